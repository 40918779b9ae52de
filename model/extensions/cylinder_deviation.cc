#include "model/extensions/cylinder_deviation.h"

#include <cmath>
#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

void AddCylinderDeviationEntries(EngineModel* m, int c) {
  constexpr double kDeg = M_PI / 180.0;
  Cylinder& cy = m->cylinders.at(c);
  const std::string n = std::to_string(c + 1), base = "cylinder." + n;
  ParameterRegistry& reg = m->registry;
  cy.pressure_gain = reg.Add(
      LinearEntry(base + ".pressure_gain", "-", 0.0, -0.5, 0.5, 0.01, "relative pressure deviation of cylinder " + n));
  cy.pressure_offset =
      reg.Add(LinearEntry(base + ".pressure_offset", "Pa", 0.0, -50e5, 50e5, 1e5, "pressure offset of cylinder " + n));
  cy.pressure_shift = reg.Add(LinearEntry(base + ".pressure_shift", "rad", 0.0, -10 * kDeg, 10 * kDeg, kDeg,
                                          "crank-angle delay of cylinder " + n));
}

void SetCylinderDeviation(EngineModel* m, const CylinderDeviationSpec& s) {
  if (s.cylinder < 0 || s.cylinder >= static_cast<int>(m->cylinders.size()))
    throw std::invalid_argument("cylinder_deviation: no cylinder " + std::to_string(s.cylinder + 1));
  const Cylinder& cy = m->cylinders[s.cylinder];
  for (auto [idx, v] :
       {std::pair{cy.pressure_gain, s.gain}, {cy.pressure_offset, s.offset}, {cy.pressure_shift, s.shift}}) {
    ParameterInfo& info = m->registry.mutable_info(idx);
    if (!(v >= info.lower && v <= info.upper))
      throw std::invalid_argument("a value within [" + std::to_string(info.lower) + ", " + std::to_string(info.upper) +
                                  "] (bounds of " + info.name + ")");
    info.default_value = v;
  }
}

FamilyInfo CylinderDeviationFamily::Info() {
  FamilyInfo f;
  f.name = "cylinder_deviation";
  f.config = "always present; extension cylinder_deviation (cylinder, gain, offset_bar, shift_deg) sets defaults";
  f.applies_to = "each cylinder";
  f.parameters = "cylinder.<n>.pressure_gain [-], cylinder.<n>.pressure_offset [Pa], cylinder.<n>.pressure_shift [rad]";
  f.null = "0";
  f.doc = "cylinder-to-cylinder differences of the gas pressure";
  // The entries exist with every cylinder: target a cylinder number (default 1).
  f.add_at_null = [](EngineModel* m, const std::string& target) {
    const int c = target.empty() ? 0 : std::stoi(target) - 1;
    if (c < 0 || c >= static_cast<int>(m->cylinders.size()))
      throw std::invalid_argument("cylinder_deviation: no cylinder '" + target + "'");
    const Cylinder& cy = m->cylinders[c];
    return std::vector<int>{cy.pressure_gain, cy.pressure_offset, cy.pressure_shift};
  };
  f.present = [](const EngineModel& m) { return !m.cylinders.empty(); };
  return f;
}

}  // namespace flywheel
