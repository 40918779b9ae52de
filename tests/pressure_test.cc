// PeriodicHermite (model/pressure.h): interpolation, C¹ continuity including the
// 720° seam, no overshoot (Fritsch–Carlson monotone pieces), Mean() against
// quadrature.
//
// Local bounds used for tolerances, on a piece [x0, x0 + h] with values y0, y1 and
// slopes d0, d1 (t = (x − x0)/h):
//   p''(t)  = [(12t − 6)(y0 − y1)/h + (6t − 4) d0 + (6t − 2) d1] / h
//           ⇒ |p''| ≤ (6|Δy|/h + 4|d0| + 4|d1|) / h
//   p'''    = [12 (y0 − y1)/h + 6 (d0 + d1)] / h²   (constant on the piece)
// Rounding of one evaluation: the value is a sum of four terms each ≤ max(|y|, h|d|),
// the slope a sum of terms ≤ 6 max|y|/h + 3 max|d|; a few ulps each.
#include "model/pressure.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "ceres/jet.h"
#include "io/config.h"

namespace flywheel {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();
constexpr double kPeriod = 4.0 * M_PI;

// A firing-like trace: baseline 1 bar, compression/combustion peak near φ = 0
// (wrapping across the seam), a flat plateau, a spike and a linear ramp; sampled
// irregularly. first_at_zero: x[0] = 0 (the seam is a knot) or x[0] > 0 (inside a piece).
PeriodicHermite SyntheticTrace(bool first_at_zero) {
  std::vector<double> x, y;
  const int n = 60;
  for (int k = 0; k < n; ++k) {
    double xk = kPeriod * (k + 0.35 * std::sin(1.7 * k)) / n;
    if (k == 0) xk = first_at_zero ? 0.0 : 0.05;
    x.push_back(xk);
    // Peak around the seam: Gaussian in the wrapped distance to 0.2 rad.
    double d = std::remainder(xk - 0.2, kPeriod);
    double v = 1e5 + 150e5 * std::exp(-d * d / (2 * 0.25 * 0.25));
    if (k >= 20 && k <= 26) v = 3e5;                       // plateau (flat pieces)
    if (k == 30) v = 40e5;                                 // isolated spike
    if (k >= 38 && k <= 44) v = 2e5 + 1e5 * (xk - x[38]);  // linear ramp
    y.push_back(v);
  }
  return PeriodicHermite(x, y, kPeriod);
}

PeriodicHermite MendesTrace() {
  const std::string path = std::string(FLYWHEEL_SOURCE_DIR) + "/configs/operating_points/d12_1500rpm_1700Nm.json";
  OperatingPoint op = LoadOperatingPoint(path, 6);
  return op.pressure.traces.at(0);
}

struct Piece {
  double x0, h, y0, y1, d0, d1;
};
Piece GetPiece(const PeriodicHermite& f, size_t k) {
  const size_t n = f.x().size();
  Piece p;
  p.x0 = f.x()[k];
  p.h = (k + 1 < n ? f.x()[k + 1] : f.x()[0] + f.period()) - p.x0;
  p.y0 = f.y()[k];
  p.y1 = f.y()[(k + 1) % n];
  p.d0 = f.slopes()[k];
  p.d1 = f.slopes()[(k + 1) % n];
  return p;
}
double MaxSecond(const Piece& p) {
  return (6 * std::abs(p.y1 - p.y0) / p.h + 4 * std::abs(p.d0) + 4 * std::abs(p.d1)) / p.h;
}
double Third(const Piece& p) {
  return std::abs(12 * (p.y0 - p.y1) / p.h + 6 * (p.d0 + p.d1)) / (p.h * p.h);
}
double MaxAbs(const std::vector<double>& v) {
  double m = 0;
  for (double a : v) m = std::max(m, std::abs(a));
  return m;
}
// Bound on |p'| over the whole trace: 1.5 max|Δ| + 2 max|d|.
double MaxSlopeBound(const PeriodicHermite& f) {
  double m = 0;
  for (size_t k = 0; k < f.x().size(); ++k) {
    const Piece p = GetPiece(f, k);
    m = std::max(m, 1.5 * std::abs(p.y1 - p.y0) / p.h + std::abs(p.d0) + std::abs(p.d1));
  }
  return m;
}

class HermiteTraces : public ::testing::TestWithParam<int> {
 protected:
  PeriodicHermite Trace() const {
    switch (GetParam()) {
      case 0:
        return SyntheticTrace(true);
      case 1:
        return SyntheticTrace(false);
      default:
        return MendesTrace();
    }
  }
};

TEST_P(HermiteTraces, InterpolatesSamplesExactly) {
  const PeriodicHermite f = Trace();
  const double ymax = MaxAbs(f.y());
  for (size_t k = 0; k < f.x().size(); ++k) {
    // At a knot t = 0 exactly: h00 = 1 and every other basis value is 0.
    double v, d;
    f.Eval(f.x()[k], &v, &d);
    EXPECT_EQ(v, f.y()[k]) << "sample " << k;
    EXPECT_EQ(d, f.slopes()[k]) << "sample " << k;  // t = 0: g10 = 1, all others 0
    // One period on either side: the argument is rounded (≤ ε·3P off), which moves
    // the value by ≤ max|p'|·ε·3P, with |p'| ≤ 1.5|Δ| + |d0| + |d1| on a piece.
    const double shift_tol = MaxSlopeBound(f) * kEps * 3 * kPeriod + 8 * kEps * ymax;
    EXPECT_NEAR(f(f.x()[k] + kPeriod), f.y()[k], shift_tol);
    EXPECT_NEAR(f(f.x()[k] - kPeriod), f.y()[k], shift_tol);
    EXPECT_NEAR(f(f.x()[k] + 3 * kPeriod), f.y()[k], 3 * shift_tol);
  }
}

TEST_P(HermiteTraces, ContinuousValueAndSlopeAtKnotsAndSeam) {
  const PeriodicHermite f = Trace();
  const size_t n = f.x().size();
  const double ymax = MaxAbs(f.y()), dmax = MaxAbs(f.slopes());
  const double delta = 1e-8;  // [rad] on each side
  auto check = [&](double xk, double left_x, double right_x, const Piece& left, const Piece& right,
                   const std::string& where) {
    double vl, dl, vr, dr;
    f.Eval(left_x, &vl, &dl);
    f.Eval(right_x, &vr, &dr);
    const double dx = std::abs(right_x - left_x) + 4 * kEps * (std::abs(xk) + kPeriod);
    const double hmin = std::min(left.h, right.h);
    // Value: |Δv| ≤ dx·max|p'| + rounding; slope: |Δp'| ≤ dx·max|p''| + rounding.
    // |p'| ≤ 1.5|Δ| + |d0| + |d1| on a piece (|6t(1−t)| ≤ 1.5, the other basis slopes ≤ 1).
    const double pmax = MaxSlopeBound(f);
    const double tol_v = dx * pmax + 16 * kEps * (ymax + hmin * dmax);
    const double tol_d = dx * std::max(MaxSecond(left), MaxSecond(right)) + 16 * kEps * (6 * ymax / hmin + 3 * dmax);
    EXPECT_NEAR(vl, vr, tol_v) << where;
    EXPECT_NEAR(dl, dr, tol_d) << where;
  };
  for (size_t k = 0; k < n; ++k) {
    const Piece right = GetPiece(f, k), left = GetPiece(f, (k + n - 1) % n);
    const double xk = f.x()[k];
    check(xk, xk - delta, xk + delta, left, right, "knot " + std::to_string(k));
  }
  // The seam x = 0 ≡ 4π, approached from below through 4π − δ and −δ.
  const Piece last = GetPiece(f, n - 1), first = GetPiece(f, 0);
  const Piece& at_seam_right = (f.x()[0] == 0.0) ? first : last;
  check(0.0, kPeriod - delta, delta, last, at_seam_right, "seam (4π − δ | δ)");
  check(0.0, -delta, delta, last, at_seam_right, "seam (−δ | δ)");
  // And the wrapped evaluations agree with each other to argument rounding.
  double a, da, b, db;
  f.Eval(-delta, &a, &da);
  f.Eval(kPeriod - delta, &b, &db);
  EXPECT_NEAR(a, b, MaxSlopeBound(f) * 4 * kEps * kPeriod + 16 * kEps * ymax);
}

TEST_P(HermiteTraces, SlopeIsTheDerivativeOfTheValue) {
  // Central differences inside each piece (stencil kept off the knots):
  // error h_fd²/6·|p'''| + rounding δ/h_fd.
  const PeriodicHermite f = Trace();
  const double ymax = MaxAbs(f.y()), dmax = MaxAbs(f.slopes());
  for (size_t k = 0; k < f.x().size(); ++k) {
    const Piece p = GetPiece(f, k);
    const double hfd = 1e-4 * p.h;
    for (double t : {0.13, 0.5, 0.77}) {
      const double x = p.x0 + t * p.h;
      double v, d;
      f.Eval(x, &v, &d);
      const double fd = (f(x + hfd) - f(x - hfd)) / (2 * hfd);
      const double delta = 16 * kEps * (ymax + p.h * dmax);
      EXPECT_NEAR(d, fd, hfd * hfd / 6 * Third(p) + delta / hfd) << "piece " << k << " t " << t;
    }
  }
}

TEST_P(HermiteTraces, NeverOvershootsTheSamples) {
  // Fritsch–Carlson: each piece is monotone between its end values, so it stays in
  // [min(y0, y1), max(y0, y1)]; a local extremum sample gets slope 0.
  const PeriodicHermite f = Trace();
  const size_t n = f.x().size();
  const double ymax = MaxAbs(f.y());
  const double tol = 16 * kEps * ymax;  // rounding of one evaluation
  for (size_t k = 0; k < n; ++k) {
    const Piece p = GetPiece(f, k);
    const double lo = std::min(p.y0, p.y1), hi = std::max(p.y0, p.y1);
    const double sgn = (p.y1 > p.y0) ? 1.0 : (p.y1 < p.y0 ? -1.0 : 0.0);
    double prev = p.y0;
    for (int s = 1; s <= 400; ++s) {
      const double v = f(p.x0 + p.h * s / 400.0);
      EXPECT_GE(v, lo - tol) << "piece " << k << " s " << s;
      EXPECT_LE(v, hi + tol) << "piece " << k << " s " << s;
      if (sgn != 0.0) EXPECT_GE(sgn * (v - prev), -tol) << "piece " << k << " not monotone";
      prev = v;
    }
    // Slope conditions at knot k (secants to the left and right).
    const Piece left = GetPiece(f, (k + n - 1) % n);
    const double dl = (left.y1 - left.y0) / left.h, dr = (p.y1 - p.y0) / p.h;
    const double dk = f.slopes()[k];
    if (dl * dr <= 0.0) {
      EXPECT_EQ(dk, 0.0) << "local extremum at knot " << k << " must have slope 0";
    } else {
      // Same sign as the secants and at most 3× the smaller one (the sufficient
      // monotonicity region of Fritsch & Carlson 1980).
      EXPECT_GT(dk * dr, 0.0) << "knot " << k;
      EXPECT_LE(std::abs(dk), 3.0 * std::min(std::abs(dl), std::abs(dr)) * (1 + 1e-12)) << "knot " << k;
    }
  }
  // Max() is the largest sample and nothing between samples exceeds it.
  EXPECT_EQ(f.Max(), *std::max_element(f.y().begin(), f.y().end()));
}

TEST_P(HermiteTraces, MeanMatchesQuadrature) {
  const PeriodicHermite f = Trace();
  const size_t n = f.x().size();
  const double ymax = MaxAbs(f.y());
  // (1) Three-point Gauss–Legendre on every piece: exact for cubics, so only
  //     rounding (a few ulps of ymax) separates it from Mean().
  const double g[3] = {-std::sqrt(0.6), 0.0, std::sqrt(0.6)};
  const double w[3] = {5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0};
  double gl = 0.0, max2 = 0.0;
  for (size_t k = 0; k < n; ++k) {
    const Piece p = GetPiece(f, k);
    for (int j = 0; j < 3; ++j) gl += 0.5 * p.h * w[j] * f(p.x0 + 0.5 * p.h * (1 + g[j]));
    max2 = std::max(max2, MaxSecond(p));
  }
  gl /= f.period();
  EXPECT_NEAR(f.Mean(), gl, 64 * kEps * ymax);
  // (2) Dense composite midpoint rule, M points: |error of the integral| ≤
  //     P·h²/24·max|p''| (valid for f' Lipschitz, which a C¹ piecewise cubic is),
  //     so |error of the mean| ≤ h²/24·max|p''|, plus M·ε·ymax of summation.
  const int M = 1 << 16;
  const double hm = f.period() / M;
  double mid = 0.0;
  for (int i = 0; i < M; ++i) mid += f((i + 0.5) * hm);
  mid /= M;
  EXPECT_NEAR(f.Mean(), mid, hm * hm / 24 * max2 + 4 * M * kEps * ymax);
}

TEST_P(HermiteTraces, JetCarriesTheSlope) {
  const PeriodicHermite f = Trace();
  using J2 = ceres::Jet<double, 2>;
  for (double x : {0.01, 1.0, 3.3, 7.7, 12.5}) {
    J2 xj(x, 0);
    xj.v[1] = 2.5;
    const J2 v = f(xj);
    double val, d;
    f.Eval(x, &val, &d);
    EXPECT_EQ(v.a, val);
    EXPECT_EQ(v.v[0], d);
    EXPECT_EQ(v.v[1], 2.5 * d);
  }
}

INSTANTIATE_TEST_SUITE_P(Traces, HermiteTraces, ::testing::Values(0, 1, 2), [](const ::testing::TestParamInfo<int>& i) {
  return std::string(i.param == 0 ? "SyntheticSeamAtKnot" : i.param == 1 ? "SyntheticSeamInsidePiece" : "Mendes2008");
});

TEST(PeriodicHermite, ReproducesLinearStretchAndConstants) {
  // Fritsch–Butland slopes are weighted harmonic means of the neighbouring secants:
  // equal secants give that slope, so a piece whose neighbours lie on the same line
  // reproduces the line exactly (up to rounding); constant data give a constant.
  std::vector<double> x = {0.0, 1.0, 1.5, 2.7, 3.1, 4.0, 6.0, 9.0};
  std::vector<double> y(x.size());
  for (size_t i = 0; i < x.size(); ++i) y[i] = 2.0 + 0.75 * x[i];
  y[0] = 5.0;  // break the line at the seam only
  const PeriodicHermite f(x, y, kPeriod);
  // Pieces [1.5, 2.7], [2.7, 3.1], [3.1, 4.0] have both end knots with linear neighbours.
  for (double xv = 1.5; xv <= 4.0; xv += 0.01) {
    double v, d;
    f.Eval(xv, &v, &d);
    EXPECT_NEAR(v, 2.0 + 0.75 * xv, 64 * kEps * 10);
    EXPECT_NEAR(d, 0.75, 64 * kEps * 10 / 0.4);
  }
  const PeriodicHermite c({0.0, 2.0, 5.0, 11.0}, {1e5, 1e5, 1e5, 1e5}, kPeriod);
  for (double xv = -3.0; xv < 20.0; xv += 0.37) {
    double v, d;
    c.Eval(xv, &v, &d);
    EXPECT_NEAR(v, 1e5, 4 * kEps * 1e5);
    EXPECT_EQ(d, 0.0);
  }
  EXPECT_NEAR(c.Mean(), 1e5, 4 * kEps * 1e5);
}

}  // namespace
}  // namespace flywheel
