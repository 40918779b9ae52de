#include "model/orders.h"

#include <cmath>
#include <stdexcept>
#include <string>

namespace flywheel {

OrderSpectrum ComputeOrders(const std::vector<double>& x, int cycles, double max_order) {
  const int M = static_cast<int>(x.size());
  if (cycles < 1 || M < 4 || M % cycles != 0)
    throw std::invalid_argument("order analysis needs whole cycles: " + std::to_string(M) +
                                " samples do not divide into " + std::to_string(cycles) + " cycles");
  const int per_cycle = M / cycles;  // samples per 4π
  // Nyquist: per_cycle/2 periods per cycle = per_cycle/4 orders.
  const double nyquist = per_cycle / 4.0;
  if (max_order >= nyquist)
    throw std::invalid_argument("max order " + std::to_string(max_order) + " is at or above the Nyquist order " +
                                std::to_string(nyquist));
  OrderSpectrum S;
  double sum = 0.0;
  for (double v : x) sum += v;
  S.mean = sum / M;
  const int kmax = static_cast<int>(std::floor(2.0 * max_order + 1e-9));
  for (int k = 1; k <= kmax; ++k) {
    const double n = 0.5 * k;
    std::complex<double> c = 0.0;
    for (int m = 0; m < M; ++m) {
      const double th = 4.0 * M_PI * cycles * m / M;
      c += x[m] * std::exp(std::complex<double>(0.0, -n * th));
    }
    c *= 2.0 / M;
    OrderComponent oc;
    oc.order = n;
    oc.coefficient = c;
    oc.amplitude = std::abs(c);
    oc.phase = std::arg(c);
    S.orders.push_back(oc);
  }
  return S;
}

}  // namespace flywheel
