// Element laws beyond the linear spring-damper (families "nonlinear_damper" and
// "staged_law"): the torsional damper's nonlinear law and a clutch damper's stiffness
// stages. Both are a law of an existing element, set by code or by the element's
// "law" in a config.
//
// kNonlinearDamper (thesis eq. 4.1, made odd and smooth):
//   T = k1 Δ + c1 Δ̇ + k2 Δ (Δ² + ε²)^(-1/4) + c2 Δ̇ √(Δ̇² + ε_v²)
// with k1, c1 the element's stiffness and damping; for |Δ| ≫ ε the k2 term is
// k2·sgn(Δ)√|Δ| and for |Δ̇| ≫ ε_v the c2 term is c2·sgn(Δ̇)Δ̇². Its tangent stiffness at
// Δ = 0 is k1 + k2/√ε, which modal analysis and the chord matrix use; the c2 term has
// zero slope at Δ̇ = 0, so they use c1. Null: k2 = c2 = 0 (the linear element). The c2
// term dissipates −c2 Δ̇² √(Δ̇² + ε_v²) (the energy balance's extension work).
// kStaged: T = (1 + g)·F(Δ) + kΔ + cΔ̇, F a monotone C¹ cubic Hermite through the
// curve's knots (Δ_j, T_j), continued linearly beyond the end knots; g the curve gain
// (null 0: the curve as given), k an optional parallel linear spring. Modal analysis and
// the chord matrix use (1 + g)·F'(Δ_lin) + k, Δ_lin where F = T_lin (the operating
// torque the curve is linearised at, e.g. full load). Conservative (potential ∫F).
#pragma once

#include <optional>
#include <vector>

#include "ceres/jet.h"
#include "model/extensions/family.h"

namespace flywheel {

enum class ElementLaw { kLinear, kNonlinearDamper, kStaged };

// A monotone torque–deflection curve (Fritsch–Carlson slopes; linear beyond the ends).
struct StageCurve {
  std::vector<double> x, y, d;  // knots [rad], [N m], slopes [N m/rad]
  double linearise_at = 0.0;    // deflection Δ_lin [rad] of the stated linearisation torque
  void Build(std::vector<double> x, std::vector<double> y, double linearise_torque);
  void Eval(double delta, double* value, double* slope) const;
  double Integral(double delta) const;  // ∫_0^Δ F [J]
  double SlopeAtLinearisation() const;
};

struct NonlinearDamperSpec {
  std::optional<double> k1, c1;  // replace the element's stiffness and damping defaults
  double k2 = 0.0;               // [N m rad^-1/2]
  double c2 = 0.0;               // [N m s² rad^-2]
  double eps_angle = 1e-2;       // ε [rad]
  double eps_speed = 1e-1;       // ε_v [rad/s]
};
// Sets element e's law (entries element.<e>.k2, .c2). k1 = 0 makes the element's
// stiffness entry linear with a null at 0 (a log parameter cannot reach 0). Throws
// std::invalid_argument where k1 or c1 lies outside its entry's bounds.
void SetNonlinearDamperLaw(EngineModel* m, int element, const NonlinearDamperSpec& spec);
// The stiffness entry of element e made linear with a null at 0 (used for k1 = 0).
void MakeStiffnessNullable(EngineModel* m, int element);

struct StagedLawSpec {
  std::vector<double> deflection;    // Δ_j [rad], increasing
  std::vector<double> torque;        // T_j [N m], non-decreasing
  double linearise_at_torque = 0.0;  // T_lin [N m]
};
// Sets element e's law (entry element.<e>.curve_gain). Throws std::invalid_argument on
// a curve that is not monotone.
void SetStagedLaw(EngineModel* m, int element, const StagedLawSpec& spec);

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

struct NonlinearDamperFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M>
  static bool Active(const M& m) {
    return Nonlinear(m);
  }
  template <typename T>
  struct Values {
    std::vector<T> k2, c2;  // per element (0 where the law is another)
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R*, V* v) {
    const int ne = static_cast<int>(m.elements.size());
    v->k2.resize(ne);
    v->c2.resize(ne);
    for (int e = 0; e < ne; ++e) {
      v->k2[e] = m.elements[e].k2 >= 0 ? p[m.elements[e].k2] : T(0.0);
      v->c2[e] = m.elements[e].c2 >= 0 ? p[m.elements[e].c2] : T(0.0);
    }
  }
  template <typename M, typename R, typename V, typename T>
  static void ElementTorque(const M& m, int e, const R&, const V& v, const T& d, const T& dd, T* t) {
    using std::sqrt;
    const auto& el = m.elements[e];
    if (el.law != ElementLaw::kNonlinearDamper) return;
    const T e2(el.eps_angle * el.eps_angle), v2(el.eps_speed * el.eps_speed);
    *t += T(v.k2[e]) * d / sqrt(sqrt(d * d + e2)) + T(v.c2[e]) * dd * sqrt(dd * dd + v2);
  }
  template <typename M>
  static double ElementTangent(const M& m, int e, const double* p) {
    const auto& el = m.elements[e];
    return (el.law == ElementLaw::kNonlinearDamper && el.k2 >= 0) ? p[el.k2] / std::sqrt(el.eps_angle) : 0.0;
  }
  template <typename M>
  static double ElementPotential(const M& m, int e, const double* p, double d) {
    const auto& el = m.elements[e];
    if (el.law != ElementLaw::kNonlinearDamper) return 0.0;
    const double e2 = el.eps_angle * el.eps_angle, k2 = el.k2 >= 0 ? p[el.k2] : 0.0;
    // ∫ k2 Δ (Δ² + ε²)^(-1/4) dΔ = (2/3) k2 [(Δ² + ε²)^(3/4) − ε^(3/2)]
    return (2.0 / 3.0) * k2 * (std::pow(d * d + e2, 0.75) - std::pow(e2, 0.75));
  }
  template <typename M, typename R, typename V, typename I>
  static double Power(const M& m, const R&, const V& v, const I&, const double*, const double* omega) {
    double pw = 0.0;
    for (size_t e = 0; e < m.elements.size(); ++e) {
      const auto& el = m.elements[e];
      if (el.law != ElementLaw::kNonlinearDamper) continue;
      // The element torque acts −a T on `from` and +b T on `to`: power −T Δ̇.
      const double dd = el.a() * omega[el.from] - el.b() * omega[el.to];
      pw -= v.c2[e] * dd * std::sqrt(dd * dd + el.eps_speed * el.eps_speed) * dd;
    }
    return pw;
  }
  template <typename M>
  static bool Nonlinear(const M& m) {
    for (const auto& el : m.elements)
      if (el.law == ElementLaw::kNonlinearDamper) return true;
    return false;
  }
};

