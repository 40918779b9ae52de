// Sensitivities of the fixed-step periodic solution (issue 13): the tangent-linear of
// the RK4 cycle map (the same steps on Jets) is the exact derivative of the states the
// residual is made of, so central differences at h = 1e-4 agree with it to 1e-6
// relative once the periodic solve converges to rounding. (With adaptive CVODES steps
// central differences below h ≈ 1e-2 are dominated by the step sequence's jumps:
// benchmarks/RESULTS.md, section 1.)
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "estimator/fit.h"
#include "estimator/fit_config.h"
#include "io/config.h"
#include "model/sensitivity.h"

namespace flywheel {
namespace {

std::string Src(const std::string& rel) {
  return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel;
}

struct Coordinate {
  const char* name;
  bool log;  // x = ln p (dp/dx = p), else x = p/scale (dp/dx = scale)
  double scale;
};

// Encoder speed at 240 angles over the cycle (the states the residual's interval means are
// made of), for each coordinate: max |dS − CD| / max |CD| ≤ 1e-6. With `richardson`, the
// central difference is extrapolated from h and 2h ((4 D(h) − D(2h))/3), for a response
// whose CD truncation error (∝ h²) is itself above 1e-6 at h = 1e-4.
void GradientCheck(const std::string& engine, const std::vector<Coordinate>& coords, bool richardson = false,
                   SolverOptions::Method method = SolverOptions::Method::kRk4) {
  const std::string name = method == SolverOptions::Method::kAbm4 ? "abm4" : "rk4";
  const EngineConfig cfg = LoadEngineConfig(Src(engine));
  const OperatingPoint op =
      LoadOperatingPoint(cfg.default_operating_point, static_cast<int>(cfg.model.cylinders.size()));
  const EngineModel& m = cfg.model;
  // The scheme named (RK4 or ABM4) with its certified step count, then that count fixed
  // and the periodic solve converged to the map's rounding.
  SolverOptions opt;
  opt.method = method;
  const PeriodicResult first = SolvePeriodic(m, cfg.params, op, opt);
  ASSERT_TRUE(first.status.ok) << first.status.message;
  ASSERT_EQ(first.method, name);
  opt.fixed_steps = first.steps_per_cycle;
  opt.certify = false;
  opt.pss_tol_speed = 3e-11;
  opt.pss_tol_angle = 1e-13;
  opt.pss_max_iterations = 60;
  std::vector<double> angles;
  for (int k = 1; k <= 240; ++k) angles.push_back(4.0 * M_PI * k / 240.0 - 0.3e-3 * (k % 7));
  std::vector<ParameterDirection> dirs;
  for (const Coordinate& c : coords) {
    const int i = m.registry.Find(c.name);
    ASSERT_GE(i, 0) << c.name;
    dirs.push_back({{{i, c.log ? cfg.params[i] : c.scale}}});
  }
  const PeriodicSensitivity S = SolvePeriodicSensitivity(m, cfg.params, op, opt, angles, &dirs);
  ASSERT_TRUE(S.status.ok) << S.status.message;
  ASSERT_EQ(S.pss.method, name);
  const int ie = m.omega_index(m.encoder_mass), it = m.time_index();
  const double h = 1e-4;
  for (size_t j = 0; j < coords.size(); ++j) {
    SCOPED_TRACE(std::string(engine) + ": " + coords[j].name);
    auto cd_at = [&](double hh) {
      Eigen::MatrixXd st[2];
      for (int sg = 0; sg < 2; ++sg) {
        std::vector<double> p = cfg.params;
        const int i = dirs[j].dp[0].first;
        const double e = sg == 0 ? hh : -hh;
        p[i] = coords[j].log ? cfg.params[i] * std::exp(e) : cfg.params[i] + e * coords[j].scale;
        const PeriodicResult r = SolvePeriodic(m, p, op, opt, nullptr, &angles);
        EXPECT_TRUE(r.status.ok) << r.status.message;
        EXPECT_EQ(r.steps_per_cycle, opt.fixed_steps);
        st[sg] = r.extra_states;
      }
      return Eigen::VectorXd((st[0].col(ie) - st[1].col(ie)) / (2 * hh));
    };
    Eigen::VectorXd cd = cd_at(h);
    if (richardson) cd = (4.0 * cd - cd_at(2 * h)) / 3.0;
    Eigen::VectorXd an(angles.size());
    for (size_t k = 0; k < angles.size(); ++k) an[k] = S.dstates[k](ie, j);
    const double rel = (an - cd).cwiseAbs().maxCoeff() / cd.cwiseAbs().maxCoeff();
    std::printf("%s %s %s encoder speed%s: max |dS - CD| / max |CD| = %.2e (max |CD| %.3e rad/s)\n", name.c_str(),
                engine.c_str(), coords[j].name, richardson ? " (Richardson)" : "", rel, cd.cwiseAbs().maxCoeff());
    EXPECT_LE(rel, 1e-6);
    (void)it;
  }
}

TEST(DiscreteSensitivity, CentralDifferenceGradientCheckD12Simple) {
  GradientCheck("configs/d12_simple.json", {{"mass.flywheel.inertia", true, 0},
                                            {"element.shaft_6_fw.stiffness", true, 0},
                                            {"element.shaft_hub_1.stiffness", true, 0},
                                            {"pressure.shift", false, 0.0175}});
}

// The same with ABM4 PECE (its steps and its RK4 start on Jets).
TEST(DiscreteSensitivity, CentralDifferenceGradientCheckD12SimpleAbm4) {
  GradientCheck("configs/d12_simple.json",
                {{"mass.flywheel.inertia", true, 0},
                 {"element.shaft_6_fw.stiffness", true, 0},
                 {"pressure.shift", false, 0.0175}},
                false, SolverOptions::Method::kAbm4);
}

// The test bed: the coupling's 12.5 Hz mode sits at 1500 rpm's half order, and the
// response to its stiffness is so curved that the plain central difference is off by
// 2.5e-6 at h = 1e-4 (6.4e-7 at 5e-5, 9.8e-6 at 2e-4: ∝ h², the difference's own
// truncation, measured); hence the extrapolated difference.
TEST(DiscreteSensitivity, CentralDifferenceGradientCheckTestbed) {
  GradientCheck("configs/d12_testbed.json",
                {{"element.coupling.stiffness", true, 0},
                 {"element.disc_mount.damping", true, 0},
                 {"geometry.reciprocating_mass", true, 0}},
                true);
}

// The fit's own Jacobian: a SpeedBlock (d12_simple on its truth campaign, S6, 1500 rpm)
// at its frozen RK4 step count, whitened residuals against central differences of the
// block's residuals at h = 1e-4 in the fit coordinates (ln p, or p/scale).
void FitBlockCheck(FixedScheme scheme) {
  FitSpec S = LoadFitSpec(Src("tests/data/fit_small_truth.json"));
  const EngineModel& m = S.engine.model;
  const std::string name = FixedSchemeName(scheme);
  S.solver.auto_scheme = scheme;
  {
    const PeriodicResult first = SolvePeriodic(m, S.engine.params, S.points[0].op, S.solver);
    ASSERT_TRUE(first.status.ok) << first.status.message;
    ASSERT_EQ(first.method, name);
    S.solver.fixed_steps = first.steps_per_cycle;
  }
  S.solver.certify = false;
  S.solver.pss_tol_speed = 3e-11;
  S.solver.pss_tol_angle = 1e-13;
  S.solver.pss_max_iterations = 60;
  S.warm_start = false;
  std::vector<ParameterDirection> dirs;
  for (const FreeParameter& f : S.params) dirs.push_back({{{f.index, f.DValueDX(S.engine.params[f.index])}}});
  SpeedBlock block(S, 0, 0);
  Eigen::VectorXd r0, rp, rm;
  Eigen::MatrixXd J;
  std::string err;
  ASSERT_TRUE(block.Evaluate(S.engine.params, &dirs, &r0, &J, &err)) << err;
  ASSERT_EQ(block.last_periodic().method, name);
  const double h = 1e-4;
  for (size_t j = 0; j < S.params.size(); ++j) {
    const FreeParameter& f = S.params[j];
    std::vector<double> pp = S.engine.params, pm = S.engine.params;
    const double x = f.ToX(S.engine.params[f.index]);
    pp[f.index] = f.FromX(x + h);
    pm[f.index] = f.FromX(x - h);
    ASSERT_TRUE(block.Evaluate(pp, nullptr, &rp, nullptr, &err)) << err;
    ASSERT_TRUE(block.Evaluate(pm, nullptr, &rm, nullptr, &err)) << err;
    const Eigen::VectorXd cd = (rp - rm) / (2 * h);
    const double rel = (J.col(j) - cd).cwiseAbs().maxCoeff() / cd.cwiseAbs().maxCoeff();
    std::printf("fit block (%s), %s: max |J - CD| / max |CD| = %.2e (max |CD| %.3e)\n", name.c_str(), f.name.c_str(),
                rel, cd.cwiseAbs().maxCoeff());
    EXPECT_LE(rel, 1e-6) << f.name;
  }
}
TEST(DiscreteSensitivity, FitBlockJacobianMatchesCentralDifferences) {
  FitBlockCheck(FixedScheme::kRk4);
}
// The same block with ABM4 as auto's scheme: the block keeps abm4 and its step count,
// and its Jacobian is ABM4's tangent-linear.
TEST(DiscreteSensitivity, FitBlockJacobianMatchesCentralDifferencesAbm4) {
  FitBlockCheck(FixedScheme::kAbm4);
}

// The fit's cost is then smooth: a small fit reaches function_tolerance 1e-10 (Ceres's
// relative cost change) with no rejected or failed evaluations and without running into
// max_iterations. Its blocks run RK4 at their first solve's certified step count.
TEST(DiscreteSensitivity, FitReachesFunctionTolerance1e10) {
  FitSpec S = LoadFitSpec(Src("tests/data/fit_small_truth.json"));
  S.function_tolerance = 1e-10;
  S.gradient_tolerance = 1e-14;
  S.parameter_tolerance = 1e-14;
  S.max_iterations = 40;
  S.progress = false;
  const FitResult R = RunFit(S);
  ASSERT_TRUE(R.ran) << R.message;
  std::printf("fit: %s after %d iterations (%s), cost %.12g -> %.12g\n", R.termination.c_str(), R.iterations,
              R.message.c_str(), R.initial_cost, R.final_cost);
  EXPECT_TRUE(R.converged) << R.message;
  EXPECT_NE(R.message.find("Function tolerance reached"), std::string::npos) << R.message;
  EXPECT_LT(R.iterations, S.max_iterations);
  EXPECT_EQ(R.failed_evaluations, 0);
  ASSERT_FALSE(R.blocks.empty());
}

}  // namespace
}  // namespace flywheel
