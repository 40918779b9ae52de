// A very stiff shaft behaves as one body: the simulator against rigid-body closed forms.
//
// (a) Two masses J_a (absolute damping c) and J_b (constant load T_L < 0, i.e. a
//     driving torque) on a stiff element. The rigid body J = J_a + J_b obeys
//     J ω̇ = −c ω − T_L:  ω(t) = ω∞ + (ω0 − ω∞) e^{−t/τ},  τ = J/c,  ω∞ = −T_L/c,
//     θ(t) = ω∞ t + (ω0 − ω∞) τ (1 − e^{−t/τ}).
//     The encoder angle is the independent variable and t a state, so both the speed
//     and the passage time of each angle are checked.
// (b) Crank-slider throws without gas or damping: energy E = ½ J_tot(θ) ω² is
//     conserved, so ω(θ) = √(2E / J_tot(θ)),
//     J_tot(θ) = Σ J_i + Σ_c (m_B r² + m_A s'(θ − ψ_c)²).
//     The elastic model departs from it by the twist the inertia torques need: from
//     the quasi-static twisted start the speed error is the quasi-static one, ∝ 1/k;
//     from an untwisted (rigid) start an undamped free vibration of angle amplitude
//     ∝ T/k at ω_n ∝ √k adds a speed error ∝ 1/√k. Both rates are asserted.
#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/kinematics.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

using nlohmann::json;
constexpr double kCycle = 4.0 * M_PI;

SolverOptions Tight() {
  SolverOptions o;
  o.rtol = 1e-10;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-12;
  o.atol_speed = 1e-10;
  o.atol_time = 1e-13;
  return o;
}

// ---------------------------------------------------------------------------
// (a) Two masses, absolute damping and constant load.
// ---------------------------------------------------------------------------
constexpr double kJa = 0.6, kJb = 0.4, kC = 2.0, kTL = -200.0, kW0 = 150.0;

struct TwoMassError {
  double speed = 0.0, angle = 0.0, t_end = 0.0;
};

TwoMassError RunTwoMass(double k) {
  // Element damping for ζ = 0.2 on the twist mode (J_red = 0.24 kg m²), so the small
  // start-up transient of the twist decays within a few of its periods.
  const double ce = 0.4 * std::sqrt(k * kJa * kJb / (kJa + kJb));
  const json j = {
      {"name", "two_mass_rigid"},
      {"masses", {{{"name", "a"}, {"inertia", kJa}, {"absolute_damping", kC}}, {{"name", "b"}, {"inertia", kJb}}}},
      {"elements", {{{"name", "s"}, {"from", "a"}, {"to", "b"}, {"stiffness", k}, {"damping", ce}}}},
      {"load_mass", "b"},
      {"encoder_mass", "b"}};
  const EngineConfig cfg = ParseEngineConfig(j, "two_mass_rigid (in memory)");
  const EngineModel& m = cfg.model;
  OperatingInputs in;
  in.load_torque = kTL;
  in.friction_scale = 1.0;
  // Start in the quasi-static twist of the rigid motion: a = (−c ω0 − T_L)/J; mass a
  // (the element's `from`) feels −T: J_a a = −c ω0 − T  ⇒  T = −c ω0 − J_a a, Δ = T/k.
  const double J = kJa + kJb;
  const double a = (-kC * kW0 - kTL) / J;
  Eigen::VectorXd y0 = RigidState(m, kW0);
  y0[m.q_index(0)] = (-kC * kW0 - kJa * a) / k;
  CycleIntegrator integ(m, Tight());
  const double th_end = 150.0;  // rad, ≈ 2.5 τ
  std::vector<double> grid;
  for (int i = 0; i <= 1500; ++i) grid.push_back(th_end * i / 1500);
  Eigen::MatrixXd out;
  Eigen::VectorXd y_end;
  const SimStatus st = integ.Integrate(cfg.params, in, y0, 0.0, th_end, &grid, &out, &y_end);
  EXPECT_TRUE(st.ok) << st.message;
  const double tau = J / kC, winf = -kTL / kC;
  TwoMassError e;
  for (size_t i = 0; i < grid.size(); ++i) {
    const double t = out(i, m.time_index());
    const double w = winf + (kW0 - winf) * std::exp(-t / tau);
    const double th = winf * t + (kW0 - winf) * tau * (1.0 - std::exp(-t / tau));
    e.speed = std::max(e.speed, std::abs(out(i, m.omega_index(1)) - w));
    e.angle = std::max(e.angle, std::abs(grid[i] - th));
  }
  e.t_end = y_end[m.time_index()];
  return e;
}