struct StagedLawFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M>
  static bool Active(const M& m) {
    return Nonlinear(m);
  }
  template <typename T>
  struct Values {
    std::vector<T> gain;  // per element (0 where the law is another)
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R*, V* v) {
    const int ne = static_cast<int>(m.elements.size());
    v->gain.resize(ne);
    for (int e = 0; e < ne; ++e) v->gain[e] = m.elements[e].curve_gain >= 0 ? p[m.elements[e].curve_gain] : T(0.0);
  }
  template <typename M, typename R, typename V, typename T>
  static void ElementTorque(const M& m, int e, const R&, const V& v, const T& d, const T&, T* t) {
    const auto& el = m.elements[e];
    if (el.law != ElementLaw::kStaged) return;
    *t += (T(1.0) + T(v.gain[e])) * detail::CurveValue(m.curves[el.curve], d);
  }
  template <typename M>
  static double ElementTangent(const M& m, int e, const double* p) {
    const auto& el = m.elements[e];
    if (el.law != ElementLaw::kStaged) return 0.0;
    return (1.0 + (el.curve_gain >= 0 ? p[el.curve_gain] : 0.0)) * m.curves[el.curve].SlopeAtLinearisation();
  }
  template <typename M>
  static double ElementPotential(const M& m, int e, const double* p, double d) {
    const auto& el = m.elements[e];
    if (el.law != ElementLaw::kStaged) return 0.0;
    return (1.0 + (el.curve_gain >= 0 ? p[el.curve_gain] : 0.0)) * m.curves[el.curve].Integral(d);
  }
  template <typename M>
  static bool Nonlinear(const M& m) {
    for (const auto& el : m.elements)
      if (el.law == ElementLaw::kStaged) return true;
    return false;
  }
};

}  // namespace flywheel
