// Auxiliary torque at an order of the crank angle (family "aux_torque"; thesis 5.2:
// camshaft, accessories) on any mass:
//   T = a cos(n θ) + b sin(n θ),  θ the true crank angle (θ_mass/ρ − sensor offset)
// a and b are linear registry parameters [N m] with null 0, so the effect can be
// differentiated where it vanishes (amplitude and phase could not).
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "model/extensions/family.h"

namespace flywheel {

struct AuxTorqueSpec {
  std::string name;
  int mass = -1;
  double order = 1.0;          // n > 0, a multiple of 0.5 (the cycle is 720°)
  double cos_amplitude = 0.0;  // a [N m]
  double sin_amplitude = 0.0;  // b [N m]
};
// Adds entries aux.<name>.cos and aux.<name>.sin; returns the torque's index.
int AddAuxTorque(EngineModel* m, const AuxTorqueSpec& spec);

struct AuxTorque {
  std::string name;
  int mass = -1;
  double order = 0.0;
  int cos_amp = -1;
  int sin_amp = -1;
};

struct AuxTorqueFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M>
  static bool Active(const M& m) {
    return !FamilyData<AuxTorqueFamily>(m).torques.empty();
  }
  struct Data {
    std::vector<AuxTorque> torques;
  };
  template <typename T>
  struct Values {
    std::vector<T> a, b;
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R*, V* v) {
    const auto& d = FamilyData<AuxTorqueFamily>(m).torques;
    v->a.resize(d.size());
    v->b.resize(d.size());
    for (size_t k = 0; k < d.size(); ++k) {
      v->a[k] = p[d[k].cos_amp];
      v->b[k] = p[d[k].sin_amp];
    }
  }
  template <typename M, typename R, typename V, typename T>
  static void Torques(const M& m, const R& P, const V& v, const T* theta, const T*, T* tau) {
    const auto& d = FamilyData<AuxTorqueFamily>(m).torques;
    for (size_t k = 0; k < d.size(); ++k) tau[d[k].mass] += Torque(m, P, v, k, theta);
  }
  template <typename M, typename R, typename V, typename I>
  static double Power(const M& m, const R& P, const V& v, const I&, const double* theta, const double* omega) {
    const auto& d = FamilyData<AuxTorqueFamily>(m).torques;
    double pw = 0.0;
    for (size_t k = 0; k < d.size(); ++k) pw += Torque(m, P, v, k, theta) * omega[d[k].mass];
    return pw;
  }
  template <typename M, typename R, typename V, typename T>
  static T Torque(const M& m, const R& P, const V& v, size_t k, const T* theta) {
    using std::cos;
    using std::sin;
    const AuxTorque& ax = FamilyData<AuxTorqueFamily>(m).torques[k];
    const T th = theta[ax.mass] / T(m.rho(ax.mass)) - P.angle_offset;
    return v.a[k] * cos(T(ax.order) * th) + v.b[k] * sin(T(ax.order) * th);
  }
};

}  // namespace flywheel
