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
FitSpec ParseFitSpec(const nlohmann::json& j, const std::string& file);

// Signals of an angle-domain point dataset as fit samples (SI units).
std::vector<SpeedSamples> SamplesFromPoint(const PointDataset& d);

struct CheckParameter {
  std::string name;
  double truth = 0.0;
  double max_rel_error = -1.0;   // |est − truth| / |truth| (or / scale where truth = 0)
  double max_sigmas = -1.0;      // |est − truth| / sd
};
struct CheckSpec {
  std::string name, file;
  FitSpec fit;
  double max_chi2_per_dof = -1.0;       // fitted blocks, whitened
  double max_rms_rpm = -1.0;            // every fitted block
  double max_holdout_rms_rpm = -1.0;    // every held-out block
  bool require_convergence = true;
  std::vector<CheckParameter> parameters;
};
CheckSpec LoadCheckSpec(const std::string& path);
CheckSpec ParseCheckSpec(const nlohmann::json& j, const std::string& path);

}  // namespace flywheel
