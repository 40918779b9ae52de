// flywheel fit: calibrate model parameters to measured flywheel speed.
#include <glog/logging.h>

#include <algorithm>
#include <cstdio>
#include <iostream>
#include <optional>

#include "cli/common.h"
#include "estimator/fit_config.h"
#include "estimator/report.h"
#include "parallel/distributed_fit.h"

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
  --distributed  under mpirun / srun: the residual blocks spread over the ranks
                 (block i on rank i mod N); rank 0 runs Ceres and writes the
                 outputs, bit-identical to the one-process fit. Without a launcher
                 (or a build without MPI) the one-process fit
  --help         this text

DIR must be new, empty, or a folder flywheel fit wrote; it is replaced as a whole
(all four files or none). The results are printed even if writing fails (exit 2).

exit codes: 0 the fit ran (see its termination), 2 bad input, 3 the fit could not run
)";
}  // namespace

int RunFit(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out", "threads", "max-iterations", "campaign", "points", "holdout", "report"},
                     {"json", "quiet", "help", "force", "distributed"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  // Ceres logs a failed start through glog as well; the command reports it itself.
  FLAGS_minloglevel = google::GLOG_FATAL;
  if (a.positional.size() != 1) throw UsageError("expected one fit configuration");
  // --distributed (issue 14): MPI starts before anything is read, so that every rank loads
  // the same config; the spec (declared after the session) is gone, and the workers told
  // to stop, before MPI is finalised.
  std::optional<mpi::Session> session;
  if (a.Has("distributed")) session.emplace();
  const bool over_ranks = session && session->active() && session->size() > 1;
  FitSpec spec = LoadFitSpecWithData(a.positional[0], a.Get("campaign"), a.Get("points"), a.Get("holdout"));
  spec.threads = static_cast<int>(a.GetInt("threads", spec.threads, 1, 256));
  spec.max_iterations = static_cast<int>(a.GetInt("max-iterations", spec.max_iterations, 1, 10000));
  if (a.Has("quiet")) spec.progress = false;
  std::shared_ptr<MpiBlockService> service;
  if (over_ranks && session->rank() > 0) {
    try {
      ServeFitBlocks(spec, *session);
    } catch (const InputError& e) {
      std::cerr << "flywheel: error: " << e.what() << "\n";
      session->Abort(kBadInput);
    } catch (const std::exception& e) {
      std::cerr << "flywheel fit --distributed: rank " << session->rank() << ": " << e.what() << "\n";
      session->Abort(kNumerical);
    }
    return kOk;
  }
  if (over_ranks) {
    service = std::make_shared<MpiBlockService>(spec, *session);
    spec.block_service = service;
  } else if (a.Has("distributed") && !a.Has("quiet")) {
    const char* why = !mpi::Built()       ? "built without MPI"
                      : session->active() ? "a single rank"
                                          : "not started by mpirun or srun";
    std::cerr << "fit --distributed: one process (" << why << "): the one-process fit\n";
  }
  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddDirectory("--out", a.Get("out"), "fit");
  PlanReport(a, &plan);
  plan.Check();
  FitResult r = RunFit(spec);
  if (service) {
    service->Stop();
    const FitTraffic& t = service->traffic();
    if (!a.Has("quiet"))
      std::fprintf(stderr,
                   "fit --distributed: %d ranks, %d blocks, %ld evaluations (%ld with Jacobians); received %.0f bytes "
                   "(%.0f per evaluation), sent %.0f; per evaluation: round %.4f s, slowest rank's blocks %.4f s, "
                   "mean rank %.4f s; fit %.3f s\n",
                   session->size(), service->num_blocks(), t.evaluations, t.jacobian_evaluations, t.bytes_received,
                   t.evaluations ? t.bytes_received / t.evaluations : 0.0, t.bytes_sent,
                   t.seconds_round / std::max(1L, t.evaluations), t.seconds_slowest_rank / std::max(1L, t.evaluations),
                   t.seconds_mean_rank / std::max(1L, t.evaluations), r.wall_seconds);
  }
  r.warnings.insert(r.warnings.begin(), spec.load_warnings.begin(), spec.load_warnings.end());
  if (!r.ran) {
    std::cerr << "flywheel fit: " << r.message << "\n";
    return kNumerical;
  }
  // The results first: a failed write must not lose them.
  if (a.Has("json"))
    std::cout << FitResultJson(spec, r).dump(1) << "\n";
  else
    std::cout << FitSummaryText(spec, r);
  std::cout.flush();
  if (a.Has("out")) WriteFitOutputs(a.Get("out"), spec, r);
  WriteCommandReport(a, argc, argv, {FitResultJson(spec, r)});
  return kOk;
}

}  // namespace flywheel::cli
