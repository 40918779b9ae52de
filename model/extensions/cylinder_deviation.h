// Cylinder-to-cylinder differences (family "cylinder_deviation"): each cylinder's gas
// pressure is
//   p_g = s·(1 + g_c)·p_ref(φ − δ − δ_c) + o + o_c − p_crankcase
// with its own gain g_c [-], offset o_c [Pa] and delay δ_c [rad], all null 0. Every
// cylinder has the three entries (AddCylinderDeviationEntries, called when a cylinder
// is added); SetCylinderDeviation moves their defaults off the null. The per-cylinder
// values are the common inputs Resolved::g_c, o_c, d_c the gas-pressure formula reads.
#pragma once

#include "model/extensions/family.h"

namespace flywheel {

struct CylinderDeviationSpec {
  int cylinder = 0;     // 0-based
  double gain = 0.0;    // g_c [-]
  double offset = 0.0;  // o_c [Pa]
  double shift = 0.0;   // δ_c [rad]
};
// Entries cylinder.<n>.pressure_gain, _offset, _shift of cylinder c (0-based, n = c + 1).
void AddCylinderDeviationEntries(EngineModel* m, int cylinder);
// Sets the defaults. Throws std::invalid_argument for an unknown cylinder or a value
// outside its entry's bounds.
void SetCylinderDeviation(EngineModel* m, const CylinderDeviationSpec& spec);

struct CylinderDeviationFamily : FamilyBase {
  static FamilyInfo Info();
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R* P, V*) {
    const int nc = static_cast<int>(m.cylinders.size());
    P->g_c.resize(nc);
    P->o_c.resize(nc);
    P->d_c.resize(nc);
    for (int c = 0; c < nc; ++c) {
      P->g_c[c] = p[m.cylinders[c].pressure_gain];
      P->o_c[c] = p[m.cylinders[c].pressure_offset];
      P->d_c[c] = p[m.cylinders[c].pressure_shift];
    }
  }
};

}  // namespace flywheel
