// A sensitivity run as a library call, as the fit's is (estimator/fit.h): what to
// compute (SensitivitySpec, from a request that names files and selections), running it
// (RunSensitivityAnalysis) and the summary text the CLI prints (SensitivitySummaryText).
// The quantities themselves are defined in estimator/sensitivity_report.h.
#pragma once

#include <string>
#include <vector>

#include "estimator/progress.h"
#include "estimator/sensitivity_report.h"

namespace flywheel {

// What a user asks for, by file and name (the `flywheel sensitivity` options).
struct SensitivityRequest {
  std::string engine_file;
  std::vector<std::string> op_files;  // operating-point files
  std::string campaign_file;          // a campaign index (optional)
  // Campaign points by name; {"all"}: every point; empty: the full-load point of each speed.
  std::vector<std::string> points;
  std::vector<std::string> params;  // registry names with '*' wildcards; empty: all
  double max_order = 12.0;
  bool perturbation_study = false;
  std::string study_point;  // implies the study; empty: the default point
  std::string solver_file;  // empty: built-in settings
  int threads = 0;          // 0: one per core
};

// What to compute, resolved.
struct SensitivitySpec {
  EngineConfig engine;
  SolverOptions solver;
  SensitivityOptions options;
  std::vector<SensitivityCoordinate> coords;
  std::vector<OperatingPoint> points;
  bool study = false;
  OperatingPoint study_point;
  int threads = 1;               // resolved (≥ 1, ≤ the number of points)
  bool progress = true;          // lines on stderr when no callback is set
  ProgressCallback on_progress;  // one line per point and per stage
};

// Resolves a request: loads the engine, the solver settings and the operating points
// (campaign points from their datasets: mean speed, load and the measured pressure),
// picks the default points (the campaign's full-load point of each speed) and the study
// point (the named one; else the campaign's 1900 rpm point, else its fastest fired
// point at the highest load; else the first operating point). Throws InputError for a
// file's content and std::invalid_argument for a request that cannot be met (a point or
// parameter name that matches nothing, a bad option value), naming what was expected.
SensitivitySpec LoadSensitivitySpec(const SensitivityRequest& request);

struct SensitivityResult {
  bool ok = false;
  std::string failed_at;  // not ok: "point NAME", "perturbation NAME", ...
  SimStatus failure;
  std::vector<PointSensitivity> points;  // in the spec's order
  std::vector<double> seconds;           // wall time per point [s]
  IdentifiabilitySummary identifiability;
  PerturbationStudy study;  // spec.study only
};

// The points on spec.threads threads, the identifiability of their stacked Jacobian and,
// if asked, the perturbation study. Stops at the first numerical failure (ok false).
SensitivityResult RunSensitivityAnalysis(const SensitivitySpec& spec);

// The tables `flywheel sensitivity` prints: per point its ranked parameters (the `top`
// first, and those with no effect), the identifiability summary, the perturbation study.
std::string SensitivitySummaryText(const SensitivitySpec& spec, const SensitivityResult& result, int top);

}  // namespace flywheel
