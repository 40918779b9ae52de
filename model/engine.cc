#include "model/engine.h"

#include <cmath>
#include <algorithm>
#include <queue>
#include <stdexcept>

namespace flywheel {

void EngineModel::Finalize() {
  const int n = num_masses();
  if (n < 1) throw std::invalid_argument("model has no masses");
  if (encoder_mass < 0 || encoder_mass >= n) throw std::invalid_argument("encoder mass not set");
  if (load_mass < 0 || load_mass >= n) throw std::invalid_argument("load mass not set");
  std::vector<std::vector<std::pair<int, double>>> adj(n);  // (neighbour, ρ_nb/ρ_self)
  for (const Element& e : elements) {
    if (e.from == e.to) throw std::invalid_argument("element '" + e.name + "' joins a mass to itself");
    if (e.from < 0 || e.from >= n || e.to < 0 || e.to >= n)
      throw std::invalid_argument("element '" + e.name + "' names a mass that does not exist");
    if (!(e.ratio > 0.0)) throw std::invalid_argument("element '" + e.name + "' ratio must be > 0");
    adj[e.from].push_back({e.to, 1.0 / e.ratio});
    adj[e.to].push_back({e.from, e.ratio});
  }
  rho_.assign(n, 0.0);
  std::vector<bool> seen(n, false);
  std::queue<int> q;
  q.push(encoder_mass);
  seen[encoder_mass] = true;
  rho_[encoder_mass] = 1.0;
  while (!q.empty()) {
    const int i = q.front();
    q.pop();
    for (auto [j, f] : adj[i]) {
      const double r = rho_[i] * f;
      if (!seen[j]) {
        seen[j] = true;
        rho_[j] = r;
        q.push(j);
      } else if (std::abs(rho_[j] - r) > 1e-12 * std::abs(r)) {
        throw std::invalid_argument("gear ratios around a loop through mass '" + masses[j].name +
                                    "' are inconsistent");
      }
    }
  }
  for (int i = 0; i < n; ++i)
    if (!seen[i])
      throw std::invalid_argument("mass '" + masses[i].name +
                                  "' is not connected to the encoder mass by any element");
  for (const Cylinder& c : cylinders)
    if (c.mass < 0 || c.mass >= n)
      throw std::invalid_argument("cylinder '" + c.name + "' sits on a mass that does not exist");
  q_index_.assign(n, -1);
  int k = 0;
  for (int i = 0; i < n; ++i)
    if (i != encoder_mass) q_index_[i] = k++;
}

std::vector<double> MeanInertias(const EngineModel& m, const std::vector<double>& p) {
  const int n = m.num_masses();
  std::vector<double> J(n);
  for (int i = 0; i < n; ++i) J[i] = p[m.masses[i].inertia];
  if (m.cylinders.empty()) return J;
  const double r = 0.5 * p[m.geometry.stroke], l = p[m.geometry.conrod_length];
  const double ma = p[m.geometry.reciprocating_mass], mb = p[m.geometry.rotating_mass];
  // Cycle mean of s'(φ)² by the trapezoidal rule on 360 points (spectrally accurate
  // for a smooth periodic integrand).
  const int ns = 360;
  const double lam = r / l;
  double mean_ds2 = 0.0, mean_b2 = 0.0;
  for (int k = 0; k < ns; ++k) {
    const double phi = 2.0 * M_PI * k / ns;
    const auto v = SliderKinematics::Eval(phi, r, l);
    mean_ds2 += v.ds * v.ds;
    // β'² of the dynamically equivalent rod (its ΔJ term).
    mean_b2 += lam * lam * std::cos(phi) * std::cos(phi) / (1.0 - lam * lam * std::sin(phi) * std::sin(phi));
  }
  mean_ds2 /= ns;
  mean_b2 /= ns;
  const double dj = m.conrod.inertia_excess >= 0 ? p[m.conrod.inertia_excess] : 0.0;
  for (const Cylinder& c : m.cylinders) J[c.mass] += mb * r * r + ma * mean_ds2 + dj * mean_b2;
  return J;
}

double KineticEnergy(const EngineModel& m, const std::vector<double>& p, const double* theta,
                     const double* omega) {
  const int n = m.num_masses();
  std::vector<double> jd(n), tau(n);
  // J(θ) of the full model (all extensions) from the same code the integrator runs.
  static const PressureSet kEmpty;
  PressureSet flat;
  OperatingInputs in;
  if (!m.cylinders.empty()) {
    // Any trace will do: J(θ) does not depend on pressure.
    flat.traces.push_back(PeriodicHermite({0.0, 1.0, 2.0, 3.0}, {1e5, 1e5, 1e5, 1e5}, 4.0 * M_PI));
    flat.trace_of_cylinder.assign(m.cylinders.size(), 0);
    in.pressure = &flat;
  } else {
    in.pressure = &kEmpty;
  }
  const Resolved<double> P = Resolve(m, p.data(), in);
  Torques(m, P, in, theta, omega, tau.data(), jd.data());
  double e = 0.0;
  for (int i = 0; i < n; ++i) e += 0.5 * jd[i] * omega[i] * omega[i];
  return e;
}

double ElementPotential(const EngineModel& m, const Element& el, double k, double k2, double gain,
                        double d) {
  double v = 0.5 * k * d * d;
  if (el.law == ElementLaw::kStaged) v += (1.0 + gain) * m.curves[el.curve].Integral(d);
  if (el.law == ElementLaw::kNonlinearDamper) {
    const double e2 = el.eps_angle * el.eps_angle;
    // ∫ k2 Δ (Δ² + ε²)^(-1/4) dΔ = (2/3) k2 [(Δ² + ε²)^(3/4) − ε^(3/2)]
    v += (2.0 / 3.0) * k2 * (std::pow(d * d + e2, 0.75) - std::pow(e2, 0.75));
  }
  return v;
}

double PotentialEnergy(const EngineModel& m, const std::vector<double>& p, const double* theta) {
  double e = 0.0;
  for (const Element& el : m.elements) {
    const double d = el.a() * theta[el.from] - el.b() * theta[el.to];
    e += ElementPotential(m, el, p[el.stiffness], el.k2 >= 0 ? p[el.k2] : 0.0,
                          el.curve_gain >= 0 ? p[el.curve_gain] : 0.0, d);
  }
  return e;
}

std::vector<double> MeanRigidTorque(const EngineModel& m, const std::vector<double>& p,
                                    const OperatingInputs& in_given, double w, int samples) {
  const int n = m.num_masses();
  std::vector<double> tq(n, 0.0), th(n), om(n), tau(n), jd(n);
  OperatingInputs in = in_given;
  in.load_torque = 0.0;
  in.friction_scale = 0.0;
  const Resolved<double> P = Resolve(m, p.data(), in);
  for (int i = 0; i < n; ++i) om[i] = m.rho(i) * w;
  for (int s = 0; s < samples; ++s) {
    const double th_e = 4.0 * M_PI * (s + 0.5) / samples;
    for (int i = 0; i < n; ++i) th[i] = m.rho(i) * th_e;
    Torques(m, P, in, th.data(), om.data(), tau.data(), jd.data());
    for (int i = 0; i < n; ++i) tq[i] += tau[i];
  }
  for (double& t : tq) t /= samples;
  return tq;
}

long long& RhsEvaluationCounter() {
  thread_local long long count = 0;
  return count;
}

}  // namespace flywheel

