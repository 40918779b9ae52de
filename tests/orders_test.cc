// Order analysis (model/orders.h) of synthetic angle-domain signals.
//
// For x(θ) = x̄ + Σ A_n cos(nθ + φ_n) sampled at θ_m = 4π K m / M over K whole
// cycles, orders n = k/2 with k < M/(2K)·… below Nyquist are exactly orthogonal on
// the grid (discrete Fourier orthogonality), so the DFT returns A_n e^{iφ_n}
// exactly up to rounding. Rounding: the angle θ_m and the phases nθ_m (up to
// Θ = 4πK·n_max rad) are rounded to ε·Θ, so each term x_m e^{−inθ_m} carries an
// error ≲ ε·S·(1 + Θ), S = |x̄| + Σ|A|. The DFT averages M such terms (weight 2/M);
// the roundings are independent from sample to sample, so the error of a
// coefficient is ≈ 2ε·S·(1 + Θ)/√M (worst case without the √M: 2ε·S·(1 + Θ)).
// For S = 17.75, K ≤ 3, n_max = 12, M = 2160 that is ≤ 1e-13: the 1e-12 tolerance
// is that estimate with a factor ≥ 10 to spare.
#include "model/orders.h"

#include <gtest/gtest.h>

#include <cmath>
#include <complex>
#include <limits>
#include <stdexcept>
#include <vector>

namespace flywheel {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();

struct Component {
  double order, amplitude, phase;
};

std::vector<double> Synthesize(double mean, const std::vector<Component>& comps, int cycles, int per_cycle) {
  const int M = cycles * per_cycle;
  std::vector<double> x(M);
  for (int m = 0; m < M; ++m) {
    const double th = 4.0 * M_PI * cycles * m / M;
    double v = mean;
    for (const auto& c : comps) v += c.amplitude * std::cos(c.order * th + c.phase);
    x[m] = v;
  }
  return x;
}

class OrdersWholeCycles : public ::testing::TestWithParam<int> {};

TEST_P(OrdersWholeCycles, RecoversAmplitudeAndPhaseExactly) {
  const int cycles = GetParam();
  const int per_cycle = 720;  // 1° samples: Nyquist order 180
  const double mean = 10.0;
  const std::vector<Component> comps = {{0.5, 2.5, 0.7}, {3.0, 1.25, -2.9}, {6.0, 4.0, M_PI / 3}};
  const double max_order = 12.0;
  const auto x = Synthesize(mean, comps, cycles, per_cycle);
  const OrderSpectrum S = ComputeOrders(x, cycles, max_order);
  double sum_abs = std::abs(mean);
  for (const auto& c : comps) sum_abs += c.amplitude;
  const double estimate = 2 * kEps * sum_abs * (1 + 4 * M_PI * cycles * max_order) / std::sqrt(double(x.size()));
  const double tol = 1e-12;
  ASSERT_LT(10 * estimate, tol);
  EXPECT_NEAR(S.mean, mean, tol);
  ASSERT_EQ(S.orders.size(), 24u);  // 0.5, 1, …, 12
  for (size_t k = 0; k < S.orders.size(); ++k) {
    const OrderComponent& oc = S.orders[k];
    EXPECT_DOUBLE_EQ(oc.order, 0.5 * (k + 1));
    const Component* match = nullptr;
    for (const auto& c : comps)
      if (std::abs(c.order - oc.order) < 1e-12) match = &c;
    if (match) {
      EXPECT_NEAR(oc.amplitude, match->amplitude, tol) << "order " << oc.order;
      // Phase error ≈ coefficient error / amplitude.
      EXPECT_NEAR(oc.phase, std::remainder(match->phase, 2 * M_PI), tol / match->amplitude) << "order " << oc.order;
      const std::complex<double> c_exact = std::polar(match->amplitude, match->phase);
      EXPECT_NEAR(std::abs(oc.coefficient - c_exact), 0.0, tol);
    } else {
      EXPECT_NEAR(oc.amplitude, 0.0, tol) << "order " << oc.order << " should be empty";
    }
    EXPECT_GT(oc.phase, -M_PI - 1e-15);
    EXPECT_LE(oc.phase, M_PI);
  }
}

INSTANTIATE_TEST_SUITE_P(Cycles, OrdersWholeCycles, ::testing::Values(1, 3));

TEST(Orders, PhaseConventionIsCosinePlusPhase) {
  // A sin(nθ) = A cos(nθ − π/2): amplitude A, phase −π/2 (coefficient −iA).
  const int M = 360;
  std::vector<double> x(M);
  for (int m = 0; m < M; ++m) x[m] = 3.0 * std::sin(2.0 * 4.0 * M_PI * m / M);
  const auto S = ComputeOrders(x, 1, 10.0);
  const OrderComponent& o2 = S.orders[3];  // order 2
  ASSERT_DOUBLE_EQ(o2.order, 2.0);
  EXPECT_NEAR(o2.amplitude, 3.0, 1e-13);
  EXPECT_NEAR(o2.phase, -M_PI / 2, 1e-13);
}

TEST(Orders, RejectsNonWholeCyclesAndOrdersAtNyquist) {
  std::vector<double> x(721, 1.0);
  EXPECT_THROW(ComputeOrders(x, 3, 6.0), std::invalid_argument);  // 721 samples, 3 cycles
  EXPECT_THROW(ComputeOrders(x, 2, 6.0), std::invalid_argument);
  std::vector<double> y(720, 1.0);
  EXPECT_THROW(ComputeOrders(y, 0, 6.0), std::invalid_argument);
  // 720 samples over 1 cycle: Nyquist order 180; 180 is rejected, 179.5 accepted.
  EXPECT_THROW(ComputeOrders(y, 1, 180.0), std::invalid_argument);
  EXPECT_NO_THROW(ComputeOrders(y, 1, 179.5));
  // 720 samples over 3 cycles: 240 per cycle, Nyquist order 60.
  EXPECT_THROW(ComputeOrders(y, 3, 60.0), std::invalid_argument);
  EXPECT_NO_THROW(ComputeOrders(y, 3, 59.5));
}

TEST(Orders, NonWholeSignalLeaksIntoNeighbours) {
  // Control: an order that is not a multiple of 1/(2K)… here 0.25 over one cycle
  // is not periodic on the window, so it leaks (the exactness above is not automatic).
  const int M = 720;
  std::vector<double> x(M);
  for (int m = 0; m < M; ++m) x[m] = std::cos(0.25 * 4.0 * M_PI * m / M);
  const auto S = ComputeOrders(x, 1, 3.0);
  EXPECT_GT(S.orders[0].amplitude, 0.1);  // order 0.5 picks up leakage
}

}  // namespace
}  // namespace flywheel
