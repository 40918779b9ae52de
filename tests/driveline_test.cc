// Drivelines: the test bed (configs/d12_testbed.json) and the two truck sets
// (configs/d12_truck_moa.json, configs/d12_truck_mike.json: gear 10 = 1.0 and a
// final drive of 2.579 with the drive shafts written in the wheels' angle, frame "to").
//
//  (a) the test bed's lightly damped 12.5 Hz mode (thesis 4.3: the half order of 1500 rpm);
//  (b) MOA's lightly damped 8.3 Hz mode (the half order of 1000 rpm) and MIKE's
//      absence of lightly damped modes near the half orders (thesis table 3.3);
//  (c) K and C of the geared models are symmetric and are the Hessians of the
//      potential and dissipation functions ½ Σ k Δ², ½ Σ c Δ̇²;
//  (d) the same driveline reflected to the crankshaft's angle is the same model:
//      same flywheel speed, same modes;
//  (e) energy is conserved by the geared driveline with damping, gas and load off;
//  (f) the periodic solver converges for both trucks in ≤ 5 cycle-equivalents.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/engine.h"
#include "model/modal.h"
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

const char* kTrucks[] = {"d12_truck_moa", "d12_truck_mike"};

EngineConfig Truck(const std::string& name) {
  return LoadEngineConfig(Src("configs/" + name + ".json"));
}

OperatingPoint TruckOp() {
  return LoadOperatingPoint(Src("configs/operating_points/d12_truck_1500rpm_1700Nm.json"), 6);
}

void PrintModes(const std::string& name, const ModalResult& r) {
  std::cout << "[modes] " << name << " undamped:";
  for (const Mode& md : r.modes) std::cout << " " << md.frequency_hz;
  std::cout << " Hz\n[modes] " << name << " damped (Hz, zeta):";
  for (const DampedMode& d : r.damped_modes) std::cout << " (" << d.frequency_hz << ", " << d.damping_ratio << ")";
  std::cout << "\n";
}

// ---- (a), (b) modes ---------------------------------------------------------------------
// Modes of the model linearised with mean inertias at the configs' own absolute
// damping (friction_scale 1; the throws' 0.3 N m s/rad move driveline modes by < 1e-3).

TEST(Driveline, TestBedHasLightlyDampedHalfOrderMode) {
  const EngineConfig tb = LoadEngineConfig(Src("configs/d12_testbed.json"));
  const ModalResult r = ComputeModes(tb.model, tb.params, 1.0);
  PrintModes("d12_testbed", r);
  int found = 0;
  for (const DampedMode& d : r.damped_modes)
    if (std::abs(d.frequency_hz - 12.5) <= 0.3) {
      ++found;
      EXPECT_LT(d.damping_ratio, 0.05) << "test-bed mode at " << d.frequency_hz << " Hz";
      EXPECT_GT(d.damping_ratio, 0.0);
      std::cout << "[modes] d12_testbed: half-order mode " << d.frequency_hz << " Hz, zeta " << d.damping_ratio << "\n";
    }
  EXPECT_EQ(found, 1) << "one damped mode at 12.5 +- 0.3 Hz";
  // Two-mass check of that mode: J_e on the engine side (flywheel, throws, damper and
  // the crank-slider's mean inertia) against the dynamometer on the coupling:
  // f = √(k (J_e + J_d)/(J_e J_d))/2π, within the engine's own flexibility (≤ 2 %).
  const std::vector<double> Jm = MeanInertias(tb.model, tb.params);
  double je = 0.0;
  for (int i = 0; i < tb.model.num_masses(); ++i)
    if (tb.model.masses[i].name != "dynamometer") je += Jm[i];
  const double jd = tb.params[tb.model.registry.Index("mass.dynamometer.inertia")];
  const double k = tb.params[tb.model.registry.Index("element.coupling.stiffness")];
  const double f2 = std::sqrt(k * (je + jd) / (je * jd)) / (2 * M_PI);
  for (const DampedMode& d : r.damped_modes) {
    if (std::abs(d.frequency_hz - 12.5) <= 0.3) {
      EXPECT_NEAR(d.natural_hz, f2, 0.02 * f2);
      std::cout << "[modes] d12_testbed: two-mass estimate " << f2 << " Hz, natural " << d.natural_hz << " Hz\n";
    }
  }
}

