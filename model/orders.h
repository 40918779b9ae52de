// Order analysis of angle-domain signals (model stage).
//
// A signal sampled uniformly in the encoder angle over K whole 720° cycles,
// M samples in all, is written x(θ) = x̄ + Σ_n A_n cos(n θ + φ_n), with n the order
// (periods per crankshaft revolution: 0.5, 1, 1.5, …), θ [rad] the encoder angle,
// A_n ≥ 0. c_n = (2/M) Σ_m x_m e^{−i n θ_m} = A_n e^{i φ_n}.
#pragma once

#include <complex>
#include <vector>

namespace flywheel {

struct OrderComponent {
  double order = 0.0;
  double amplitude = 0.0;            // A_n, units of the signal
  double phase = 0.0;                // φ_n [rad] in (−π, π]
  std::complex<double> coefficient;  // A_n e^{iφ_n}
};

struct OrderSpectrum {
  double mean = 0.0;
  std::vector<OrderComponent> orders;  // n = 0.5, 1, …, max_order
};

// samples: the signal at θ_m = 4π·cycles·m / M, m = 0..M−1. Throws
// std::invalid_argument if M is not a multiple of `cycles` or max_order is above
// the Nyquist order.
OrderSpectrum ComputeOrders(const std::vector<double>& samples, int cycles, double max_order);

}  // namespace flywheel
