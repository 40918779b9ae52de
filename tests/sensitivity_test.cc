// Periodic-steady-state sensitivities (SolvePeriodicSensitivity) against central
// differences of the periodic solve itself, on d12_simple at 1500 rpm / 1700 N m
// (friction balance) and on the test-bed driveline (load balance through a gear-free
// tree with the encoder on the disc).
#include "model/sensitivity.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "io/config.h"

namespace flywheel {
namespace {

constexpr double kCycle = 4.0 * M_PI;

SolverOptions Tight() {
  SolverOptions o;
  o.rtol = 1e-10;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-12;
  o.atol_speed = 1e-10;
  o.atol_time = 1e-14;
  o.pss_tol_speed = 1e-6;
  o.pss_tol_angle = 1e-9;
  return o;
}

std::vector<double> MarkAngles(double step_deg) {
  std::vector<double> a;
  for (double d = 0.0; d <= 720.0 + 1e-9; d += step_deg) a.push_back(d * M_PI / 180.0);
  return a;
}

// Checks d(time at marks)/dx and d(encoder speed)/dx against central differences in
// the direction coordinates (log for positive parameters, registry scale for linear).
void CheckAgainstFd(const EngineConfig& cfg, const OperatingPoint& op, const std::vector<std::string>& names, double h,
                    double rel_tol, double abs_w, double abs_t, double abs_u) {
  const EngineModel& m = cfg.model;
  const SolverOptions opt = Tight();
  const std::vector<double> angles = MarkAngles(6.0);
  std::vector<ParameterDirection> dirs;
  std::vector<int> idx;
  std::vector<bool> is_log;
  for (const auto& nm : names) {
    const int i = m.registry.Find(nm);
    ASSERT_GE(i, 0) << nm;
    idx.push_back(i);
    const bool lg = m.registry.info(i).param == Parametrisation::kLog;
    is_log.push_back(lg);
    ParameterDirection d;
    d.dp.push_back({i, lg ? cfg.params[i] : m.registry.info(i).scale});
    dirs.push_back(d);
  }
  const PeriodicSensitivity base = SolvePeriodicSensitivity(m, cfg.params, op, opt, angles, &dirs);
  ASSERT_TRUE(base.status.ok) << base.status.message;
  ASSERT_EQ(base.dstates.size(), angles.size());
  const int it = m.time_index(), iw = m.omega_index(m.encoder_mass);
  // Residual pipeline: the same states without directions.
  const PeriodicSensitivity plain = SolvePeriodicSensitivity(m, cfg.params, op, opt, angles, nullptr);
  ASSERT_TRUE(plain.status.ok);
  EXPECT_EQ((plain.states - base.states).cwiseAbs().maxCoeff(), 0.0)
      << "states must not depend on whether derivatives were asked for";
  for (size_t j = 0; j < names.size(); ++j) {
    auto at = [&](double sgn) {
      std::vector<double> p = cfg.params;
      const int i = idx[j];
      p[i] = is_log[j] ? p[i] * std::exp(sgn * h) : p[i] + sgn * h * m.registry.info(i).scale;
      return SolvePeriodicSensitivity(m, p, op, opt, angles, nullptr);
    };
    const PeriodicSensitivity plus = at(+1), minus = at(-1);
    ASSERT_TRUE(plus.status.ok && minus.status.ok) << names[j];
    double max_fd_t = 0, max_err_t = 0, max_fd_w = 0, max_err_w = 0;
    for (size_t k = 0; k < angles.size(); ++k) {
      const double fdt = (plus.states(k, it) - minus.states(k, it)) / (2 * h);
      const double fdw = (plus.states(k, iw) - minus.states(k, iw)) / (2 * h);
      max_fd_t = std::max(max_fd_t, std::abs(fdt));
      max_fd_w = std::max(max_fd_w, std::abs(fdw));
      max_err_t = std::max(max_err_t, std::abs(fdt - base.dstates[k](it, j)));
      max_err_w = std::max(max_err_w, std::abs(fdw - base.dstates[k](iw, j)));
    }
    EXPECT_GT(max_fd_w, 0.0) << names[j];
    std::printf("%-32s dt/dx fd %.3e err %.2e | dw/dx fd %.3e err %.2e\n", names[j].c_str(), max_fd_t, max_err_t,
                max_fd_w, max_err_w);
    EXPECT_LT(max_err_t, rel_tol * max_fd_t + abs_t) << names[j] << " time";
    EXPECT_LT(max_err_w, rel_tol * max_fd_w + abs_w) << names[j] << " encoder speed";
    // Balance unknown and cycle time.
    const double fd_u = (op.balance == Balance::kFriction)
                            ? (plus.pss.friction_scale - minus.pss.friction_scale) / (2 * h)
                            : (plus.pss.load_torque - minus.pss.load_torque) / (2 * h);
    EXPECT_NEAR(base.d_balance[j], fd_u, rel_tol * std::abs(fd_u) + abs_u) << names[j] << " balance";
  }
  EXPECT_LE(base.cycle_equivalents, base.pss.iterations + 1 + m.num_states() + names.size());
}

TEST(PeriodicSensitivity, D12SimpleMatchesCentralDifferences) {
  const std::string root = FLYWHEEL_SOURCE_DIR;
  const EngineConfig cfg = LoadEngineConfig(root + "/configs/d12_simple.json");
  const OperatingPoint op = LoadOperatingPoint(root + "/configs/operating_points/d12_1500rpm_1700Nm.json", 6);
  CheckAgainstFd(cfg, op,
                 {"element.damper.stiffness", "element.damper.damping", "mass.damper_ring.inertia",
                  "element.shaft_6_fw.stiffness", "mass.flywheel.inertia", "pressure.scale", "pressure.shift",
                  "pressure.offset", "mass.throw3.absolute_damping", "element.shaft_3_4.damping"},
                 1e-2, 1e-3, 2e-4, 1e-8, 3e-6);
}

// The two ways CVODES integrates the sensitivities (SolverOptions::sens_augmented):
// the augmented system [y; s_1; …] with the block-max error norm, and the staggered
// sensitivity module. At the fit's tolerances both must land on the same periodic
// derivatives as a tight reference, to about the sensitivity tolerance, and the
// augmented one must not take fewer steps (its error test is the same max over the
// state and every direction, not an average that would loosen it).
TEST(PeriodicSensitivity, AugmentedAndStaggeredAgree) {
  const std::string root = FLYWHEEL_SOURCE_DIR;
  const EngineConfig cfg = LoadEngineConfig(root + "/configs/d12_simple.json");
  const OperatingPoint op = LoadOperatingPoint(root + "/configs/operating_points/d12_1500rpm_1700Nm.json", 6);
  const EngineModel& m = cfg.model;
  std::vector<ParameterDirection> dirs;
  for (const char* nm : {"mass.flywheel.inertia", "element.damper.stiffness", "element.damper.damping",
                         "element.shaft_3_4.stiffness", "pressure.shift", "pressure.scale"}) {
    const int i = m.registry.Find(nm);
    ASSERT_GE(i, 0) << nm;
    const bool lg = m.registry.info(i).param == Parametrisation::kLog;
    dirs.push_back({{{i, lg ? cfg.params[i] : m.registry.info(i).scale}}});
  }
  const std::vector<double> angles = MarkAngles(3.0);
  SolverOptions fit;  // the fit's defaults
  fit.pss_tol_speed = 1e-5;
  fit.pss_tol_angle = 1e-8;
  fit.method = SolverOptions::Method::kCvodes;  // the two CVODES sensitivity modes compared
  SolverOptions ref = Tight();
  ref.sens_rtol = 1e-9;
  const PeriodicSensitivity R = SolvePeriodicSensitivity(m, cfg.params, op, ref, angles, &dirs);
  ASSERT_TRUE(R.status.ok) << R.status.message;
  SolverOptions stg = fit;
  stg.sens_augmented = false;
  const PeriodicSensitivity A = SolvePeriodicSensitivity(m, cfg.params, op, fit, angles, &dirs);
  const PeriodicSensitivity S = SolvePeriodicSensitivity(m, cfg.params, op, stg, angles, &dirs);
  ASSERT_TRUE(A.status.ok) << A.status.message;
  ASSERT_TRUE(S.status.ok) << S.status.message;
  const int it = m.time_index(), iw = m.omega_index(m.encoder_mass);
  for (size_t j = 0; j < dirs.size(); ++j) {
    double scale_t = 0, scale_w = 0, ea_t = 0, ea_w = 0, es_t = 0, es_w = 0, d_t = 0;
    for (size_t k = 0; k < angles.size(); ++k) {
      scale_t = std::max(scale_t, std::abs(R.dstates[k](it, j)));
      scale_w = std::max(scale_w, std::abs(R.dstates[k](iw, j)));
      ea_t = std::max(ea_t, std::abs(A.dstates[k](it, j) - R.dstates[k](it, j)));
      ea_w = std::max(ea_w, std::abs(A.dstates[k](iw, j) - R.dstates[k](iw, j)));
      es_t = std::max(es_t, std::abs(S.dstates[k](it, j) - R.dstates[k](it, j)));
      es_w = std::max(es_w, std::abs(S.dstates[k](iw, j) - R.dstates[k](iw, j)));
      d_t = std::max(d_t, std::abs(A.dstates[k](it, j) - S.dstates[k](it, j)));
    }
    std::printf("direction %zu: |A-ref| t %.1e w %.1e, |S-ref| t %.1e w %.1e (of %.2e, %.2e)\n", j, ea_t / scale_t,
                ea_w / scale_w, es_t / scale_t, es_w / scale_w, scale_t, scale_w);
    // Relative 1e-4 of the column, plus an absolute floor a few times the
    // sensitivities' absolute tolerances (100 × atol: 1e-9 s, 1e-5 rad/s) accumulated
    // over the cycle.
    const double abs_t = 5e-9, abs_w = 1e-4;
    EXPECT_LT(ea_t, 1e-4 * scale_t + abs_t) << "augmented, time, direction " << j;
    EXPECT_LT(ea_w, 1e-4 * scale_w + abs_w) << "augmented, speed, direction " << j;
    EXPECT_LT(es_t, 1e-4 * scale_t + abs_t) << "staggered, time, direction " << j;
    EXPECT_LT(es_w, 1e-4 * scale_w + abs_w) << "staggered, speed, direction " << j;
    EXPECT_LT(d_t, 1e-4 * scale_t + abs_t) << "augmented vs staggered, direction " << j;
    // No looser than the staggered module's error control.
    EXPECT_LT(ea_t, 2 * es_t + 1e-5 * scale_t + 0.1 * abs_t) << "augmented looser, time, direction " << j;
    EXPECT_LT(ea_w, 2 * es_w + 1e-5 * scale_w + 0.1 * abs_w) << "augmented looser, speed, direction " << j;
    // The friction scale is fixed by the mean-speed tolerance (fit: 1e-5 rad/s), which
    // bounds how well its derivative agrees between tolerance settings.
    std::printf("  d friction scale: ref %.6e, augmented %.6e, staggered %.6e\n", R.d_balance[j], A.d_balance[j],
                S.d_balance[j]);
    EXPECT_NEAR(A.d_balance[j], R.d_balance[j], 3e-3 * std::abs(R.d_balance[j]) + 3e-7);
    EXPECT_NEAR(S.d_balance[j], R.d_balance[j], 3e-3 * std::abs(R.d_balance[j]) + 3e-7);
  }
  EXPECT_GE(A.sens_stats.steps, 0.9 * S.sens_stats.steps);
  std::printf("steps: augmented %ld, staggered %ld\n", A.sens_stats.steps, S.sens_stats.steps);
  // The states are the periodic solve's in both (the same cycle integrator).
  EXPECT_EQ((A.states - S.states).cwiseAbs().maxCoeff(), 0.0);
}

TEST(PeriodicSensitivity, TestBedEncoderOnDiscLoadBalance) {
  const std::string root = FLYWHEEL_SOURCE_DIR;
  const EngineConfig cfg = LoadEngineConfig(root + "/configs/d12_testbed.json");
  OperatingPoint op = LoadOperatingPoint(root + "/configs/operating_points/d12_testbed_1500rpm_100pct.json", 6);
  op.balance = Balance::kLoad;
  op.friction_scale = 1.0;
  CheckAgainstFd(cfg, op, {"element.coupling.stiffness", "mass.dynamometer.inertia", "pressure.scale"},
                 // The load is fixed by the mean-speed tolerance to about pss_tol·Σc ≈ 1e-5 N m,
                 // which over 2h = 2e-3 is a central-difference noise of ~5e-3 N m per unit.
                 1e-3, 1e-3, 1e-3, 1e-8, 1e-2);
}

// One cycle from a fixed initial state (no periodic solve): every sensitivity column
// (initial state, friction scale, parameters) against central differences of the
// plain integrator at tight tolerances.
TEST(SensitivityIntegrator, OneCycleMatchesCentralDifferences) {
  const std::string root = FLYWHEEL_SOURCE_DIR;
  const EngineConfig cfg = LoadEngineConfig(root + "/configs/d12_simple.json");
  const OperatingPoint op = LoadOperatingPoint(root + "/configs/operating_points/d12_1500rpm_1700Nm.json", 6);
  const EngineModel& m = cfg.model;
  SolverOptions opt = Tight();
  // Central differences of an adaptive integrator are only as smooth as its step
  // sequence: at rtol 1e-8 they scatter by percents for h ≤ 1e-4 (the sensitivities
  // do not move between rtol 1e-8 and 1e-12). Hence rtol 1e-12 and h = 1e-2 here.
  opt.rtol = 1e-12;
  opt.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  opt.atol_speed = 1e-12;
  opt.atol_angle = 1e-14;
  opt.atol_time = 1e-15;
  const PeriodicResult pss = SolvePeriodic(m, cfg.params, op, opt);
  ASSERT_TRUE(pss.status.ok);
  OperatingInputs in;
  in.pressure = &op.pressure;
  in.load_torque = pss.load_torque;
  in.friction_scale = pss.friction_scale;
  const int n = m.num_states();
  std::vector<SensitivityIntegrator::Direction> dirs;
  auto blank = [&] {
    SensitivityIntegrator::Direction d;
    d.dy0 = Eigen::VectorXd::Zero(n);
    return d;
  };
  SensitivityIntegrator::Direction d = blank();
  d.dy0[m.omega_index(0)] = 1.0;  // damper-ring speed
  dirs.push_back(d);
  d = blank();
  d.dy0[m.q_index(4)] = 1e-3;  // a throw's relative angle
  dirs.push_back(d);
  d = blank();
  d.d_friction_scale = 0.01;
  dirs.push_back(d);
  const int ik = m.registry.Find("element.shaft_3_4.stiffness");
  d = blank();
  d.dp.push_back({ik, cfg.params[ik]});
  dirs.push_back(d);
  const int is = m.registry.Find("pressure.shift");
  d = blank();
  d.dp.push_back({is, 0.0175});
  dirs.push_back(d);
  const std::vector<double> grid = MarkAngles(30.0);
  SensitivityIntegrator si(m, opt);
  Eigen::MatrixXd states, s_end;
  std::vector<Eigen::MatrixXd> S;
  Eigen::VectorXd y_end;
  const SimStatus st = si.Integrate(cfg.params, in, pss.y0, dirs, 0.0, kCycle, grid, &states, &S, &y_end, &s_end);
  ASSERT_TRUE(st.ok) << st.message;
  CycleIntegrator ci(m, opt);
  for (size_t j = 0; j < dirs.size(); ++j) {
    const double h = 1e-2;
    Eigen::MatrixXd out[2];
    for (int sgn = 0; sgn < 2; ++sgn) {
      const double e = sgn == 0 ? h : -h;
      std::vector<double> p = cfg.params;
      for (auto [i, c] : dirs[j].dp) p[i] += e * c;
      OperatingInputs in2 = in;
      in2.friction_scale += e * dirs[j].d_friction_scale;
      Eigen::VectorXd y0 = pss.y0 + e * dirs[j].dy0, ye;
      ASSERT_TRUE(ci.Integrate(p, in2, y0, 0.0, kCycle, &grid, &out[sgn], &ye).ok);
    }
    const Eigen::MatrixXd fd = (out[0] - out[1]) / (2 * h);
    double worst = 0.0;
    for (size_t k = 0; k < grid.size(); ++k)
      for (int r = 0; r < n; ++r) {
        const double scale = fd.col(r).cwiseAbs().maxCoeff();
        if (scale > 0) worst = std::max(worst, std::abs(fd(k, r) - S[k](r, j)) / scale);
      }
    EXPECT_LT(worst, 5e-4) << "direction " << j;  // O(h²) truncation at h = 1e-2
  }
}

}  // namespace
}  // namespace flywheel