TEST(Rigid, TwoMassesFollowTheExponentialApproach) {
  // Tolerance. Elastic part: the encoder (mass b) differs from the centre of inertia
  // by (J_a/J)·Δ̇ with Δ̇ = Ṫ/k, |Ṫ| ≤ c|a|(1 + J_a c/J·…) ≤ 2c|a|·1.2 = 480 N m/s at
  // t = 0 (|a| = 100 rad/s²): ≤ 0.6·480/k = 2.9e-6 rad/s at k = 1e8. Integration part:
  // rtol 1e-10 on |ω| ≈ 150 accumulated over ≈ 8600 steps of a contracting mode, bounded
  // by 1e-8 ω0 = 1.5e-6 rad/s. Angle: the same bounds times τ = 0.5 s.
  const double k = 1e8;
  const TwoMassError e = RunTwoMass(k);
  const double tol_w = 0.6 * 480.0 / k + 1e-8 * kW0;
  EXPECT_LT(e.speed, tol_w);
  EXPECT_LT(e.angle, tol_w * 0.5);
  // The run covers ≈ 2.5 time constants (the approach is really exercised).
  EXPECT_GT(e.t_end, 2.0 * (kJa + kJb) / kC);
}

TEST(Rigid, TwoMassElasticErrorFallsAsOneOverK) {
  const TwoMassError e6 = RunTwoMass(1e6), e7 = RunTwoMass(1e7);
  // Quasi-static deviation ∝ 1/k: a decade in k is a decade in error (integration
  // error ≈ 2e-7 rad/s is far below both).
  ASSERT_GT(e7.speed, 20 * 2e-7);
  EXPECT_GT(e6.speed / e7.speed, 5.0);
  EXPECT_LT(e6.speed / e7.speed, 20.0);
  EXPECT_LT(e6.speed, 0.6 * 480.0 / 1e6);
}

// ---------------------------------------------------------------------------
// (b) Three crank throws and a flywheel, no gas, no damping.
// ---------------------------------------------------------------------------
constexpr double kR = 0.077, kL = 0.255, kMa = 4.5, kMb = 2.7;
constexpr double kJt = 0.1, kJfw = 1.0;

json ThrowsConfig(double k) {
  return {{"name", "three_throws_rigid"},
          {"geometry",
           {{"bore", 0.127},
            {"stroke", 2 * kR},
            {"conrod_length", kL},
            {"reciprocating_mass", kMa},
            {"rotating_mass", kMb}}},
          {"masses",
           {{{"name", "t1"}, {"inertia", kJt}},
            {{"name", "t2"}, {"inertia", kJt}},
            {{"name", "t3"}, {"inertia", kJt}},
            {{"name", "fw"}, {"inertia", kJfw}}}},
          {"elements",
           {{{"name", "s1"}, {"from", "t1"}, {"to", "t2"}, {"stiffness", k}},
            {{"name", "s2"}, {"from", "t2"}, {"to", "t3"}, {"stiffness", k}},
            {{"name", "s3"}, {"from", "t3"}, {"to", "fw"}, {"stiffness", k}}}},
          {"cylinders",
           {{{"name", "c1"}, {"mass", "t1"}}, {{"name", "c2"}, {"mass", "t2"}}, {{"name", "c3"}, {"mass", "t3"}}}},
          {"firing_order", {1, 3, 2}},
          {"firing_interval_deg", 240},
          {"load_mass", "fw"},
          {"encoder_mass", "fw"}};
}

struct ThrowsResult {
  double error = 0.0;        // max |ω_fw − ω_rigid(θ)| over two cycles [rad/s]
  double fluctuation = 0.0;  // max |ω_rigid(θ) − ω0| [rad/s]
};

