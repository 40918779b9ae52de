// flywheel cylinders: which cylinder is off, by how much, with what confidence, from
// flywheel speed alone (estimator/cylinders.h).
#include <glog/logging.h>

#include <iostream>

#include "cli/common.h"
#include "estimator/cylinders.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel cylinders CYL.json [options]

Per operating point of CYL.json (format flywheel-cylinders/1, see README
"Cylinder imbalance"), with the calibrated engine's parameters fixed, fits the
per-cylinder pressure gains (cylinder.<n>.pressure_gain; with "estimate":
["pressure_gain", "pressure_shift"] also the phases) to the measured flywheel
speed, with exact Jacobians (CVODES forward sensitivities). A common gain is the
pressure scale and is fitted with them; the gains carry one constraint (the
gauge, stated in the output), and the decision uses gauge-free quantities only:
each cylinder's work relative to the others, and the chi2 of "all cylinders
equal" at the false-alarm level alpha. An imbalanced point names its off
cylinder(s), each with its offset in % of indicated work and as injected fuel
(combustion model), and a misfire flag. The fast linear path (orders 0.5..6 to
gains, one matrix built per point at the balanced model) is set beside it.

options:
  --out DIR   write cylinders.json, cylinders_estimates.csv and
              cylinders_decisions.csv (atomically; DIR new, empty, or written
              by flywheel cylinders)
  --json      print cylinders.json on stdout instead of the summary
  --quiet     no progress lines
  --force     replace an existing DIR that flywheel cylinders did not write
  --help      this text

exit codes: 0 every point analysed, 2 bad input, 3 a point could not be analysed
(the others are printed; nothing is written)
)";
}  // namespace

int RunCylinders(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out"}, {"json", "quiet", "help", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  FLAGS_minloglevel = google::GLOG_FATAL;
  if (a.positional.size() != 1) throw UsageError("expected one cylinders configuration");
  CylindersSpec spec = LoadCylindersSpec(a.positional[0]);
  if (a.Has("quiet")) spec.progress = false;
  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddDirectory("--out", a.Get("out"), "cylinders");
  plan.Check();
  const CylindersResult r = flywheel::RunCylinders(spec);
  const nlohmann::json j = CylindersJson(spec, r);
  if (a.Has("json"))
    std::cout << j.dump(1) << "\n";
  else
    std::cout << CylindersSummaryText(spec, r);
  std::cout.flush();
  if (!r.all_ok) {
    for (const PointCylinders& p : r.points)
      if (!p.ok) std::cerr << "flywheel cylinders: point " << p.point << ": " << p.error << "\n";
    return kNumerical;
  }
  if (a.Has("out"))
    WriteDirectoryAtomic(a.Get("out"), "cylinders",
                         {{"cylinders_estimates.csv", CylindersEstimatesCsv(r)},
                          {"cylinders_decisions.csv", CylindersDecisionsCsv(r)},
                          {"cylinders.json", j.dump(1) + "\n"}});
  return kOk;
}

}  // namespace flywheel::cli
