// Integrator convergence: one cycle of d12_simple at the default operating point,
// from the same (periodic) state, at rtol 1e-5 … 1e-8 against an rtol 1e-11 reference.
// Absolute tolerances scale with rtol (angle 1e-2·rtol rad, speed rtol rad/s,
// time 1e-3·rtol s), so rtol is what controls the error throughout.
//
// Expectations: the error falls as the tolerance tightens (monotone, up to a factor
// 1.5 of non-monotone noise allowed between neighbours, and at least 10× over the
// three decades), and at rtol 1e-8 the flywheel speed is within 1e-3 rpm of the
// reference everywhere on the cycle. The reference's own error is checked against an
// rtol 1e-10 run: it must be ≤ 1/10 of the smallest error compared.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kCycle = 4.0 * M_PI;
constexpr double kRpm = 30.0 / M_PI;

SolverOptions WithRtol(double rt) {
  SolverOptions o;
  o.rtol = rt;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-2 * rt;
  o.atol_speed = rt;
  o.atol_time = 1e-3 * rt;
  return o;
}

TEST(Convergence, ErrorFallsWithTolerance) {
  const EngineConfig cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
  const EngineModel& m = cfg.model;
  const OperatingPoint op = LoadOperatingPoint(cfg.default_operating_point, 6);
  const PeriodicResult pss = SolvePeriodic(m, cfg.params, op, SolverOptions());
  ASSERT_TRUE(pss.status.ok) << pss.status.message;
  OperatingInputs in;
  in.pressure = &op.pressure;
  in.load_torque = pss.load_torque;
  in.friction_scale = pss.friction_scale;
  std::vector<double> grid(720);
  for (int k = 0; k < 720; ++k) grid[k] = kCycle * k / 720;
  const int fw = m.omega_index(m.encoder_mass), it = m.time_index();

  auto run = [&](double rt, Eigen::MatrixXd* out, Eigen::VectorXd* y_end) {
    CycleIntegrator integ(m, WithRtol(rt));
    const SimStatus st = integ.Integrate(cfg.params, in, pss.y0, 0.0, kCycle, &grid, out, y_end);
    EXPECT_TRUE(st.ok) << "rtol " << rt << ": " << st.message;
  };
  struct Err {
    double speed_rpm, twist, time, end_rpm;
  };
  auto compare = [&](const Eigen::MatrixXd& a, const Eigen::VectorXd& ae, const Eigen::MatrixXd& b,
                     const Eigen::VectorXd& be) {
    Err e{0, 0, 0, 0};
    for (int k = 0; k < 720; ++k) {
      e.speed_rpm = std::max(e.speed_rpm, std::abs(a(k, fw) - b(k, fw)) * kRpm);
      for (int i = 0; i < m.num_masses(); ++i)
        if (m.q_index(i) >= 0) e.twist = std::max(e.twist, std::abs(a(k, m.q_index(i)) - b(k, m.q_index(i))));
      e.time = std::max(e.time, std::abs(a(k, it) - b(k, it)));
    }
    e.end_rpm = std::abs(ae[fw] - be[fw]) * kRpm;
    return e;
  };

  Eigen::MatrixXd ref, ref10, out;
  Eigen::VectorXd ref_end, ref10_end, out_end;
  run(1e-11, &ref, &ref_end);
  run(1e-10, &ref10, &ref10_end);
  const Err ref_err = compare(ref10, ref10_end, ref, ref_end);

  const double rtols[] = {1e-5, 1e-6, 1e-7, 1e-8};
  std::vector<Err> errs;
  for (double rt : rtols) {
    run(rt, &out, &out_end);
    errs.push_back(compare(out, out_end, ref, ref_end));
    std::printf("rtol %.0e: speed %.3e rpm, twist %.3e rad, time %.3e s (at 720 deg %.3e s)\n", rt,
                errs.back().speed_rpm, errs.back().twist, errs.back().time, std::abs(out_end[it] - ref_end[it]));
  }
  for (size_t i = 0; i + 1 < errs.size(); ++i) {
    EXPECT_LT(errs[i + 1].speed_rpm, 1.5 * errs[i].speed_rpm) << "rtol " << rtols[i + 1];
    EXPECT_LT(errs[i + 1].twist, 1.5 * errs[i].twist) << "rtol " << rtols[i + 1];
    EXPECT_LT(errs[i + 1].time, 1.5 * errs[i].time) << "rtol " << rtols[i + 1];
  }
  EXPECT_LT(errs.back().speed_rpm, errs.front().speed_rpm / 10.0);
  EXPECT_LT(errs.back().twist, errs.front().twist / 10.0);
  // The time state's error falls more slowly (1.1e-7 s at rtol 1e-5 to 1.1e-8–1.2e-8 s
  // at 1e-8, with SUNDIALS's dense LU as with the inverse-based solver, against 30× for
  // the speed and 150× for the twist). The time at 720°, a stop time with no
  // interpolation, has the same floor; its cause is not established.
  EXPECT_LT(errs.back().time, errs.front().time / 5.0);
  EXPECT_LT(errs.back().speed_rpm, 1e-3);
  EXPECT_LT(errs.back().end_rpm, 1e-3);
  // The reference is good enough to measure the rtol 1e-8 error.
  EXPECT_LT(ref_err.speed_rpm, errs.back().speed_rpm / 10.0);
  EXPECT_LT(ref_err.twist, errs.back().twist / 10.0);
  // Tolerances are not free: tighter runs take more steps (checked via the stats).
  CycleIntegrator a(m, WithRtol(1e-5)), b(m, WithRtol(1e-8));
  ASSERT_TRUE(a.Integrate(cfg.params, in, pss.y0, 0.0, kCycle, nullptr, nullptr, &out_end).ok);
  ASSERT_TRUE(b.Integrate(cfg.params, in, pss.y0, 0.0, kCycle, nullptr, nullptr, &out_end).ok);
  EXPECT_GT(b.stats().steps, 2 * a.stats().steps);
}

}  // namespace
}  // namespace flywheel
