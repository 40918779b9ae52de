#include "model/extensions/sensor_offset.h"

#include <cmath>

#include "model/engine.h"

namespace flywheel {

void AddSensorOffset(EngineModel* m, const SensorOffsetSpec& s) {
  constexpr double kDeg = M_PI / 180.0;
  MutableFamilyData<SensorOffsetFamily>(m).offset =
      m->registry.Add(LinearEntry("sensor.angle_offset", "rad", s.offset, -30 * kDeg, 30 * kDeg, kDeg,
                                  "angle of the speed sensor's zero after firing TDC of cylinder 1"));
}

FamilyInfo SensorOffsetFamily::Info() {
  FamilyInfo f;
  f.name = "sensor_offset";
  f.config = "extension sensor_offset (offset_deg)";
  f.applies_to = "the encoder's angle (cylinder and auxiliary forcing)";
  f.parameters = "sensor.angle_offset [rad]";
  f.null = "0";
  f.doc = "angle of the speed sensor's zero after firing TDC of cylinder 1 (thesis 4.4.2, 4.5.2)";
  f.add_at_null = [](EngineModel* m, const std::string&) {
    AddSensorOffset(m, SensorOffsetSpec{});
    return std::vector<int>{FamilyData<SensorOffsetFamily>(*m).offset};
  };
  f.present = [](const EngineModel& m) { return FamilyData<SensorOffsetFamily>(m).offset >= 0; };
  return f;
}

}  // namespace flywheel
