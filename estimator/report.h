// Fit results as JSON, CSV and text (estimator stage), and the CI gate's checks with
// their JUnit-style XML.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "estimator/fit.h"
#include "estimator/fit_config.h"

namespace flywheel {

nlohmann::json FitResultJson(const FitSpec& spec, const FitResult& r);
// Estimates (one row per coordinate), per-block quality, and every block's trace.
std::string FitParametersCsv(const FitResult& r);
std::string FitPointsCsv(const FitResult& r);
std::string FitTracesCsv(const FitResult& r);
// Human-readable summary for stdout.
std::string FitSummaryText(const FitSpec& spec, const FitResult& r);
// Writes fit.json, fit_parameters.csv, fit_points.csv, fit_traces.csv as the folder dir,
// all or nothing (a staged folder put in place by one rename; the caller checks dir
// first with an OutputPlan). Throws InputError naming dir when it cannot.
// `extra` files go into the same folder (flywheel check --out: check.json).
void WriteFitOutputs(const std::string& dir, const FitSpec& spec, const FitResult& r,
                     const std::vector<std::pair<std::string, std::string>>& extra = {});

struct CheckOutcome {
  std::string name;  // e.g. "chi2_per_dof[1500rpm_100pct/s6]"
  bool passed = false;
  std::string detail;  // measured value against threshold
};
std::vector<CheckOutcome> EvaluateChecks(const CheckSpec& c, const FitResult& r);
std::string JUnitXml(const CheckSpec& c, const FitResult& r, const std::vector<CheckOutcome>& o);

}  // namespace flywheel
