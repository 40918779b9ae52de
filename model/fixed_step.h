// Fixed-step explicit cycle integration (model stage, internal): classical RK4 in
// equal steps of encoder angle, with the states at output angles from the cubic
// Hermite interpolant through the step ends (values and slopes; the slope at a step's
// end is the next step's first stage, so dense output costs no extra right-hand side).
//
// Templated on the scalar: the same steps on doubles give the cycle map, on
// ceres::Jet they give its exact tangent-linear (the discrete scheme's forward
// sensitivities, model/sensitivity.cc). Workspaces are allocated once per size; a step
// allocates nothing.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "model/engine.h"

namespace flywheel::fixed_step {

template <typename T>
struct Workspace {
  std::vector<T> k1, k2, k3, k4, yt, ya;
  void Size(int n) {
    if (static_cast<int>(k1.size()) == n) return;
    k1.assign(n, T(0.0));
    k2 = k1;
    k3 = k1;
    k4 = k1;
    yt = k1;
    ya = k1;
  }
};

inline bool Finite(double x) {
  return std::isfinite(x);
}
template <int N>
bool Finite(const ceres::Jet<double, N>& x) {
  return std::isfinite(x.a);
}

struct Outcome {
  bool ok = true;
  double theta = 0.0;  // where it stopped
  std::string message;
  long steps = 0, rhs = 0;
};

// Integrates y (size 2N, in/out) from theta0 to theta_end in `steps` RK4 steps. For
// each angle grid[0..ng) (non-decreasing, within [theta0, theta_end]) writes the state
// into row `k` of out (row-major, 2N per row) through put(k, const T* state).
template <typename T, typename Put>
Outcome Rk4(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, T* y, double theta0,
            double theta_end, int steps, const double* grid, int ng, Put put, Workspace<T>* ws) {
  const int n = m.num_states();
  ws->Size(n);
  T *k1 = ws->k1.data(), *k2 = ws->k2.data(), *k3 = ws->k3.data(), *k4 = ws->k4.data();
  T *yt = ws->yt.data(), *ya = ws->ya.data();
  Outcome o;
  const double h = (theta_end - theta0) / steps;
  int g = 0;
  auto bad = [&](double th, const char* what) {
    o.ok = false;
    o.theta = th;
    o.message = std::string("RK4 ") + what + " at encoder angle " + std::to_string(th * 180.0 / M_PI) + " deg";
    return o;
  };
  auto rhs = [&](double th, const T* yy, T* f) {
    ++o.rhs;
    ++RhsEvaluationCounter();
    if (!AngleRhs(m, P, in, th, yy, f)) return false;
    for (int i = 0; i < n; ++i)
      if (!Finite(f[i])) return false;
    return true;
  };
  if (!rhs(theta0, y, k1)) return bad(theta0, "right-hand side failed (encoder speed not positive or non-finite)");
  while (g < ng && grid[g] <= theta0 + 1e-14) put(g++, y);
  for (int s = 0; s < steps; ++s) {
    const double ta = theta0 + s * h;
    const double tb = (s + 1 == steps) ? theta_end : theta0 + (s + 1) * h;
    const double hh = tb - ta;
    // k1 = f(ta, y) is already in k1.
    for (int i = 0; i < n; ++i) yt[i] = y[i] + T(0.5 * hh) * k1[i];
    if (!rhs(ta + 0.5 * hh, yt, k2)) return bad(ta, "right-hand side failed");
    for (int i = 0; i < n; ++i) yt[i] = y[i] + T(0.5 * hh) * k2[i];
    if (!rhs(ta + 0.5 * hh, yt, k3)) return bad(ta, "right-hand side failed");
    for (int i = 0; i < n; ++i) yt[i] = y[i] + T(hh) * k3[i];
    if (!rhs(tb, yt, k4)) return bad(ta, "right-hand side failed");
    for (int i = 0; i < n; ++i) {
      ya[i] = y[i];
      y[i] = y[i] + T(hh / 6.0) * (k1[i] + T(2.0) * (k2[i] + k3[i]) + k4[i]);
      k4[i] = k1[i];  // keep f(ta, y_a) for the interpolant
    }
    for (int i = 0; i < n; ++i)
      if (!Finite(y[i])) return bad(tb, "produced a non-finite state (unstable step?)");
    // f(tb, y_b): the next step's first stage and the interpolant's end slope.
    if (!rhs(tb, y, k1)) return bad(tb, "right-hand side failed (encoder speed not positive or non-finite)");
    ++o.steps;
    while (g < ng && grid[g] <= tb + 1e-14 * std::max(1.0, std::abs(tb))) {
      const double u = std::min(1.0, std::max(0.0, (grid[g] - ta) / hh));
      const double u2 = u * u, u3 = u2 * u;
      const double h00 = 2 * u3 - 3 * u2 + 1, h10 = (u3 - 2 * u2 + u) * hh;
      const double h01 = -2 * u3 + 3 * u2, h11 = (u3 - u2) * hh;
      for (int i = 0; i < n; ++i) yt[i] = T(h00) * ya[i] + T(h10) * k4[i] + T(h01) * y[i] + T(h11) * k1[i];
      put(g++, yt);
    }
  }
  o.theta = theta_end;
  return o;
}

}  // namespace flywheel::fixed_step
