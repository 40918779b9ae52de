#include "estimator/stats.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace flywheel {

std::vector<CorrelatedGroup> CorrelatedGroups(const Eigen::MatrixXd& R, const Eigen::MatrixXd& cov, double threshold) {
  const int n = static_cast<int>(R.rows());
  std::vector<int> group(n, -1);
  std::vector<CorrelatedGroup> out;
  for (int i = 0; i < n; ++i) {
    if (group[i] >= 0) continue;
    const int g = static_cast<int>(out.size());
    std::vector<int> stack{i}, mem{i};
    group[i] = g;
    while (!stack.empty()) {
      const int a = stack.back();
      stack.pop_back();
      for (int b = 0; b < n; ++b)
        if (b != a && group[b] < 0 && std::abs(R(a, b)) > threshold) {
          group[b] = g;
          stack.push_back(b);
          mem.push_back(b);
        }
    }
    if (mem.size() < 2) {
      group[i] = -2;  // alone
      continue;
    }
    std::sort(mem.begin(), mem.end());
    const int k = static_cast<int>(mem.size());
    CorrelatedGroup G;
    G.members = mem;
    Eigen::MatrixXd C(k, k);
    for (int a = 0; a < k; ++a)
      for (int b = 0; b < k; ++b) {
        C(a, b) = cov(mem[a], mem[b]);
        if (a != b) G.max_abs_r = std::max(G.max_abs_r, std::abs(R(mem[a], mem[b])));
      }
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(C);
    const Eigen::VectorXd top = es.eigenvectors().col(k - 1);
    G.direction = Eigen::VectorXd::Zero(n);
    for (int a = 0; a < k; ++a) G.direction[mem[a]] = top[a];
    G.sd = std::sqrt(std::max(0.0, es.eigenvalues()[k - 1]));
    out.push_back(std::move(G));
  }
  return out;
}

namespace {
// Q(a, x) = e^{−x} x^a / Γ(a) · h for x ≥ a + 1: the continued fraction h (modified Lentz).
double QContinuedFraction(double a, double x) {
  const double tiny = 1e-300;
  double b = x + 1.0 - a, c = 1.0 / tiny, d = 1.0 / b, h = d;
  for (int i = 1; i < 100000; ++i) {
    const double an = -i * (i - a);
    b += 2.0;
    d = an * d + b;
    if (std::abs(d) < tiny) d = tiny;
    c = b + an / c;
    if (std::abs(c) < tiny) c = tiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < 1e-16) break;
  }
  return h;
}
}  // namespace

double GammaQ(double a, double x) {
  if (!(x > 0.0)) return 1.0;
  const double lg = std::lgamma(a);
  if (x < a + 1.0) {
    // Series for P(a, x) = e^{-x} x^a / Γ(a) Σ x^n / (a (a+1) ... (a+n)).
    double term = 1.0 / a, sum = term, ap = a;
    for (int n = 0; n < 100000; ++n) {
      ap += 1.0;
      term *= x / ap;
      sum += term;
      if (std::abs(term) < std::abs(sum) * 1e-16) break;
    }
    const double p = sum * std::exp(-x + a * std::log(x) - lg);
    return std::max(0.0, 1.0 - p);
  }
  return std::exp(-x + a * std::log(x) - lg) * QContinuedFraction(a, x);
}

double LogGammaQ(double a, double x) {
  if (!(x > 0.0)) return 0.0;
  if (x < a + 1.0) return std::log(GammaQ(a, x));  // Q ≥ about 0.3 here: no underflow
  // The continued fraction of GammaQ, kept in log space: Q underflows for x ≳ 700 + a ln x.
  return -x + a * std::log(x) - std::lgamma(a) + std::log(QContinuedFraction(a, x));
}

double ChiSquareLogSf(double x, double k) {
  return x <= 0.0 ? 0.0 : LogGammaQ(0.5 * k, 0.5 * x);
}

double ChiSquareSf(double x, double k) {
  return x <= 0.0 ? 1.0 : GammaQ(0.5 * k, 0.5 * x);
}

double ChiSquareQuantile(double q, double k) {
  double lo = 0.0, hi = std::max(1.0, k);
  while (1.0 - ChiSquareSf(hi, k) < q) hi *= 2.0;
  for (int i = 0; i < 200; ++i) {
    const double mid = 0.5 * (lo + hi);
    (1.0 - ChiSquareSf(mid, k) < q ? lo : hi) = mid;
  }
  return 0.5 * (lo + hi);
}

std::vector<double> HolmAdjust(const std::vector<double>& p) {
  const size_t m = p.size();
  std::vector<size_t> order(m);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return p[a] < p[b]; });
  std::vector<double> adj(m);
  double run = 0.0;
  for (size_t i = 0; i < m; ++i) {
    run = std::max(run, std::min(1.0, static_cast<double>(m - i) * p[order[i]]));
    adj[order[i]] = run;
  }
  return adj;
}

double KsUniformStatistic(std::vector<double> u) {
  std::sort(u.begin(), u.end());
  const double n = static_cast<double>(u.size());
  double d = 0.0;
  for (size_t i = 0; i < u.size(); ++i) d = std::max({d, (i + 1) / n - u[i], u[i] - i / n});
  return d;
}

double KsPValue(double d, int n) {
  const double sn = std::sqrt(static_cast<double>(n));
  const double t = (sn + 0.12 + 0.11 / sn) * d;
  if (t < 0.2) return 1.0;  // Q_KS(0.2) = 1 − 1e-22: the series does not converge numerically below
  double sum = 0.0;
  for (int j = 1; j <= 100; ++j) sum += 2.0 * ((j % 2) ? 1.0 : -1.0) * std::exp(-2.0 * j * j * t * t);
  return std::clamp(sum, 0.0, 1.0);
}

}  // namespace flywheel
