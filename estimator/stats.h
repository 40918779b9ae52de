// Distribution functions and multiple-testing corrections for the estimator's tests.
#pragma once

#include <Eigen/Dense>
#include <vector>

namespace flywheel {

// Regularised upper incomplete gamma Q(a, x) = Γ(a, x)/Γ(a), a > 0, x ≥ 0.
double GammaQ(double a, double x);
// Upper tail P(X > x) of a χ² variable with k degrees of freedom (k > 0); 1 for x ≤ 0.
double ChiSquareSf(double x, double k);
// Their logarithms, accurate where the tail underflows to 0 (ranking tests whose p-values
// are all below 1e-300: a score of 5e6 with 6 dof against one of 2e6 with 1 dof).
double LogGammaQ(double a, double x);
double ChiSquareLogSf(double x, double k);
// The χ² quantile: x with P(X ≤ x) = q (0 < q < 1), by bisection on ChiSquareSf.
double ChiSquareQuantile(double q, double k);
// Holm's step-down adjusted p-values (family-wise error control, any dependence):
// p_(i) adjusted = max_{j ≤ i} min(1, (m − j + 1) p_(j)), in the input order.
std::vector<double> HolmAdjust(const std::vector<double>& p);
// Kolmogorov–Smirnov test of a sample against U(0, 1): the statistic D and its
// asymptotic p-value (Kolmogorov's series with Stephens' small-sample correction).
double KsUniformStatistic(std::vector<double> u);
double KsPValue(double d, int n);

// Correlated groups of estimates: the connected sets linked by |correlation| > threshold
// (a chain a–b, b–c is one group even where |r(a, c)| is below it), each with its largest
// |r| between members and the combination its data determine least: the principal direction
// of its block of the covariance (unit length, zero outside the group) and that direction's
// standard deviation. Estimates linked to none are in no group. Groups in order of their
// first member.
struct CorrelatedGroup {
  std::vector<int> members;
  double max_abs_r = 0.0;
  Eigen::VectorXd direction;
  double sd = 0.0;
};
std::vector<CorrelatedGroup> CorrelatedGroups(const Eigen::MatrixXd& correlation, const Eigen::MatrixXd& covariance,
                                              double threshold = 0.95);

}  // namespace flywheel
