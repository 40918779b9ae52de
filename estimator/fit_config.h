// Fit configurations (`format: flywheel-fit/1`) and check configurations
// (`format: flywheel-check/1`), strict like every config: an unknown key, a missing
// key, a wrong type or a non-physical value is an InputError naming the file and key.
// Layout documented in README.md ("Calibration").
#pragma once

#include <string>
#include <vector>

#include "estimator/fit.h"
#include "io/dataset.h"

namespace flywheel {

FitSpec LoadFitSpec(const std::string& path);
// The same with the config's data overridden (`flywheel fit --campaign/--points/--holdout`):
// a non-empty campaign replaces data by that campaign index (its holdout list too, unless
// holdout is given); points and holdout (comma-separated names) replace the lists. A
// point name the campaign lacks is an InputError naming the option.
FitSpec LoadFitSpecWithData(const std::string& path, const std::string& campaign, const std::string& points,
                            const std::string& holdout);
// Adds the pressure nuisances (FitSpec::pressure_nuisance) not already among the
// parameters: pressure.offset per point (prior σ sys_offset [Pa]), pressure.scale (prior
// σ sys_scale_rel, relative) and pressure.shift (prior σ sys_phase [rad]), each with its
// prior at the engine's value; one with no stated systematic (0, or offset unstated at
// some point: all_stated false) is left out. Records each decision in pressure_nuisances.
void AddPressureNuisances(FitSpec* spec, double sys_offset, double sys_scale_rel, double sys_phase, bool all_stated);
// map_pressures false leaves out the mapping below (the numerical part of loading: a
// periodic solve per point), for callers that check the config alone (the fuzz harness).
FitSpec ParseFitSpec(const nlohmann::json& j, const std::string& file, bool map_pressures = true);
// Maps every point's measured pressure from its timebase body's angle to the measured
// throw's own angle (estimator/pressure_mapping.h) at the parameters' initial values;
// ParseFitSpec calls it unless the config says "pressure_angle": "timebase". Failures are
// load warnings (that point's pressure stays as measured).
void MapFitPressures(FitSpec* spec);

// Signals of an angle-domain point dataset as fit samples (SI units).
std::vector<SpeedSamples> SamplesFromPoint(const PointDataset& d);

struct CheckParameter {
  std::string name;
  double truth = 0.0;
  double max_rel_error = -1.0;  // |est − truth| / |truth| (or / scale where truth = 0)
  double max_sigmas = -1.0;     // |est − truth| / sd
};
struct CheckSpec {
  std::string name, file;
  FitSpec fit;
  double max_chi2_per_dof = -1.0;         // fitted blocks, whitened
  double max_global_chi2_per_dof = -1.0;  // the whole fit: 2 cost / (m − n), priors included
  // Every fitted block's residual orders, each amplitude over its white-noise unit
  // σ_rms·√(2/N) (the std of a DFT amplitude's components for N samples of std σ).
  double max_order_sigmas = -1.0;
  double max_rms_rpm = -1.0;          // every fitted block
  double max_holdout_rms_rpm = -1.0;  // every held-out block
  bool require_convergence = true;
  std::vector<CheckParameter> parameters;
};
CheckSpec LoadCheckSpec(const std::string& path);
CheckSpec ParseCheckSpec(const nlohmann::json& j, const std::string& path, bool map_pressures = true);

}  // namespace flywheel
