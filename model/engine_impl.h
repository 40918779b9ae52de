// Template implementations for model/engine.h. Not to be included directly.
#pragma once

#include <cmath>

namespace flywheel {

template <typename T>
Resolved<T> Resolve(const EngineModel& m, const T* p, const OperatingInputs& in) {
  Resolved<T> P;
  const int n = m.num_masses();
  P.J.resize(n);
  P.c_abs.resize(n);
  for (int i = 0; i < n; ++i) {
    P.J[i] = p[m.masses[i].inertia];
    P.c_abs[i] = p[m.masses[i].absolute_damping];
  }
  const int ne = static_cast<int>(m.elements.size());
  P.k.resize(ne);
  P.c.resize(ne);
  for (int e = 0; e < ne; ++e) {
    P.k[e] = p[m.elements[e].stiffness];
    P.c[e] = p[m.elements[e].damping];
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
  P.load = T(in.load_torque);
  P.friction_scale = T(in.friction_scale);
  return P;
}

template <typename T>
void Accelerations(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in,
                   const T* theta, const T* omega, T* domega, T* j_diag,
                   T* element_torque) {
  const int n = m.num_masses();
  // τ and J(θ) accumulate in place: domega holds τ until the final division.
  T* tau = domega;
  T jd_local[64];
  T* jd = j_diag ? j_diag : (n <= 64 ? jd_local : nullptr);
  std::vector<T> jd_heap;
  if (!jd) {
    jd_heap.resize(n);
    jd = jd_heap.data();
  }
  for (int i = 0; i < n; ++i) {
    tau[i] = -P.friction_scale * P.c_abs[i] * omega[i];
    jd[i] = P.J[i];
  }
  tau[m.load_mass] -= P.load;
  // Elements: Δ = θ_from − g θ_to, T = kΔ + cΔ̇; −T on from, +g T on to.
  const int ne = static_cast<int>(m.elements.size());
  for (int e = 0; e < ne; ++e) {
    const Element& el = m.elements[e];
    const T g(el.ratio);
    const T d = theta[el.from] - g * theta[el.to];
    const T dd = omega[el.from] - g * omega[el.to];
    const T te = P.k[e] * d + P.c[e] * dd;
    tau[el.from] -= te;
    tau[el.to] += g * te;
    if (element_torque) element_torque[e] = te;
  }
  // Cylinders: gas torque and crank-slider mass torque, varying inertia.
  const int nc = static_cast<int>(m.cylinders.size());
  if (nc > 0) {
    const T mbr2 = P.m_b * P.r * P.r;
    for (int c = 0; c < nc; ++c) {
      const Cylinder& cy = m.cylinders[c];
      const int i = cy.mass;
      const T phi = theta[i] - T(cy.phase);
      const auto kin = SliderKinematics::Eval(phi, P.r, P.l);
      const PeriodicHermite& tr = in.pressure->traces[in.pressure->trace_of_cylinder[c]];
      const T pref = tr(phi - P.p_shift - P.d_c[c]);
      const T pg = P.p_scale * (T(1.0) + P.g_c[c]) * pref + P.p_offset + P.o_c[c] -
                   T(in.pressure->crankcase_pressure);
      tau[i] += P.area * kin.ds * pg - P.m_a * kin.ds * kin.d2s * omega[i] * omega[i];
      jd[i] += mbr2 + P.m_a * kin.ds * kin.ds;
    }
  }
  for (int i = 0; i < n; ++i) domega[i] = tau[i] / jd[i];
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
  using std::isfinite;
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