TEST(Driveline, MoaHasLightlyDampedModeAtHalfOrderOf1000rpm) {
  const EngineConfig t = Truck("d12_truck_moa");
  const ModalResult r = ComputeModes(t.model, t.params, 1.0);
  PrintModes("d12_truck_moa", r);
  int found = 0;
  for (const DampedMode& d : r.damped_modes)
    if (std::abs(d.frequency_hz - 8.3) <= 0.4 && d.damping_ratio < 0.05) {
      ++found;
      std::cout << "[modes] d12_truck_moa: " << d.frequency_hz << " Hz, zeta " << d.damping_ratio << "\n";
    }
  EXPECT_EQ(found, 1) << "one damped mode with zeta < 0.05 at 8.3 +- 0.4 Hz";
}

// Half orders n = 0.5, 1.5 at 1000, 1500, 1900 rpm: f = n·rpm/60. A mode "near" one is
// within ±15 % in damped frequency. Returns the lightly damped (ζ < 0.1) ones.
std::vector<std::string> LightModesNearHalfOrders(const ModalResult& r) {
  std::vector<std::string> hits;
  for (double rpm : {1000.0, 1500.0, 1900.0})
    for (double n : {0.5, 1.5}) {
      const double f = n * rpm / 60.0;
      for (const DampedMode& d : r.damped_modes)
        if (std::abs(d.frequency_hz - f) <= 0.15 * f && d.damping_ratio < 0.1)
          hits.push_back(std::to_string(d.frequency_hz) + " Hz (zeta " + std::to_string(d.damping_ratio) +
                         ") near order " + std::to_string(n) + " at " + std::to_string(rpm) + " rpm");
    }
  return hits;
}

TEST(Driveline, MikeHasNoLightlyDampedModeNearHalfOrders) {
  const EngineConfig t = Truck("d12_truck_mike");
  const ModalResult r = ComputeModes(t.model, t.params, 1.0);
  PrintModes("d12_truck_mike", r);
  const std::vector<std::string> hits = LightModesNearHalfOrders(r);
  for (const std::string& h : hits) ADD_FAILURE() << "MIKE: " << h;
  // The bands are not empty of modes: MIKE's driveline modes lie in them, damped.
  int in_band = 0;
  for (const DampedMode& d : r.damped_modes)
    if (d.frequency_hz > 0.85 * 0.5 * 1000 / 60 && d.frequency_hz < 1.15 * 1.5 * 1900 / 60) ++in_band;
  EXPECT_GE(in_band, 1);
  // The criterion discriminates: MOA fails it (its 8.3 Hz mode).
  const EngineConfig moa = Truck("d12_truck_moa");
  EXPECT_FALSE(LightModesNearHalfOrders(ComputeModes(moa.model, moa.params, 1.0)).empty());
}

// ---- (c) symmetry and the energy functions -----------------------------------------------

// K from V(θ) = PotentialEnergy (½ Σ k Δ², Δ in each element's frame): V is quadratic,
// so the central second difference (V(+,+) − V(+,−) − V(−,+) + V(−,−))/4h² is exact up
// to rounding: ε·V/h² with V ~ k h², i.e. ~1e-15·k. Tolerance 1e-9 of max |K|. The
// same with the stiffnesses replaced by the dampings gives the relative part of C
// (D = ½ Σ c Δ̇² has the same form in θ̇); C − that is diagonal (absolute dampers).
Eigen::MatrixXd Hessian(const EngineModel& m, const std::vector<double>& p) {
  const int n = m.num_masses();
  const double h = 1e-3;
  Eigen::MatrixXd H(n, n);
  std::vector<double> th(n, 0.0);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      double acc = 0.0;
      for (int si : {1, -1})
        for (int sj : {1, -1}) {
          std::fill(th.begin(), th.end(), 0.0);
          th[i] += si * h;
          th[j] += sj * h;
          acc += si * sj * PotentialEnergy(m, p, th.data());
        }
      H(i, j) = acc / (4 * h * h);
    }
  return H;
}

