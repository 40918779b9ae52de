#include "model/pressure.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace flywheel {

PeriodicHermite::PeriodicHermite(std::vector<double> x, std::vector<double> y, double period)
    : x_(std::move(x)), y_(std::move(y)), period_(period) {
  const size_t n = x_.size();
  if (n < 4 || y_.size() != n) {
    throw std::invalid_argument("pressure trace needs at least 4 samples (x and y of equal length)");
  }
  if (!(period_ > 0.0)) throw std::invalid_argument("trace period must be positive");
  for (size_t i = 0; i < n; ++i) {
    if (!std::isfinite(x_[i]) || !std::isfinite(y_[i]))
      throw std::invalid_argument("trace sample " + std::to_string(i) + " is not finite");
    if (x_[i] < 0.0 || x_[i] >= period_)
      throw std::invalid_argument("trace sample " + std::to_string(i) + " outside [0, period)");
    if (i > 0 && !(x_[i] > x_[i - 1]))
      throw std::invalid_argument("trace angles must increase strictly (sample " + std::to_string(i) + ")");
  }
  // Secants of the closed (periodic) polygon.
  std::vector<double> h(n), del(n);
  for (size_t i = 0; i < n; ++i) {
    const double x1 = (i + 1 < n) ? x_[i + 1] : x_[0] + period_;
    const double y1 = (i + 1 < n) ? y_[i + 1] : y_[0];
    h[i] = x1 - x_[i];
    del[i] = (y1 - y_[i]) / h[i];
  }
  // Fritsch–Carlson slopes (weighted harmonic mean, Fritsch & Butland 1984 form).
  d_.assign(n, 0.0);
  for (size_t i = 0; i < n; ++i) {
    const size_t im = (i + n - 1) % n;
    const double dl = del[im], dr = del[i];
    if (dl * dr <= 0.0) {
      d_[i] = 0.0;
    } else {
      const double w1 = 2.0 * h[i] + h[im], w2 = h[i] + 2.0 * h[im];
      d_[i] = (w1 + w2) / (w1 / dl + w2 / dr);
    }
  }
}

void PeriodicHermite::Eval(double x, double* value, double* slope) const {
  double xr = std::fmod(x, period_);
  if (xr < 0.0) xr += period_;
  const size_t n = x_.size();
  // Interval k with x_[k] <= xr < x_[k+1] (k = n-1 wraps to x_[0] + period).
  size_t k;
  if (xr < x_[0]) {
    k = n - 1;
    xr += period_;
  } else {
    k = static_cast<size_t>(std::upper_bound(x_.begin(), x_.end(), xr) - x_.begin()) - 1;
  }
  Piece(k, xr, value, slope);
}

void PeriodicHermite::EvalHinted(double x, int* hint, double* value, double* slope) const {
  double xr = x;
  if (xr >= period_) {
    xr -= period_;  // exact for x in [period, 2 period) (Sterbenz), as fmod is
    if (xr >= period_) xr = std::fmod(x, period_);
  } else if (xr < 0.0) {
    xr = (xr >= -period_) ? xr : std::fmod(x, period_);  // fmod(x) = x for |x| < period
    xr += period_;  // as Eval: −tiny + period may round to period (the last piece's end)
  }
  const size_t n = x_.size();
  size_t k;
  if (xr < x_[0]) {
    k = n - 1;
    xr += period_;
  } else {
    size_t h = (*hint >= 0 && static_cast<size_t>(*hint) < n) ? static_cast<size_t>(*hint) : 0;
    // x_[k] <= xr < x_[k+1] (x_[n] read as +inf: the last interval is [x_[n-1], period)).
    auto inside = [&](size_t j) { return x_[j] <= xr && (j + 1 == n || xr < x_[j + 1]); };
    if (inside(h)) {
      k = h;
    } else if (h + 1 < n && inside(h + 1)) {
      k = h + 1;
    } else if (h + 2 < n && inside(h + 2)) {
      k = h + 2;
    } else {
      k = static_cast<size_t>(std::upper_bound(x_.begin(), x_.end(), xr) - x_.begin()) - 1;
    }
  }
  *hint = static_cast<int>(k);
  Piece(k, xr, value, slope);
}

void PeriodicHermite::Piece(size_t k, double xr, double* value, double* slope) const {
  const size_t n = x_.size();
  const double x0 = x_[k];
  const double x1 = (k + 1 < n) ? x_[k + 1] : x_[0] + period_;
  const double y0 = y_[k];
  const double y1 = (k + 1 < n) ? y_[k + 1] : y_[0];
  const double d0 = d_[k];
  const double d1 = (k + 1 < n) ? d_[k + 1] : d_[0];
  const double h = x1 - x0;
  const double t = (xr - x0) / h;
  const double t2 = t * t, t3 = t2 * t;
  const double h00 = 2 * t3 - 3 * t2 + 1, h10 = t3 - 2 * t2 + t;
  const double h01 = -2 * t3 + 3 * t2, h11 = t3 - t2;
  *value = h00 * y0 + h10 * h * d0 + h01 * y1 + h11 * h * d1;
  const double g00 = 6 * t2 - 6 * t, g10 = 3 * t2 - 4 * t + 1;
  const double g01 = -6 * t2 + 6 * t, g11 = 3 * t2 - 2 * t;
  *slope = (g00 * y0 + g01 * y1) / h + g10 * d0 + g11 * d1;
}

double PeriodicHermite::Mean() const {
  // ∫ of a cubic Hermite piece = h (y0 + y1)/2 + h² (d0 − d1)/12.
  const size_t n = x_.size();
  double s = 0.0;
  for (size_t k = 0; k < n; ++k) {
    const double x1 = (k + 1 < n) ? x_[k + 1] : x_[0] + period_;
    const double y1 = (k + 1 < n) ? y_[k + 1] : y_[0];
    const double d1 = (k + 1 < n) ? d_[k + 1] : d_[0];
    const double h = x1 - x_[k];
    s += h * (y_[k] + y1) / 2.0 + h * h * (d_[k] - d1) / 12.0;
  }
  return s / period_;
}

double PeriodicHermite::Max() const {
  // Monotone pieces: the maximum is at a sample.
  return *std::max_element(y_.begin(), y_.end());
}

}  // namespace flywheel
