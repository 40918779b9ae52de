// flywheel fit: calibrate model parameters to measured flywheel speed.
#include <iostream>

#include <glog/logging.h>

#include "cli/common.h"
#include "estimator/fit_config.h"
#include "estimator/report.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel fit FIT.json [options]

Fits the free parameters of FIT.json (format flywheel-fit/1, see README
"Calibration") to the measured interval-mean flywheel speeds of its operating
points: one residual block per point and instrument, the periodic steady state
passed through the same instrument (mark passage times), residuals divided by
each sample's sigma and whitened for neighbouring-sample correlation; exact
Jacobians from CVODES forward sensitivities; Ceres Levenberg-Marquardt.
Progress, one line per iteration, goes to stderr.

Prints estimates with 95 % intervals, the singular values of the whitened
Jacobian and the parameter combinations the data cannot determine, and fit
quality per point (fitted and held out) and per order.

options:
  --campaign FILE  fit the fired points of this campaign index instead of the
                 config's data (the config's holdout list is dropped unless
                 --holdout is given)
  --points A,B   fit only these points (of --campaign, or of the config's campaign)
  --holdout A,B  hold these points out (with --campaign or --points)
  --out DIR      write fit.json, fit_parameters.csv, fit_points.csv and
                 fit_traces.csv (measured, simulated, sigma, residual per sample)
  --threads N    override options.threads
  --max-iterations N
  --quiet        no progress lines
  --json         print fit.json on stdout instead of the table
  --help         this text

exit codes: 0 the fit ran (see its termination), 2 bad input, 3 the fit could not run
)";
}  // namespace

int RunFit(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out", "threads", "max-iterations", "campaign", "points", "holdout"},
                     {"json", "quiet", "help"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  // Ceres logs a failed start through glog as well; the command reports it itself.
  FLAGS_minloglevel = google::GLOG_FATAL;
  if (a.positional.size() != 1) throw UsageError("expected one fit configuration");
  FitSpec spec = LoadFitSpecWithData(a.positional[0], a.Get("campaign"), a.Get("points"), a.Get("holdout"));
  if (a.Has("threads")) spec.threads = static_cast<int>(a.GetDouble("threads", 2));
  if (a.Has("max-iterations")) spec.max_iterations = static_cast<int>(a.GetDouble("max-iterations", 50));
  if (spec.threads < 1 || spec.max_iterations < 1) throw UsageError("--threads and --max-iterations must be >= 1");
  if (a.Has("quiet")) spec.progress = false;
  const FitResult r = RunFit(spec);
  if (!r.ran) {
    std::cerr << "flywheel fit: " << r.message << "\n";
    return kNumerical;
  }
  if (a.Has("out")) WriteFitOutputs(a.Get("out"), spec, r);
  if (a.Has("json")) std::cout << FitResultJson(spec, r).dump(1) << "\n";
  else std::cout << FitSummaryText(spec, r);
  return kOk;
}

}  // namespace flywheel::cli