ThrowsResult RunThrows(double k, bool quasi_static_start) {
  const EngineConfig cfg = ParseEngineConfig(ThrowsConfig(k), "three_throws_rigid (in memory)");
  const EngineModel& m = cfg.model;
  PressureSet flat;
  flat.crankcase_pressure = 1e5;
  flat.traces.push_back(PeriodicHermite({0.0, 1.0, 2.0, 3.0}, {1e5, 1e5, 1e5, 1e5}, kCycle));
  flat.trace_of_cylinder.assign(3, 0);
  OperatingInputs in;
  in.pressure = &flat;
  in.load_torque = 0.0;
  in.friction_scale = 0.0;
  // Per-mass varying inertia and mass torque along rigid rotation.
  auto j_mass = [&](int i, double th) {
    double J = (i == 3) ? kJfw : kJt;
    for (const Cylinder& c : m.cylinders)
      if (c.mass == i) {
        const auto v = SliderKinematics::Eval(th - c.phase, kR, kL);
        J += kMb * kR * kR + kMa * v.ds * v.ds;
      }
    return J;
  };
  auto j_total = [&](double th) {
    double J = 0.0;
    for (int i = 0; i < 4; ++i) J += j_mass(i, th);
    return J;
  };
  const double w0 = 150.0;
  Eigen::VectorXd y0 = RigidState(m, w0);
  if (quasi_static_start) {
    // Rigid acceleration a = Σ τ_i / J_tot with τ_i = −m_A s' s'' ω² per cylinder; the
    // chain's element torques follow mass by mass (−T on `from`, +T on `to`):
    // T_1 = τ_1 − J_1 a, T_{e+1} = T_e + τ_{e+1} − J_{e+1} a; twist Δ_e = T_e/k.
    std::vector<double> tau(4, 0.0);
    for (const Cylinder& c : m.cylinders) {
      const auto v = SliderKinematics::Eval(-c.phase, kR, kL);
      tau[c.mass] -= kMa * v.ds * v.d2s * w0 * w0;
    }
    const double a = (tau[0] + tau[1] + tau[2]) / j_total(0.0);
    double T = 0.0;
    std::vector<double> d(3);
    for (int e = 0; e < 3; ++e) {
      T += tau[e] - j_mass(e, 0.0) * a;
      d[e] = T / k;
    }
    y0[m.q_index(2)] = d[2];
    y0[m.q_index(1)] = d[1] + d[2];
    y0[m.q_index(0)] = d[0] + d[1] + d[2];
  }
  const double energy = 0.5 * j_total(0.0) * w0 * w0;
  CycleIntegrator integ(m, Tight());
  std::vector<double> grid;
  for (int i = 0; i <= 1440; ++i) grid.push_back(2 * kCycle * i / 1440);
  Eigen::MatrixXd out;
  Eigen::VectorXd y_end;
  const SimStatus st = integ.Integrate(cfg.params, in, y0, 0.0, 2 * kCycle, &grid, &out, &y_end);
  EXPECT_TRUE(st.ok) << st.message;
  ThrowsResult r;
  for (size_t i = 0; i < grid.size(); ++i) {
    const double w = std::sqrt(2.0 * energy / j_total(grid[i]));
    r.error = std::max(r.error, std::abs(out(i, m.omega_index(3)) - w));
    r.fluctuation = std::max(r.fluctuation, std::abs(w - w0));
  }
  return r;
}

TEST(Rigid, StiffThrowsFollowTheEnergySolution) {
  const ThrowsResult r7 = RunThrows(1e7, true), r8 = RunThrows(1e8, true), r9 = RunThrows(1e9, true);
  // The varying inertia makes the speed fluctuate by ≈ 1 % (≈ 1.3 rad/s): the
  // comparison is against a non-trivial closed form.
  EXPECT_GT(r9.fluctuation, 1.0);
  // ∝ 1/k: each decade of stiffness gains a decade (7–14 allows the O(1/k²) terms and
  // the integration floor, ≈ 1e-6 rad/s, which is < 1 % of the k = 1e9 error).
  EXPECT_GT(r7.error / r8.error, 7.0);
  EXPECT_LT(r7.error / r8.error, 14.0);
  EXPECT_GT(r8.error / r9.error, 7.0);
  EXPECT_LT(r8.error / r9.error, 14.0);
  // Size: the speed error is the rate of change of the twist the inertia torques
  // need, ≈ ω0 · d/dθ(T/k); T is at most the sum of the three mass torques
  // τ_c = m_A s' s'' ω0², so |error| ≲ ω0 · 3 m_A ω0² max|(s' s'')'| / k.
  double dmax = 0.0;
  for (int i = 0; i < 3600; ++i) {
    const double th = 2 * M_PI * i / 3600, h = 1e-4;
    const auto p = SliderKinematics::Eval(th + h, kR, kL), q = SliderKinematics::Eval(th - h, kR, kL);
    dmax = std::max(dmax, std::abs(p.ds * p.d2s - q.ds * q.d2s) / (2 * h));
  }
  const double w0 = 150.0, coeff = w0 * 3 * kMa * w0 * w0 * dmax;
  EXPECT_LT(r7.error, coeff / 1e7);
  EXPECT_LT(r8.error, coeff / 1e8);
  EXPECT_LT(r9.error, coeff / 1e9);
}

TEST(Rigid, UntwistedStartAddsAFreeVibrationFallingAsOneOverRootK) {
  const ThrowsResult r7 = RunThrows(1e7, false), r8 = RunThrows(1e8, false), r9 = RunThrows(1e9, false);
  const double s10 = std::sqrt(10.0);
  EXPECT_GT(r7.error / r8.error, 0.75 * s10);
  EXPECT_LT(r7.error / r8.error, 1.4 * s10);
  EXPECT_GT(r8.error / r9.error, 0.75 * s10);
  EXPECT_LT(r8.error / r9.error, 1.4 * s10);
  // And it is larger than the quasi-static error at the same stiffness.
  EXPECT_GT(r9.error, 5.0 * RunThrows(1e9, true).error);
}

}  // namespace
}  // namespace flywheel
