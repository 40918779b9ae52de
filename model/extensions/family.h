// Effect families (model stage): what every file in model/extensions/ provides.
//
// A family is one physical effect the simple model can be extended by (a damper law,
// an auxiliary torque, friction beyond viscous, ...). Its file holds
//   - its spec struct and a builder code can call (AddAuxTorque(EngineModel*, spec), ...),
//     which adds its registry entries (name, unit, bounds, scale, parametrisation,
//     null or null limit, one line of doc);
//   - a family struct (derived from FamilyBase) whose static templated hooks are the
//     family's part of each stage of the right-hand side, of the linearisation and of
//     the energy balance. A hook a family does not define is FamilyBase's no-op.
// The families are listed once, in model/extensions/catalogue.h (`Families`): Torques,
// Resolve, MeanInertias, Linearise and the energy bookkeeping call every family's hook
// for their stage in that order (static dispatch, templated on the scalar: the same code
// serves double and ceres::Jet). Catalogue() lists every family's FamilyInfo.
//
// Hook arguments: M the EngineModel, R the Resolved<T> values, V the family's own
// Values<T> (resolved once per evaluation point), T the scalar (double or Jet).
#pragma once

#include <functional>
#include <string>
#include <tuple>
#include <vector>

#include "model/kinematics.h"
#include "model/parameters.h"

namespace flywheel {

class EngineModel;

// One catalogue entry.
struct FamilyInfo {
  std::string name;                    // catalogue key (the config's extension type where it has one)
  std::string config;                  // how a config switches it on
  std::string applies_to;              // what it attaches to: "any element", "the load mass", ...
  std::string parameters;              // the registry entries it adds
  std::string null;                    // the null value, or the null limit
  bool differentiable_at_null = true;  // false where the null is a limit (k → ∞)
  std::string doc;                     // one line
  // Adds one instance at its null to a built model, on `target` (a mass, element or
  // cylinder number as `applies_to` says; empty: the family's default target), and
  // finalises the model again. Returns the registry indices of the parameters it adds
  // (for a null limit: the parameter that reaches it). Throws std::invalid_argument
  // where the target does not exist or the family is not applicable.
  std::function<std::vector<int>(EngineModel*, const std::string& target)> add_at_null;
  // Whether the model has the family (false for the structural family: always there).
  std::function<bool(const EngineModel&)> present;
};

// Registry entries (the conventions every family uses).
// A positive quantity without a zero null: log-parametrised, bounds [v/1000, 1000 v].
ParameterInfo LogEntry(const std::string& name, const std::string& unit, double v, const std::string& doc);
// A quantity whose null is 0: linear with a scale; a large default widens [lo, hi] to 10 v.
ParameterInfo LinearEntry(const std::string& name, const std::string& unit, double v, double lo, double hi,
                          double scale, const std::string& doc);

// A cylinder's state at one evaluation, shared by every family's cylinder hook.
template <typename T>
struct CylinderState {
  int mass;                        // the throw's mass
  T phi;                           // its own angle (0 at its firing TDC)
  SliderKinematics::Value<T> kin;  // s, s', s''
  T pg;                            // gas pressure p_g [Pa]
  T omega;                         // the throw's speed ω
  T w2;                            // ω²
};

// No-op hooks (a family overrides the ones it needs by defining a static of the same name).
struct FamilyBase {
  struct Data {};  // the family's structure, held in EngineModel
  template <typename T>
  struct Values {};  // its resolved parameters, held in Resolved<T>
  // Reads the family's parameters from p (may set the common inputs in *P).
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M&, const T*, R*, V*) {}
  // Torques on masses from their speed (after viscous absolute damping, before the load).
  template <typename M, typename R, typename V, typename T>
  static void MassTorques(const M&, const R&, const V&, const T*, T*) {}
  // Added to element e's torque T(Δ, Δ̇) (after kΔ + cΔ̇). T may differ from V's scalar.
  template <typename M, typename R, typename V, typename T>
  static void ElementTorque(const M&, int, const R&, const V&, const T&, const T&, T*) {}
  // Added to element e's stiffness in the mean-inertia linear model (modal, chord).
  template <typename M>
  static double ElementTangent(const M&, int, const double*) {
    return 0.0;
  }
  // Added to element e's potential energy at deflection d [J].
  template <typename M>
  static double ElementPotential(const M&, int, const double*, double) {
    return 0.0;
  }
  // Torques from angles and speeds (after the elements).
  template <typename M, typename R, typename V, typename T>
  static void Torques(const M&, const R&, const V&, const T*, const T*, T*) {}
  // Per cylinder c, after its gas and crank-slider mass torque: torque and inertia.
  template <typename M, typename R, typename V, typename T>
  static void CylinderTorque(const M&, int, const R&, const V&, const CylinderState<T>&, T*, T*) {}
  // Added to each throw's cycle-mean inertia in the linear model [kg m²].
  template <typename M>
  static double MeanCylinderInertia(const M&, const double*, double, double) {
    return 0.0;
  }
  // The power [W] the family's torques put into the masses at (θ, ω) (energy balance);
  // 0 for conservative families (their work over a periodic orbit vanishes).
  template <typename M, typename R, typename V, typename I>
  static double Power(const M&, const R&, const V&, const I&, const double*, const double*) {
    return 0.0;
  }
  // Whether the family makes the model nonlinear in (θ, ω) (the periodic solver then
  // rebuilds its chord matrix from orbit-averaged tangents).
  template <typename M>
  static bool Nonlinear(const M&) {
    return false;
  }
  // Whether the model has terms of the family in the stages of Torques (MassTorques,
  // ElementTorque, Torques, CylinderTorque). A family with any of those hooks must say
  // when it is there: Torques skips every family's stage hooks where none is active
  // (the simple model's right-hand side then costs what it did before families).
  template <typename M>
  static bool Active(const M&) {
    return false;
  }
};

// The family list and its index arithmetic.
template <typename... F>
struct FamilyList {
  using DataTuple = std::tuple<typename F::Data...>;
  template <typename T>
  using ValuesTuple = std::tuple<typename F::template Values<T>...>;
};

template <typename F, typename List>
struct FamilyIndex;
template <typename F, typename... Rest>
struct FamilyIndex<F, FamilyList<F, Rest...>> {
  static constexpr size_t value = 0;
};
template <typename F, typename G, typename... Rest>
struct FamilyIndex<F, FamilyList<G, Rest...>> {
  static constexpr size_t value = 1 + FamilyIndex<F, FamilyList<Rest...>>::value;
};

// Calls fn.template operator()<F>() for every family F of the list, in order.
template <typename... F, typename Fn>
inline void ForEachFamily(FamilyList<F...>, Fn&& fn) {
  (fn.template operator()<F>(), ...);
}

// A family's structure in a model (defined in catalogue.h, after the list).
template <typename F, typename M>
const typename F::Data& FamilyData(const M& m);
template <typename F, typename M>
typename F::Data& MutableFamilyData(M* m);

}  // namespace flywheel
