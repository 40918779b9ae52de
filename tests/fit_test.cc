// Calibration (estimator/fit.h): the residual block's Jacobian against central
// differences, residuals independent of whether a Jacobian was asked for, parameter
// recovery on campaigns synthesised by the simple model (noise-free: to 1e-4; with
// AR(1) instrument noise at the bundled test bed's levels: 95 % intervals that cover
// the truth in 90–98 % of ≥ 400 trials from ≥ 50 seeds), and failed simulations
// inside a fit (steps rejected, fit completes; a failure at the start is reported).
#include "estimator/fit.h"

#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "estimator/fit_config.h"
#include "io/dataset.h"

namespace flywheel {
namespace {

const std::string kRoot = FLYWHEEL_SOURCE_DIR;

// A fit of d12_simple on the sample layout, σ, ρ, pressure and load of bundled
// test-bed points (both instruments, the Rotec's body renamed to the flywheel: the
// simple model's disc is rigid). Speeds are replaced by the truth's simulation.
FitSpec SyntheticSpec(const std::vector<std::string>& points, const std::vector<std::string>& params, bool rotec) {
  FitSpec S;
  S.name = "synthetic";
  S.engine = LoadEngineConfig(kRoot + "/configs/d12_simple.json");
  S.solver.pss_tol_speed = 1e-5;
  S.solver.pss_tol_angle = 1e-8;
  S.progress = false;
  S.threads = 2;
  for (const auto& nm : points) {
    const std::string file = kRoot + "/datasets/d12_testbed/points/" + nm + ".json";
    const PointDataset d = ReadPoint(file);
    FitPoint fp;
    fp.name = d.name;
    fp.file = file;
    fp.op = OperatingPointFromDataset(d, 6);
    for (SpeedSamples x : SamplesFromPoint(d)) {
      if (x.instrument == "rotec") {
        if (!rotec) continue;
        x.body = "flywheel";
      }
      fp.signals.push_back(x);
    }
    S.points.push_back(fp);
  }
  for (const auto& nm : params) S.params.push_back(FreeParameterFor(S.engine, S.engine.model.registry.Index(nm)));
  return S;
}

std::vector<ParameterDirection> Directions(const FitSpec& S, const std::vector<double>& p) {
  std::vector<ParameterDirection> d;
  for (const auto& f : S.params) d.push_back({{{f.index, f.DValueDX(p[f.index])}}});
  return d;
}

TEST(FitBlock, JacobianMatchesCentralDifferencesAndResidualIsUnchanged) {
  FitSpec S = SyntheticSpec({"1500rpm_100pct"},
                            {"mass.flywheel.inertia", "element.shaft_6_fw.stiffness", "element.damper.stiffness",
                             "element.damper.damping", "pressure.shift", "pressure.offset"},
                            true);
  // Tight tolerances: central differences of an adaptive integrator are only as smooth
  // as its step sequence (see tests/sensitivity_test.cc).
  S.solver.rtol = 1e-10;
  S.solver.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  S.solver.atol_angle = 1e-12;
  S.solver.atol_speed = 1e-10;
  S.solver.atol_time = 1e-14;
  S.solver.pss_tol_speed = 1e-6;
  S.solver.pss_tol_angle = 1e-9;
  // Every periodic solve from the harmonic start: a warm start from the previous
  // evaluation leaves each difference quotient with its own convergence error
  // (≤ 10 pss_tol per solve, 1/(2h) = 50 times amplified), not the common one.
  S.warm_start = false;
  for (int sig = 0; sig < 2; ++sig) {
    SpeedBlock b(S, 0, sig);
    const std::vector<double> p = S.engine.params;
    const auto dirs = Directions(S, p);
    Eigen::VectorXd r0, r1;
    Eigen::MatrixXd J;
    std::string err;
    ASSERT_TRUE(b.Evaluate(p, nullptr, &r0, nullptr, &err)) << err;
    ASSERT_TRUE(b.Evaluate(p, &dirs, &r1, &J, &err)) << err;
    EXPECT_EQ((r0 - r1).cwiseAbs().maxCoeff(), 0.0) << "residual must not depend on the Jacobian request";
    SpeedBlock fresh(S, 0, sig);  // no cache: a cold evaluation gives the same residual
    Eigen::VectorXd r2;
    ASSERT_TRUE(fresh.Evaluate(p, &dirs, &r2, &J, &err));
    EXPECT_EQ((r0 - r2).cwiseAbs().maxCoeff(), 0.0);
    for (size_t j = 0; j < S.params.size(); ++j) {
      const double h = 1e-2;
      Eigen::VectorXd rp, rm;
      std::vector<double> pp = p, pm = p;
      const FreeParameter& f = S.params[j];
      pp[f.index] = f.FromX(f.ToX(p[f.index]) + h);
      pm[f.index] = f.FromX(f.ToX(p[f.index]) - h);
      ASSERT_TRUE(b.Evaluate(pp, nullptr, &rp, nullptr, &err)) << err;
      ASSERT_TRUE(b.Evaluate(pm, nullptr, &rm, nullptr, &err)) << err;
      const Eigen::VectorXd fd = (rp - rm) / (2 * h);
      const double scale = fd.cwiseAbs().maxCoeff();
      const double worst = (fd - J.col(j)).cwiseAbs().maxCoeff();
      std::printf("%-6s %-30s max|fd| %.4e  max|J-fd| %.3e\n", b.samples().instrument.c_str(), f.name.c_str(), scale,
                  worst);
      EXPECT_GT(scale, 0.0) << f.name;
      EXPECT_LT(worst, 3e-3 * scale + 1e-3) << b.samples().instrument << " " << f.name;
    }
  }
}

const std::vector<std::string> kEight = {"mass.flywheel.inertia",    "element.shaft_6_fw.stiffness",
                                         "element.damper.stiffness", "element.damper.damping",
                                         "mass.damper_ring.inertia", "pressure.shift",
                                         "pressure.scale",           "element.shaft_3_4.stiffness"};

TEST(FitRecovery, NoiseFreeRecoversEightParametersTo1e4) {
  FitSpec S = SyntheticSpec({"1000rpm_100pct", "1500rpm_100pct", "1900rpm_100pct"}, kEight, true);
  std::vector<double> truth = S.engine.params;
  truth[S.engine.model.registry.Index("pressure.shift")] = 0.004;  // a non-zero truth
  std::string err;
  ASSERT_TRUE(SimulateMeasurements(&S, truth, &err)) << err;
  // Start 5–10 % away (shift 0.3° away).
  const double start[] = {0.92, 1.08, 1.1, 0.9, 1.07, 0.0, 0.95, 0.93};
  for (size_t i = 0; i < S.params.size(); ++i) {
    FreeParameter& f = S.params[i];
    f.initial = f.param == Parametrisation::kLog ? truth[f.index] * start[i] : truth[f.index] - 0.005;
  }
  const FitResult r = RunFit(S);
  ASSERT_TRUE(r.ran) << r.message;
  EXPECT_TRUE(r.converged) << r.termination << " " << r.message;
  ASSERT_EQ(r.estimates.size(), 8u);
  for (const auto& e : r.estimates) {
    const FreeParameter& f = S.params[e.param];
    const double t = truth[f.index];
    const double rel = std::abs(e.value - t) / (t != 0.0 ? std::abs(t) : f.scale);
    std::printf("%-30s truth %.8g estimate %.8g rel %.2e\n", e.name.c_str(), t, e.value, rel);
    EXPECT_LT(rel, 1e-4) << e.name;
  }
  EXPECT_LT(r.final_cost, 1e-3);
}

TEST(FitRecovery, PerPointParametersNoiseFree) {
  // Shared flywheel inertia and shaft stiffness; the pressure scale per point (a
  // different truth at each).
  FitSpec S = SyntheticSpec({"1000rpm_100pct", "1900rpm_100pct"},
                            {"mass.flywheel.inertia", "element.shaft_6_fw.stiffness", "pressure.scale"}, false);
  S.params[2].per_point = true;
  const double scale_truth[] = {1.03, 0.98};
  const int is = S.engine.model.registry.Index("pressure.scale");
  std::string err;
  for (int k = 0; k < 2; ++k) {
    FitSpec one = S;
    one.points = {S.points[k]};
    std::vector<double> t = S.engine.params;
    t[is] = scale_truth[k];
    ASSERT_TRUE(SimulateMeasurements(&one, t, &err)) << err;
    S.points[k].signals = one.points[0].signals;
  }
  S.params[0].initial *= 0.93;
  S.params[1].initial *= 1.1;
  const FitResult r = RunFit(S);
  ASSERT_TRUE(r.ran) << r.message;
  ASSERT_EQ(r.estimates.size(), 4u);  // 2 shared + 1 per point × 2 points
  EXPECT_NEAR(r.estimates[0].value / 2.8, 1.0, 1e-4);
  EXPECT_NEAR(r.estimates[1].value / 3.498e6, 1.0, 1e-4);
  EXPECT_EQ(r.estimates[2].point, "1000rpm_100pct");
  EXPECT_NEAR(r.estimates[2].value, scale_truth[0], 1e-4);
  EXPECT_EQ(r.estimates[3].point, "1900rpm_100pct");
  EXPECT_NEAR(r.estimates[3].value, scale_truth[1], 1e-4);
}

TEST(FitRecovery, PriorsPullAndBoundsAreReported) {
  FitSpec S = SyntheticSpec({"1500rpm_100pct"}, {"mass.flywheel.inertia", "element.damper.stiffness"}, false);
  const std::vector<double> truth = S.engine.params;
  std::string err;
  ASSERT_TRUE(SimulateMeasurements(&S, truth, &err)) << err;
  // The flywheel inertia's upper bound below the truth (2.8): the estimate sits on it.
  S.params[0].upper = 2.7;
  S.params[0].initial = 2.6;
  // A tight prior (0.01 %) on the damper stiffness away from the truth (13000) holds it
  // at the prior; the data alone would return 13000.
  S.params[1].has_prior = true;
  S.params[1].prior_value = 14000.0;
  S.params[1].prior_sigma = 1e-4;
  const FitResult r = RunFit(S);
  ASSERT_TRUE(r.ran) << r.message;
  EXPECT_NEAR(r.estimates[0].value, 2.7, 1e-9);
  EXPECT_EQ(r.estimates[0].at_bound, "upper");
  bool warned = false;
  for (const auto& w : r.warnings) warned |= w.find("mass.flywheel.inertia is at its upper bound") != std::string::npos;
  EXPECT_TRUE(warned);
  EXPECT_NEAR(r.estimates[1].value / 14000.0, 1.0, 1e-3);
  EXPECT_TRUE(r.estimates[1].has_prior);
  // Without the prior the same data give the truth back.
  S.params[1].has_prior = false;
  S.params[0].upper = 28.0;
  const FitResult f = RunFit(S);
  ASSERT_TRUE(f.ran) << f.message;
  EXPECT_NEAR(f.estimates[1].value / 13000.0, 1.0, 1e-4);
  EXPECT_TRUE(f.estimates[0].at_bound.empty());
}

// AR(1) noise with each sample's σ and the signal's lag-1 correlation.
void AddNoise(FitSpec* S, const FitSpec& clean, std::mt19937_64* rng) {
  std::normal_distribution<double> g(0.0, 1.0);
  for (size_t k = 0; k < S->points.size(); ++k)
    for (size_t s = 0; s < S->points[k].signals.size(); ++s) {
      auto& sig = S->points[k].signals[s];
      const auto& c = clean.points[k].signals[s];
      const double rho = sig.lag1;
      double e = g(*rng);
      for (size_t j = 0; j < sig.speed.size(); ++j) {
        if (j > 0) e = rho * e + std::sqrt(1.0 - rho * rho) * g(*rng);
        sig.speed[j] = c.speed[j] + sig.sigma[j] * e;
      }
    }
}

TEST(FitRecovery, NoisyIntervalsCoverTheTruth) {
  // Looser integration keeps 50 fits affordable; data and fit use the same settings.
  FitSpec clean = SyntheticSpec({"1000rpm_100pct", "1900rpm_100pct"}, kEight, false);
  clean.solver.rtol = 1e-7;
  clean.solver.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  // At rtol 1e-7 the periodic residual's floor is about 1e-4 rad/s (1900 rpm: 1.3e-4 seen),
  // so the periodic tolerance sits above it; 3e-4 rad/s is 4 % of the S6 floor (0.0068 rad/s).
  clean.solver.pss_tol_speed = 3e-4;
  clean.solver.pss_tol_angle = 1e-7;
  clean.threads = 2;
  clean.max_iterations = 10;
  const std::vector<double> truth = clean.engine.params;
  std::string err;
  ASSERT_TRUE(SimulateMeasurements(&clean, truth, &err)) << err;
  // Noise drawn in seed order (deterministic); two fits at a time, one thread each
  // (a fit's serial parts leave the second core idle otherwise).
  std::mt19937_64 rng(20041216);
  const int kSeeds = 50;
  std::vector<FitSpec> specs(kSeeds, clean);
  for (auto& S : specs) {
    AddNoise(&S, clean, &rng);
    S.threads = 1;
  }
  std::vector<FitResult> results(kSeeds);
  std::atomic<int> next{0};
  auto worker = [&] {
    for (int k = next++; k < kSeeds; k = next++) results[k] = RunFit(specs[k]);
  };
  std::thread t1(worker), t2(worker);
  t1.join();
  t2.join();
  int trials = 0, covered = 0, seeds = 0;
  double z2 = 0.0;
  for (int seed = 0; seed < kSeeds; ++seed) {
    const FitResult& r = results[seed];
    ASSERT_TRUE(r.ran) << r.message;
    ++seeds;
    for (const auto& e : r.estimates) {
      const FreeParameter& f = clean.params[e.param];
      const double xt = f.ToX(truth[f.index]);
      ASSERT_GT(e.sd_x, 0.0) << e.name;
      const double z = (e.x - xt) / e.sd_x;
      z2 += z * z;
      ++trials;
      covered += std::abs(z) <= 1.96;
    }
  }
  const double frac = double(covered) / trials;
  std::printf("coverage: %d of %d intervals (%.1f %%) from %d seeds; mean z^2 %.3f\n", covered, trials, 100 * frac,
              seeds, z2 / trials);
  EXPECT_GE(trials, 400);
  EXPECT_GE(seeds, 50);
  EXPECT_GE(frac, 0.90);
  EXPECT_LE(frac, 0.98);
}

TEST(FitRobustness, FailedSimulationsAreRejectedStepsNotCrashes) {
  FitSpec S =
      SyntheticSpec({"1500rpm_100pct"}, {"mass.flywheel.inertia", "element.damper.stiffness", "pressure.shift"}, false);
  const std::vector<double> truth = S.engine.params;
  std::string err;
  ASSERT_TRUE(SimulateMeasurements(&S, truth, &err)) << err;
  S.params[0].initial *= 0.9;
  S.params[1].initial *= 1.2;
  const FitResult clean = RunFit(S);
  ASSERT_TRUE(clean.ran);
  // The first two trial points after the start (residual-only evaluations) fail
  // inside CVODES.
  FitSpec F = S;
  auto trials = std::make_shared<int>(0);
  F.inject_failure = [trials](int, long n, bool jac) { return n > 2 && !jac && ++*trials <= 2; };
  const FitResult r = RunFit(F);
  ASSERT_TRUE(r.ran) << r.message;
  EXPECT_TRUE(r.converged) << r.message;
  EXPECT_GE(r.failed_evaluations, 1);
  bool warned = false;
  for (const auto& w : r.warnings) warned |= w.find("CVODES") != std::string::npos;
  EXPECT_TRUE(warned) << "the failure's CVODES flag is reported";
  for (size_t i = 0; i < r.estimates.size(); ++i)
    EXPECT_NEAR(r.estimates[i].x, clean.estimates[i].x, 1e-4) << r.estimates[i].name;
  // A failure at the very first evaluation: the fit cannot run, and says why.
  FitSpec G = S;
  G.inject_failure = [](int, long n, bool) { return n == 1; };
  const FitResult g = RunFit(G);
  EXPECT_FALSE(g.ran);
  EXPECT_NE(g.message.find("CV_TOO_MUCH_WORK"), std::string::npos) << g.message;
}

}  // namespace
}  // namespace flywheel
