// Crank-slider kinematics (model stage).
//
// Piston displacement from TDC for an in-line crank-slider (no pin offset),
// crank radius r, connecting-rod length l, lambda = r / l < 1:
//   s(θ)   = r (1 − cos θ) + l (1 − √(1 − λ² sin² θ))
//   s'(θ)  = r sin θ [1 + λ cos θ / √(1 − λ² sin² θ)]
//   s''(θ) = r cos θ + r λ [cos 2θ (1 − λ² sin² θ) + λ² sin² θ cos² θ] / (1 − λ² sin² θ)^{3/2}
// θ in rad (0 at the cylinder's TDC), lengths in m, s' in m/rad, s'' in m/rad².
// Templated on the scalar so the same code serves double and ceres::Jet.
#pragma once

#include <cmath>

namespace flywheel {

struct SliderKinematics {
  template <typename T>
  struct Value {
    T s, ds, d2s;
  };

  template <typename T>
  static Value<T> Eval(const T& theta, const T& r, const T& l) {
    using std::cos;
    using std::sin;
    return FromSinCos(sin(theta), cos(theta), r, l);
  }

  // The same from sin θ and cos θ.
  template <typename T>
  static Value<T> FromSinCos(const T& sn, const T& cs, const T& r, const T& l) {
    using std::sqrt;
    const T lam = r / l;
    const T w = T(1.0) - lam * lam * sn * sn;  // > 0 because λ < 1
    const T rw = sqrt(w);
    Value<T> v;
    v.s = r * (T(1.0) - cs) + l * (T(1.0) - rw);
    v.ds = r * sn * (T(1.0) + lam * cs / rw);
    const T c2 = cs * cs - sn * sn;
    v.d2s = r * cs + r * lam * (c2 * w + lam * lam * sn * sn * cs * cs) / (w * rw);
    return v;
  }
};

// Statically equivalent two-point-mass split of a connecting rod of mass m_rod whose
// centre of gravity lies a fraction `a` of its length from the big end:
//   m_A (reciprocating, at the piston pin) = m_piston + a·m_rod
//   m_B (rotating, at the crank pin)       = (1 − a)·m_rod
struct StaticMassSplit {
  double m_a;
  double m_b;
};
inline StaticMassSplit SplitRodMass(double m_piston, double m_rod, double a) {
  return {m_piston + a * m_rod, (1.0 - a) * m_rod};
}

}  // namespace flywheel
