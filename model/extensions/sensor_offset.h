// Speed-sensor angle offset (family "sensor_offset"; the phase shifts of thesis 4.4.2
// and 4.5.2): the angle δ_s between the sensor's zero and firing TDC of cylinder 1. The
// model's angles are the sensor's; cylinder and auxiliary forcing see θ − δ_s (the
// common input Resolved::angle_offset). Null δ_s = 0.
#pragma once

#include "model/extensions/family.h"

namespace flywheel {

struct SensorOffsetSpec {
  double offset = 0.0;  // δ_s [rad]
};
// Adds entry sensor.angle_offset. Throws std::invalid_argument where the model has it.
void AddSensorOffset(EngineModel* m, const SensorOffsetSpec& spec);

struct SensorOffsetFamily : FamilyBase {
  static FamilyInfo Info();
  struct Data {
    int offset = -1;  // registry index of δ_s, −1 without the family
  };
  template <typename M, typename T, typename R, typename V>
  static void Resolve(const M& m, const T* p, R* P, V*) {
    const int i = FamilyData<SensorOffsetFamily>(m).offset;
    P->angle_offset = i >= 0 ? p[i] : T(0.0);
  }
};

}  // namespace flywheel
