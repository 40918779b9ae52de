// Crank-slider kinematics (model/kinematics.h) against closed forms and finite
// differences.
//
// Finite-difference tolerances. For a central difference of step h,
//   D1(h) = (f(x+h) − f(x−h)) / 2h        = f'  + h²/6  f'''(ξ)
//   D2(h) = (f(x+h) − 2f(x) + f(x−h)) / h² = f'' + h²/12 f''''(ξ)
// plus rounding: if each evaluation of f carries an absolute error δ, D1 carries
// at most δ/h and D2 at most 4δ/h².
//
// Derivative bounds. With λ = r/l < 1, s(θ) = r[(1 − cos θ) + Σ_j A_2j (1 − cos 2jθ)]
// (the classical Fourier series of the slider, A_2 = λ/4 + λ³/16 + …, A_4 = −λ³/64 − …,
// |A_2j| falling like λ^{2j−1}), so |s^(k)| ≤ r [1 + Σ_j (2j)^k |A_2j|]. For λ ≤ 0.45
// and k ≤ 5 that sum is below 1 + 2^{k+1}λ (e.g. λ = 0.3, k = 5: the sum is about
// 4, the bound 20): we use M_k = r (1 + 2^{k+1} λ).
//
// Rounding of one evaluation: s = r(1 − cos θ) + l(1 − √w) has terms of size r and
// l, each with a few ulps of error, so δ_s = 8 ε (r + l); s' and s'' are sums of
// terms of size ≤ r(1 + λ)/(1 − λ²)^{3/2}, δ = 8 ε r (1 + λ) / (1 − λ²)^{3/2}.
#include "model/kinematics.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

#include "ceres/jet.h"

