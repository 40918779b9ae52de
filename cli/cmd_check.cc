// flywheel check: the CI gate on fit quality and parameter recovery.
#include <iostream>

#include <glog/logging.h>

#include "cli/common.h"
#include "estimator/fit_config.h"
#include "estimator/report.h"
#include "io/json_reader.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel check CHECK.json [options]

Runs the fit named in CHECK.json (format flywheel-check/1) and tests it against
the thresholds there (or, with "diagnose" naming a flywheel-diagnose/1 config
instead of "fit", runs that diagnosis and tests max_significant_effects and
expect_classes): convergence, chi2 per sample of every fitted block, rms
residual [rpm] of fitted and held-out blocks, and recovery of named parameters
(relative error and/or distance in standard deviations from a known truth).

options:
  --junit FILE   write JUnit-style XML (one testcase per threshold)
  --out DIR      also write the fit outputs (as flywheel fit --out)
  --quiet        no fit progress lines
  --help         this text

exit codes: 0 every threshold met, 1 a threshold failed, 2 bad input,
            3 the fit could not run at all
)";
}  // namespace

int RunCheck(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"junit", "out"}, {"quiet", "help"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  // Ceres logs a failed start through glog as well; the command reports it itself.
  FLAGS_minloglevel = google::GLOG_FATAL;
  if (a.positional.size() != 1) throw UsageError("expected one check configuration");
  {
    // A gate on a diagnosis ("diagnose" instead of "fit"): cli/cmd_check_diagnosis.cc.
    const nlohmann::json j = ReadJsonFile(a.positional[0]);
    if (IsDiagnosisCheck(j)) return RunDiagnosisCheck(a.positional[0], j, a.Get("junit", ""), a.Has("quiet"));
  }
  CheckSpec c = LoadCheckSpec(a.positional[0]);
  if (a.Has("quiet")) c.fit.progress = false;
  const FitResult r = RunFit(c.fit);
  if (!r.ran) {
    std::cerr << "flywheel check: " << r.message << "\n";
    if (a.Has("junit")) {
      std::vector<CheckOutcome> o = {{"fit_ran", false, r.message}};
      WriteFileAtomic(a.Get("junit"), JUnitXml(c, r, o));
    }
    return kNumerical;
  }
  if (a.Has("out")) WriteFitOutputs(a.Get("out"), c.fit, r);
  const std::vector<CheckOutcome> o = EvaluateChecks(c, r);
  if (a.Has("junit")) WriteFileAtomic(a.Get("junit"), JUnitXml(c, r, o));
  int fails = 0;
  for (const auto& x : o) {
    std::cout << (x.passed ? "PASS " : "FAIL ") << x.name << ": " << x.detail << "\n";
    fails += !x.passed;
  }
  std::cout << "check " << c.name << ": " << (o.size() - fails) << "/" << o.size() << " passed\n";
  return fails ? kGateFailed : kOk;
}

}  // namespace flywheel::cli
