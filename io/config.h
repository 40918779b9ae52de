// Configuration files (io stage): engine, operating point, solver settings.
// Layout documented in README.md ("Config reference"); `flywheel print-config`
// prints an annotated template of each. Loading is strict: unknown keys, missing
// required keys, wrong types and non-physical values throw InputError naming the
// file and key path. Relative paths inside a config resolve against its folder.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "model/engine.h"
#include "model/simulator.h"

namespace flywheel {

struct EngineConfig {
  EngineModel model;
  std::vector<double> params;  // registry defaults = the config's values
  std::string file;
  std::string default_operating_point;  // absolute path, or empty
};

EngineConfig LoadEngineConfig(const std::string& path);
EngineConfig ParseEngineConfig(const nlohmann::json& j, const std::string& file);
// The engine config at `path` extended by `overlay` exactly as a config whose "base" is
// `path` would be (arrays appended, entries with a matching name updated, other keys
// replaced): how code adds masses, elements, laws and extensions to a loaded engine.
EngineConfig LoadEngineConfigWith(const std::string& path, nlohmann::json overlay);
// The merge rule of "base" and LoadEngineConfigWith, on JSON: `layer`'s masses, elements,
// cylinders and extensions are appended to `merged`'s, an entry whose "name" matches an
// existing one updates it (keys merged); other keys replace. skip_identical: an entry
// equal to one already there is not appended again (layers that may repeat an entry).
nlohmann::json MergeConfigLayer(nlohmann::json merged, const nlohmann::json& layer, bool skip_identical = false);

// num_cylinders: the engine's, to check per-cylinder entries.
OperatingPoint LoadOperatingPoint(const std::string& path, int num_cylinders);
OperatingPoint ParseOperatingPoint(const nlohmann::json& j, const std::string& file, int num_cylinders);

SolverOptions LoadSolverOptions(const std::string& path);
SolverOptions ParseSolverOptions(const nlohmann::json& j, const std::string& file);

// Reads a pressure trace (CSV: angle, pressure; delimiter and units as given) and
// returns a closed periodic trace over the cylinder's own angle [rad], in Pa.
struct TraceOptions {
  std::string file;
  char delimiter = ',';
  std::string angle_unit = "deg";     // deg | rad
  std::string pressure_unit = "bar";  // Pa | kPa | bar | MPa
  double firing_tdc = 0.0;            // angle in the file's unit where this cylinder fires
  std::string closure = "none";       // none | mean | drift
  double closure_tolerance = 1e-9;    // relative mismatch accepted as closed
  double peak = 0.0;                  // if > 0: rescale so max = peak [Pa]
  double scale = 1.0;                 // multiplies the pressure after unit conversion
  std::string config_file, key_path;  // for error messages
};
PeriodicHermite LoadPressureTrace(const TraceOptions& opt);

// Annotated templates for print-config.
nlohmann::json EngineTemplate();
nlohmann::json OperatingPointTemplate();
nlohmann::json SolverTemplate();

// The JSON vocabulary of Balance (an operating point's "balance", result files):
// "friction", "load", "none". ParseBalance returns false for any other word.
const char* BalanceName(Balance b);
bool ParseBalance(const std::string& word, Balance* b);

// Resolves `rel` against the folder of `base_file`.
std::string ResolvePath(const std::string& base_file, const std::string& rel);

}  // namespace flywheel
