// The ABM4 PECE stepper (model/fixed_step.h, issue 13) on problems with exact solutions,
// independent of the engine model and of any numerical reference:
//   - order: on a harmonic oscillator and on y' = cos(θ) y (exact e^{sin θ}), halving the
//     step cuts the end-point and the dense-output (Hermite) errors by ≈ 2⁴ = 16;
//   - the linear stability region: the growth per step measured by running the stepper on
//     y' = λy agrees with the spectral radius derived from its characteristic polynomial
//     (fixed_step::Abm4Amplification), and the limits quoted in the header hold: the real
//     interval ends at z = −1.285, the imaginary axis is weakly unstable (≈ 0.1–0.16 |z|⁶ per
//     step), and along a ray 1° past it the region ends at |z| ≈ 0.92;
//   - the step count that ChooseFixedSteps derives from those limits keeps every
//     eigenvalue of the linear model inside the region.
#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <cstdio>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/fixed_step.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

struct Errors {
  double end_error = 0.0;    // max |y − exact| at θ_end over the components
  double dense_error = 0.0;  // max over the output grid (between step ends)
  long rhs = 0;
};

// Harmonic oscillator q'' = −ω² q, state (q, q'), q(0) = 1, q'(0) = 0: q = cos ωθ.
Errors Oscillator(int steps, bool abm4) {
  const double w = 3.0, T = 4.0;
  auto rhs = [&](double, const double* y, double* f) {
    f[0] = y[1];
    f[1] = -w * w * y[0];
    return true;
  };
  std::vector<double> grid;
  for (int k = 0; k <= 97; ++k) grid.push_back(T * k / 97.0);  // not on the step ends
  Errors r;
  auto put = [&](int k, const double* y) {
    r.dense_error = std::max(r.dense_error, std::abs(y[0] - std::cos(w * grid[k])));
    r.dense_error = std::max(r.dense_error, std::abs(y[1] + w * std::sin(w * grid[k])));
  };
  fixed_step::Workspace<double> ws;
  double y[2] = {1.0, 0.0};
  const fixed_step::Outcome o =
      abm4 ? fixed_step::Abm4Steps(2, rhs, y, 0.0, T, steps, grid.data(), static_cast<int>(grid.size()), put, &ws)
           : fixed_step::Rk4Steps(2, rhs, y, 0.0, T, steps, grid.data(), static_cast<int>(grid.size()), put, &ws);
  EXPECT_TRUE(o.ok) << o.message;
  EXPECT_EQ(o.steps, steps);
  r.end_error = std::max(std::abs(y[0] - std::cos(w * T)), std::abs(y[1] + w * std::sin(w * T)));
  r.rhs = o.rhs;
  return r;
}

TEST(Abm4, FourthOrderOnHarmonicOscillator) {
  std::vector<Errors> runs;
  for (int n : {100, 200, 400, 800, 1600}) runs.push_back(Oscillator(n, true));
  for (size_t k = 0; k + 1 < runs.size(); ++k) {
    const double re = runs[k].end_error / runs[k + 1].end_error;
    const double rd = runs[k].dense_error / runs[k + 1].dense_error;
    std::printf("oscillator: %d -> %d steps: end error %.3e -> %.3e (ratio %.2f), dense %.3e -> %.3e (ratio %.2f)\n",
                100 << k, 200 << k, runs[k].end_error, runs[k + 1].end_error, re, runs[k].dense_error,
                runs[k + 1].dense_error, rd);
    // The largest error over the grid (the end included) halves cleanly from the start;
    // the end point's alone approaches 16 from below (9.1, 13.2, 14.8, 15.5 measured: its
    // h⁴ and h⁵ terms partly cancel at this θ_end).
    EXPECT_GT(rd, 14.0);
    EXPECT_LT(rd, 18.5);
    if (k >= 2) {
      EXPECT_GT(re, 14.0);
      EXPECT_LT(re, 18.0);
    }
  }
  // 2 right-hand sides per step after the three RK4 start steps (4 each, plus f_0).
  EXPECT_EQ(runs[0].rhs, 1 + 3 * 4 + (100 - 3) * 2);
  // At the same step ABM4's error is a few times RK4's (error constants 19/720 and
  // 1/120 on y' = λy; the global errors differ from that by the phase behaviour).
  const Errors rk = Oscillator(400, false);
  std::printf("oscillator, 400 steps: RK4 end error %.3e, ABM4 %.3e\n", rk.end_error, runs[2].end_error);
  EXPECT_GT(runs[2].end_error, rk.end_error);
  EXPECT_LT(runs[2].end_error, 10.0 * rk.end_error);
}

