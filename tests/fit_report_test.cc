// The fit's report (estimator/fit.cc), each quantity against a value computed here by
// hand from its definition, so that a change in the reporting layer cannot pass:
//   - χ² of a known residual vector under AR(1) whitening (the 1/√(1−ρ²) factor);
//   - a block's mean speed is the time mean of its samples, not the point's nominal;
//   - the 95 % interval is x ± 1.96 sd mapped through the parametrisation (log, linear);
//   - sd_value is the delta method's |dv/dx| sd_x;
//   - σ̂² = χ²/(m − n), and the covariance scaling ("stated": max(1, σ̂²); "estimated": σ̂²);
//   - χ² quantiles (the misfit limit) against tabulated values, and the misfit warning
//     on data whose stated σ is ten times too small, none on honest data.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include "estimator/fit.h"
#include "estimator/fit_config.h"
#include "estimator/report.h"
#include "estimator/stats.h"
#include "io/dataset.h"

namespace flywheel {
namespace {

const std::string kRoot = FLYWHEEL_SOURCE_DIR;
constexpr double kCycle = 4 * M_PI;

// d12_simple on one bundled test-bed point's S6 layout (σ, ρ, pressure, load), speeds
// replaced by the model's own simulation plus white noise of the stated σ (seeded).
FitSpec Spec(const std::vector<std::string>& params, double noise_scale, std::uint64_t seed) {
  FitSpec S;
  S.name = "report";
  S.engine = LoadEngineConfig(kRoot + "/configs/d12_simple.json");
  S.solver.pss_tol_speed = 1e-5;
  S.solver.pss_tol_angle = 1e-8;
  S.progress = false;
  S.threads = 2;
  S.max_iterations = 8;
  const std::string file = kRoot + "/datasets/d12_testbed/points/1500rpm_100pct.json";
  const PointDataset d = ReadPoint(file);
  FitPoint fp;
  fp.name = d.name;
  fp.file = file;
  fp.op = OperatingPointFromDataset(d, 6);
  for (const SpeedSamples& x : SamplesFromPoint(d))
    if (x.instrument == "s6") fp.signals.push_back(x);
  S.points.push_back(fp);
  for (const auto& nm : params) S.params.push_back(FreeParameterFor(S.engine, S.engine.model.registry.Index(nm)));
  std::string err;
  EXPECT_TRUE(SimulateMeasurements(&S, S.engine.params, &err)) << err;
  std::mt19937_64 g(seed);
  std::normal_distribution<double> n(0.0, 1.0);
  for (auto& sg : S.points[0].signals) {
    for (size_t j = 0; j < sg.speed.size(); ++j) sg.speed[j] += noise_scale * sg.sigma[j] * n(g);
    sg.lag1 = 0.0;  // the noise is white: whitening it as AR(1) would inflate χ² by (1+ρ²)/(1−ρ²)
  }
  return S;
}

// χ² of r = (1, 2, −1, 0.5) at ρ = 0.6, by hand:
//   w1 = 1, w2 = (2 − 0.6·1)/0.8 = 1.75, w3 = (−1 − 0.6·2)/0.8 = −2.75,
//   w4 = (0.5 + 0.6)/0.8 = 1.375;  Σw² = 1 + 3.0625 + 7.5625 + 1.890625 = 13.515625.
// Without the 1/√(1−ρ²) factor it would be 1 + 1.96 + 4.84 + 1.21 = 9.01; with whitening
// off (options.whiten false), Σr² = 6.25.
TEST(FitReport, Ar1WhiteningChi2ByHand) {
  FitSpec S = Spec({"mass.flywheel.inertia"}, 0.0, 1);
  S.points[0].signals[0].lag1 = 0.6;
  SpeedBlock b(S, 0, 0);
  Eigen::VectorXd r(4);
  r << 1.0, 2.0, -1.0, 0.5;
  const Eigen::VectorXd w = b.Whiten(r);
  EXPECT_NEAR(w[1], 1.75, 1e-14);
  EXPECT_NEAR(w[3], 1.375, 1e-14);
  EXPECT_NEAR(w.squaredNorm(), 13.515625, 1e-12);
  S.whiten = false;
  SpeedBlock b0(S, 0, 0);
  EXPECT_NEAR(b0.Whiten(r).squaredNorm(), 6.25, 1e-14);
}

// The block's mean speed is the time mean of its samples, 4π / Σ(Δθ/ω_j), not the point's
// nominal: samples scaled by 1.001 move it by exactly that factor.
TEST(FitReport, BlockMeanSpeedIsTheSamplesTimeMean) {
  FitSpec S = Spec({"mass.flywheel.inertia"}, 0.0, 1);
  for (double& w : S.points[0].signals[0].speed) w *= 1.001;
  const SpeedSamples& x = S.points[0].signals[0];
  double t = 0;
  for (double w : x.speed) t += x.interval / w;
  ASSERT_NEAR(x.interval * x.speed.size(), kCycle, 1e-9);
  SpeedBlock b(S, 0, 0);
  EXPECT_NEAR(b.mean_speed(), kCycle / t, 1e-12 * b.mean_speed());
  EXPECT_GT(std::abs(b.mean_speed() - S.points[0].op.mean_speed), 5e-4 * b.mean_speed());
}

// One fit, a log-parametrised and a linear parameter; noise of the stated σ.
class FitReportRun : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    spec_ = new FitSpec(Spec({"mass.flywheel.inertia", "pressure.shift"}, 1.0, 7));
    result_ = new FitResult(RunFit(*spec_));
  }
  static void TearDownTestSuite() {
    delete spec_;
    delete result_;
  }
  static FitSpec* spec_;
  static FitResult* result_;
};
FitSpec* FitReportRun::spec_ = nullptr;
FitResult* FitReportRun::result_ = nullptr;

