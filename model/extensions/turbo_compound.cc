#include "model/extensions/turbo_compound.h"

#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

void AddTurboCompound(EngineModel* m, const TurboCompoundSpec& s) {
  if (s.mass < 0 || s.mass >= m->num_masses()) throw std::invalid_argument("turbo_compound: no such mass");
  auto& d = MutableFamilyData<TurboCompoundFamily>(m);
  const int i = m->registry.Add(LinearEntry("turbo_compound.torque", "N m", s.torque, -1e4, 1e4, 100.0,
                                            "mean torque the turbo-compound returns to the crankshaft"));
  d.mass = s.mass;
  d.torque = i;
}

FamilyInfo TurboCompoundFamily::Info() {
  FamilyInfo f;
  f.name = "turbo_compound";
  f.config = "extension turbo_compound (mass, torque)";
  f.applies_to = "any mass (default the load mass)";
  f.parameters = "turbo_compound.torque [N m]";
  f.null = "0";
  f.doc = "the constant torque a turbo-compound returns to the crankshaft (thesis ch. 6)";
  f.add_at_null = [](EngineModel* m, const std::string& target) {
    TurboCompoundSpec s;
    s.mass = target.empty() ? m->load_mass : m->mass_index(target);
    if (s.mass < 0) throw std::invalid_argument("turbo_compound: no mass '" + target + "'");
    AddTurboCompound(m, s);
    return std::vector<int>{FamilyData<TurboCompoundFamily>(*m).torque};
  };
  f.present = [](const EngineModel& m) { return FamilyData<TurboCompoundFamily>(m).torque >= 0; };
  return f;
}

}  // namespace flywheel
