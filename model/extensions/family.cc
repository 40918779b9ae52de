#include "model/extensions/family.h"

#include <algorithm>

namespace flywheel {

ParameterInfo LogEntry(const std::string& name, const std::string& unit, double v, const std::string& doc) {
  ParameterInfo p;
  p.name = name;
  p.unit = unit;
  p.default_value = v;
  p.lower = v * 1e-3;
  p.upper = v * 1e3;
  p.scale = v;
  p.param = Parametrisation::kLog;
  p.has_null = false;
  p.doc = doc;
  return p;
}

ParameterInfo LinearEntry(const std::string& name, const std::string& unit, double v, double lo, double hi,
                          double scale, const std::string& doc) {
  ParameterInfo p;
  p.name = name;
  p.unit = unit;
  p.default_value = v;
  p.lower = std::min(lo, 10.0 * v);  // a large value widens the bounds
  p.upper = std::max(hi, 10.0 * v);  // instead of failing in ParameterRegistry::Add
  p.scale = scale;
  p.param = Parametrisation::kLinear;
  p.has_null = true;
  p.null_value = 0.0;
  p.doc = doc;
  return p;
}

}  // namespace flywheel