namespace flywheel {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();

struct Geometry {
  double r, l;
};

// D12-like (r = 0.077 m, λ = 0.302) and a short-rod case (λ = 0.45).
const Geometry kGeometries[] = {{0.077, 0.255}, {0.05, 0.05 / 0.45}};

double Bound(const Geometry& g, int k) {
  const double lam = g.r / g.l;
  return g.r * (1.0 + std::pow(2.0, k + 1) * lam);
}

double RoundingS(const Geometry& g) {
  return 8.0 * kEps * (g.r + g.l);
}
double RoundingDerivs(const Geometry& g) {
  const double lam = g.r / g.l;
  return 8.0 * kEps * g.r * (1.0 + lam) / std::pow(1.0 - lam * lam, 1.5);
}

std::vector<double> TestAngles() {
  std::vector<double> a;
  for (int k = -20; k <= 40; ++k) a.push_back(k * 0.1987);  // irregular, covers [−4, 8] rad
  a.push_back(0.0);
  a.push_back(M_PI / 2);
  a.push_back(M_PI);
  return a;
}

TEST(Kinematics, FirstDerivativeMatchesCentralDifference) {
  const double h = 1e-4;
  for (const Geometry& g : kGeometries) {
    const double tol = h * h / 6.0 * Bound(g, 3) + RoundingS(g) / h;
    for (double th : TestAngles()) {
      const auto p = SliderKinematics::Eval(th + h, g.r, g.l);
      const auto m = SliderKinematics::Eval(th - h, g.r, g.l);
      const auto v = SliderKinematics::Eval(th, g.r, g.l);
      EXPECT_NEAR(v.ds, (p.s - m.s) / (2 * h), tol) << "theta=" << th << " r=" << g.r;
    }
  }
}

TEST(Kinematics, SecondDerivativeMatchesCentralDifferenceOfFirst) {
  const double h = 1e-4;
  for (const Geometry& g : kGeometries) {
    const double tol = h * h / 6.0 * Bound(g, 4) + RoundingDerivs(g) / h;
    for (double th : TestAngles()) {
      const auto p = SliderKinematics::Eval(th + h, g.r, g.l);
      const auto m = SliderKinematics::Eval(th - h, g.r, g.l);
      const auto v = SliderKinematics::Eval(th, g.r, g.l);
      EXPECT_NEAR(v.d2s, (p.ds - m.ds) / (2 * h), tol) << "theta=" << th << " r=" << g.r;
    }
  }
}

TEST(Kinematics, SecondDerivativeMatchesSecondDifferenceOfS) {
  // h balances h²/12·M4 against 4δ/h²: h ≈ (48 δ / M4)^{1/4} ≈ 1e-4 .. 3e-4.
  const double h = 2e-4;
  for (const Geometry& g : kGeometries) {
    const double tol = h * h / 12.0 * Bound(g, 4) + 4.0 * RoundingS(g) / (h * h);
    for (double th : TestAngles()) {
      const auto p = SliderKinematics::Eval(th + h, g.r, g.l);
      const auto m = SliderKinematics::Eval(th - h, g.r, g.l);
      const auto v = SliderKinematics::Eval(th, g.r, g.l);
      EXPECT_NEAR(v.d2s, (p.s - 2 * v.s + m.s) / (h * h), tol) << "theta=" << th;
    }
  }
}

TEST(Kinematics, FiniteDifferenceErrorFallsAsHSquared) {
  // The FD error of s' must fall by ≈ 4 when h halves (O(h²) truncation): a wrong
  // s' would leave a constant error. Taken at θ = 1 rad where s''' ≠ 0, with h
  // large enough that truncation dominates rounding by > 10⁴.
  const Geometry g = kGeometries[0];
  const double th = 1.0;
  const double exact = SliderKinematics::Eval(th, g.r, g.l).ds;
  auto err = [&](double h) {
    const auto p = SliderKinematics::Eval(th + h, g.r, g.l);
    const auto m = SliderKinematics::Eval(th - h, g.r, g.l);
    return std::abs((p.s - m.s) / (2 * h) - exact);
  };
  const double e1 = err(1e-2), e2 = err(5e-3);
  // Ratio 4 up to the O(h⁴) term: (1 + O(h²)) relative, i.e. within 1 %.
  EXPECT_NEAR(e1 / e2, 4.0, 0.04);
}

TEST(Kinematics, TextbookValues) {
  for (const Geometry& g : kGeometries) {
    const double r = g.r, lam = g.r / g.l;
    const double tol = RoundingDerivs(g);
    const auto v0 = SliderKinematics::Eval(0.0, r, g.l);
    const auto v90 = SliderKinematics::Eval(M_PI / 2, r, g.l);
    const auto v180 = SliderKinematics::Eval(M_PI, r, g.l);
    // TDC: s = 0, s' = 0, s'' = r(1 + λ).
    EXPECT_EQ(v0.s, 0.0);
    EXPECT_EQ(v0.ds, 0.0);
    EXPECT_NEAR(v0.d2s, r * (1.0 + lam), tol);
    // BDC: s = 2r (the stroke), s' = 0, s'' = −r(1 − λ).
    EXPECT_NEAR(v180.s, 2.0 * r, RoundingS(g));
    EXPECT_NEAR(v180.ds, 0.0, tol);
    EXPECT_NEAR(v180.d2s, -r * (1.0 - lam), tol);
    // Crank at 90°: s' = r exactly (the rod's angular term vanishes with cos θ),
    // s = r + l(1 − √(1 − λ²)).
    EXPECT_NEAR(v90.ds, r, tol);
    EXPECT_NEAR(v90.s, r + g.l * (1.0 - std::sqrt(1.0 - lam * lam)), RoundingS(g));
  }
}

TEST(Kinematics, SymmetryAndPeriodicity) {
  // s is even and 2π-periodic; s' odd; s'' even.
  for (const Geometry& g : kGeometries) {
    for (double th : TestAngles()) {
      const auto a = SliderKinematics::Eval(th, g.r, g.l);
      const auto b = SliderKinematics::Eval(-th, g.r, g.l);
      const auto c = SliderKinematics::Eval(th + 2 * M_PI, g.r, g.l);
      // Arguments th and th + 2π differ in their rounding by ε·|th + 2π| ≤ 1e-15 rad;
      // that moves s by ≤ |s'|·1e-15, covered by the δ tolerances ×(1 + 10).
      const double ts = 10 * RoundingS(g), td = 10 * RoundingDerivs(g);
      EXPECT_NEAR(a.s, b.s, ts);
      EXPECT_NEAR(a.ds, -b.ds, td);
      EXPECT_NEAR(a.d2s, b.d2s, td);
      EXPECT_NEAR(a.s, c.s, ts);
      EXPECT_NEAR(a.ds, c.ds, td);
      EXPECT_NEAR(a.d2s, c.d2s, td);
    }
  }
}

TEST(Kinematics, StrokeBoundsAndLongRodLimit) {
  // 0 ≤ s ≤ 2r everywhere; as l → ∞ the motion becomes harmonic:
  // s → r(1 − cos θ), s' → r sin θ, s'' → r cos θ with error O(λ) = O(r/l).
  const double r = 0.07;
  for (double th : TestAngles()) {
    const auto v = SliderKinematics::Eval(th, r, 0.25);
    EXPECT_GE(v.s, -1e-17);
    EXPECT_LE(v.s, 2 * r + 1e-16);
    const double l = 1e6;  // λ = 7e-8
    const auto w = SliderKinematics::Eval(th, r, l);
    // |s − r(1 − cos θ)| ≤ r λ/2 sin²θ; |s' − r sin θ| ≤ rλ; |s'' − r cos θ| ≤ r λ·(1 + O(λ²)).
    const double lam = r / l;
    EXPECT_NEAR(w.s, r * (1 - std::cos(th)), r * lam + 8 * kEps * l);
    EXPECT_NEAR(w.ds, r * std::sin(th), 1.01 * r * lam + 1e-16);
    EXPECT_NEAR(w.d2s, r * std::cos(th), 1.01 * r * lam + 1e-16);
  }
}

TEST(Kinematics, JetMatchesDoubleAndCarriesDerivatives) {
  // The Jet instantiation runs the same operations on .a, so the values agree to
  // the last few ulps; the dual parts are the exact partial derivatives:
  //   ∂s/∂θ = s',  ∂s'/∂θ = s'' (compared with the closed form to rounding),
  //   ∂/∂r and ∂/∂l against central differences (step 1e-6·value; truncation
  //   h²/6·|∂³s/∂r³| with |∂³s/∂r³| ≲ 3λ²… / l ≤ 10/l: ≤ 1e-12·(r²/l)·10, tiny,
  //   so the rounding δ/h dominates).
  using J3 = ceres::Jet<double, 3>;
  for (const Geometry& g : kGeometries) {
    for (double th : TestAngles()) {
      J3 tj(th, 0), rj(g.r, 1), lj(g.l, 2);
      const auto vj = SliderKinematics::Eval(tj, rj, lj);
      const auto vd = SliderKinematics::Eval(th, g.r, g.l);
      EXPECT_NEAR(vj.s.a, vd.s, 4 * kEps * (g.r + g.l));
      EXPECT_NEAR(vj.ds.a, vd.ds, 4 * kEps * g.r * 2);
      EXPECT_NEAR(vj.d2s.a, vd.d2s, 4 * kEps * g.r * 3);
      EXPECT_NEAR(vj.s.v[0], vd.ds, RoundingDerivs(g));
      EXPECT_NEAR(vj.ds.v[0], vd.d2s, RoundingDerivs(g));
      const double hr = 1e-6 * g.r, hl = 1e-6 * g.l;
      const auto rp = SliderKinematics::Eval(th, g.r + hr, g.l);
      const auto rm = SliderKinematics::Eval(th, g.r - hr, g.l);
      const auto lp = SliderKinematics::Eval(th, g.r, g.l + hl);
      const auto lm = SliderKinematics::Eval(th, g.r, g.l - hl);
      // ∂s/∂r = O(1), ∂s/∂l = O(λ²): tolerances δ/h + h²·(second-order bound 10/l).
      EXPECT_NEAR(vj.s.v[1], (rp.s - rm.s) / (2 * hr), RoundingS(g) / hr + 10 * hr * hr / g.l);
      EXPECT_NEAR(vj.s.v[2], (lp.s - lm.s) / (2 * hl), RoundingS(g) / hl + 10 * hl * hl / g.l);
      EXPECT_NEAR(vj.ds.v[1], (rp.ds - rm.ds) / (2 * hr), RoundingDerivs(g) / hr + 10 * hr * hr / g.l);
      EXPECT_NEAR(vj.d2s.v[2], (lp.d2s - lm.d2s) / (2 * hl), RoundingDerivs(g) / hl + 10 * hl * hl / g.l);
    }
  }
}

TEST(Kinematics, StaticMassSplitConservesMassAndMoment) {
  // m_A + m_B = m_piston + m_rod, and the rod's share at the small end times its
  // distance from the big end equals m_rod·a (first moment about the big end).
  const double mp = 2.5, mr = 4.0, a = 0.3;
  const auto s = SplitRodMass(mp, mr, a);
  EXPECT_DOUBLE_EQ(s.m_a + s.m_b, mp + mr);
  EXPECT_DOUBLE_EQ((s.m_a - mp) * 1.0, mr * a);  // small end at distance 1 (in rod lengths)
  EXPECT_DOUBLE_EQ(s.m_b, (1.0 - a) * mr);
}

}  // namespace
}  // namespace flywheel