TEST(Driveline, GearedStiffnessAndDampingAreSymmetricHessians) {
  for (const char* name : kTrucks) {
    const EngineConfig t = Truck(name);
    const EngineModel& m = t.model;
    const LinearModel L = Linearise(m, t.params, 1.0);
    const double kmax = L.K.cwiseAbs().maxCoeff(), cmax = L.C.cwiseAbs().maxCoeff();
    EXPECT_LE((L.K - L.K.transpose()).cwiseAbs().maxCoeff(), 1e-12 * kmax) << name;
    EXPECT_LE((L.C - L.C.transpose()).cwiseAbs().maxCoeff(), 1e-12 * cmax) << name;
    EXPECT_LE((L.K - Hessian(m, t.params)).cwiseAbs().maxCoeff(), 1e-9 * kmax) << name;
    std::vector<double> pc = t.params;
    for (const Element& el : m.elements) pc[el.stiffness] = t.params[el.damping];
    const Eigen::MatrixXd Crel = L.C - L.C_abs;
    EXPECT_LE((Crel - Hessian(m, pc)).cwiseAbs().maxCoeff(), 1e-9 * cmax) << name;
    EXPECT_TRUE(L.C_abs.isDiagonal());
    // The frame-"to" drive shafts in closed form: Δ = θ_fd/g − θ_w, so
    // K(fd,fd) ∋ k/g², K(fd,w) = −k/g, K(w,w) = k + k_tyre.
    int fd = -1, w = -1;
    for (int i = 0; i < m.num_masses(); ++i) {
      if (m.masses[i].name == "final_drive") fd = i;
      if (m.masses[i].name == "wheels") w = i;
    }
    ASSERT_GE(fd, 0);
    ASSERT_GE(w, 0);
    const double g = 2.579;
    const double k = t.params[m.registry.Index("element.drive_shafts.stiffness")];
    const double kp = t.params[m.registry.Index("element.propshaft.stiffness")];
    const double kt = t.params[m.registry.Index("element.tyres.stiffness")];
    const double c = t.params[m.registry.Index("element.drive_shafts.damping")];
    EXPECT_NEAR(L.K(fd, w), -k / g, 1e-12 * k) << name;
    EXPECT_NEAR(L.K(fd, fd), kp + k / (g * g), 1e-12 * kp) << name;
    EXPECT_NEAR(L.K(w, w), k + kt, 1e-12 * kt) << name;
    EXPECT_NEAR(L.C(fd, w), -c / g, 1e-12 * c) << name;
    EXPECT_NEAR(m.rho(w), 1.0 / g, 1e-15) << name;
  }
}

// ---- (d) the reflected model ---------------------------------------------------------------

// The same driveline in the crankshaft's angle φ_i = θ_i/ρ_i (ρ_i = ω_i/ω_flywheel in
// rigid rotation): T = ½ Σ J_i ρ_i² φ̇_i², and an element with Δ = a θ_from − b θ_to
// (a = 1, b = g in frame "from"; a = 1/g, b = 1 in frame "to") has a ρ_from = b ρ_to,
// so Δ = a ρ_from (φ_from − φ_to): stiffness and damping (a ρ_from)² k, c, ratio 1.
// Absolute damping c_i ρ_i², load torque T_L ρ_load. For the trucks: wheels and
// rollers J/g², drive shafts and tyres k/g², c/g², load 4384.3/2.579 = 1700 N m.
nlohmann::json TruckJson(const std::string& name) {
  nlohmann::json j = ReadJson(Src("configs/d12_simple.json"));
  const nlohmann::json t = ReadJson(Src("configs/" + name + ".json"));
  EXPECT_EQ(t["base"], "d12_simple.json");
  for (const auto& ms : t["masses"]) j["masses"].push_back(ms);
  for (const auto& el : t["elements"]) j["elements"].push_back(el);
  j["name"] = t["name"];
  j["load_mass"] = t["load_mass"];
  return j;
}

nlohmann::json Reflect(const nlohmann::json& geared, const EngineModel& m) {
  nlohmann::json j = geared;
  auto index = [&](const std::string& nm) {
    for (int i = 0; i < m.num_masses(); ++i)
      if (m.masses[i].name == nm) return i;
    ADD_FAILURE() << "no mass " << nm;
    return 0;
  };
  for (auto& ms : j["masses"]) {
    const double r = m.rho(index(ms["name"]));
    ms["inertia"] = ms["inertia"].get<double>() * r * r;
    if (ms.contains("absolute_damping")) ms["absolute_damping"] = ms["absolute_damping"].get<double>() * r * r;
  }
  for (auto& el : j["elements"]) {
    const double g = el.value("ratio", 1.0);
    const bool to = el.value("frame", std::string("from")) == "to";
    const double s = (to ? 1.0 / g : 1.0) * m.rho(index(el["from"]));
    el["stiffness"] = el["stiffness"].get<double>() * s * s;
    if (el.contains("damping")) el["damping"] = el["damping"].get<double>() * s * s;
    el["ratio"] = 1.0;
    el["frame"] = "from";
  }
  j["name"] = geared["name"].get<std::string>() + "_reflected";
  return j;
}

