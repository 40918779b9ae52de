// The staged element law (clutch-damper stiffness stages): curve properties, equivalence
// with a linear element for a straight curve, energy, and the staged truck driveline.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>

#include "io/config.h"
#include "io/json_reader.h"
#include "model/modal.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

const std::string kSrc = FLYWHEEL_SOURCE_DIR;
constexpr double kDeg = M_PI / 180.0;

TEST(StageCurve, InterpolatesKnotsMonotoneAndC1) {
  StageCurve c;
  const std::vector<double> x{-5 * kDeg, -3 * kDeg, 0.0, 5.5 * kDeg, 10 * kDeg};
  const std::vector<double> y{-1000, -30, 0, 50, 3500};
  c.Build(x, y, 1700.0);
  for (size_t i = 0; i < x.size(); ++i) {
    double v, s;
    c.Eval(x[i], &v, &s);
    EXPECT_NEAR(v, y[i], 1e-9 * 3500) << i;
  }
  // Monotone, and C¹: left and right slopes agree at every knot (h = 1e-9 rad; the
  // cubic's second derivative is bounded by ~6|Δy|/h_k² ≈ 1e7 N m/rad², so the slope
  // changes by < 1e-1 over 2h — compare to 1e-3 of the stiff stage's 4.4e4).
  double prev = -1e300;
  for (double d = -8 * kDeg; d <= 13 * kDeg; d += 0.01 * kDeg) {
    double v, s;
    c.Eval(d, &v, &s);
    EXPECT_GE(v, prev - 1e-9);
    EXPECT_GE(s, -1e-9);
    prev = v;
  }
  for (double xk : x) {
    double v1, s1, v2, s2;
    c.Eval(xk - 1e-9, &v1, &s1);
    c.Eval(xk + 1e-9, &v2, &s2);
    EXPECT_NEAR(s1, s2, 44.0) << xk;
    EXPECT_NEAR(v1, v2, 1e-3);
  }
  // Linearisation point: F(Δ_lin) = 1700 N m on the stiff stage.
  double v, s;
  c.Eval(c.linearise_at, &v, &s);
  EXPECT_NEAR(v, 1700.0, 1e-6);
  EXPECT_GT(c.linearise_at, 5.5 * kDeg);
  EXPECT_LT(c.linearise_at, 10 * kDeg);
  // The integral is the antiderivative: d/dΔ ∫F = F (central difference, h = 1e-6 rad:
  // truncation h²|F''|/6 ≈ 2e-6 N m against F ~ 1e3).
  for (double d : {-4 * kDeg, 2 * kDeg, 7 * kDeg, 12 * kDeg}) {
    const double h = 1e-6;
    const double fd = (c.Integral(d + h) - c.Integral(d - h)) / (2 * h);
    c.Eval(d, &v, &s);
    EXPECT_NEAR(fd, v, 1e-4 * std::max(1.0, std::abs(v))) << d;
  }
}

nlohmann::json Simple() {
  return ReadJsonFile(kSrc + "/configs/d12_simple.json");
}

// A straight curve through the origin with slope k equals a linear element of stiffness k.
TEST(StagedLaw, StraightCurveEqualsLinearElement) {
  const double k = 1.3e4;  // d12_simple's damper stiffness
  nlohmann::json lin = Simple(), st = Simple();
  for (auto& e : st["elements"])
    if (e["name"] == "damper") {
      e["stiffness"] = 0.0;
      e["law"] = {{"type", "staged"},
                  {"deflection_deg", {-20.0, 0.0, 20.0}},
                  {"torque", {-k * 20 * kDeg, 0.0, k * 20 * kDeg}},
                  {"linearise_at_torque", 0.0}};
    }
  const EngineConfig a = ParseEngineConfig(lin, kSrc + "/configs/d12_simple.json");
  const EngineConfig b = ParseEngineConfig(st, kSrc + "/configs/d12_simple.json");
  const OperatingPoint op = LoadOperatingPoint(kSrc + "/configs/operating_points/d12_1500rpm_1700Nm.json", 6);
  SolverOptions so;
  so.rtol = 1e-10;
  so.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  so.atol_speed = 1e-9;
  so.atol_angle = 1e-12;
  so.pss_tol_speed = 1e-6;  // ≈ 1e-5 rpm cycle-map residual
  const PeriodicResult ra = SolvePeriodic(a.model, a.params, op, so);
  const PeriodicResult rb = SolvePeriodic(b.model, b.params, op, so);
  ASSERT_TRUE(ra.status.ok) << ra.status.message;
  ASSERT_TRUE(rb.status.ok) << rb.status.message;
  // Same equations (the curve is exactly linear inside its end knots), reached by
  // different chord paths (the staged law rebuilds its chord from orbit tangents): they
  // agree to the periodic solve's tolerance, 1e-6 rad/s residual amplified by at most
  // the slow mode's 1/(1 − μ) ≈ 30 → 3e-5 rad/s ≈ 3e-4 rpm; bound 5e-4 rpm.
  double dmax = 0;
  const int e = a.model.encoder_mass;
  for (int i = 0; i < ra.trace.y.rows(); ++i)
    dmax = std::max(dmax, std::abs(ra.trace.y(i, a.model.omega_index(e)) - rb.trace.y(i, b.model.omega_index(e))));
  EXPECT_LT(dmax * 30 / M_PI, 5e-4);
  // Modal: the tangent of the straight curve is k.
  const ModalResult ma = ComputeModes(a.model, a.params), mb = ComputeModes(b.model, b.params);
  for (size_t i = 0; i < ma.modes.size(); ++i)
    EXPECT_NEAR(ma.modes[i].frequency_hz, mb.modes[i].frequency_hz, 1e-9 * (1 + ma.modes[i].frequency_hz));
  // The curve gain is differentiable at its null: ∂f/∂g = F(Δ)·(torque path) ≠ 0.
  const int gi = b.model.registry.Index("element.damper.curve_gain");
  EXPECT_EQ(b.model.registry.info(gi).param, Parametrisation::kLinear);
  OperatingInputs in{&op.pressure, rb.load_torque, rb.friction_scale};
  const int n = b.model.num_states(), np = static_cast<int>(b.params.size());
  std::vector<double> dfdp(n * np);
  Eigen::VectorXd y = rb.trace.y.row(40).transpose();
  ASSERT_TRUE(RhsJacobians(b.model, b.params, in, rb.trace.theta[40], y.data(), nullptr, dfdp.data()));
  double colmax = 0;
  for (int r = 0; r < n; ++r) colmax = std::max(colmax, std::abs(dfdp[r * np + gi]));
  EXPECT_GT(colmax, 0.0);
}

