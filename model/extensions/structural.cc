#include "model/extensions/structural.h"

#include <algorithm>
#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

int AddMass(EngineModel* m, const MassSpec& s) {
  Mass ms;
  ms.name = s.name;
  ms.inertia = m->registry.Add(
      LogEntry("mass." + s.name + ".inertia", "kg m^2", s.inertia, "rotating inertia of mass " + s.name));
  ms.absolute_damping =
      m->registry.Add(LinearEntry("mass." + s.name + ".absolute_damping", "N m s/rad", s.absolute_damping, 0.0, 1e4,
                                  std::max(s.absolute_damping, 0.1), "viscous damping of " + s.name + " to ground"));
  m->masses.push_back(ms);
  return m->num_masses() - 1;
}

int AddElement(EngineModel* m, const ElementSpec& s) {
  ParameterRegistry& reg = m->registry;
  Element el;
  el.name = s.name;
  el.from = s.from;
  el.to = s.to;
  el.ratio = s.ratio;
  el.frame_to = s.frame_to;
  const std::string base = "element." + el.name;
  const double k = s.stiffness, c = s.damping;
  if (k > 0)
    el.stiffness = reg.Add(LogEntry(base + ".stiffness", "N m/rad", k, "stiffness of " + el.name));
  else
    el.stiffness = reg.Add(LinearEntry(base + ".stiffness", "N m/rad", 0.0, 0.0, 1e10, 1e4,
                                       "stiffness of " + el.name + " (none: neutral relative angle)"));
  el.damping = reg.Add(LinearEntry(base + ".damping", "N m s/rad", c, 0.0, 1e6, std::max(c, 1.0),
                                   "relative viscous damping of " + el.name));
  if (s.rigid_null) {
    ParameterInfo& info = reg.mutable_info(el.stiffness);
    info.null_limit = "k -> infinity: the model with '" + m->masses[el.to].name + "' lumped onto '" +
                      m->masses[el.from].name + "' (inertia reflected as J/g^2, g = " + std::to_string(el.ratio) +
                      "); the difference falls as 1/k";
  }
  m->elements.push_back(el);
  return static_cast<int>(m->elements.size()) - 1;
}

int AddCompliantMass(EngineModel* m, const CompliantMassSpec& s) {
  const int from = m->mass_index(s.attach_to);
  if (from < 0) throw std::invalid_argument("no mass '" + s.attach_to + "' to attach '" + s.mass.name + "' to");
  const int to = AddMass(m, s.mass);
  ElementSpec e;
  e.name = s.element.empty() ? s.attach_to + "-" + s.mass.name : s.element;
  e.from = from;
  e.to = to;
  e.stiffness = s.stiffness;
  e.damping = s.damping;
  e.ratio = s.ratio;
  e.rigid_null = true;
  const int ei = AddElement(m, e);
  if (s.encoder) m->encoder_mass = to;
  m->Finalize();
  return ei;
}

FamilyInfo StructuralFamily::Info() {
  FamilyInfo f;
  f.name = "structural_coupling";
  f.config = "element \"null\": \"rigid\"; code: AddCompliantMass";
  f.applies_to = "any mass (a new mass on a compliant element; may be the new encoder body)";
  f.parameters = "element.<e>.stiffness [N m/rad] (log), mass.<m>.inertia";
  f.null = "limit k -> infinity: the new inertia lumped onto the mass it hangs on (J/g^2)";
  f.differentiable_at_null = false;
  f.doc = "test-bed shaft, disc mount, clutch, shafts, tyres: a mass on a compliant element";
  f.add_at_null = [](EngineModel* m, const std::string& target) {
    // A light disc (1 % of the inertia of the mass it hangs on) on a stiff mount: the
    // first mode of the pair sits far above the engine's orders.
    // The disc's inertia is taken from the mass it hangs on, so the rigid limit is the
    // model as it was.
    const std::string on = target.empty() ? m->masses[m->encoder_mass].name : target;
    const int i = m->mass_index(on);
    if (i < 0) throw std::invalid_argument("structural_coupling: no mass '" + on + "'");
    ParameterInfo& host = m->registry.mutable_info(m->masses[i].inertia);
    CompliantMassSpec s;
    s.mass.name = "disc_on_" + on;
    s.mass.inertia = 0.01 * host.default_value;
    host.default_value -= s.mass.inertia;
    s.attach_to = on;
    s.stiffness = 1e7;
    s.damping = 10.0;
    const int e = AddCompliantMass(m, s);
    return std::vector<int>{m->elements[e].stiffness};
  };
  f.present = [](const EngineModel&) { return false; };
  return f;
}

}  // namespace flywheel
