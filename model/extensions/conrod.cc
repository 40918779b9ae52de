#include "model/extensions/conrod.h"

#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

void AddDynamicConrod(EngineModel* m, const ConrodSpec& s) {
  if (m->cylinders.empty()) throw std::invalid_argument("conrod_dynamic needs an engine with cylinders");
  MutableFamilyData<ConrodFamily>(m).inertia_excess = m->registry.Add(LinearEntry(
      "conrod.inertia_excess", "kg m^2", s.inertia_excess, -1.0, 1.0, 0.01,
      "rod inertia about its CG minus its two-point-mass value m a (1 - a) l^2 (dynamically equivalent rod)"));
}

FamilyInfo ConrodFamily::Info() {
  FamilyInfo f;
  f.name = "conrod_dynamic";
  f.config = "extension conrod_dynamic (rod_mass, cog_fraction, rod_inertia)";
  f.applies_to = "every cylinder's throw";
  f.parameters = "conrod.inertia_excess [kg m^2]";
  f.null = "dJ = 0 (the statically equivalent two-point-mass rod)";
  f.doc = "dynamically equivalent connecting rod, thesis 4.2 and A.1";
  f.add_at_null = [](EngineModel* m, const std::string&) {
    AddDynamicConrod(m, ConrodSpec{});
    return std::vector<int>{FamilyData<ConrodFamily>(*m).inertia_excess};
  };
  f.present = [](const EngineModel& m) { return FamilyData<ConrodFamily>(m).inertia_excess >= 0; };
  return f;
}

}  // namespace flywheel
