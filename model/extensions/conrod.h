// Dynamically equivalent connecting rod (family "conrod_dynamic"; thesis 4.2, A.1;
// derived from the rod's kinetic energy, see README): with rod mass m, centre of gravity
// a fraction a of l from the big end and moment of inertia J_rod about it, the
// crank-slider's inertia about the crank axis is
//   I(φ) = m_A s'² + m_B r² + ΔJ β'(φ)²,   ΔJ = J_rod − m a (1 − a) l²,
// β the rod's angle (sin β = λ sin φ), β' = λ cos φ / √(1 − λ² sin² φ); so each throw gets
//   J(θ) += ΔJ β'²  and  τ −= ΔJ β' β'' ω².
// m_A = m_piston + a m and m_B = (1 − a) m are the statically equivalent masses; ΔJ = 0 is
// that model exactly (the null). Conservative: the term is part of the kinetic energy.
#pragma once

#include <cmath>

#include "model/extensions/family.h"

namespace flywheel {

struct ConrodSpec {
  double inertia_excess = 0.0;  // ΔJ [kg m²]
};
// ΔJ of a rod of mass m [kg], CG fraction a from the big end, inertia J_rod about its CG
// [kg m²] and length l [m].
inline double ConrodInertiaExcess(double rod_mass, double cog_fraction, double rod_inertia, double length) {
  return rod_inertia - rod_mass * cog_fraction * (1.0 - cog_fraction) * length * length;
}
// Adds the rod's ΔJ (entry conrod.inertia_excess). Throws std::invalid_argument without
// cylinders or where the model has it already.
void AddDynamicConrod(EngineModel* m, const ConrodSpec& spec);

struct ConrodFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M>
  static bool Active(const M& m) {
    return FamilyData<ConrodFamily>(m).inertia_excess >= 0;
  }
  struct Data {
    int inertia_excess = -1;  // registry index of ΔJ, −1 without the family
  };
  template <typename T>
  struct Values {
    T dj;
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R*, V* v) {
    const int i = FamilyData<ConrodFamily>(m).inertia_excess;
    v->dj = i >= 0 ? p[i] : T(0.0);
  }
  template <typename M, typename R, typename V, typename T>
  static void CylinderTorque(const M& m, int, const R& P, const V& v, const CylinderState<T>& cs, T* tau, T* jd) {
    using std::cos;
    using std::sin;
    using std::sqrt;
    if (FamilyData<ConrodFamily>(m).inertia_excess < 0) return;
    const T lam = P.r / P.l;
    const T sn = sin(cs.phi), cn = cos(cs.phi);
    const T w = T(1.0) - lam * lam * sn * sn;
    const T rw = sqrt(w);
    const T b1 = lam * cn / rw;                               // β'
    const T b2 = lam * sn * (lam * lam - T(1.0)) / (w * rw);  // β''
    jd[cs.mass] += v.dj * b1 * b1;
    tau[cs.mass] -= v.dj * b1 * b2 * cs.w2;
  }
  // ΔJ times the cycle mean of β'² (trapezoidal rule on 360 points).
  template <typename M>
  static double MeanCylinderInertia(const M& m, const double* p, double r, double l) {
    const int i = FamilyData<ConrodFamily>(m).inertia_excess;
    if (i < 0) return 0.0;
    const int ns = 360;
    const double lam = r / l;
    double mean_b2 = 0.0;
    for (int k = 0; k < ns; ++k) {
      const double phi = 2.0 * M_PI * k / ns;
      mean_b2 += lam * lam * std::cos(phi) * std::cos(phi) / (1.0 - lam * lam * std::sin(phi) * std::sin(phi));
    }
    mean_b2 /= ns;
    return p[i] * mean_b2;
  }
};

}  // namespace flywheel
