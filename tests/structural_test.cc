// Structural extensions (extra masses on compliant elements) converge to their lumped
// reference as 1/k: the registry says so for every element with "null": "rigid"
// (ParameterInfo::null_limit), and this is the test of that statement.
//
// Test bed (configs/d12_testbed.json): flywheel → coupling → dynamometer (load), and
// flywheel → disc_mount → rotec_disc (encoder). Reference: d12_simple with the
// dynamometer's and the disc's inertias added to the flywheel's, the load on the
// flywheel. Geared: a mass hung from the flywheel through a ratio g = 2.579 with its
// stiffness written in its own angle (frame "to"); reference: J/g² on the flywheel,
// and the load g·T_L on the hung mass becomes T_L on the flywheel.
//
// Scaling. Both stiffness and damping are multiplied by the factor f (c ∝ k, the
// element's relaxation time c/k fixed). With T the torque an element carries, its
// deflection obeys k(Δ + (c/k)Δ̇) = T, so Δ = O(T/k) and the lumped model's error is
// A/f + B/f² + …: clean 1/k. (Damping held fixed also gives 1/k to leading order, but
// leaves a stiff mode with damping ratio ∝ 1/√f that the BDF integrator must resolve
// step by step; with c ∝ k the stiff mode is an overdamped relaxation that BDF steps
// over.) The relative size of the 1/f² term is ~J ν²/k at the forcing's frequencies
// ν: small once the element's (scaled) mode lies far above the engine's response.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/engine.h"
#include "model/simulator.h"
#include "tests/test_utilities.h"

