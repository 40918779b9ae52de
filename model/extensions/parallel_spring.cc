#include "model/extensions/parallel_spring.h"

#include <stdexcept>

#include "model/engine.h"

namespace flywheel {

int AddParallelSpring(EngineModel* m, const ParallelSpringSpec& s) {
  if (s.element < 0 || s.element >= static_cast<int>(m->elements.size()))
    throw std::invalid_argument("parallel_spring: no element " + std::to_string(s.element));
  const std::string& e = m->elements[s.element].name;
  const int i = m->registry.Add(LinearEntry("element." + e + ".parallel_stiffness", "N m/rad", s.stiffness, -1e9, 1e9,
                                            1e4, "constant-stiffness spring in parallel with " + e));
  auto& d = MutableFamilyData<ParallelSpringFamily>(m);
  d.element.push_back(s.element);
  d.stiffness.push_back(i);
  return i;
}

FamilyInfo ParallelSpringFamily::Info() {
  FamilyInfo f;
  f.name = "parallel_spring";
  f.config = "code only: AddParallelSpring";
  f.applies_to = "any element";
  f.parameters = "element.<e>.parallel_stiffness [N m/rad]";
  f.null = "k_p = 0";
  f.doc = "a constant-stiffness spring across an element (the worked example of a new family)";
  f.add_at_null = [](EngineModel* m, const std::string& target) {
    ParallelSpringSpec s;
    s.element = 0;
    if (!target.empty()) {
      s.element = -1;
      for (size_t e = 0; e < m->elements.size(); ++e)
        if (m->elements[e].name == target) s.element = static_cast<int>(e);
    }
    return std::vector<int>{AddParallelSpring(m, s)};
  };
  f.present = [](const EngineModel& m) { return !FamilyData<ParallelSpringFamily>(m).element.empty(); };
  return f;
}

}  // namespace flywheel