// Same flywheel speed: the two models are one ODE in different coordinates, but the
// integrators differ (absolute tolerances act on θ_i vs φ_i), so they agree to the
// solver's accuracy, not bit for bit. With rtol 1e-10 the cycle map's noise is
// ≈ 5e-7 rad/s and the periodic solve is asked for 1e-6 rad/s (1e-5 rpm) on each:
// tolerance 2e-5 rpm on the trace (both errors), 1e-7 on the friction scale
// (δω/ω̄ for δω = 2e-6 rad/s, ×10). Undamped modes: J̄^{-1/2} K J̄^{-1/2} is the same
// symmetric matrix in both coordinates up to rounding, so the frequencies agree to
// 1e-9 relative. Damped modes come from the non-symmetric first-order matrix A, which
// differs between the coordinates by a diagonal similarity; the eigensolver's backward
// error moves an eigenvalue λ by ~κ ε ‖A‖ with ‖A‖ ≈ ω_max² (the stiffest mode), so
// its relative error is ~κ ε ω_max²/|λ|: 2e-10·κ at 36 Hz, larger for lower modes
// (the engine's own damper mode at 36 Hz, which no reflection touches, differs by
// 3e-9: rounding alone). Tolerance 256 ε ω_max²/|λ| on f (relative) and on ζ
// (absolute), i.e. κ up to ~256: 1.4e-9 at 1.2 kHz, 9e-8 at 36 Hz, 4e-7 at 8 Hz. A
// reflection error (a g missing anywhere) moves the driveline modes by ≥ 1e-3.
TEST(Driveline, ReflectedTruckIsTheSameModel) {
  const OperatingPoint op = TruckOp();
  for (const char* name : kTrucks) {
    const EngineConfig loaded = Truck(name);
    const nlohmann::json gj = TruckJson(name);
    const EngineConfig geared = ParseEngineConfig(gj, Src("configs/d12_simple.json"));
    // The JSON assembled here is the loader's merged config: same registry, same values.
    ASSERT_EQ(geared.params, loaded.params) << name;
    const EngineConfig refl = ParseEngineConfig(Reflect(gj, geared.model), Src("configs/d12_simple.json"));
    for (int i = 0; i < refl.model.num_masses(); ++i) EXPECT_EQ(refl.model.rho(i), 1.0) << name;
    const double g = 2.579;
    EXPECT_NEAR(refl.params[refl.model.registry.Index("mass.wheels.inertia")], 180.6 / (g * g), 1e-12);
    EXPECT_NEAR(refl.params[refl.model.registry.Index("element.tyres.stiffness")], 1e6 / (g * g), 1e-6);

    const ModalResult mg = ComputeModes(geared.model, geared.params, 1.0);
    const ModalResult mr = ComputeModes(refl.model, refl.params, 1.0);
    ASSERT_EQ(mg.modes.size(), mr.modes.size());
    ASSERT_EQ(mg.damped_modes.size(), mr.damped_modes.size());
    const double fmax = mg.modes.back().frequency_hz;
    for (size_t k = 0; k < mg.modes.size(); ++k)  // the rigid mode is 0 in both (abs. floor)
      EXPECT_NEAR(mg.modes[k].frequency_hz, mr.modes[k].frequency_hz,
                  std::max(1e-9 * mg.modes[k].frequency_hz, 1e-12 * fmax))
          << name << " mode " << k;
    const double wmax2 = std::pow(2 * M_PI * fmax, 2);
    for (size_t k = 0; k < mg.damped_modes.size(); ++k) {
      const double tol = 256.0 * 2.2e-16 * wmax2 / (2 * M_PI * mg.damped_modes[k].natural_hz);
      EXPECT_NEAR(mg.damped_modes[k].frequency_hz, mr.damped_modes[k].frequency_hz,
                  tol * mg.damped_modes[k].frequency_hz)
          << name << " damped mode " << k;
      EXPECT_NEAR(mg.damped_modes[k].damping_ratio, mr.damped_modes[k].damping_ratio, tol)
          << name << " damping ratio " << k;
    }

    SolverOptions opt;
    opt.rtol = 1e-10;
    opt.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
    opt.atol_angle = 1e-12;
    opt.atol_speed = 1e-9;
    opt.atol_time = 1e-13;
    opt.pss_tol_speed = 1e-6;
    opt.pss_tol_angle = 1e-9;
    OperatingPoint opr = op;
    opr.load_torque = op.load_torque / g;  // 1700 N m on the reflected rollers
    const PeriodicResult rg = SolvePeriodic(geared.model, geared.params, op, opt);
    const PeriodicResult rr = SolvePeriodic(refl.model, refl.params, opr, opt);
    ASSERT_TRUE(rg.status.ok) << rg.status.message;
    ASSERT_TRUE(rr.status.ok) << rr.status.message;
    const int eg = geared.model.omega_index(geared.model.encoder_mass);
    const int er = refl.model.omega_index(refl.model.encoder_mass);
    const double d = (rg.trace.y.col(eg) - rr.trace.y.col(er)).cwiseAbs().maxCoeff() * kRpm;
    const double range = (rg.trace.y.col(eg).maxCoeff() - rg.trace.y.col(eg).minCoeff()) * kRpm;
    EXPECT_LE(d, 2e-5) << name;
    EXPECT_NEAR(rg.friction_scale, rr.friction_scale, 1e-7 * rg.friction_scale) << name;
    // The wheels' speed: geared ω_w = reflected φ̇_w / g.
    int w = -1;
    for (int i = 0; i < geared.model.num_masses(); ++i)
      if (geared.model.masses[i].name == "wheels") w = i;
    const double dw = (rg.trace.y.col(geared.model.omega_index(w)) - rr.trace.y.col(refl.model.omega_index(w)) / g)
                          .cwiseAbs()
                          .maxCoeff() *
                      kRpm;
    EXPECT_LE(dw, 2e-5) << name;
    std::cout << "[reflect] " << name << ": max |d flywheel speed| = " << d << " rpm (trace range " << range
              << " rpm), wheels " << dw << " rpm, friction scale " << rg.friction_scale << " vs " << rr.friction_scale
              << ", cycles " << rg.iterations << "/" << rr.iterations << "\n";
  }
}

