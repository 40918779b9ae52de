#include "model/engine.h"

#include <algorithm>
#include <cmath>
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
        throw std::invalid_argument("gear ratios around a loop through mass '" + masses[j].name + "' are inconsistent");
      }
    }
  }
  for (int i = 0; i < n; ++i)
    if (!seen[i])
      throw std::invalid_argument("mass '" + masses[i].name + "' is not connected to the encoder mass by any element");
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
  double mean_ds2 = 0.0;
  for (int k = 0; k < ns; ++k) {
    const double phi = 2.0 * M_PI * k / ns;
    const auto v = SliderKinematics::Eval(phi, r, l);
    mean_ds2 += v.ds * v.ds;
  }
  mean_ds2 /= ns;
  // The families' mean inertia per throw (the dynamically equivalent rod's ΔJ β'²).
  double extra = 0.0;
  ForEachFamily(Families{}, [&]<typename F>() { extra += F::MeanCylinderInertia(m, p.data(), r, l); });
  for (const Cylinder& c : m.cylinders) J[c.mass] += mb * r * r + ma * mean_ds2 + extra;
  return J;
}

double KineticEnergy(const EngineModel& m, const std::vector<double>& p, const double* theta, const double* omega) {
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

double ElementPotential(const EngineModel& m, const std::vector<double>& p, int e, double d) {
  double v = 0.5 * p[m.elements[e].stiffness] * d * d;
  ForEachFamily(Families{}, [&]<typename F>() { v += F::ElementPotential(m, e, p.data(), d); });
  return v;
}

double ElementTangentStiffness(const EngineModel& m, const std::vector<double>& p, int e) {
  double k = p[m.elements[e].stiffness];
  ForEachFamily(Families{}, [&]<typename F>() { k += F::ElementTangent(m, e, p.data()); });
  return k;
}

double PotentialEnergy(const EngineModel& m, const std::vector<double>& p, const double* theta) {
  double e = 0.0;
  for (size_t i = 0; i < m.elements.size(); ++i) {
    const Element& el = m.elements[i];
    const double d = el.a() * theta[el.from] - el.b() * theta[el.to];
    e += ElementPotential(m, p, static_cast<int>(i), d);
  }
  return e;
}

double ExtensionPower(const EngineModel& m, const Resolved<double>& P, const OperatingInputs& in, const double* theta,
                      const double* omega) {
  double pw = 0.0;
  ForEachFamily(Families{},
                [&]<typename F>() { pw += F::Power(m, P, FamilyValues<F, double>(P.ext), in, theta, omega); });
  return pw;
}

bool HasNonlinearFamily(const EngineModel& m) {
  bool nl = false;
  ForEachFamily(Families{}, [&]<typename F>() { nl = nl || F::Nonlinear(m); });
  return nl;
}

std::vector<double> MeanRigidTorque(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in_given,
                                    double w, int samples) {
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

bool RhsJacobians(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in, double theta_e,
                  const double* y, double* dfdy, double* dfdp) {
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