namespace flywheel {

bool RhsJacobians(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in,
                  double theta_e, const double* y, double* dfdy, double* dfdp) {
  constexpr int kC = 8;
  using Jet = ceres::Jet<double, kC>;
  const int n = m.num_states();
  const int np = static_cast<int>(p.size());
  std::vector<Jet> yj(n), fj(n), pj(np);
  if (dfdy) {
    for (int i = 0; i < np; ++i) pj[i] = Jet(p[i]);
    const Resolved<Jet> P = Resolve(m, pj.data(), in);
    for (int c0 = 0; c0 < n; c0 += kC) {
      for (int i = 0; i < n; ++i) {
        yj[i] = Jet(y[i]);
        if (i >= c0 && i < c0 + kC) yj[i].v[i - c0] = 1.0;
      }
      if (!AngleRhs(m, P, in, theta_e, yj.data(), fj.data())) return false;
      for (int r = 0; r < n; ++r)
        for (int c = c0; c < std::min(n, c0 + kC); ++c) dfdy[r * n + c] = fj[r].v[c - c0];
    }
  }
  if (dfdp) {
    for (int i = 0; i < n; ++i) yj[i] = Jet(y[i]);
    for (int c0 = 0; c0 < np; c0 += kC) {
      for (int i = 0; i < np; ++i) {
        pj[i] = Jet(p[i]);
        if (i >= c0 && i < c0 + kC) pj[i].v[i - c0] = 1.0;
      }
      const Resolved<Jet> P = Resolve(m, pj.data(), in);
      if (!AngleRhs(m, P, in, theta_e, yj.data(), fj.data())) return false;
      for (int r = 0; r < n; ++r)
        for (int c = c0; c < std::min(np, c0 + kC); ++c) dfdp[r * np + c] = fj[r].v[c - c0];
    }
  }
  return true;
}

}  // namespace flywheel

