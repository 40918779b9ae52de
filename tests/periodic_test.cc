// Periodic steady state (SolvePeriodic) of d12_simple at its default operating point
// (1500 rpm, 1700 N m, friction balance), checked against physics and a long transient.
//
// Slow mode. The rigid-body mode decays with τ = J_tot/c_tot (J_tot = Σ ρ_i² J̄_i, c_tot
// = friction_scale·Σ ρ_i² c_abs,i ≈ 3.76/1.60 = 2.35 s), i.e. by μ = e^{−T/τ} ≈ 0.966 per
// cycle. Two consequences used below:
//  * A transient converges to the periodic orbit like μ^c: from x_c = x∞ + Aμ^c, the
//    distance left after cycle N is |x_N − x_{N−5}|·μ⁵/(1 − μ⁵), measurable.
//  * The periodic solver stops on |Φ(z) − z| ≤ tol. Its friction scale carries the
//    error that makes the orbit drift by ≤ tol per cycle in the slow direction, and a
//    transient run at that friction settles up to tol/(1 − μ) ≈ 29·tol away (0.03 rpm
//    at the default tol of 0.001 rpm). The 0.01 rpm comparisons therefore solve with
//    pss_tol 1e-6 rad/s at rtol 1e-10 and run the transient at rtol 1e-9, whose
//    per-cycle bias (≈ 7e-5 rpm), amplified the same way, is ≤ 0.002 rpm; at the
//    default rtol 1e-8 it is ≈ 0.01 rpm (see convergence_test).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/kinematics.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kCycle = 4.0 * M_PI;
constexpr double kRpm = 30.0 / M_PI;

