// The fit's problem structure (estimator/fit_problem.h) and what FitResult keeps at the
// solution: the whitened residual vector and Jacobian with their row map, and the SVD of
// the Jacobian (the hat matrix's ingredients).
#include "estimator/fit_problem.h"

#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "estimator/fit.h"
#include "estimator/fit_config.h"
#include "io/dataset.h"

namespace flywheel {
namespace {

const std::string kRoot = FLYWHEEL_SOURCE_DIR;

// d12_simple on two bundled test-bed points' sample layouts (S6 and Rotec, the Rotec's body
// renamed to the flywheel), speeds replaced by the model's own simulation at nominal values
// plus a deterministic perturbation, so the fit has a non-zero residual.
FitSpec Spec(bool holdout_second, bool per_point_shift) {
  FitSpec S;
  S.name = "fit_problem";
  S.engine = LoadEngineConfig(kRoot + "/configs/d12_simple.json");
  S.solver.pss_tol_speed = 1e-5;
  S.solver.pss_tol_angle = 1e-8;
  S.progress = false;
  S.threads = 2;
  for (const std::string nm : {"1500rpm_100pct", "1000rpm_50pct"}) {
    const std::string file = kRoot + "/datasets/d12_testbed/points/" + nm + ".json";
    const PointDataset d = ReadPoint(file);
    FitPoint fp;
    fp.name = d.name;
    fp.file = file;
    fp.op = OperatingPointFromDataset(d, 6);
    for (SpeedSamples x : SamplesFromPoint(d)) {
      if (x.instrument == "rotec") x.body = "flywheel";
      fp.signals.push_back(x);
    }
    S.points.push_back(fp);
  }
  S.points[1].holdout = holdout_second;
  const auto& reg = S.engine.model.registry;
  for (const std::string nm : {"mass.flywheel.inertia", "element.damper.stiffness"})
    S.params.push_back(FreeParameterFor(S.engine, reg.Index(nm)));
  FreeParameter shift = FreeParameterFor(S.engine, reg.Index("pressure.shift"));
  shift.per_point = per_point_shift;
  S.params.push_back(shift);
  std::string err;
  EXPECT_TRUE(SimulateMeasurements(&S, S.engine.params, &err)) << err;
  for (auto& pt : S.points)
    for (auto& sig : pt.signals)
      for (size_t j = 0; j < sig.speed.size(); ++j) sig.speed[j] += 0.5 * sig.sigma[j] * std::sin(0.7 * j + 1.3);
  // Start away from the truth.
  S.params[0].initial *= 1.05;
  S.params[1].initial *= 0.9;
  return S;
}

TEST(FitProblem, LayoutColumnsAndValuesFollowThePerPointSlots) {
  const FitSpec S = Spec(false, true);
  const FitProblem P(S);
  ASSERT_EQ(P.num_coordinates(), 2 + 2);  // two shared, the shift per point
  EXPECT_EQ(P.blocks().size(), 4u);
  EXPECT_TRUE(P.held().empty());
  EXPECT_EQ(P.Columns(0), (std::vector<int>{0, 1, 2}));
  EXPECT_EQ(P.Columns(1), (std::vector<int>{0, 1, 3}));
  const std::vector<double> x = {std::log(2.0), std::log(3e5), 0.01, -0.02};
  const int shift = S.params[2].index;
  EXPECT_DOUBLE_EQ(P.Values(x, 0)[shift], 0.01 * S.params[2].scale);
  EXPECT_DOUBLE_EQ(P.Values(x, 1)[shift], -0.02 * S.params[2].scale);
  EXPECT_NEAR(P.Values(x, 1)[S.params[0].index], 2.0, 1e-15);
  const auto d = P.Directions(1, P.Values(x, 1));
  ASSERT_EQ(d.size(), 3u);
  EXPECT_NEAR(d[0].dp[0].second, 2.0, 1e-15);              // ∂J/∂ln J = J
  EXPECT_DOUBLE_EQ(d[2].dp[0].second, S.params[2].scale);  // linear: ∂p/∂x = scale
}

TEST(FitProblem, FitResultKeepsResidualJacobianRowsAndSvd) {
  FitSpec S = Spec(true, false);
  S.params[2].has_prior = true;  // one prior row after the blocks' rows
  S.params[2].prior_value = 0.0;
  S.params[2].prior_sigma = 2.0;
  // Progress through the callback (estimator/progress.h): one line per Ceres iteration,
  // the initial evaluation included, and nothing on stderr.
  std::vector<std::string> lines;
  S.progress = true;
  S.on_progress = [&](const std::string& l) { lines.push_back(l); };
  testing::internal::CaptureStderr();
  const FitResult R = RunFit(S);
  const std::string err = testing::internal::GetCapturedStderr();
  ASSERT_TRUE(R.ran) << R.message;
  EXPECT_EQ(static_cast<int>(lines.size()), R.iterations + 1);
  ASSERT_FALSE(lines.empty());
  EXPECT_EQ(lines.front().rfind("iter   0  cost", 0), 0u) << lines.front();
  EXPECT_EQ(err.find("fit: iter"), std::string::npos) << err;
  const FitProblem P(S);
  int block_rows = 0;
  for (const auto& b : P.blocks()) block_rows += b->num_residuals();
  ASSERT_EQ(R.residual.size(), block_rows + 1);
  ASSERT_EQ(static_cast<int>(R.rows.size()), block_rows + 1);
  ASSERT_EQ(R.jacobian.rows(), block_rows + 1);
  ASSERT_EQ(R.jacobian.cols(), 3);
  // The residual is the one Ceres minimised: ½|r|² = final cost.
  EXPECT_NEAR(0.5 * R.residual.squaredNorm(), R.final_cost, 1e-9 * R.final_cost);
  // The prior row: (x − x_prior)/σ and its Jacobian 1/σ in its column.
  EXPECT_TRUE(R.rows.back().is_prior());
  EXPECT_EQ(R.rows.back().prior, 2);
  EXPECT_NEAR(R.residual[block_rows], (R.x[2] - 0.0) / 2.0, 1e-14);
  EXPECT_NEAR(R.jacobian(block_rows, 2), 0.5, 1e-14);
  // Row map: only fitted points, samples counting up per block.
  for (int k = 0; k < block_rows; ++k) {
    EXPECT_EQ(R.rows[k].point, 0);
    if (k > 0 && R.rows[k].signal == R.rows[k - 1].signal) EXPECT_EQ(R.rows[k].sample, R.rows[k - 1].sample + 1);
  }
  // The same residual and Jacobian from a fresh problem evaluated at the solution, and an
  // extra direction along a free parameter's registry entry reproduces that column.
  const std::vector<double> p = P.Values(R.x, 0);
  const FreeParameter& fw = S.params[0];
  const std::vector<ParameterDirection> extra = {{{{fw.index, fw.DValueDX(p[fw.index])}}}};
  const FitProblem::Evaluation E = P.Evaluate(R.x, true, extra, false, 2);
  ASSERT_TRUE(E.ok) << E.error;
  ASSERT_EQ(E.residual.size(), block_rows);
  // (A fresh problem solves cold, the fit warm-started: they agree within the periodic
  // tolerance, about 1e-5 rpm against σ ≈ 0.1 rpm here: 1e-3 in whitened units.)
  EXPECT_LT((E.residual - R.residual.head(block_rows)).cwiseAbs().maxCoeff(), 1e-3);
  const double jscale = R.jacobian.topRows(block_rows).cwiseAbs().maxCoeff();
  EXPECT_LT((E.jacobian - R.jacobian.topRows(block_rows)).cwiseAbs().maxCoeff(), 1e-4 * jscale);
  EXPECT_LT((E.extra.col(0) - E.jacobian.col(0)).cwiseAbs().maxCoeff(), 1e-9 * jscale);
  // With the held-out blocks: their rows follow, and their Jacobian columns are the shared ones.
  const FitProblem::Evaluation H = P.Evaluate(R.x, true, {}, true, 2);
  ASSERT_TRUE(H.ok) << H.error;
  EXPECT_GT(H.residual.size(), block_rows);
  EXPECT_EQ(H.rows.back().point, 1);
  // SVD: J = U S Vᵀ with orthonormal U and V.
  const Eigen::MatrixXd back = R.svd_u * R.singular_values.asDiagonal() * R.svd_v.transpose();
  EXPECT_LT((back - R.jacobian).cwiseAbs().maxCoeff(), 1e-10 * jscale);
  EXPECT_LT((R.svd_u.transpose() * R.svd_u - Eigen::MatrixXd::Identity(3, 3)).cwiseAbs().maxCoeff(), 1e-10);
  // At the optimum the gradient Jᵀr vanishes relative to |J||r|.
  EXPECT_LT((R.jacobian.transpose() * R.residual).norm(), 1e-2 * jscale * R.residual.norm());
}

// options.max_seconds: the optimiser stops at the limit (checked between iterations),
// unconverged, and the result says why.
TEST(FitProblem, TimeLimitStopsTheFitAndSaysSo) {
  FitSpec S = Spec(false, false);
  S.max_seconds = 1e-3;
  const FitResult R = RunFit(S);
  ASSERT_TRUE(R.ran) << R.message;
  EXPECT_FALSE(R.converged);
  EXPECT_LE(R.iterations, 1);
  EXPECT_NE(R.message.find("options.max_seconds"), std::string::npos) << R.message;
  bool warned = false;
  for (const auto& w : R.warnings) warned |= w.find("time limit") != std::string::npos;
  EXPECT_TRUE(warned);
}

}  // namespace
}  // namespace flywheel
