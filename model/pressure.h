// Cylinder pressure over the 720° cycle (model stage).
//
// A trace is a periodic, C¹ piecewise-cubic Hermite interpolant of samples of
// absolute cylinder pressure p [Pa] against the cylinder's own crank angle
// φ [rad], 0 at its firing TDC, period 4π. Slopes follow Fritsch–Carlson (the
// harmonic mean of neighbouring secants, zero at local extrema), so the curve
// never overshoots the samples and is C¹ everywhere, including across 720° → 0°.
// A trace whose first and last samples disagree is not accepted here: the io
// layer must close it explicitly (see io/config.h, "closure").
#pragma once

#include <string>
#include <vector>

#include "ceres/jet.h"

namespace flywheel {

class PeriodicHermite {
 public:
  PeriodicHermite() = default;
  // x: strictly increasing sample angles in [0, period); y: values at x.
  // The function closes through (x[0] + period, y[0]). Throws std::invalid_argument
  // on fewer than 4 samples, non-increasing x, or x outside [0, period).
  PeriodicHermite(std::vector<double> x, std::vector<double> y, double period);

  // Value and first derivative at any real x (wrapped into [0, period)).
  void Eval(double x, double* value, double* slope) const;
  // The same, with the interval carried between calls in *hint (any int at first; an
  // integrator keeps one per cylinder): x is wrapped by adding or subtracting one
  // period where that suffices (exact, as fmod is), and the interval is looked up from
  // the hint's forward neighbours before a binary search. Same value as Eval, bit for bit.
  void EvalHinted(double x, int* hint, double* value, double* slope) const;
  double operator()(double x) const {
    double v, d;
    Eval(x, &v, &d);
    return v;
  }
  template <int N>
  ceres::Jet<double, N> operator()(const ceres::Jet<double, N>& x) const {
    double v, d;
    Eval(x.a, &v, &d);
    return ceres::Jet<double, N>(v, d * x.v);
  }
  double operator()(double x, int* hint) const {
    double v, d;
    if (hint)
      EvalHinted(x, hint, &v, &d);
    else
      Eval(x, &v, &d);
    return v;
  }
  template <int N>
  ceres::Jet<double, N> operator()(const ceres::Jet<double, N>& x, int* hint) const {
    double v, d;
    if (hint)
      EvalHinted(x.a, hint, &v, &d);
    else
      Eval(x.a, &v, &d);
    return ceres::Jet<double, N>(v, d * x.v);
  }

  const std::vector<double>& x() const { return x_; }
  const std::vector<double>& y() const { return y_; }
  const std::vector<double>& slopes() const { return d_; }
  double period() const { return period_; }
  bool empty() const { return x_.empty(); }
  // Mean over one period (exact for the cubic pieces).
  double Mean() const;
  double Max() const;

 private:
  void Piece(size_t k, double xr, double* value, double* slope) const;
  std::vector<double> x_, y_, d_;
  double period_ = 0.0;
};

// The pressure inputs of an operating point: one or more traces and, per cylinder,
// which trace drives it. With one measured cylinder every cylinder uses trace 0,
// evaluated at its own phase (what the thesis did).
struct PressureSet {
  std::vector<PeriodicHermite> traces;  // absolute pressure [Pa] over φ ∈ [0, 4π)
  std::vector<int> trace_of_cylinder;   // size N_c
  // Cycle-to-cycle variation (synthesis of consecutive cycles): where set (≥ 0), the
  // cylinder uses this trace before its firing TDC in the current encoder cycle
  // (mass angle < its phase ψ), i.e. the previous combustion event, and
  // trace_of_cylinder from its firing TDC on. The switch is at firing TDC, where
  // traces that differ only in combustion coincide. Empty: no switch.
  std::vector<int> previous_trace_of_cylinder;
  double crankcase_pressure = 1.0e5;  // back-side pressure [Pa]; p_g = p − this
  std::string source;                 // provenance, for reports

  // The trace cylinder c uses at mass angle theta_mass (within the current cycle).
  const PeriodicHermite& Trace(int c, double theta_mass, double phase) const {
    if (!previous_trace_of_cylinder.empty() && previous_trace_of_cylinder[c] >= 0 && theta_mass < phase)
      return traces[previous_trace_of_cylinder[c]];
    return traces[trace_of_cylinder[c]];
  }
};

inline double ScalarPart(double x) {
  return x;
}
template <int N>
double ScalarPart(const ceres::Jet<double, N>& x) {
  return x.a;
}

}  // namespace flywheel