// ---- (e) energy conservation of the geared driveline ----------------------------------------

// Damping, gas and load off: E = Σ ½ J_i(θ) ω_i² + ½ Σ k Δ² is constant. The drift is
// the integrator's (rtol 1e-10: ~1e-8 of E, see conrod_test); bound 1e-6 of E. E is
// dominated by the rigid rotation (½·Σ J ρ² ω² ≈ 1.3e6 J), so the test is made
// sensitive by twisting the driveline: ≈ 300 J of strain energy swing between the
// shafts; the drift must also be below 1e-3 of that exchange. A wrong gear factor in
// an element's torque (−aT on from, +bT on to) does work (a ω_from − b ω_to ≠ Δ̇)
// of the order of the exchange.
TEST(Driveline, GearedDrivelineConservesEnergy) {
  for (const char* name : kTrucks) {
    const EngineConfig t = Truck(name);
    const EngineModel& m = t.model;
    std::vector<double> p = t.params;
    for (const Mass& ms : m.masses) p[ms.absolute_damping] = 0.0;
    for (const Element& el : m.elements) p[el.damping] = 0.0;
    PressureSet gas;  // absolute pressure = crankcase pressure: no gas torque
    gas.traces.push_back(PeriodicHermite({0.0, 1.0, 2.0, 3.0}, {1e5, 1e5, 1e5, 1e5}, 4.0 * M_PI));
    gas.trace_of_cylinder.assign(m.cylinders.size(), 0);
    gas.crankcase_pressure = 1e5;
    OperatingInputs in;
    in.pressure = &gas;
    in.load_torque = 0.0;
    in.friction_scale = 0.0;
    Eigen::VectorXd y0 = RigidState(m, 1500.0 * M_PI / 30.0);
    auto qi = [&](const std::string& nm) {
      for (int i = 0; i < m.num_masses(); ++i)
        if (m.masses[i].name == nm) return m.q_index(i);
      return -1;
    };
    // Twists (q_i = θ_i − ρ_i θ_flywheel): clutch 0.05, propshaft 0.01, drive shafts
    // 0.05 rad (wheel angle), tyres 0.01 rad.
    const double g = 2.579;
    y0[qi("transmission")] = -0.05;
    y0[qi("final_drive")] = -0.06;
    y0[qi("wheels")] = -0.06 / g - 0.05;
    y0[qi("rollers")] = -0.06 / g - 0.06;
    SolverOptions opt;
    opt.rtol = 1e-10;
    opt.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
    opt.atol_angle = 1e-12;
    opt.atol_speed = 1e-9;
    opt.atol_time = 1e-13;
    CycleIntegrator integ(m, opt);
    const int cycles = 3;
    std::vector<double> grid;
    for (int k = 0; k <= cycles * 360; ++k) grid.push_back(k * 2.0 * M_PI / 180.0);
    Eigen::MatrixXd out;
    Eigen::VectorXd yend;
    const SimStatus st = integ.Integrate(p, in, y0, 0.0, grid.back(), &grid, &out, &yend);
    ASSERT_TRUE(st.ok) << name << ": " << st.message;
    std::vector<double> th(m.num_masses()), om(m.num_masses());
    auto energy = [&](double the, const Eigen::VectorXd& y, double* pe) {
      Unpack(m, the, y.data(), th.data(), om.data());
      *pe = PotentialEnergy(m, p, th.data());
      return KineticEnergy(m, p, th.data(), om.data()) + *pe;
    };
    double pe0;
    const double e0 = energy(0.0, y0, &pe0);
    double drift = 0.0, pe_lo = pe0, pe_hi = pe0;
    for (size_t k = 0; k < grid.size(); ++k) {
      double pe;
      const double e = energy(grid[k], out.row(k).transpose(), &pe);
      drift = std::max(drift, std::abs(e - e0));
      pe_lo = std::min(pe_lo, pe);
      pe_hi = std::max(pe_hi, pe);
    }
    std::cout << "[energy] " << name << ": E " << e0 << " J, strain energy " << pe_lo << " .. " << pe_hi
              << " J, max drift " << drift << " J (" << drift / e0 << " relative)\n";
    EXPECT_LT(drift / e0, 1e-6) << name;
    EXPECT_GT(pe_hi - pe_lo, 100.0) << name;
    EXPECT_LT(drift, 1e-3 * (pe_hi - pe_lo)) << name;
  }
}

