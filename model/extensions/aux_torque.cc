#include "model/extensions/aux_torque.h"

#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

int AddAuxTorque(EngineModel* m, const AuxTorqueSpec& s) {
  if (s.mass < 0 || s.mass >= m->num_masses())
    throw std::invalid_argument("aux_torque '" + s.name + "': no mass " + std::to_string(s.mass));
  AuxTorque ax;
  ax.name = s.name;
  ax.mass = s.mass;
  ax.order = s.order;
  const std::string base = "aux." + ax.name;
  ax.cos_amp = m->registry.Add(LinearEntry(base + ".cos", "N m", s.cos_amplitude, -1e4, 1e4, 10.0,
                                           "cosine part of auxiliary torque " + ax.name));
  ax.sin_amp = m->registry.Add(
      LinearEntry(base + ".sin", "N m", s.sin_amplitude, -1e4, 1e4, 10.0, "sine part of auxiliary torque " + ax.name));
  auto& d = MutableFamilyData<AuxTorqueFamily>(m).torques;
  d.push_back(ax);
  return static_cast<int>(d.size()) - 1;
}

FamilyInfo AuxTorqueFamily::Info() {
  FamilyInfo f;
  f.name = "aux_torque";
  f.config = "extension aux_torque (name, mass, order, cos_amplitude, sin_amplitude)";
  f.applies_to = "any mass";
  f.parameters = "aux.<name>.cos [N m], aux.<name>.sin [N m]";
  f.null = "a = b = 0";
  f.doc = "a torque at one order of the crank angle (camshaft, accessories; thesis 5.2)";
  // target "MASS" or "MASS:ORDER" (default: the first mass, order 1.5).
  f.add_at_null = [](EngineModel* m, const std::string& target) {
    std::string mass = target;
    double order = 1.5;
    if (const auto colon = target.find(':'); colon != std::string::npos) {
      mass = target.substr(0, colon);
      order = std::stod(target.substr(colon + 1));
    }
    AuxTorqueSpec s;
    s.mass = mass.empty() ? 0 : m->mass_index(mass);
    if (s.mass < 0) throw std::invalid_argument("aux_torque: no mass '" + mass + "'");
    s.order = order;
    s.name =
        "order" + std::to_string(order).substr(0, std::to_string(order).find('.') + 2) + "_" + m->masses[s.mass].name;
    const int k = AddAuxTorque(m, s);
    const AuxTorque& ax = FamilyData<AuxTorqueFamily>(*m).torques[k];
    return std::vector<int>{ax.cos_amp, ax.sin_amp};
  };
  f.present = [](const EngineModel& m) { return !FamilyData<AuxTorqueFamily>(m).torques.empty(); };
  return f;
}

}  // namespace flywheel
