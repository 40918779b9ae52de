// Template implementations for model/engine.h. Not to be included directly.
#pragma once

#include <cmath>

namespace flywheel {

namespace detail {
template <typename T>
T ParamOr(const T* p, int idx, double fallback) {
  return idx >= 0 ? p[idx] : T(fallback);
}
}  // namespace detail

namespace detail {
inline double CurveValue(const StageCurve& c, double d) {
  double v, s;
  c.Eval(d, &v, &s);
  return v;
}
template <int N>
ceres::Jet<double, N> CurveValue(const StageCurve& c, const ceres::Jet<double, N>& d) {
  double v, s;
  c.Eval(d.a, &v, &s);
  return ceres::Jet<double, N>(v, s * d.v);
}
}  // namespace detail

template <typename T>
T ElementTorque(const EngineModel& m, const Element& el, const T& k, const T& c, const T& k2,
                const T& c2, const T& gain, const T& d, const T& dd) {
  using std::pow;
  using std::sqrt;
  T t = k * d + c * dd;
  if (el.law == ElementLaw::kNonlinearDamper) {
    const T e2(el.eps_angle * el.eps_angle), v2(el.eps_speed * el.eps_speed);
    t += k2 * d / sqrt(sqrt(d * d + e2)) + c2 * dd * sqrt(dd * dd + v2);
  } else if (el.law == ElementLaw::kStaged) {
    t += (T(1.0) + gain) * detail::CurveValue(m.curves[el.curve], d);
  }
  return t;
}

// Gas pressure of cylinder c at its own angle φ (trace tr chosen by the caller):
// p_g = s·(1 + g_c)·p_ref(φ − δ − δ_c) + o + o_c − p_crankcase.
template <typename T>
T GasPressure(const Resolved<T>& P, const PressureSet& ps, const PeriodicHermite& tr, int c,
              const T& phi) {
  const T pref = tr(phi - P.p_shift - P.d_c[c]);
  return P.p_scale * (T(1.0) + P.g_c[c]) * pref + P.p_offset + P.o_c[c] - T(ps.crankcase_pressure);
}

template <typename T>
Resolved<T> Resolve(const EngineModel& m, const T* p, const OperatingInputs& in) {
  using detail::ParamOr;
  Resolved<T> P;
  const int n = m.num_masses();
  P.J.resize(n);
  P.c_abs.resize(n);
  P.w_fric.resize(n);
  T wsum(0.0);
  for (int i = 0; i < n; ++i) {
    P.J[i] = p[m.masses[i].inertia];
    P.c_abs[i] = p[m.masses[i].absolute_damping];
    wsum += P.c_abs[i];
  }
  // Friction weights: the absolute-damping distribution (structure: use the values).
  for (int i = 0; i < n; ++i) P.w_fric[i] = (wsum > T(0.0)) ? P.c_abs[i] / wsum : T(0.0);
  const int ne = static_cast<int>(m.elements.size());
  P.k.resize(ne);
  P.c.resize(ne);
  P.k2.resize(ne);
  P.c2.resize(ne);
  P.curve_gain.resize(ne);
  for (int e = 0; e < ne; ++e) {
    P.k[e] = p[m.elements[e].stiffness];
    P.c[e] = p[m.elements[e].damping];
    P.k2[e] = ParamOr(p, m.elements[e].k2, 0.0);
    P.c2[e] = ParamOr(p, m.elements[e].c2, 0.0);
    P.curve_gain[e] = ParamOr(p, m.elements[e].curve_gain, 0.0);
  }
  const int nc = static_cast<int>(m.cylinders.size());
  if (nc > 0) {
    const T bore = p[m.geometry.bore];
    P.r = T(0.5) * p[m.geometry.stroke];
    P.l = p[m.geometry.conrod_length];
    P.area = T(M_PI / 4.0) * bore * bore;
    P.m_a = p[m.geometry.reciprocating_mass];
    P.m_b = p[m.geometry.rotating_mass];
    P.p_scale = p[m.pressure.scale];
    P.p_offset = p[m.pressure.offset];
    P.p_shift = p[m.pressure.shift];
  } else {
    P.r = P.l = P.area = P.m_a = P.m_b = T(0.0);
    P.p_scale = T(1.0);
    P.p_offset = P.p_shift = T(0.0);
  }
  P.g_c.resize(nc);
  P.o_c.resize(nc);
  P.d_c.resize(nc);
  for (int c = 0; c < nc; ++c) {
    P.g_c[c] = p[m.cylinders[c].pressure_gain];
    P.o_c[c] = p[m.cylinders[c].pressure_offset];
    P.d_c[c] = p[m.cylinders[c].pressure_shift];
  }
  const int na = static_cast<int>(m.aux_torques.size());
  P.aux_a.resize(na);
  P.aux_b.resize(na);
  for (int a = 0; a < na; ++a) {
    P.aux_a[a] = ParamOr(p, m.aux_torques[a].cos_amp, 0.0);
    P.aux_b[a] = ParamOr(p, m.aux_torques[a].sin_amp, 0.0);
  }
  P.rod_dj = ParamOr(p, m.conrod.inertia_excess, 0.0);
  P.sensor_offset = ParamOr(p, m.sensor_offset, 0.0);
  P.coulomb = ParamOr(p, m.friction.coulomb, 0.0);
  P.quadratic = ParamOr(p, m.friction.quadratic, 0.0);
  P.piston_force = ParamOr(p, m.friction.piston_force, 0.0);
  P.piston_pressure = ParamOr(p, m.friction.piston_pressure, 0.0);
  P.load = T(in.load_torque);
  P.friction_scale = T(in.friction_scale);
  return P;
}

template <typename T>
void Torques(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in,
             const T* theta, const T* omega, T* tau, T* jd, T* element_torque) {
  using std::cos;
  using std::sin;
  using std::sqrt;
  using std::tanh;
  using std::abs;
  const int n = m.num_masses();
  const bool nonviscous = m.friction.coulomb >= 0 || m.friction.quadratic >= 0;
  for (int i = 0; i < n; ++i) {
    tau[i] = -P.friction_scale * P.c_abs[i] * omega[i];
    jd[i] = P.J[i];
    if (nonviscous)
      tau[i] -= P.w_fric[i] * (P.coulomb * tanh(omega[i]) + P.quadratic * omega[i] * abs(omega[i]));
  }
  tau[m.load_mass] -= P.load;
  // Elements: Δ = a θ_from − b θ_to with (a, b) = (1, g) in from's frame or (1/g, 1) in
  // to's frame; T = law(Δ, Δ̇) acts −a T on from and +b T on to.
  const int ne = static_cast<int>(m.elements.size());
  for (int e = 0; e < ne; ++e) {
    const Element& el = m.elements[e];
    // Deflection in the element's frame; a = ∂Δ/∂θ_from, b = −∂Δ/∂θ_to.
    const double a = el.a(), b = el.b();
    const T d = T(a) * theta[el.from] - T(b) * theta[el.to];
    const T dd = T(a) * omega[el.from] - T(b) * omega[el.to];
    const T te = ElementTorque(m, el, P.k[e], P.c[e], P.k2[e], P.c2[e], P.curve_gain[e], d, dd);
    tau[el.from] -= T(a) * te;
    tau[el.to] += T(b) * te;
    if (element_torque) element_torque[e] = te;
  }
  // Auxiliary torques at orders of the true crank angle.
  for (size_t a = 0; a < m.aux_torques.size(); ++a) {
    const AuxTorque& ax = m.aux_torques[a];
    if (ax.order == 0.0) {
      tau[ax.mass] += P.aux_a[a];
    } else {
      const T th = theta[ax.mass] / T(m.rho(ax.mass)) - P.sensor_offset;
      tau[ax.mass] += P.aux_a[a] * cos(T(ax.order) * th) + P.aux_b[a] * sin(T(ax.order) * th);
    }
  }
  // Cylinders: gas torque, crank-slider mass torque, varying inertia, piston friction.
  const int nc = static_cast<int>(m.cylinders.size());
  if (nc > 0) {
    const T mbr2 = P.m_b * P.r * P.r;
    const bool rod = m.conrod.inertia_excess >= 0;
    const bool ring = m.friction.piston_force >= 0 || m.friction.piston_pressure >= 0;
    const T lam = P.r / P.l;
    for (int c = 0; c < nc; ++c) {
      const Cylinder& cy = m.cylinders[c];
      const int i = cy.mass;
      const T phi = theta[i] - T(cy.phase) - P.sensor_offset;
      const auto kin = SliderKinematics::Eval(phi, P.r, P.l);
      const PeriodicHermite& tr = in.pressure->Trace(c, ScalarPart(theta[i]) / m.rho(i), cy.phase);
      const T pg = GasPressure(P, *in.pressure, tr, c, phi);
      const T w2 = omega[i] * omega[i];
      tau[i] += P.area * kin.ds * pg - P.m_a * kin.ds * kin.d2s * w2;
      jd[i] += mbr2 + P.m_a * kin.ds * kin.ds;
      if (rod) {
        const T sn = sin(phi), cs = cos(phi);
        const T w = T(1.0) - lam * lam * sn * sn;
        const T rw = sqrt(w);
        const T b1 = lam * cs / rw;                                  // β'
        const T b2 = lam * sn * (lam * lam - T(1.0)) / (w * rw);     // β''
        jd[i] += P.rod_dj * b1 * b1;
        tau[i] -= P.rod_dj * b1 * b2 * w2;
      }
      if (ring) {
        const T eps(1e-4);
        const T sabs = sqrt(kin.ds * kin.ds + eps * eps) - eps;
        const T force = P.piston_force + P.piston_pressure * P.area * pg;
        tau[i] -= force * sabs * tanh(omega[i]);
      }
    }
  }
}

template <typename T>
void Accelerations(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in,
                   const T* theta, const T* omega, T* domega, T* j_diag,
                   T* element_torque) {
  const int n = m.num_masses();
  T jd_local[64];
  std::vector<T> jd_heap;
  T* jd = j_diag;
  if (!jd) {
    if (n <= 64) {
      jd = jd_local;
    } else {
      jd_heap.resize(n);
      jd = jd_heap.data();
    }
  }
  Torques(m, P, in, theta, omega, domega, jd, element_torque);
  for (int i = 0; i < n; ++i) domega[i] /= jd[i];
}

template <typename T>
void Unpack(const EngineModel& m, double theta_e, const T* y, T* theta, T* omega) {
  const int n = m.num_masses();
  for (int i = 0; i < n; ++i) {
    const int qi = m.q_index(i);
    theta[i] = (qi < 0) ? T(theta_e) : T(m.rho(i) * theta_e) + y[qi];
    omega[i] = y[m.omega_index(i)];
  }
}

template <typename T>
bool AngleRhs(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in,
              double theta_e, const T* y, T* dy) {
  const int n = m.num_masses();
  T buf[3 * 64];
  std::vector<T> heap;
  T* theta = buf;
  if (n > 64) {
    heap.resize(3 * n);
    theta = heap.data();
  }
  T* omega = theta + n;
  T* acc = omega + n;
  Unpack(m, theta_e, y, theta, omega);
  const T we = omega[m.encoder_mass];
  if (!(we > T(0.0))) return false;
  Accelerations(m, P, in, theta, omega, acc);
  const T inv = T(1.0) / we;
  for (int i = 0; i < n; ++i) {
    const int qi = m.q_index(i);
    if (qi >= 0) dy[qi] = (omega[i] - T(m.rho(i)) * we) * inv;
    dy[m.omega_index(i)] = acc[i] * inv;
  }
  dy[m.time_index()] = inv;
  return true;
}

}  // namespace flywheel
