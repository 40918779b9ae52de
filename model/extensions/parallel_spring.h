// Parallel spring (family "parallel_spring"): a constant-stiffness spring k_p in
// parallel with any element, T += k_p Δ (Δ the element's deflection in its frame).
// Linear with null 0, so, unlike the element's own log-parametrised stiffness, it can
// be freed where it vanishes and may turn negative (a softer element than configured).
// Conservative (potential ½ k_p Δ²); modal analysis and the chord matrix add k_p to the
// element's stiffness. Built from code only (no config key): the worked example of
// adding a family (README, "Layout").
#pragma once

#include <vector>

#include "model/extensions/family.h"

namespace flywheel {

struct ParallelSpringSpec {
  int element = -1;
  double stiffness = 0.0;  // k_p [N m/rad]
};
// Adds entry element.<e>.parallel_stiffness; returns its registry index.
int AddParallelSpring(EngineModel* m, const ParallelSpringSpec& spec);

struct ParallelSpringFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M>
  static bool Active(const M& m) {
    return !FamilyData<ParallelSpringFamily>(m).element.empty();
  }
  struct Data {
    std::vector<int> element, stiffness;  // per spring: element index, registry index
  };
  template <typename T>
  struct Values {
    std::vector<T> k;
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R*, V* v) {
    const Data& d = FamilyData<ParallelSpringFamily>(m);
    v->k.resize(d.stiffness.size());
    for (size_t s = 0; s < d.stiffness.size(); ++s) v->k[s] = p[d.stiffness[s]];
  }
  template <typename M, typename R, typename V, typename T>
  static void ElementTorque(const M& m, int e, const R&, const V& v, const T& d, const T&, T* t) {
    const Data& data = FamilyData<ParallelSpringFamily>(m);
    for (size_t s = 0; s < data.element.size(); ++s)
      if (data.element[s] == e) *t += T(v.k[s]) * d;
  }
  template <typename M>
  static double ElementTangent(const M& m, int e, const double* p) {
    const Data& data = FamilyData<ParallelSpringFamily>(m);
    double k = 0.0;
    for (size_t s = 0; s < data.element.size(); ++s)
      if (data.element[s] == e) k += p[data.stiffness[s]];
    return k;
  }
  template <typename M>
  static double ElementPotential(const M& m, int e, const double* p, double d) {
    return 0.5 * ElementTangent(m, e, p) * d * d;
  }
};

}  // namespace flywheel