// y' = cos(θ) y, y(0) = 1: y = e^{sin θ}. Non-autonomous, so the predictor's and the
// start steps' angles count.
TEST(Abm4, FourthOrderOnNonAutonomousScalar) {
  auto err = [](int steps) {
    auto rhs = [](double th, const double* y, double* f) {
      f[0] = std::cos(th) * y[0];
      return true;
    };
    fixed_step::Workspace<double> ws;
    double y = 1.0;
    const double T = 6.0;
    std::vector<double> grid;
    for (int k = 0; k <= 61; ++k) grid.push_back(T * k / 61.0);
    double e = 0.0;
    auto put = [&](int k, const double* yy) { e = std::max(e, std::abs(*yy - std::exp(std::sin(grid[k])))); };
    const fixed_step::Outcome o = fixed_step::Abm4Steps(1, rhs, &y, 0.0, T, steps, grid.data(), 62, put, &ws);
    EXPECT_TRUE(o.ok);
    return e;
  };
  double prev = 0.0;
  for (int n : {120, 240, 480, 960, 1920}) {
    const double e = err(n);
    std::printf("y' = cos(t) y, %d steps: max error %.3e (ratio %.2f)\n", n, e, prev / e);
    if (prev > 0.0) {
      EXPECT_GT(prev / e, 14.0) << n;
      EXPECT_LT(prev / e, 18.0) << n;
    }
    prev = e;
  }
}

// Growth per step of the stepper on y' = λy (λ = a + ib as the real system
// (u, v)' = (au − bv, bu + av)) at step h = 1: |y_N|/|y_M| over the steps M..N, to the
// 1/(N − M), after the start has died out.
double MeasuredGrowth(std::complex<double> z, int steps) {
  auto rhs = [&](double, const double* y, double* f) {
    f[0] = z.real() * y[0] - z.imag() * y[1];
    f[1] = z.imag() * y[0] + z.real() * y[1];
    return true;
  };
  // The envelope: the largest |y| over the 64 step ends up to the middle and up to the
  // end (for real z the dominant roots are a complex pair, and |y| beats with their phase).
  fixed_step::Workspace<double> ws;
  const int half = steps / 2;
  std::vector<double> grid;
  for (int k = 63; k >= 0; --k) grid.push_back(half - k);
  for (int k = 63; k >= 0; --k) grid.push_back(2 * half - k);
  double nrm[2] = {0, 0};
  auto put = [&](int k, const double* y) { nrm[k / 64] = std::max(nrm[k / 64], std::hypot(y[0], y[1])); };
  double y[2] = {1.0, 0.3};
  const fixed_step::Outcome o = fixed_step::Abm4Steps(2, rhs, y, 0.0, 2 * half, 2 * half, grid.data(), 128, put, &ws);
  EXPECT_TRUE(o.ok) << o.message;
  return std::pow(nrm[1] / nrm[0], 1.0 / half);
}