TEST_F(FitReportRun, IntervalIsXPlusMinus196SdMapped) {
  const FitResult& r = *result_;
  ASSERT_TRUE(r.ran) << r.message;
  ASSERT_EQ(r.estimates.size(), 2u);
  // mass.flywheel.inertia is log-parametrised: x = ln J, interval J·exp(±1.96 sd_x).
  const EstimateRow& j = r.estimates[0];
  ASSERT_EQ(spec_->params[j.param].param, Parametrisation::kLog);
  EXPECT_NEAR(j.value, std::exp(j.x), 1e-12 * j.value);
  EXPECT_NEAR(j.ci_low, j.value * std::exp(-1.96 * j.sd_x), 1e-12 * j.value);
  EXPECT_NEAR(j.ci_high, j.value * std::exp(1.96 * j.sd_x), 1e-12 * j.value);
  // pressure.shift is linear with scale 1° (in rad): x = δ/scale, interval (x ± 1.96 sd_x)·scale.
  const EstimateRow& s = r.estimates[1];
  const double sc = spec_->params[s.param].scale;
  ASSERT_EQ(spec_->params[s.param].param, Parametrisation::kLinear);
  ASSERT_NEAR(sc, M_PI / 180, 1e-15);
  EXPECT_NEAR(s.ci_low, (s.x - 1.96 * s.sd_x) * sc, 1e-15);
  EXPECT_NEAR(s.ci_high, (s.x + 1.96 * s.sd_x) * sc, 1e-15);
  EXPECT_GT(j.sd_x, 0.0);
  EXPECT_GT(s.sd_x, 0.0);
}

// Delta method: sd_value = |dv/dx| sd_x — J·sd_x for v = exp(x), scale·sd_x for v = x·scale.
TEST_F(FitReportRun, SdValueIsTheDeltaMethod) {
  const FitResult& r = *result_;
  ASSERT_TRUE(r.ran);
  const EstimateRow &j = r.estimates[0], &s = r.estimates[1];
  EXPECT_NEAR(j.sd_value, j.value * j.sd_x, 1e-12 * j.sd_value);
  EXPECT_NEAR(s.sd_value, spec_->params[s.param].scale * s.sd_x, 1e-12 * s.sd_value);
  // And sd_x is the root of the covariance's diagonal.
  EXPECT_NEAR(j.sd_x, std::sqrt(r.covariance_x(0, 0)), 1e-15);
}

// σ̂² = χ²/(m − n): m the residuals (the block's samples, no priors here), n the
// coordinates; and with "stated" scaling the covariance is scaled by max(1, σ̂²).
TEST_F(FitReportRun, Sigma2HatCountsTheFittedParameters) {
  const FitResult& r = *result_;
  ASSERT_TRUE(r.ran);
  const int m = static_cast<int>(spec_->points[0].signals[0].speed.size());
  ASSERT_EQ(r.num_residuals, m);
  ASSERT_EQ(r.num_coordinates, 2);
  EXPECT_EQ(r.dof, m - 2);
  double chi2 = 0;
  for (const auto& b : r.blocks) chi2 += b.chi2;
  EXPECT_NEAR(chi2, 2 * r.final_cost, 1e-6 * chi2);
  EXPECT_NEAR(r.sigma2_hat, chi2 / (m - 2), 1e-6 * r.sigma2_hat);
  EXPECT_EQ(r.sigma_scaling, "stated");
  EXPECT_DOUBLE_EQ(r.covariance_scale, std::max(1.0, r.sigma2_hat));
}

