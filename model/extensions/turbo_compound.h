// Turbo-compound (family "turbo_compound"; thesis ch. 6): the constant torque T_tc the
// power turbine returns to the crankshaft through its gear train, on one mass. Null 0.
#pragma once

#include <vector>

#include "model/extensions/family.h"

namespace flywheel {

struct TurboCompoundSpec {
  int mass = -1;
  double torque = 0.0;  // T_tc [N m]
};
// Adds entry turbo_compound.torque. Throws std::invalid_argument where the model has one.
void AddTurboCompound(EngineModel* m, const TurboCompoundSpec& spec);

struct TurboCompoundFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M>
  static bool Active(const M& m) {
    return FamilyData<TurboCompoundFamily>(m).torque >= 0;
  }
  struct Data {
    int mass = -1;
    int torque = -1;  // registry index of T_tc, −1 without the family
  };
  template <typename T>
  struct Values {
    T torque;
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R*, V* v) {
    const int i = FamilyData<TurboCompoundFamily>(m).torque;
    v->torque = i >= 0 ? p[i] : T(0.0);
  }
  template <typename M, typename R, typename V, typename T>
  static void Torques(const M& m, const R&, const V& v, const T*, const T*, T* tau) {
    const Data& d = FamilyData<TurboCompoundFamily>(m);
    if (d.torque >= 0) tau[d.mass] += v.torque;
  }
  template <typename M, typename R, typename V, typename I>
  static double Power(const M& m, const R&, const V& v, const I&, const double*, const double* omega) {
    const Data& d = FamilyData<TurboCompoundFamily>(m);
    return d.torque >= 0 ? v.torque * omega[d.mass] : 0.0;
  }
};

}  // namespace flywheel
