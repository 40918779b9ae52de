// Template implementations for model/engine.h. Not to be included directly.
#pragma once

#include <cmath>

namespace flywheel {

template <typename T, typename S>
T ElementTorque(const EngineModel& m, const Resolved<S>& P, int e, const T& d, const T& dd) {
  T t = T(P.k[e]) * d + T(P.c[e]) * dd;
  if (P.ext_active)
    ForEachFamily(Families{}, [&]<typename F>() { F::ElementTorque(m, e, P, FamilyValues<F, S>(P.ext), d, dd, &t); });
  return t;
}

// Gas pressure of cylinder c at its own angle φ (trace tr chosen by the caller):
// p_g = s·(1 + g_c)·p_ref(φ − δ − δ_c) + o + o_c − p_crankcase.
template <typename T>
T GasPressure(const Resolved<T>& P, const PressureSet& ps, const PeriodicHermite& tr, int c, const T& phi,
              int* hint = nullptr) {
  const T pref = tr(phi - P.p_shift - P.d_c[c], hint);
  return P.p_scale * (T(1.0) + P.g_c[c]) * pref + P.p_offset + P.o_c[c] - T(ps.crankcase_pressure);
}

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
    P.dpsi_cos.resize(nc);
    P.dpsi_sin.resize(nc);
    for (int c = 0; c < nc; ++c) {
      const double d = m.cylinders[c].phase - m.cylinders[0].phase;
      P.dpsi_cos[c] = std::cos(d);
      P.dpsi_sin[c] = std::sin(d);
    }
  } else {
    P.r = P.l = P.area = P.m_a = P.m_b = T(0.0);
    P.p_scale = T(1.0);
    P.p_offset = P.p_shift = T(0.0);
  }
  P.angle_offset = T(0.0);
  P.load = T(in.load_torque);
  P.friction_scale = T(in.friction_scale);
  // The families' values (and the common inputs they set: angle_offset, g_c, o_c, d_c).
  ForEachFamily(Families{}, [&]<typename F>() {
    F::Resolve(m, p, &P, &std::get<FamilyIndex<F, Families>::value>(P.ext));
    P.ext_active = P.ext_active || F::Active(m);
  });
  return P;
}

// The stages of the right-hand side: masses (viscous absolute damping, then the
// families' speed-dependent torques), the load, the elements (kΔ + cΔ̇ and the
// families' element terms), the families' free torques, then per cylinder the gas and
// crank-slider mass torque and the families' cylinder terms.
template <typename T>
void Torques(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, const T* theta, const T* omega,
             T* tau, T* jd, T* element_torque) {
  const int n = m.num_masses();
  for (int i = 0; i < n; ++i) {
    tau[i] = -P.friction_scale * P.c_abs[i] * omega[i];
    jd[i] = P.J[i];
  }
  const bool ext = P.ext_active;
  if (ext)
    ForEachFamily(Families{}, [&]<typename F>() { F::MassTorques(m, P, FamilyValues<F, T>(P.ext), omega, tau); });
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
    const T te = ElementTorque(m, P, e, d, dd);
    tau[el.from] -= T(a) * te;
    tau[el.to] += T(b) * te;
    if (element_torque) element_torque[e] = te;
  }
  if (ext)
    ForEachFamily(Families{}, [&]<typename F>() { F::Torques(m, P, FamilyValues<F, T>(P.ext), theta, omega, tau); });
  // Cylinders: gas torque, crank-slider mass torque, varying inertia, then the families'.
  const int nc = static_cast<int>(m.cylinders.size());
  if (nc > 0) {
    using std::cos;
    using std::sin;
    const T mbr2 = P.m_b * P.r * P.r;
    const int i0 = m.cylinders[0].mass;
    T s0(0.0), c0(0.0);  // sin, cos of cylinder 0's angle
    for (int c = 0; c < nc; ++c) {
      const Cylinder& cy = m.cylinders[c];
      CylinderState<T> cs;
      const int i = cs.mass = cy.mass;
      cs.phi = theta[i] - T(cy.phase) - P.angle_offset;
      // φ_c = φ_0 − (ψ_c − ψ_0) + (θ_i − θ_i0): one sin/cos for all throws where the twist
      // θ_i − θ_i0 is small (the series' remainder δ⁹/9! is below 3e-24 at 0.01 rad).
      const T dl = theta[i] - theta[i0];
      const double adl = std::abs(ScalarPart(dl));
      T sn, cn;
      if (c == 0 || !P.shared_trig || !(adl < 1e-2)) {
        sn = sin(cs.phi);
        cn = cos(cs.phi);
        if (c == 0) {
          s0 = sn;
          c0 = cn;
        }
      } else {
        const T d2 = dl * dl;
        const T sd = dl * (T(1.0) - d2 / T(6.0) * (T(1.0) - d2 / T(20.0) * (T(1.0) - d2 / T(42.0))));
        const T cd = T(1.0) - d2 / T(2.0) * (T(1.0) - d2 / T(12.0) * (T(1.0) - d2 / T(30.0) * (T(1.0) - d2 / T(56.0))));
        const double cp = P.dpsi_cos[c], sp = P.dpsi_sin[c];
        const T sa = s0 * T(cp) - c0 * T(sp), ca = c0 * T(cp) + s0 * T(sp);
        sn = sa * cd + ca * sd;
        cn = ca * cd - sa * sd;
      }
      cs.kin = SliderKinematics::FromSinCos(sn, cn, P.r, P.l);
      const PeriodicHermite& tr = in.pressure->Trace(c, ScalarPart(theta[i]) / m.rho(i), cy.phase);
      cs.pg = GasPressure(P, *in.pressure, tr, c, cs.phi, in.pressure_hint ? in.pressure_hint + c : nullptr);
      cs.omega = omega[i];
      cs.w2 = omega[i] * omega[i];
      tau[i] += P.area * cs.kin.ds * cs.pg - P.m_a * cs.kin.ds * cs.kin.d2s * cs.w2;
      jd[i] += mbr2 + P.m_a * cs.kin.ds * cs.kin.ds;
      if (ext)
        ForEachFamily(Families{},
                      [&]<typename F>() { F::CylinderTorque(m, c, P, FamilyValues<F, T>(P.ext), cs, tau, jd); });
    }
  }
}

template <typename T>
void Accelerations(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, const T* theta,
                   const T* omega, T* domega, T* j_diag, T* element_torque) {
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
bool AngleRhs(const EngineModel& m, const Resolved<T>& P, const OperatingInputs& in, double theta_e, const T* y,
              T* dy) {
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