namespace flywheel {
namespace {

constexpr double kRpm = 30.0 / M_PI;

using flywheel_test::Src;

nlohmann::json ReadJson(const std::string& path) {
  std::ifstream f(path);
  EXPECT_TRUE(f.good()) << path;
  return nlohmann::json::parse(f);
}

// Integration and periodic-solver tolerances well below the smallest difference
// measured (the largest factor's): rtol 1e-10 puts the cycle map's noise floor near
// 5e-7 rad/s (5e-6 rpm), the periodic solve is asked for 1e-6 rad/s.
SolverOptions Tight() {
  SolverOptions o;
  o.rtol = 1e-10;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-12;
  o.atol_speed = 1e-9;
  o.atol_time = 1e-13;
  o.pss_tol_speed = 1e-6;
  o.pss_tol_angle = 1e-9;
  return o;
}

std::vector<double> EncoderSpeed(const EngineModel& m, const PeriodicResult& r) {
  const Eigen::VectorXd w = r.trace.y.col(m.omega_index(m.encoder_mass));
  return std::vector<double>(w.data(), w.data() + w.size());
}

double MaxAbsDiffRpm(const std::vector<double>& a, const std::vector<double>& b) {
  EXPECT_EQ(a.size(), b.size());
  double d = 0.0;
  for (size_t k = 0; k < std::min(a.size(), b.size()); ++k) d = std::max(d, std::abs(a[k] - b[k]));
  return d * kRpm;
}

// d12_simple with `extra` kg m² on the flywheel (the lumped reference).
EngineConfig LumpedReference(double extra) {
  nlohmann::json j = ReadJson(Src("configs/d12_simple.json"));
  for (auto& ms : j["masses"])
    if (ms["name"] == "flywheel") ms["inertia"] = ms["inertia"].get<double>() + extra;
  return ParseEngineConfig(j, Src("configs/d12_simple.json"));
}

void ScaleElement(const EngineModel& m, std::vector<double>* p, const std::string& el, double f) {
  (*p)[m.registry.Index("element." + el + ".stiffness")] *= f;
  (*p)[m.registry.Index("element." + el + ".damping")] *= f;
}

// Errors e(f) for the factors; prints them with the successive ratios.
std::vector<double> Errors(const std::string& what, const EngineConfig& cfg, const std::vector<std::string>& els,
                           const OperatingPoint& op, const std::vector<double>& ref,
                           const std::vector<double>& factors) {
  std::vector<double> e;
  for (double f : factors) {
    std::vector<double> p = cfg.params;
    for (const std::string& el : els) ScaleElement(cfg.model, &p, el, f);
    const PeriodicResult r = SolvePeriodic(cfg.model, p, op, Tight());
    EXPECT_TRUE(r.status.ok) << what << " f = " << f << ": " << r.status.message;
    e.push_back(MaxAbsDiffRpm(EncoderSpeed(cfg.model, r), ref));
    std::cout << "[1/k] " << what << ": f = " << f << "  max|d speed| = " << e.back() << " rpm"
              << (e.size() > 1 ? "  ratio " + std::to_string(e[e.size() - 2] / e.back()) : std::string()) << "  ("
              << r.iterations << " cycles)\n";
  }
  return e;
}

// Factors on k (and c) of the compliant elements: the test bed's coupling mode moves
// from 12.5 Hz to 12.5·√f Hz = 395, 1250, 3950 Hz, above the engine's response.
const std::vector<double> kFactors = {1e3, 1e4, 1e5};

// e(f) = A/f + B/f² gives e(f)/e(10f) = 10 (1 + b/f)/(1 + b/10f), b = B/A: the ratio
// differs from 10 by ≈ 9 b/f. With |b/f| ≈ ε(f) = J ν²/k(f) (the quasi-static
// expansion parameter of a mass J on a spring k driven at ν), the band is
// |ratio − 10| ≤ 10 ε(f) at the lower factor of each pair. Solver noise (≈ 5e-6 rpm)
// is below 1e-3 of the smallest error, so it does not widen the band.
void CheckOneOverK(const std::string& what, const std::vector<double>& e, double J, double k0) {
  const double nu = 3.0 * 1500.0 * M_PI / 30.0;
  for (size_t i = 0; i + 1 < e.size(); ++i) {
    const double eps = J * nu * nu / (k0 * kFactors[i]);
    const double ratio = e[i] / e[i + 1];
    EXPECT_NEAR(ratio, 10.0, 10.0 * eps) << what << ": errors at f = " << kFactors[i] << " and " << kFactors[i + 1]
                                         << " (" << e[i] << ", " << e[i + 1] << " rpm)";
    EXPECT_GT(e[i + 1], 100.0 * 5e-6) << what << ": error at the largest factor is at the noise floor";
  }
  // The next ratio is closer to 10: the 1/f² term fades (the approach is asymptotic).
  if (e.size() >= 3) {
    EXPECT_LT(std::abs(e[1] / e[2] - 10.0), std::abs(e[0] / e[1] - 10.0)) << what;
  }
}

TEST(Structural, TestBedConvergesToLumpedAsOneOverK) {
  const EngineConfig tb = LoadEngineConfig(Src("configs/d12_testbed.json"));
  const ParameterRegistry& reg = tb.model.registry;
  // The registry states the null as a limit, and the loader reads it as such.
  for (const char* el : {"coupling", "disc_mount"}) {
    const ParameterInfo& k = reg.info(reg.Index(std::string("element.") + el + ".stiffness"));
    EXPECT_FALSE(k.null_limit.empty()) << el;
    EXPECT_FALSE(k.has_null) << el << ": a rigid null is a limit, not a value";
  }
  const double extra =
      tb.params[reg.Index("mass.dynamometer.inertia")] + tb.params[reg.Index("mass.rotec_disc.inertia")];
  EXPECT_DOUBLE_EQ(extra, 3.02);
  const EngineConfig lumped = LumpedReference(extra);
  const OperatingPoint op = LoadOperatingPoint(Src("configs/operating_points/d12_1500rpm_1700Nm.json"), 6);
  const PeriodicResult rr = SolvePeriodic(lumped.model, lumped.params, op, Tight());
  ASSERT_TRUE(rr.status.ok) << rr.status.message;
  const std::vector<double> ref = EncoderSpeed(lumped.model, rr);
  const std::vector<double> e = Errors("test bed", tb, {"coupling", "disc_mount"}, op, ref, kFactors);
  // The 1/f² term relative to the 1/f term: ε(f) = J ν²/k(f), J = 3.02 kg m² (the
  // dynamometer dominates; the disc's 0.02 kg m² on a 15× stiffer mount adds 1e-3 of
  // it), ν = order 3 at 1500 rpm (the firing order, the largest excitation).
  CheckOneOverK("test bed", e, extra, tb.params[reg.Index("element.coupling.stiffness")]);
}

TEST(Structural, GearedMassConvergesToReflectedAsOneOverK) {
  constexpr double g = 2.579, Jh = 20.0;
  nlohmann::json j = ReadJson(Src("configs/d12_simple.json"));
  j["name"] = "d12_geared_mass";
  j["masses"].push_back({{"name", "hung"}, {"inertia", Jh}});
  // Stiffness in the hung mass's angle: 1.035e4·g² N m/rad, i.e. the test bed's coupling
  // once reflected to the flywheel (k/g²); damping likewise 8·g².
  j["elements"].push_back({{"name", "gear_shaft"},
                           {"from", "flywheel"},
                           {"to", "hung"},
                           {"stiffness", 1.035e4 * g * g},
                           {"damping", 8.0 * g * g},
                           {"ratio", g},
                           {"frame", "to"},
                           {"null", "rigid"}});
  j["load_mass"] = "hung";
  const EngineConfig geared = ParseEngineConfig(j, Src("configs/d12_simple.json"));
  int hung = -1;
  for (int i = 0; i < geared.model.num_masses(); ++i)
    if (geared.model.masses[i].name == "hung") hung = i;
  ASSERT_GE(hung, 0);
  ASSERT_NEAR(geared.model.rho(hung), 1.0 / g, 1e-15);  // ω_hung = ω_flywheel / g
  OperatingPoint op = LoadOperatingPoint(Src("configs/operating_points/d12_1500rpm_1700Nm.json"), 6);
  const OperatingPoint op_lumped = op;
  op.load_torque = 1700.0 * g;  // the same power at the hung mass's speed ω/g
  const EngineConfig lumped = LumpedReference(Jh / (g * g));
  const PeriodicResult rr = SolvePeriodic(lumped.model, lumped.params, op_lumped, Tight());
  ASSERT_TRUE(rr.status.ok) << rr.status.message;
  const std::vector<double> ref = EncoderSpeed(lumped.model, rr);
  const std::vector<double> e = Errors("geared", geared, {"gear_shaft"}, op, ref, kFactors);
  // In the hung mass's own angle: J ν²/k with ν/g its speed, = (J/g²) ν²/(k/g²).
  CheckOneOverK("geared", e, Jh / (g * g),
                geared.params[geared.model.registry.Index("element.gear_shaft.stiffness")] / (g * g));
}

}  // namespace
}  // namespace flywheel
