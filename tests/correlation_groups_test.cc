// The fit's correlation warnings come as groups (issue 17): six cylinder gains that the
// speed sees only through their sum give one group, not 15 pairwise lines, with the
// combination the data determine least.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <vector>

#include "estimator/stats.h"

namespace flywheel {
namespace {

Eigen::MatrixXd Correlation(const Eigen::MatrixXd& cov) {
  const Eigen::VectorXd s = cov.diagonal().cwiseSqrt();
  return cov.cwiseQuotient(s * s.transpose());
}

// Six gains with a common part (equicorrelated, rho = 0.98, sds 1..6 % apart) and a seventh
// estimate independent of them: one group of six; its least determined combination is the
// covariance block's principal eigenvector, for equal sds the plain sum (1, ..., 1)/sqrt(6)
// with sd sqrt(sigma^2 (1 + 5 rho)).
TEST(CorrelatedGroups, SixEquicorrelatedGainsAreOneGroupWithTheirSum) {
  const int n = 7;
  const double rho = 0.98, sg = 0.02;
  Eigen::MatrixXd cov = Eigen::MatrixXd::Zero(n, n);
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b < 6; ++b) cov(a, b) = sg * sg * (a == b ? 1.0 : rho);
  cov(6, 6) = 0.3;
  const auto groups = CorrelatedGroups(Correlation(cov), cov, 0.95);
  ASSERT_EQ(groups.size(), 1u);
  EXPECT_EQ(groups[0].members, (std::vector<int>{0, 1, 2, 3, 4, 5}));
  EXPECT_NEAR(groups[0].max_abs_r, rho, 1e-12);
  EXPECT_NEAR(groups[0].sd, sg * std::sqrt(1 + 5 * rho), 1e-12);
  Eigen::VectorXd sum = Eigen::VectorXd::Zero(n);
  sum.head(6).setConstant(1.0 / std::sqrt(6.0));
  EXPECT_NEAR(std::abs(groups[0].direction.dot(sum)), 1.0, 1e-12);
  EXPECT_EQ(groups[0].direction[6], 0.0);
}

// A chain a-b-c (|r| 0.97 and 0.96, but r(a, c) only 0.93) is one group; a pair below the
// threshold is none; a second linked pair is a second group, in the order of first members.
TEST(CorrelatedGroups, ChainsJoinAndWeakPairsStayOut) {
  Eigen::MatrixXd R = Eigen::MatrixXd::Identity(7, 7);
  auto set = [&](int a, int b, double r) { R(a, b) = R(b, a) = r; };
  set(0, 2, 0.97);
  set(2, 4, -0.96);
  set(0, 4, -0.93);
  set(1, 3, 0.94);  // below 0.95: not reported
  set(5, 6, 0.99);
  const Eigen::VectorXd s = (Eigen::VectorXd(7) << 1, 2, 3, 4, 5, 6, 7).finished();
  const Eigen::MatrixXd cov = R.cwiseProduct(s * s.transpose());
  const auto groups = CorrelatedGroups(R, cov, 0.95);
  ASSERT_EQ(groups.size(), 2u);
  EXPECT_EQ(groups[0].members, (std::vector<int>{0, 2, 4}));
  EXPECT_NEAR(groups[0].max_abs_r, 0.97, 1e-12);
  EXPECT_EQ(groups[1].members, (std::vector<int>{5, 6}));
  EXPECT_NEAR(groups[1].max_abs_r, 0.99, 1e-12);
  // The direction is the block's principal eigenvector: C v = lambda v with lambda = sd^2.
  for (const auto& g : groups) {
    EXPECT_NEAR(g.direction.norm(), 1.0, 1e-12);
    const Eigen::VectorXd cv = cov * g.direction;
    EXPECT_LT((cv - g.sd * g.sd * g.direction).norm(), 1e-9 * g.sd * g.sd);
    for (int i = 0; i < 7; ++i)
      if (std::find(g.members.begin(), g.members.end(), i) == g.members.end()) EXPECT_EQ(g.direction[i], 0.0);
  }
}

}  // namespace
}  // namespace flywheel