namespace flywheel {

void StageCurve::Build(std::vector<double> xs, std::vector<double> ys, double linearise_torque) {
  const size_t n = xs.size();
  if (n < 2 || ys.size() != n) throw std::invalid_argument("a stage curve needs at least 2 knots");
  for (size_t i = 1; i < n; ++i) {
    if (!(xs[i] > xs[i - 1])) throw std::invalid_argument("stage-curve deflections must increase");
    if (!(ys[i] >= ys[i - 1])) throw std::invalid_argument("stage-curve torques must not decrease");
  }
  x = std::move(xs);
  y = std::move(ys);
  std::vector<double> h(n - 1), del(n - 1);
  for (size_t i = 0; i + 1 < n; ++i) {
    h[i] = x[i + 1] - x[i];
    del[i] = (y[i + 1] - y[i]) / h[i];
  }
  d.assign(n, 0.0);
  d[0] = del[0];
  d[n - 1] = del[n - 2];
  for (size_t i = 1; i + 1 < n; ++i) {
    if (del[i - 1] * del[i] <= 0.0) {
      d[i] = 0.0;
    } else {
      const double w1 = 2.0 * h[i] + h[i - 1], w2 = h[i] + 2.0 * h[i - 1];
      d[i] = (w1 + w2) / (w1 / del[i - 1] + w2 / del[i]);
    }
  }
  // Δ_lin: where F = linearise_torque (bisection on the monotone curve, extended linearly).
  double lo = x.front() - 10.0, hi = x.back() + 10.0;
  for (int it = 0; it < 200; ++it) {
    const double mid = 0.5 * (lo + hi);
    double v, s;
    Eval(mid, &v, &s);
    (v < linearise_torque ? lo : hi) = mid;
  }
  linearise_at = 0.5 * (lo + hi);
}

void StageCurve::Eval(double dl, double* value, double* slope) const {
  const size_t n = x.size();
  if (dl <= x.front()) {
    *value = y.front() + d.front() * (dl - x.front());
    *slope = d.front();
    return;
  }
  if (dl >= x.back()) {
    *value = y.back() + d.back() * (dl - x.back());
    *slope = d.back();
    return;
  }
  const size_t k = static_cast<size_t>(std::upper_bound(x.begin(), x.end(), dl) - x.begin()) - 1;
  const double h = x[k + 1] - x[k], t = (dl - x[k]) / h;
  const double t2 = t * t, t3 = t2 * t;
  *value = (2 * t3 - 3 * t2 + 1) * y[k] + (t3 - 2 * t2 + t) * h * d[k] + (-2 * t3 + 3 * t2) * y[k + 1] +
           (t3 - t2) * h * d[k + 1];
  *slope = ((6 * t2 - 6 * t) * y[k] + (-6 * t2 + 6 * t) * y[k + 1]) / h + (3 * t2 - 4 * t + 1) * d[k] +
           (3 * t2 - 2 * t) * d[k + 1];
  (void)n;
}

double StageCurve::Integral(double delta) const {
  // Composite Gauss–Legendre (exact for the cubic pieces and the linear ends when the
  // panels align with knots; here fine panels keep it to rounding).
  const double a = 0.0, b = delta;
  if (a == b) return 0.0;
  std::vector<double> pts{a, b};
  for (double xk : x)
    if ((xk - a) * (xk - b) < 0) pts.push_back(xk);
  std::sort(pts.begin(), pts.end());
  const double g = 0.5773502691896257;
  double s = 0.0;
  for (size_t i = 0; i + 1 < pts.size(); ++i) {
    const double m = 0.5 * (pts[i] + pts[i + 1]), r = 0.5 * (pts[i + 1] - pts[i]);
    double v1, v2, sl;
    Eval(m - g * r, &v1, &sl);
    Eval(m + g * r, &v2, &sl);
    s += r * (v1 + v2);
  }
  return b > a ? s : -s;
}

double StageCurve::SlopeAtLinearisation() const {
  double v, s;
  Eval(linearise_at, &v, &s);
  return s;
}

}  // namespace flywheel