struct D12 {
  D12() {
    cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
    op = LoadOperatingPoint(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/operating_points/d12_1500rpm_1700Nm.json", 6);
  }
  EngineConfig cfg;
  OperatingPoint op;
};

SolverOptions Tight() {
  SolverOptions o;
  o.rtol = 1e-10;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-12;
  o.atol_speed = 1e-10;
  o.atol_time = 1e-13;
  o.pss_tol_speed = 1e-6;
  o.pss_tol_angle = 1e-9;
  return o;
}

double TotalMeanInertia(const EngineModel& m, const std::vector<double>& p) {
  const std::vector<double> J = MeanInertias(m, p);
  double s = 0.0;
  for (int i = 0; i < m.num_masses(); ++i) s += m.rho(i) * m.rho(i) * J[i];
  return s;
}
double TotalAbsoluteDamping(const EngineModel& m, const std::vector<double>& p, double scale) {
  double s = 0.0;
  for (int i = 0; i < m.num_masses(); ++i) s += m.rho(i) * m.rho(i) * p[m.masses[i].absolute_damping];
  return scale * s;
}

// Indicated work per cycle in closed form: each throw completes exactly one 4π cycle
// of its own angle per encoder cycle (its twist is periodic), so its gas work is
// ∮ A_p s'(φ) p_g(φ) dφ whatever the vibration. Midpoint rule on 28800 points
// (0.025°) of a C¹ integrand: relative error ≪ 1e-6.
double IndicatedWork(const EngineModel& m, const std::vector<double>& p, const PressureSet& ps) {
  const double r = 0.5 * p[m.geometry.stroke], l = p[m.geometry.conrod_length];
  const double area = M_PI / 4 * p[m.geometry.bore] * p[m.geometry.bore];
  double w = 0.0;
  const int M = 28800;
  for (size_t c = 0; c < m.cylinders.size(); ++c) {
    const PeriodicHermite& tr = ps.traces[ps.trace_of_cylinder[c]];
    for (int k = 0; k < M; ++k) {
      const double phi = kCycle * (k + 0.5) / M;
      const double pg = p[m.pressure.scale] * (1 + p[m.cylinders[c].pressure_gain]) *
                            tr(phi - p[m.pressure.shift] - p[m.cylinders[c].pressure_shift]) +
                        p[m.pressure.offset] + p[m.cylinders[c].pressure_offset] - ps.crankcase_pressure;
      w += area * SliderKinematics::Eval(phi, r, l).ds * pg * (kCycle / M);
    }
  }
  return w;
}

TEST(Periodic, DefaultPointConvergesAndBalancesEnergy) {
  const D12 d;
  const EngineModel& m = d.cfg.model;
  const PeriodicResult R = SolvePeriodic(m, d.cfg.params, d.op, SolverOptions());
  ASSERT_TRUE(R.status.ok) << R.status.message;
  // Chord cycles as before; the default's (RK4) step-doubling certification adds a solve at
  // twice the steps (2 cycle-equivalents per cycle it takes, at most 3).
  EXPECT_LE(R.iterations, 5);
  EXPECT_LE(R.cycle_equivalents, (R.method == "rk4" || R.method == "abm4") ? 5.0 + 6.0 : 5.0);
  EXPECT_NEAR(R.mean_speed * kRpm, 1500.0, 1e-3);
  EXPECT_NEAR(kCycle / R.cycle_time, R.mean_speed, 1e-12 * R.mean_speed);
  // The residual history is what the solver converged on.
  ASSERT_FALSE(R.residual_history.empty());
  EXPECT_LE(R.residual_history.back(), SolverOptions().pss_tol_speed);
  // Energy per cycle: gas = load + absolute + relative dissipation, to 1e-4.
  const double sum = R.load_work + R.dissipated_absolute + R.dissipated_relative;
  EXPECT_NEAR(R.gas_work, sum, 1e-4 * R.gas_work);
  // Each term against physics: load work T_L·4π (the load sits on the encoder body,
  // whose angle advances exactly 4π); indicated work from the closed form; relative
  // dissipation positive and small (the shaft loss factor is 0.035).
  EXPECT_NEAR(R.load_work, 1700.0 * kCycle, 1e-6 * 1700.0 * kCycle);
  const double wi = IndicatedWork(m, d.cfg.params, d.op.pressure);
  EXPECT_NEAR(R.gas_work, wi, 1e-5 * wi);
  EXPECT_GT(R.dissipated_relative, 0.0);
  EXPECT_LT(R.dissipated_relative, 0.05 * R.gas_work);
  // The friction scale closes the rigid energy balance: c_tot ω̄² T ≈ W_gas − W_load,
  // to the share of the relative dampers and the speed fluctuation (≤ 2 %).
  const double c_tot = TotalAbsoluteDamping(m, d.cfg.params, R.friction_scale);
  EXPECT_NEAR(c_tot * R.mean_speed * R.mean_speed * R.cycle_time, wi - R.load_work, 0.02 * (wi - R.load_work));
  // Trace: one cycle on the output grid, periodic end state.
  ASSERT_EQ(R.trace.theta.size(), 720u);
  const int fw = m.omega_index(m.encoder_mass);
  EXPECT_NEAR(R.trace.y_end[fw], R.y0[fw], 2 * SolverOptions().pss_tol_speed);
}

struct TransientCheck {
  double trace_diff_rpm = 0.0;  // max over the last cycle of |ω_fw,transient − ω_fw,pss|
  double remaining_rpm = 0.0;   // slow-mode distance still left (geometric bound)
};

// Runs SimulateTransient from a rigid state whose speed is the J̄-weighted mean of the
// periodic state's speeds (so the slow mode starts nearly at rest; the fast modes, at
// most ζω ≈ 80 1/s slower, die within a cycle), for `cycles` cycles at the periodic
// solution's friction scale and load.
TransientCheck CompareWithTransient(const EngineModel& m, const std::vector<double>& p, const OperatingPoint& op,
                                    const PeriodicResult& R, int cycles) {
  OperatingInputs in;
  in.pressure = &op.pressure;
  in.load_torque = R.load_torque;
  in.friction_scale = R.friction_scale;
  const std::vector<double> J = MeanInertias(m, p);
  double jw = 0.0, js = 0.0;
  for (int i = 0; i < m.num_masses(); ++i) {
    jw += J[i] * m.rho(i) * R.y0[m.omega_index(i)];
    js += J[i] * m.rho(i) * m.rho(i);
  }
  // rtol 1e-9 for the transient: its per-cycle bias (≈ 7e-5 rpm, convergence_test)
  // amplified by 1/(1 − μ) ≈ 29 stays ≤ 0.002 rpm, a fifth of the 0.01 rpm asserted.
  SolverOptions o = Tight();
  o.rtol = 1e-9;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-11;
  o.atol_speed = 1e-9;
  o.atol_time = 1e-12;
  const TransientResult T = SimulateTransient(m, p, in, RigidState(m, jw / js), cycles, o);
  EXPECT_TRUE(T.status.ok) << T.status.message;
  TransientCheck c;
  if (!T.status.ok) return c;
  const int fw = m.omega_index(m.encoder_mass);
  EXPECT_EQ(T.last_cycle.theta.size(), R.trace.theta.size());
  for (int k = 0; k < static_cast<int>(R.trace.theta.size()); ++k)
    c.trace_diff_rpm = std::max(c.trace_diff_rpm, std::abs(T.last_cycle.y(k, fw) - R.trace.y(k, fw)) * kRpm);
  const double tau = TotalMeanInertia(m, p) / TotalAbsoluteDamping(m, p, R.friction_scale);
  const double mu5 = std::exp(-5 * R.cycle_time / tau);
  c.remaining_rpm = std::abs(T.section_states(cycles, fw) - T.section_states(cycles - 5, fw)) * kRpm * mu5 / (1 - mu5);
  return c;
}

TEST(Periodic, MatchesALongTransient) {
  const D12 d;
  const EngineModel& m = d.cfg.model;
  const PeriodicResult R = SolvePeriodic(m, d.cfg.params, d.op, Tight());
  ASSERT_TRUE(R.status.ok) << R.status.message;
  EXPECT_NEAR(R.mean_speed * kRpm, 1500.0, 1e-4);
  const TransientCheck c = CompareWithTransient(m, d.cfg.params, d.op, R, 30);
  EXPECT_LT(c.remaining_rpm, 0.002) << "the slow mode has not decayed";
  EXPECT_LT(c.trace_diff_rpm, 0.01);
}

TEST(Periodic, SlowModeTimeConstantIsJOverC) {
  // From rigid rotation at the mean speed the flywheel starts ≈ 24 rpm off its
  // periodic value at θ = 0; cycles 10–29 (after the fast modes) decay geometrically.
  // Differences of successive section states cancel the unknown limit.
  // Prediction τ = J_tot/c_tot. The relative dampers also take energy, W_rel ∝ ω^k
  // for the vibration they damp; linearising J ω̇ ω = P_gas − c ω² − P_rel − T_L ω
  // about the orbit shortens τ by a fraction (k − 1)·W_rel/W_abs. With k ≤ 5 (forced
  // response ∝ ω² in torque near but below resonance) that is ≤ 4·W_rel/W_abs ≈ 5 %.
  const D12 d;
  const EngineModel& m = d.cfg.model;
  const PeriodicResult R = SolvePeriodic(m, d.cfg.params, d.op, SolverOptions());
  ASSERT_TRUE(R.status.ok) << R.status.message;
  OperatingInputs in;
  in.pressure = &d.op.pressure;
  in.load_torque = R.load_torque;
  in.friction_scale = R.friction_scale;
  const TransientResult T = SimulateTransient(m, d.cfg.params, in, RigidState(m, d.op.mean_speed), 30, SolverOptions());
  ASSERT_TRUE(T.status.ok) << T.status.message;
  const int fw = m.omega_index(m.encoder_mass);
  auto diff = [&](int c) { return T.section_states(c + 1, fw) - T.section_states(c, fw); };
  ASSERT_GT(std::abs(diff(10)), 0.05 / kRpm);  // a decay well above the integration noise
  const double mu_a = std::pow(diff(20) / diff(10), 1.0 / 10), mu_b = std::pow(diff(29) / diff(20), 1.0 / 9);
  EXPECT_NEAR(mu_a, mu_b, 0.002) << "decay not yet geometric (fast modes still present)";
  const double tau_meas = -R.cycle_time / std::log(std::pow(diff(29) / diff(10), 1.0 / 19));
  const double tau_pred = TotalMeanInertia(m, d.cfg.params) / TotalAbsoluteDamping(m, d.cfg.params, R.friction_scale);
  EXPECT_NEAR(tau_pred, 2.35, 0.01);  // 3.757 kg m² / 1.599 N m s/rad
  const double shortening = 4.0 * R.dissipated_relative / R.dissipated_absolute;
  EXPECT_LT(tau_meas, tau_pred * 1.005);
  EXPECT_GT(tau_meas, tau_pred * (1.0 - shortening - 0.005));
}

TEST(Periodic, NeutralDamperAngleConvergesAndMatchesTransient) {
  // Damper with damping only (stiffness 0): the ring's angle relative to the hub is
  // neutral, so the cycle map has an eigenvalue exactly 1 and the chord matrix a null
  // direction. The solver must still converge (minimum-norm chord steps) and agree
  // with the transient.
  const D12 d;
  const EngineModel& m = d.cfg.model;
  std::vector<double> p = d.cfg.params;
  p[m.registry.Index("element.damper.stiffness")] = 0.0;
  {
    const PeriodicResult R = SolvePeriodic(m, p, d.op, SolverOptions());
    ASSERT_TRUE(R.status.ok) << R.status.message;
    // Chord cycles as before; the default's (RK4) step-doubling certification adds a solve at
    // twice the steps (2 cycle-equivalents per cycle it takes, at most 3).
    EXPECT_LE(R.iterations, 6);
    EXPECT_LE(R.cycle_equivalents, (R.method == "rk4" || R.method == "abm4") ? 6.0 + 6.0 : 6.0);
    EXPECT_NEAR(R.mean_speed * kRpm, 1500.0, 1e-3);
    EXPECT_NEAR(R.gas_work, R.load_work + R.dissipated_absolute + R.dissipated_relative, 1e-4 * R.gas_work);
  }
  const PeriodicResult R = SolvePeriodic(m, p, d.op, Tight());
  ASSERT_TRUE(R.status.ok) << R.status.message;
  const TransientCheck c = CompareWithTransient(m, p, d.op, R, 30);
  EXPECT_LT(c.remaining_rpm, 0.002) << "the slow mode has not decayed";
  EXPECT_LT(c.trace_diff_rpm, 0.01);
}

TEST(Periodic, LoadBalanceSolvesTheLoad) {
  // balance = load with friction scale 1: the solved load closes the energy balance
  // and holds the mean speed.
  const D12 d;
  OperatingPoint op = d.op;
  op.balance = Balance::kLoad;
  op.friction_scale = 1.0;
  const PeriodicResult R = SolvePeriodic(d.cfg.model, d.cfg.params, op, SolverOptions());
  ASSERT_TRUE(R.status.ok) << R.status.message;
  EXPECT_NEAR(R.mean_speed * kRpm, 1500.0, 1e-3);
  EXPECT_EQ(R.friction_scale, 1.0);
  EXPECT_NEAR(R.load_work, R.load_torque * kCycle, 1e-6 * R.load_work);
  EXPECT_NEAR(R.gas_work, R.load_work + R.dissipated_absolute + R.dissipated_relative, 1e-4 * R.gas_work);
  // Rigid estimate: T_L ≈ W_gas/4π − c ω̄ (relative dissipation shifts it by W_rel/4π).
  const double c_abs = TotalAbsoluteDamping(d.cfg.model, d.cfg.params, 1.0);
  EXPECT_NEAR(R.load_torque, R.gas_work / kCycle - c_abs * R.mean_speed,
              2 * R.dissipated_relative / kCycle + 0.01 * R.load_torque);
}

// A fit restarts every periodic solve from its block's previous solution
// (PeriodicStart). From there the chord iteration must reach the same orbit as from
// the harmonic start, within the periodic tolerances, for either balance, in no more
// cycles; the balance unknown carries over rescaled by the rigid-rotation estimate
// (the pressure scale below changes the indicated work by 2 %).
void CheckWarmStart(Balance balance) {
  const D12 d;
  const EngineModel& m = d.cfg.model;
  OperatingPoint op = d.op;
  op.balance = balance;
  if (balance == Balance::kLoad) op.friction_scale = 1.0;
  // The fit's periodic tolerances, at an rtol whose cycle-to-cycle integration noise
  // (≈ 1e-5 rad/s at rtol 1e-8) stays below them, so that the cycle counts compare
  // convergence rather than noise.
  SolverOptions opt = Tight();
  opt.pss_tol_speed = 1e-5;
  opt.pss_tol_angle = 1e-8;
  const PeriodicResult first = SolvePeriodic(m, d.cfg.params, op, opt);
  ASSERT_TRUE(first.status.ok) << first.status.message;
  ASSERT_TRUE(first.as_start.valid());
  std::vector<double> p = d.cfg.params;
  p[m.registry.Find("mass.flywheel.inertia")] *= 1.03;
  p[m.registry.Find("element.shaft_6_fw.stiffness")] *= 0.97;
  p[m.registry.Find("pressure.scale")] *= 1.02;
  const PeriodicResult cold = SolvePeriodic(m, p, op, opt);
  const PeriodicResult warm = SolvePeriodic(m, p, op, opt, nullptr, nullptr, &first.as_start);
  ASSERT_TRUE(cold.status.ok) << cold.status.message;
  ASSERT_TRUE(warm.status.ok) << warm.status.message;
  std::printf("cycles: cold %d, warm %d\n", cold.iterations, warm.iterations);
  for (double r : cold.residual_history) std::printf(" %.2e", r);
  std::printf("\n");
  for (double r : warm.residual_history) std::printf(" %.2e", r);
  std::printf("\n");
  EXPECT_LE(warm.iterations, cold.iterations);
  double dw = 0.0, dq = 0.0;
  for (int i = 0; i < m.num_masses(); ++i) {
    dw = std::max(dw, std::abs(warm.y0[m.omega_index(i)] - cold.y0[m.omega_index(i)]));
    if (m.q_index(i) >= 0) dq = std::max(dq, std::abs(warm.y0[m.q_index(i)] - cold.y0[m.q_index(i)]));
  }
  // Each solve stops within 10 tol of the fixed point (its chord step).
  EXPECT_LT(dw, 20 * opt.pss_tol_speed);
  EXPECT_LT(dq, 20 * opt.pss_tol_angle);
  EXPECT_NEAR(warm.mean_speed, cold.mean_speed, 2 * opt.pss_tol_speed);
  if (balance == Balance::kFriction)
    EXPECT_NEAR(warm.friction_scale, cold.friction_scale, 1e-5 * cold.friction_scale);
  else
    EXPECT_NEAR(warm.load_torque, cold.load_torque, 1e-5 * cold.load_torque);
  // The flywheel trace over the cycle.
  const int ie = m.omega_index(m.encoder_mass);
  EXPECT_LT((warm.trace.y.col(ie) - cold.trace.y.col(ie)).cwiseAbs().maxCoeff() * kRpm, 1e-3);
  // A start of the wrong size is ignored (harmonic start instead).
  PeriodicStart bad = first.as_start;
  bad.z.conservativeResize(bad.z.size() - 1);
  const PeriodicResult ignored = SolvePeriodic(m, p, op, opt, nullptr, nullptr, &bad);
  ASSERT_TRUE(ignored.status.ok);
  EXPECT_EQ(ignored.iterations, cold.iterations);
  EXPECT_EQ((ignored.y0 - cold.y0).cwiseAbs().maxCoeff(), 0.0);
}

TEST(Periodic, WarmStartReachesTheSameOrbitFrictionBalance) {
  CheckWarmStart(Balance::kFriction);
}
TEST(Periodic, WarmStartReachesTheSameOrbitLoadBalance) {
  CheckWarmStart(Balance::kLoad);
}

TEST(Periodic, LoadAboveIndicatedTorqueFailsClearly) {
  const D12 d;
  OperatingPoint op = d.op;
  op.load_torque = 5000.0;  // indicated ≈ 1954 N m
  const PeriodicResult R = SolvePeriodic(d.cfg.model, d.cfg.params, op, SolverOptions());
  EXPECT_FALSE(R.status.ok);
  EXPECT_NE(R.status.message.find("indicated torque"), std::string::npos) << R.status.message;
  EXPECT_NE(R.status.message.find("5000"), std::string::npos) << R.status.message;
  op.balance = Balance::kNone;
  const PeriodicResult R2 = SolvePeriodic(d.cfg.model, d.cfg.params, op, SolverOptions());
  EXPECT_FALSE(R2.status.ok);
  EXPECT_NE(R2.status.message.find("indicated torque"), std::string::npos) << R2.status.message;
}

TEST(Periodic, IntegratorFailureIsReportedWithFlagAndAngle) {
  const D12 d;
  SolverOptions o;
  o.max_steps = 10;
  const PeriodicResult R = SolvePeriodic(d.cfg.model, d.cfg.params, d.op, o);
  EXPECT_FALSE(R.status.ok);
  EXPECT_LT(R.status.cvode_flag, 0);  // CV_TOO_MUCH_WORK
  EXPECT_NE(R.status.message.find("CV_TOO_MUCH_WORK"), std::string::npos) << R.status.message;
  EXPECT_NE(R.status.message.find("cycle 1"), std::string::npos) << R.status.message;
  // Ten steps of at most 1° each (the integrator's maximum step): 0 < θ ≤ 10°.
  EXPECT_GT(R.status.theta, 0.0);
  EXPECT_LE(R.status.theta, 10.0 * M_PI / 180.0 * (1 + 1e-9));
  // The transient reports the same way.
  OperatingInputs in;
  in.pressure = &d.op.pressure;
  in.load_torque = 1700.0;
  const TransientResult T =
      SimulateTransient(d.cfg.model, d.cfg.params, in, RigidState(d.cfg.model, d.op.mean_speed), 2, o);
  EXPECT_FALSE(T.status.ok);
  EXPECT_LT(T.status.cvode_flag, 0);
  EXPECT_GT(T.status.theta, 0.0);
  EXPECT_LE(T.status.theta, 10.0 * M_PI / 180.0 * (1 + 1e-9));
}

// The energy balance's friction scale must stay positive. A load that the rigid estimate
// still covers but that leaves nothing once the relative dampers' work on the vibrating
// orbit is counted: the chord steps keep pushing the scale to zero, and the solve fails
// saying so (it neither crashes nor returns a negative friction).
TEST(Periodic, FrictionBalanceThatNeedsNegativeFrictionFailsClearly) {
  const D12 d;
  const PeriodicResult first = SolvePeriodic(d.cfg.model, d.cfg.params, d.op, SolverOptions());
  ASSERT_TRUE(first.status.ok) << first.status.message;
  ASSERT_GT(first.dissipated_relative, 0.0);
  OperatingPoint op = d.op;
  op.load_torque += (first.dissipated_absolute + 0.5 * first.dissipated_relative) / (4.0 * M_PI);
  const PeriodicResult R = SolvePeriodic(d.cfg.model, d.cfg.params, op, SolverOptions());
  EXPECT_FALSE(R.status.ok);
  EXPECT_NE(R.status.message.find("friction scale to zero"), std::string::npos) << R.status.message;
  // A load that leaves a tenth of the absolute dampers' work still solves, with the
  // friction scale the balance gives: gas = load + absolute + relative.
  OperatingPoint op2 = d.op;
  op2.load_torque += 0.9 * first.dissipated_absolute / (4.0 * M_PI);
  const PeriodicResult R2 = SolvePeriodic(d.cfg.model, d.cfg.params, op2, SolverOptions());
  ASSERT_TRUE(R2.status.ok) << R2.status.message;
  EXPECT_GT(R2.friction_scale, 0.0);
  EXPECT_NEAR(R2.gas_work + R2.extension_work, R2.load_work + R2.dissipated_absolute + R2.dissipated_relative,
              1e-4 * R2.gas_work);
  EXPECT_NEAR(R2.friction_scale, 0.1 * first.friction_scale, 0.02 * first.friction_scale);
}

// Near the limit (a load that leaves the friction a twentieth of its value), solves from
// stale starts whose friction scale is 1, 3 and 20 times the original (20 to 400 times
// the answer) reach the same friction scale: the chord's first steps must not leave the
// positive scales (a step that would is shortened).
TEST(Periodic, StaleStartsNearTheFrictionLimitReachTheSameScale) {
  const D12 d;
  const SolverOptions opt;
  const PeriodicResult first = SolvePeriodic(d.cfg.model, d.cfg.params, d.op, opt);
  ASSERT_TRUE(first.status.ok) << first.status.message;
  OperatingPoint op = d.op;
  op.load_torque += 0.95 * first.dissipated_absolute / (4.0 * M_PI);
  const PeriodicResult cold = SolvePeriodic(d.cfg.model, d.cfg.params, op, opt);
  ASSERT_TRUE(cold.status.ok) << cold.status.message;
  EXPECT_NEAR(cold.friction_scale, 0.05 * first.friction_scale, 0.01 * first.friction_scale);
  for (double f : {1.0, 3.0, 20.0}) {
    PeriodicStart s = first.as_start;
    s.u *= f;
    const PeriodicResult warm = SolvePeriodic(d.cfg.model, d.cfg.params, op, opt, nullptr, nullptr, &s);
    ASSERT_TRUE(warm.status.ok) << "factor " << f << ": " << warm.status.message;
    EXPECT_NEAR(warm.friction_scale, cold.friction_scale, 1e-3 * cold.friction_scale) << "factor " << f;
    EXPECT_NEAR(warm.mean_speed, cold.mean_speed, 10 * opt.pss_tol_speed) << "factor " << f;
  }
}

}  // namespace
}  // namespace flywheel
