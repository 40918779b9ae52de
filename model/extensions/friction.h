// Friction beyond viscous absolute damping (family "friction"; all null 0). Distributed
// over the masses in proportion to their absolute-damping weights w_i (Σ w = 1):
//   T_i = −w_i (T_c tanh(ω_i/ω_s) + c_q ω_i |ω_i|)
// and per cylinder a piston-ring force F = F_0 + μ_p A_p p_g opposing the piston:
//   T = −F · |s'|_ε · tanh(ω/ω_s),  |x|_ε = √(x² + ε²) − ε, ε = 1e-4 m/rad, ω_s = 1 rad/s.
// Dissipative: its power Σ T ω enters the energy balance as extension work.
#pragma once

#include <cmath>
#include <vector>

#include "model/extensions/family.h"

namespace flywheel {

struct FrictionSpec {
  double coulomb = 0.0;          // T_c [N m]
  double quadratic = 0.0;        // c_q [N m s²/rad²]
  double piston_force = 0.0;     // F_0 [N] (engines with cylinders)
  double piston_pressure = 0.0;  // μ_p [-] (engines with cylinders)
};
// Adds entries friction.coulomb, .quadratic and, with cylinders, .piston_force,
// .piston_pressure. Throws std::invalid_argument where the model has them.
void AddFriction(EngineModel* m, const FrictionSpec& spec);

struct FrictionFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M>
  static bool Active(const M& m) {
    const Data& d = FamilyData<FrictionFamily>(m);
    return d.nonviscous() || d.ring();
  }
  struct Data {
    int coulomb = -1, quadratic = -1, piston_force = -1, piston_pressure = -1;  // registry indices
    bool nonviscous() const { return coulomb >= 0 || quadratic >= 0; }
    bool ring() const { return piston_force >= 0 || piston_pressure >= 0; }
  };
  template <typename T>
  struct Values {
    std::vector<T> w;  // distribution weights (Σ = 1)
    T coulomb, quadratic, piston_force, piston_pressure;
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R* P, V* v) {
    const Data& d = FamilyData<FrictionFamily>(m);
    const int n = m.num_masses();
    v->w.resize(n);
    T wsum(0.0);
    for (int i = 0; i < n; ++i) wsum += P->c_abs[i];
    // The absolute-damping distribution (structure: use the values).
    for (int i = 0; i < n; ++i) v->w[i] = (wsum > T(0.0)) ? P->c_abs[i] / wsum : T(0.0);
    v->coulomb = d.coulomb >= 0 ? p[d.coulomb] : T(0.0);
    v->quadratic = d.quadratic >= 0 ? p[d.quadratic] : T(0.0);
    v->piston_force = d.piston_force >= 0 ? p[d.piston_force] : T(0.0);
    v->piston_pressure = d.piston_pressure >= 0 ? p[d.piston_pressure] : T(0.0);
  }
  template <typename M, typename R, typename V, typename T>
  static void MassTorques(const M& m, const R&, const V& v, const T* omega, T* tau) {
    using std::abs;
    using std::tanh;
    if (!FamilyData<FrictionFamily>(m).nonviscous()) return;
    for (int i = 0; i < m.num_masses(); ++i)
      tau[i] -= v.w[i] * (v.coulomb * tanh(omega[i]) + v.quadratic * omega[i] * abs(omega[i]));
  }
  template <typename M, typename R, typename V, typename T>
  static void CylinderTorque(const M& m, int, const R& P, const V& v, const CylinderState<T>& cs, T* tau, T*) {
    using std::tanh;
    if (!FamilyData<FrictionFamily>(m).ring()) return;
    tau[cs.mass] -= RingForce(P, v, cs) * RingLever(cs) * tanh(cs.omega);
  }
  // −Σ_i w_i (T_c tanh ω_i + c_q ω_i|ω_i|) ω_i − Σ_c F_c |s'|_ε tanh(ω) ω.
  template <typename M, typename R, typename V, typename I>
  static double Power(const M& m, const R& P, const V& v, const I& in, const double* theta, const double* omega) {
    const Data& d = FamilyData<FrictionFamily>(m);
    double pw = 0.0;
    if (d.nonviscous())
      for (int i = 0; i < m.num_masses(); ++i)
        pw -= v.w[i] * (v.coulomb * std::tanh(omega[i]) + v.quadratic * omega[i] * std::abs(omega[i])) * omega[i];
    if (d.ring() && !m.cylinders.empty()) {
      for (size_t c = 0; c < m.cylinders.size(); ++c) {
        const auto& cy = m.cylinders[c];
        CylinderState<double> cs;
        cs.mass = cy.mass;
        cs.phi = theta[cy.mass] - cy.phase - P.angle_offset;
        cs.kin = SliderKinematics::Eval(cs.phi, P.r, P.l);
        const auto& tr = in.pressure->Trace(c, theta[cy.mass] / m.rho(cy.mass), cy.phase);
        cs.pg = GasPressure(P, *in.pressure, tr, static_cast<int>(c), cs.phi);
        pw -= RingForce(P, v, cs) * RingLever(cs) * std::tanh(omega[cy.mass]) * omega[cy.mass];
      }
    }
    return pw;
  }
  template <typename R, typename V, typename T>
  static T RingForce(const R& P, const V& v, const CylinderState<T>& cs) {
    return v.piston_force + v.piston_pressure * P.area * cs.pg;
  }
  template <typename T>
  static T RingLever(const CylinderState<T>& cs) {
    using std::sqrt;
    const T eps(1e-4);
    return sqrt(cs.kin.ds * cs.kin.ds + eps * eps) - eps;
  }
};

}  // namespace flywheel
