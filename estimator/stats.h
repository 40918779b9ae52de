// Distribution functions and multiple-testing corrections for the estimator's tests.
#pragma once

#include <vector>

namespace flywheel {

// Regularised upper incomplete gamma Q(a, x) = Γ(a, x)/Γ(a), a > 0, x ≥ 0.
double GammaQ(double a, double x);
// Upper tail P(X > x) of a χ² variable with k degrees of freedom (k > 0); 1 for x ≤ 0.
double ChiSquareSf(double x, double k);
// The χ² quantile: x with P(X ≤ x) = q (0 < q < 1), by bisection on ChiSquareSf.
double ChiSquareQuantile(double q, double k);
// Holm's step-down adjusted p-values (family-wise error control, any dependence):
// p_(i) adjusted = max_{j ≤ i} min(1, (m − j + 1) p_(j)), in the input order.
std::vector<double> HolmAdjust(const std::vector<double>& p);
// Kolmogorov–Smirnov test of a sample against U(0, 1): the statistic D and its
// asymptotic p-value (Kolmogorov's series with Stephens' small-sample correction).
double KsUniformStatistic(std::vector<double> u);
double KsPValue(double d, int n);

}  // namespace flywheel