// ---- (f) periodic steady state ----------------------------------------------------------------

TEST(Driveline, TruckPeriodicSolveConvergesFast) {
  const OperatingPoint op = TruckOp();
  const SolverOptions opt;
  for (const char* name : kTrucks) {
    const EngineConfig t = Truck(name);
    const PeriodicResult r = SolvePeriodic(t.model, t.params, op, opt);
    ASSERT_TRUE(r.status.ok) << name << ": " << r.status.message;
    // The chord iteration's cycles at the returned method; with the default (RK4) the
    // step-doubling certification adds a solve at twice the steps (2 cycle-equivalents
    // per cycle it takes: 3 + 2·2 = 7 here).
    EXPECT_LE(r.iterations, 5) << name;
    EXPECT_LE(r.cycle_equivalents, (r.method == "rk4" || r.method == "abm4") ? 5.0 + 2.0 * 3 : 5.0) << name;
    EXPECT_NEAR(r.mean_speed, op.mean_speed, opt.pss_tol_speed) << name;
    // Load work at the rollers: 4384.3 N m over 4π/2.579 rad = 1700 N m · 4π.
    EXPECT_NEAR(r.load_work, 1700.0 * 4.0 * M_PI, 1e-6 * r.load_work) << name;
    // Energy balance through the gears (as in variants_test: 1e-5 of the gas work).
    EXPECT_NEAR(r.gas_work + r.extension_work, r.load_work + r.dissipated_absolute + r.dissipated_relative,
                1e-5 * r.gas_work)
        << name;
    std::cout << "[pss] " << name << ": " << r.iterations << " cycles, residuals";
    for (double x : r.residual_history) std::cout << " " << x;
    const int e = t.model.omega_index(t.model.encoder_mass);
    std::cout << " rad/s; friction scale " << r.friction_scale << "; flywheel speed "
              << r.trace.y.col(e).minCoeff() * kRpm << " .. " << r.trace.y.col(e).maxCoeff() * kRpm << " rpm\n";
  }
}

}  // namespace
}  // namespace flywheel