// Energy conservation with the staged clutch, all damping, gas and load off.
TEST(StagedLaw, EnergyConservedWithoutDissipation) {
  const EngineConfig c = LoadEngineConfig(kSrc + "/configs/d12_truck_moa_staged.json");
  std::vector<double> p = c.params;
  for (const auto& e : c.model.registry.entries())
    if (e.name.find(".damping") != std::string::npos || e.name.find("absolute_damping") != std::string::npos)
      p[c.model.registry.Index(e.name)] = 0.0;
  PressureSet flat;
  flat.traces.push_back(PeriodicHermite({0.0, 1.0, 2.0, 3.0}, {1e5, 1e5, 1e5, 1e5}, 4 * M_PI));
  flat.trace_of_cylinder.assign(6, 0);
  OperatingInputs in{&flat, 0.0, 0.0};
  Eigen::VectorXd y = RigidState(c.model, 157.0);
  // Wind the clutch onto its stiff stage (deflection 8°) and let it swing.
  const int trans = [&] {
    for (int i = 0; i < c.model.num_masses(); ++i)
      if (c.model.masses[i].name == "transmission") return i;
    return -1;
  }();
  ASSERT_GE(trans, 0);
  y[c.model.q_index(trans)] = -8 * kDeg;
  SolverOptions so;
  so.rtol = 1e-10;
  so.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  so.atol_angle = 1e-12;
  so.atol_speed = 1e-9;
  CycleIntegrator integ(c.model, so);
  Eigen::VectorXd ye;
  auto energy = [&](const Eigen::VectorXd& s, double th) {
    std::vector<double> t(c.model.num_masses()), o(c.model.num_masses());
    Unpack(c.model, th, s.data(), t.data(), o.data());
    return KineticEnergy(c.model, p, t.data(), o.data()) + PotentialEnergy(c.model, p, t.data());
  };
  const double e0 = energy(y, 0.0);
  ASSERT_TRUE(integ.Integrate(p, in, y, 0.0, 4 * M_PI, nullptr, nullptr, &ye).ok);
  const double e1 = energy(ye, 4 * M_PI);
  EXPECT_LT(std::abs(e1 - e0) / e0, 1e-7);
  // Not trivially conserved: the clutch's strain energy changed a lot.
  std::vector<double> t0(c.model.num_masses()), o0(c.model.num_masses());
  Unpack(c.model, 0.0, y.data(), t0.data(), o0.data());
  EXPECT_GT(PotentialEnergy(c.model, p, t0.data()), 10.0);
}

// The staged truck: periodic steady state within 5 cycle-equivalents, energy closes.
TEST(StagedLaw, TruckPeriodicSteadyState) {
  const EngineConfig c = LoadEngineConfig(kSrc + "/configs/d12_truck_moa_staged.json");
  const OperatingPoint op = LoadOperatingPoint(c.default_operating_point, 6);
  const PeriodicResult r = SolvePeriodic(c.model, c.params, op, SolverOptions());
  ASSERT_TRUE(r.status.ok) << r.status.message;
  // Chord cycles as before; the default's (RK4) step-doubling certification adds a solve at
  // twice the steps (2 cycle-equivalents per cycle it takes, at most 3).
  EXPECT_LE(r.iterations, 5);
  EXPECT_LE(r.cycle_equivalents, (r.method == "rk4" || r.method == "abm4") ? 5.0 + 6.0 : 5.0);
  EXPECT_NEAR(r.mean_speed * 30 / M_PI, 1500.0, 1e-3);
  const double imb = r.gas_work + r.extension_work - r.load_work - r.dissipated_absolute - r.dissipated_relative;
  EXPECT_LT(std::abs(imb) / r.gas_work, 1e-5);
  // The clutch sits on its stiff stage: mean element torque ≈ 1700 N m engine torque.
  const OperatingInputs in{&op.pressure, r.load_torque, r.friction_scale};
  const TraceSignals s = ComputeSignals(c.model, c.params, in, r.trace);
  int ci = -1;
  for (size_t e = 0; e < c.model.elements.size(); ++e)
    if (c.model.elements[e].name == "clutch") ci = static_cast<int>(e);
  ASSERT_GE(ci, 0);
  EXPECT_NEAR(s.element_torque.col(ci).mean(), 1700.0, 20.0);
}

}  // namespace
}  // namespace flywheel