// χ² quantiles at 99.9 % (estimator/stats.h, the misfit limit) against tabulated values:
// 29.588 for 10 dof, 149.449 for 100, 1143.917 for 1000 (to their printed digits).
TEST(FitReport, ChiSquareQuantile) {
  EXPECT_NEAR(ChiSquareQuantile(0.999, 10), 29.588, 6e-4);
  EXPECT_NEAR(ChiSquareQuantile(0.999, 100), 149.449, 6e-4);
  EXPECT_NEAR(ChiSquareQuantile(0.999, 1000), 1143.917, 6e-4);
  EXPECT_NEAR(ChiSquareQuantile(0.5, 1000), 999.333, 6e-4);
}

// The misfit warning: the same data with σ stated ten times too small (χ²/dof ≈ 100) is
// flagged overall and per block, with the word that the intervals are not to be trusted;
// the honest data (χ²/dof ≈ 1) are not. "estimated" scaling then scales by σ̂² itself.
TEST_F(FitReportRun, MisfitWarnedOnlyWhenChi2BeyondItsQuantile) {
  auto has_misfit = [](const FitResult& r) {
    for (const auto& w : r.warnings)
      if (w.find("misfit") != std::string::npos && w.find("not to be trusted") != std::string::npos) return true;
    return false;
  };
  ASSERT_TRUE(result_->ran);
  EXPECT_FALSE(result_->misfit) << result_->sigma2_hat;
  EXPECT_FALSE(has_misfit(*result_));
  FitSpec bad = *spec_;
  for (double& s : bad.points[0].signals[0].sigma) s /= 10;
  bad.sigma = FitSpec::Sigma::kEstimated;
  const FitResult r = RunFit(bad);
  ASSERT_TRUE(r.ran) << r.message;
  std::printf("[fit report] sigma / 10: chi2/dof %.1f (limit %.3f)\n", r.sigma2_hat, r.chi2_limit / r.dof);
  EXPECT_TRUE(r.misfit);
  EXPECT_TRUE(has_misfit(r));
  EXPECT_EQ(r.sigma_scaling, "estimated");
  EXPECT_DOUBLE_EQ(r.covariance_scale, r.sigma2_hat);
}

// The check's global χ²/dof and per-order thresholds on a hand-built result: χ²/dof =
// 2·cost/dof = 2·150/100 = 3; a block of N = 200 samples of σ = 0.1 rpm has the noise unit
// 0.1·√(2/200) = 0.01 rpm, so an order of 0.05 rpm is 5 units.
TEST(FitReport, CheckGlobalChi2AndOrderThresholds) {
  CheckSpec c;
  c.require_convergence = false;
  FitResult r;
  r.dof = 100;
  r.final_cost = 150.0;
  r.chi2_limit = ChiSquareQuantile(0.999, 100);
  BlockReport b;
  b.point = "p";
  b.instrument = "s6";
  b.ok = true;
  b.samples = 200;
  b.sigma_rpm.assign(200, 0.1);
  b.orders = {1.0, 3.0};
  b.order_residual_rpm = {0.01, 0.05};
  r.blocks.push_back(b);
  auto find = [](const std::vector<CheckOutcome>& o, const std::string& name) {
    for (const auto& x : o)
      if (x.name == name) return x;
    ADD_FAILURE() << "no outcome " << name;
    return CheckOutcome{};
  };
  c.max_global_chi2_per_dof = 3.1;
  c.max_order_sigmas = 5.1;
  auto o = EvaluateChecks(c, r);
  EXPECT_TRUE(find(o, "chi2_per_dof").passed) << find(o, "chi2_per_dof").detail;
  EXPECT_TRUE(find(o, "order_residual[p/s6]").passed) << find(o, "order_residual[p/s6]").detail;
  c.max_global_chi2_per_dof = 2.9;
  c.max_order_sigmas = 4.9;
  o = EvaluateChecks(c, r);
  EXPECT_FALSE(find(o, "chi2_per_dof").passed);
  EXPECT_FALSE(find(o, "order_residual[p/s6]").passed);
  EXPECT_NE(find(o, "order_residual[p/s6]").detail.find("order 3"), std::string::npos);
}

}  // namespace
}  // namespace flywheel
