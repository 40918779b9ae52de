// Fixed-step explicit cycle integration (model stage, internal): classical RK4, or the
// fourth-order Adams–Bashforth–Moulton predictor–corrector in PECE mode (ABM4: 2
// right-hand sides per step, started by three RK4 steps), in equal steps of encoder
// angle, with the states at output angles from the cubic Hermite interpolant through the
// step ends (values and slopes; the slope at a step's end is the next step's first stage
// for RK4 and the final evaluation for ABM4, so dense output costs no extra right-hand
// side).
//
// Templated on the scalar: the same steps on doubles give the cycle map, on
// ceres::Jet they give its exact tangent-linear (the discrete scheme's forward
// sensitivities, model/sensitivity.cc). Workspaces are allocated once per size; a step
// allocates nothing.
#pragma once

#include <cmath>
#include <complex>
#include <string>
#include <vector>

#include "model/engine.h"

namespace flywheel::fixed_step {

template <typename T>
struct Workspace {
  std::vector<T> k1, k2, k3, k4, yt, ya;
  std::vector<T> f[4], fp;  // ABM4: the last four derivatives (rotated by pointer), f(predictor)
  void Size(int n) {
    if (static_cast<int>(k1.size()) == n) return;
    k1.assign(n, T(0.0));
    k2 = k1;
    k3 = k1;
    k4 = k1;
    yt = k1;
    ya = k1;
    for (auto& v : f) v = k1;
    fp = k1;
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

// The steppers on any right-hand side rhs(θ, const T* y, T* f) → bool (false: failed;
// a non-finite derivative counts as failed) of n states; `name` prefixes the messages.
// The model's cycle integration uses Rk4/Abm4 below; the tests use these on problems
// with exact solutions.
//
// Integrates y (size n, in/out) from theta0 to theta_end in `steps` RK4 steps. For each
// angle grid[0..ng) (non-decreasing, within [theta0, theta_end]) writes the state into
// row `k` of out through put(k, const T* state).
template <typename T, typename Rhs, typename Put>
Outcome Rk4Steps(int n, Rhs rhs_in, T* y, double theta0, double theta_end, int steps, const double* grid, int ng,
                 Put put, Workspace<T>* ws, const char* name = "RK4") {
  ws->Size(n);
  T *k1 = ws->k1.data(), *k2 = ws->k2.data(), *k3 = ws->k3.data(), *k4 = ws->k4.data();
  T *yt = ws->yt.data(), *ya = ws->ya.data();
  Outcome o;
  const double h = (theta_end - theta0) / steps;
  int g = 0;
  auto bad = [&](double th, const char* what) {
    o.ok = false;
    o.theta = th;
    o.message = std::string(name) + " " + what + " at encoder angle " + std::to_string(th * 180.0 / M_PI) + " deg";
    return o;
  };
  auto rhs = [&](double th, const T* yy, T* f) {
    ++o.rhs;
    if (!rhs_in(th, yy, f)) return false;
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

// The same in `steps` equal steps of ABM4 in PECE mode:
//   P: y* = y_n + h/24 (55 f_n − 59 f_{n−1} + 37 f_{n−2} − 9 f_{n−3})   (Adams–Bashforth 4)
//   E: f* = f(θ_{n+1}, y*)
//   C: y_{n+1} = y_n + h/24 (9 f* + 19 f_n − 5 f_{n−1} + f_{n−2})     (Adams–Moulton 4)
//   E: f_{n+1} = f(θ_{n+1}, y_{n+1})
// The first three steps are RK4 (the history f_0 … f_3, 13 right-hand sides); fewer than
// four steps are all RK4. Dense output as RK4's: the Hermite cubic through (y_n, f_n) and
// (y_{n+1}, f_{n+1}), the final E's derivative. Linear stability (y' = λy, z = hλ): see
// Abm4StableWithin below; the real interval is [−1.285, 0], and on the imaginary axis the
// principal root grows by ≈ 0.1–0.16 |z|⁶ per step (1.6e-7 at |z| = 0.1, 1.5e-3 at 0.5),
// so a mode is stable only with some damping: the boundary along the ray at angle φ past
// the imaginary axis is at |z| = 0.26 (φ = 0.01°), 0.43 (0.1°), 0.69 (0.5°), 0.92 (1°),
// 0.89–0.93 (2°–45°).
template <typename T, typename Rhs, typename Put>
Outcome Abm4Steps(int n, Rhs rhs_in, T* y, double theta0, double theta_end, int steps, const double* grid, int ng,
                  Put put, Workspace<T>* ws, const char* name = "ABM4") {
  if (steps < 4) return Rk4Steps(n, rhs_in, y, theta0, theta_end, steps, grid, ng, put, ws, name);
  ws->Size(n);
  T *k2 = ws->k2.data(), *k3 = ws->k3.data(), *k4 = ws->k4.data();
  T *yt = ws->yt.data(), *ya = ws->ya.data(), *fp = ws->fp.data();
  // F[0] = f_n, F[1] = f_{n−1}, F[2] = f_{n−2}, F[3] = f_{n−3}.
  T* F[4] = {ws->f[0].data(), ws->f[1].data(), ws->f[2].data(), ws->f[3].data()};
  Outcome o;
  const double h = (theta_end - theta0) / steps;
  int g = 0;
  auto bad = [&](double th, const char* what) {
    o.ok = false;
    o.theta = th;
    o.message = std::string(name) + " " + what + " at encoder angle " + std::to_string(th * 180.0 / M_PI) + " deg";
    return o;
  };
  auto rhs = [&](double th, const T* yy, T* f) {
    ++o.rhs;
    if (!rhs_in(th, yy, f)) return false;
    for (int i = 0; i < n; ++i)
      if (!Finite(f[i])) return false;
    return true;
  };
  if (!rhs(theta0, y, F[0])) return bad(theta0, "right-hand side failed (encoder speed not positive or non-finite)");
  while (g < ng && grid[g] <= theta0 + 1e-14) put(g++, y);
  for (int s = 0; s < steps; ++s) {
    const double ta = theta0 + s * h;
    const double tb = (s + 1 == steps) ? theta_end : theta0 + (s + 1) * h;
    const double hh = tb - ta;
    for (int i = 0; i < n; ++i) ya[i] = y[i];
    if (s < 3) {  // RK4 start step from (ta, y, f_n = F[0])
      const T* k1 = F[0];
      for (int i = 0; i < n; ++i) yt[i] = y[i] + (0.5 * hh) * k1[i];
      if (!rhs(ta + 0.5 * hh, yt, k2)) return bad(ta, "(RK4 start step) right-hand side failed");
      for (int i = 0; i < n; ++i) yt[i] = y[i] + (0.5 * hh) * k2[i];
      if (!rhs(ta + 0.5 * hh, yt, k3)) return bad(ta, "(RK4 start step) right-hand side failed");
      for (int i = 0; i < n; ++i) yt[i] = y[i] + hh * k3[i];
      if (!rhs(tb, yt, k4)) return bad(ta, "(RK4 start step) right-hand side failed");
      for (int i = 0; i < n; ++i) y[i] = y[i] + (hh / 6.0) * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    } else {
      const double a = hh / 24.0;
      for (int i = 0; i < n; ++i) yt[i] = y[i] + a * (55.0 * F[0][i] - 59.0 * F[1][i] + 37.0 * F[2][i] - 9.0 * F[3][i]);
      if (!rhs(tb, yt, fp)) return bad(ta, "right-hand side failed at the predictor (unstable step?)");
      for (int i = 0; i < n; ++i) y[i] = y[i] + a * (9.0 * fp[i] + 19.0 * F[0][i] - 5.0 * F[1][i] + F[2][i]);
    }
    for (int i = 0; i < n; ++i)
      if (!Finite(y[i])) return bad(tb, "produced a non-finite state (unstable step?)");
    // f(tb, y_{n+1}) into the oldest slot, which then becomes f_n.
    if (!rhs(tb, y, F[3])) return bad(tb, "right-hand side failed (encoder speed not positive or non-finite)");
    T* t = F[3];
    F[3] = F[2];
    F[2] = F[1];
    F[1] = F[0];
    F[0] = t;
    ++o.steps;
    // Dense output on (ta, tb]: Hermite through (ya, F[1] = f(ta)) and (y, F[0] = f(tb)).
    while (g < ng && grid[g] <= tb + 1e-14 * std::max(1.0, std::abs(tb))) {
      const double u = std::min(1.0, std::max(0.0, (grid[g] - ta) / hh));
      const double u2 = u * u, u3 = u2 * u;
      const double h00 = 2 * u3 - 3 * u2 + 1, h10 = (u3 - 2 * u2 + u) * hh;
      const double h01 = -2 * u3 + 3 * u2, h11 = (u3 - u2) * hh;
      for (int i = 0; i < n; ++i) yt[i] = h00 * ya[i] + h10 * F[1][i] + h01 * y[i] + h11 * F[0][i];
      put(g++, yt);
    }
  }
  o.theta = theta_end;
  return o;
}

// The model's angle-domain right-hand side (model/engine.h), counted in
// RhsEvaluationCounter.
template <typename T>
auto ModelRhs(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in) {
  return [&m, &P, &in](double th, const T* yy, T* f) {
    ++RhsEvaluationCounter();
    return AngleRhs(m, P, in, th, yy, f);
  };
}

// Integrates the model's state y (size 2N, in/out) from theta0 to theta_end in `steps`
// RK4 steps, with output at grid[0..ng) as Rk4Steps.
template <typename T, typename Put>
Outcome Rk4(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, T* y, double theta0,
            double theta_end, int steps, const double* grid, int ng, Put put, Workspace<T>* ws) {
  return Rk4Steps(m.num_states(), ModelRhs(m, P, in), y, theta0, theta_end, steps, grid, ng, put, ws, "RK4");
}

// The same with ABM4 PECE steps.
template <typename T, typename Put>
Outcome Abm4(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, T* y, double theta0,
             double theta_end, int steps, const double* grid, int ng, Put put, Workspace<T>* ws) {
  return Abm4Steps(m.num_states(), ModelRhs(m, P, in), y, theta0, theta_end, steps, grid, ng, put, ws, "ABM4");
}

// ABM4 PECE on y' = λy at z = hλ: y_{n+1} = Σ c_k y_{n−k}, i.e. the roots of
//   ζ⁴ − (1 + a(1 + 55b) + 19b) ζ³ − (−59ab − 5b) ζ² − (37ab + b) ζ + 9ab,  a = 9z/24, b = z/24
// (the predictor substituted into the corrector). Whether all of them lie strictly inside
// |ζ| < r, by the Schur–Cohn test (p(rζ) reduced degree by degree; no root finding).
inline bool Abm4StableWithin(std::complex<double> z, double r) {
  using C = std::complex<double>;
  const C a = 9.0 * z / 24.0, b = z / 24.0;
  // c[k]: coefficient of ζ^k of p(r ζ).
  C c[5] = {9.0 * a * b, -(37.0 * a * b + b), -(-59.0 * a * b - 5.0 * b), -(1.0 + a * (1.0 + 55.0 * b) + 19.0 * b),
            C(1.0)};
  double rk = 1.0;
  for (int k = 0; k <= 4; ++k, rk *= r) c[k] *= rk;
  for (int d = 4; d >= 1; --d) {
    if (!(std::abs(c[d]) > std::abs(c[0]))) return false;
    C nc[5];
    for (int k = 0; k < d; ++k) nc[k] = std::conj(c[d]) * c[k + 1] - c[0] * std::conj(c[d - 1 - k]);
    for (int k = 0; k < d; ++k) c[k] = nc[k];
  }
  return true;
}

// The spectral radius of that step (the largest root modulus), by bisection on r to 1e-13.
inline double Abm4Amplification(std::complex<double> z) {
  double lo = 0.0, hi = 1.0;
  while (!Abm4StableWithin(z, hi)) hi *= 2.0;
  while (hi - lo > 1e-13 * hi) {
    const double mid = 0.5 * (lo + hi);
    (Abm4StableWithin(z, mid) ? hi : lo) = mid;
  }
  return hi;
}

}  // namespace flywheel::fixed_step
