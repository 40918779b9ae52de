#include "cli/common.h"

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>

#include "io/limits.h"

namespace flywheel::cli {

double Args::GetDouble(const std::string& k, double d) const {
  if (!Has(k)) return d;
  const std::string& s = options.at(k);
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  if (end == s.c_str() || *end != '\0' || !std::isfinite(v))
    throw UsageError("--" + k + " expects a number, got '" + s + "'");
  return v;
}

long long Args::GetInt(const std::string& k, long long d, long long lo, long long hi) const {
  if (!Has(k)) return d;
  const std::string& s = options.at(k);
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(s.c_str(), &end, 10);
  if (end == s.c_str() || *end != '\0' || errno == ERANGE || v < lo || v > hi)
    throw UsageError("--" + k + " expects a whole number in [" + std::to_string(lo) + ", " + std::to_string(hi) +
                     "], got '" + s + "'");
  return v;
}

OutputPlan Outputs(const Args& a) {
  return OutputPlan(a.Has("force"));
}

std::string PrefixFile(const std::string& prefix, const std::string& ext) {
  if (prefix.empty() || prefix.back() == '/') return "";
  const std::string base = prefix.substr(prefix.find_last_of('/') + 1);
  if (base == "." || base == "..") return "";
  return prefix + ext;
}

Args ParseArgs(int argc, char** argv, const std::vector<std::string>& value_options,
               const std::vector<std::string>& flags) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    std::string s = argv[i];
    if (s == "-h" && std::find(flags.begin(), flags.end(), "help") != flags.end()) s = "--help";
    if (s.size() > 1 && s[0] == '-' && s[1] != '-') throw UsageError("unknown option " + s);
    if (s == "--") throw UsageError("unknown option --");
    if (s.rfind("--", 0) == 0) {
      std::string key = s.substr(2), val;
      const auto eq = key.find('=');
      const bool has_eq = eq != std::string::npos;
      if (has_eq) {
        val = key.substr(eq + 1);
        key = key.substr(0, eq);
      }
      if (std::find(flags.begin(), flags.end(), key) != flags.end()) {
        if (has_eq) throw UsageError("--" + key + " takes no value");
        a.options[key] = "1";
      } else if (std::find(value_options.begin(), value_options.end(), key) != value_options.end()) {
        if (!has_eq) {
          if (i + 1 >= argc) throw UsageError("--" + key + " needs a value");
          val = argv[++i];
        }
        a.options[key] = val;
      } else {
        throw UsageError("unknown option --" + key);
      }
    } else {
      a.positional.push_back(s);
    }
  }
  return a;
}

Loaded LoadCase(const Args& a, bool need_op) {
  if (a.positional.size() != 1) throw UsageError("expected one engine config file");
  Loaded L{LoadEngineConfig(a.positional[0]), {}, {}};
  if (a.Has("solver")) L.solver = LoadSolverOptions(a.Get("solver"));
  if (a.Has("step-deg")) {
    const double s = a.GetDouble("step-deg", 1.0);
    const double n = 720.0 / s;
    if (!(s >= kMinStepDeg && s <= 720.0) || std::abs(n - std::round(n)) > 1e-9)
      throw UsageError("--step-deg must be at least " + std::to_string(kMinStepDeg) +
                       " deg and divide 720 into whole samples");
    L.solver.output_step = s * M_PI / 180.0;
  }
  if (need_op) {
    std::string op = a.Get("op", L.engine.default_operating_point);
    if (op.empty())
      throw UsageError("no operating point: give --op FILE (the engine config names no default_operating_point)");
    L.op = LoadOperatingPoint(op, static_cast<int>(L.engine.model.cylinders.size()));
  }
  return L;
}

}  // namespace flywheel::cli
