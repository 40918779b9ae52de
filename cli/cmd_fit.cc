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
  --report FILE  write a self-contained HTML report (plots) of the result
  --json         print fit.json on stdout instead of the table
  --force        replace an existing folder DIR that flywheel fit did not write
  --help         this text

DIR must be new, empty, or a folder flywheel fit wrote; it is replaced as a whole
(all four files or none). The results are printed even if writing fails (exit 2).

exit codes: 0 the fit ran (see its termination), 2 bad input, 3 the fit could not run
)";
}  // namespace

int RunFit(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out", "threads", "max-iterations", "campaign", "points", "holdout", "report"},
                     {"json", "quiet", "help", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  // Ceres logs a failed start through glog as well; the command reports it itself.
  FLAGS_minloglevel = google::GLOG_FATAL;
  if (a.positional.size() != 1) throw UsageError("expected one fit configuration");
  FitSpec spec = LoadFitSpecWithData(a.positional[0], a.Get("campaign"), a.Get("points"), a.Get("holdout"));
  spec.threads = static_cast<int>(a.GetInt("threads", spec.threads, 1, 256));
  spec.max_iterations = static_cast<int>(a.GetInt("max-iterations", spec.max_iterations, 1, 10000));
  if (a.Has("quiet")) spec.progress = false;
  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddDirectory("--out", a.Get("out"), "fit");
  PlanReport(a, &plan);
  plan.Check();
  FitResult r = RunFit(spec);
  r.warnings.insert(r.warnings.begin(), spec.load_warnings.begin(), spec.load_warnings.end());
  if (!r.ran) {
    std::cerr << "flywheel fit: " << r.message << "\n";
    return kNumerical;
  }
  // The results first: a failed write must not lose them.
  if (a.Has("json")) std::cout << FitResultJson(spec, r).dump(1) << "\n";
  else std::cout << FitSummaryText(spec, r);
  std::cout.flush();
  if (a.Has("out")) WriteFitOutputs(a.Get("out"), spec, r);
  WriteCommandReport(a, argc, argv, {FitResultJson(spec, r)});
  return kOk;
}

}  // namespace flywheel::cli