TEST(Abm4, StabilityRegionMeasuredAgreesWithDerived) {
  const double deg = M_PI / 180.0;
  struct Pt {
    std::complex<double> z;
    bool stable;
  };
  const std::vector<Pt> pts = {{{-1.27, 0.0}, true},
                               {{-1.30, 0.0}, false},  // real axis ends at −1.285
                               {{0.0, 0.3}, false},
                               {{0.0, 0.5}, false},  // weakly unstable on iR
                               {std::polar(0.90, M_PI / 2 + deg), true},
                               {std::polar(0.95, M_PI / 2 + deg), false},  // 1° past iR
                               {std::polar(0.40, M_PI / 2 + 0.1 * deg), true},
                               {std::polar(0.47, M_PI / 2 + 0.1 * deg), false},
                               {std::polar(0.5, M_PI), true}};
  for (const Pt& p : pts) {
    const double derived = fixed_step::Abm4Amplification(p.z);
    // Long enough that the principal root dominates and the growth is resolved, short
    // enough that the state stays within double range (|ln ρ| · steps ≲ 200).
    const int steps = static_cast<int>(std::min(40000.0, std::max(400.0, 200.0 / std::abs(std::log(derived)))));
    const double measured = MeasuredGrowth(p.z, steps);
    std::printf("z = %+.4f%+.4fi: spectral radius derived %.9f, measured %.9f\n", p.z.real(), p.z.imag(), derived,
                measured);
    // (On the real axis the beat of the dominant complex pair leaves 0.2 % of ρ − 1.)
    EXPECT_NEAR(measured, derived, 1e-7 + 5e-3 * std::abs(derived - 1.0)) << p.z;
    EXPECT_EQ(derived < 1.0, p.stable) << p.z;
    EXPECT_EQ(fixed_step::Abm4StableWithin(p.z, 1.0), p.stable) << p.z;
  }
  // On the imaginary axis the principal root grows like c|z|⁶ with c ≈ 0.1–0.16.
  for (double y : {0.2, 0.3, 0.5}) {
    const double g = fixed_step::Abm4Amplification({0.0, y}) - 1.0;
    EXPECT_GT(g / std::pow(y, 6), 0.08) << y;
    EXPECT_LT(g / std::pow(y, 6), 0.16) << y;
  }
  // z = 0: the principal root 1 and the parasitic ones 0.
  EXPECT_NEAR(fixed_step::Abm4Amplification(0.0), 1.0, 1e-12);
}

// The step count ChooseFixedSteps gives ABM4 keeps every eigenvalue of the mean-inertia
// linear model inside the region with the margin (1/0.85), and one 20 % coarser does not
// (the bound is the tight one, not a loose guess).
TEST(Abm4, ChosenStepCountKeepsTheLinearModelStable) {
  for (const char* engine : {"configs/d12_simple.json", "configs/d12_testbed.json", "configs/d12_truck_moa.json"}) {
    SCOPED_TRACE(engine);
    const EngineConfig cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/" + engine);
    const EngineModel& m = cfg.model;
    const double w = 1500.0 * M_PI / 30.0;
    const StepChoice c = ChooseFixedSteps(m, cfg.params, 1.0, w, FixedScheme::kAbm4);
    const StepChoice r = ChooseFixedSteps(m, cfg.params, 1.0, w, FixedScheme::kRk4);
    EXPECT_DOUBLE_EQ(c.lambda_max, r.lambda_max);
    const LinearModel L = Linearise(m, cfg.params, 1.0);
    const int n = m.num_masses();
    Eigen::MatrixXd A = Eigen::MatrixXd::Zero(2 * n, 2 * n);
    A.block(0, n, n, n).setIdentity();
    A.block(n, 0, n, n) = -(L.J.cwiseInverse().asDiagonal() * L.K);
    A.block(n, n, n, n) = -(L.J.cwiseInverse().asDiagonal() * L.C);
    const Eigen::VectorXcd ev = Eigen::EigenSolver<Eigen::MatrixXd>(A, false).eigenvalues() / w;
    auto max_radius = [&](int steps, double scale) {
      double rho = 0.0;
      for (int i = 0; i < ev.size(); ++i)
        rho = std::max(rho, fixed_step::Abm4Amplification(scale * 4 * M_PI / steps * ev[i]));
      return rho;
    };
    std::printf("%s at 1500 rpm: |lambda|max %.2f /rad, ABM4 stable %d, first %d steps (RK4 stable %d, first %d)\n",
                engine, c.lambda_max, c.stable_steps, c.steps, r.stable_steps, r.steps);
    EXPECT_LE(max_radius(c.stable_steps, 1.0 / 0.85), 1.0 + 1e-12);
    EXPECT_GT(max_radius(static_cast<int>(0.8 * c.stable_steps), 1.0), 1.0);
    EXPECT_GE(c.steps, c.stable_steps);
    EXPECT_GE(c.steps, static_cast<int>(std::ceil(4 * M_PI * c.lambda_max / 0.75)));
  }
}

}  // namespace
}  // namespace flywheel
