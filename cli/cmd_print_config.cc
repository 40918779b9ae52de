// flywheel print-config: documented templates, or the parameter registry of a config.
#include <cstdio>
#include <iostream>

#include "cli/common.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel print-config (engine | operating-point | solver | ENGINE.json) [--json]

engine, operating-point, solver: print an annotated template of that config.
ENGINE.json: print the parameter registry the config defines: every number a fit or
a sensitivity may move, with unit, default, bounds, scale, parametrisation and null.
)";
}  // namespace

int RunPrintConfig(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {}, {"json", "help"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected engine, operating-point, solver or a config file");
  const std::string w = a.positional[0];
  if (w == "engine") {
    std::cout << EngineTemplate().dump(2) << "\n";
    return kOk;
  }
  if (w == "operating-point") {
    std::cout << OperatingPointTemplate().dump(2) << "\n";
    return kOk;
  }
  if (w == "solver") {
    std::cout << SolverTemplate().dump(2) << "\n";
    return kOk;
  }
  const EngineConfig cfg = LoadEngineConfig(w);
  const auto& reg = cfg.model.registry;
  if (a.Has("json")) {
    nlohmann::json j = nlohmann::json::array();
    for (const auto& e : reg.entries())
      j.push_back({{"name", e.name},
                   {"unit", e.unit},
                   {"default", e.default_value},
                   {"lower", e.lower},
                   {"upper", e.upper},
                   {"scale", e.scale},
                   {"parametrisation", e.param == Parametrisation::kLog ? "log" : "linear"},
                   {"null", e.has_null ? nlohmann::json(e.null_value) : nlohmann::json(nullptr)},
                   {"differentiable_at_null", e.has_null && e.param == Parametrisation::kLinear},
                   {"null_limit", e.null_limit.empty() ? nlohmann::json(nullptr) : nlohmann::json(e.null_limit)},
                   {"doc", e.doc}});
    std::cout << j.dump(1) << "\n";
    return kOk;
  }
  std::printf("%-40s %-10s %12s %12s %12s %10s %6s %5s\n", "parameter", "unit", "default", "lower", "upper", "scale",
              "param", "null");
  for (const auto& e : reg.entries())
    std::printf("%-40s %-10s %12.5g %12.5g %12.5g %10.3g %6s %5s\n", e.name.c_str(), e.unit.c_str(), e.default_value,
                e.lower, e.upper, e.scale, e.param == Parametrisation::kLog ? "log" : "lin", e.has_null ? "0" : "-");
  return kOk;
}

}  // namespace flywheel::cli
