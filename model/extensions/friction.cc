#include "model/extensions/friction.h"

#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

void AddFriction(EngineModel* m, const FrictionSpec& s) {
  ParameterRegistry& reg = m->registry;
  auto& d = MutableFamilyData<FrictionFamily>(m);
  d.coulomb = reg.Add(LinearEntry("friction.coulomb", "N m", s.coulomb, -1e3, 1e4, 10.0,
                                  "speed-independent friction torque, distributed like absolute damping"));
  d.quadratic = reg.Add(LinearEntry("friction.quadratic", "N m s^2/rad^2", s.quadratic, -1.0, 1.0, 1e-3,
                                    "friction growing with speed squared"));
  if (!m->cylinders.empty()) {
    d.piston_force = reg.Add(LinearEntry("friction.piston_force", "N", s.piston_force, -1e4, 1e4, 100.0,
                                         "piston-ring friction force per cylinder"));
    d.piston_pressure = reg.Add(LinearEntry("friction.piston_pressure", "-", s.piston_pressure, -0.5, 0.5, 0.01,
                                            "piston-ring friction per unit gas force (angle-dependent friction)"));
  }
}

FamilyInfo FrictionFamily::Info() {
  FamilyInfo f;
  f.name = "friction";
  f.config = "extension friction (coulomb, quadratic, piston_force, piston_pressure_coefficient)";
  f.applies_to = "every mass (distributed like absolute damping) and every cylinder";
  f.parameters =
      "friction.coulomb [N m], friction.quadratic [N m s^2/rad^2], friction.piston_force [N], "
      "friction.piston_pressure [-]";
  f.null = "0";
  f.doc = "friction beyond viscous: Coulomb-like, quadratic, piston-ring";
  f.add_at_null = [](EngineModel* m, const std::string&) {
    AddFriction(m, FrictionSpec{});
    const Data& d = FamilyData<FrictionFamily>(*m);
    std::vector<int> r{d.coulomb, d.quadratic};
    if (d.piston_force >= 0) r.insert(r.end(), {d.piston_force, d.piston_pressure});
    return r;
  };
  f.present = [](const EngineModel& m) {
    const Data& d = FamilyData<FrictionFamily>(m);
    return d.coulomb >= 0 || d.piston_force >= 0;
  };
  return f;
}

}  // namespace flywheel
