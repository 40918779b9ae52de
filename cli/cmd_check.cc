// flywheel check: the CI gate on fit quality and parameter recovery.
#include <glog/logging.h>

#include <iostream>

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
  --out DIR      also write the fit outputs (as flywheel fit --out) and check.json
                 (the thresholds' outcomes, for flywheel report)
  --report FILE  write a self-contained HTML report: the pass/fail table and the fit's plots
  --quiet        no fit progress lines
  --force        replace an existing JUnit file / a DIR that flywheel fit did not write
  --help         this text

exit codes: 0 every threshold met, 1 a threshold failed, 2 bad input,
            3 the fit could not run at all
)";
}  // namespace

int RunCheck(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"junit", "out", "report"}, {"quiet", "help", "force"});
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
    if (IsDiagnosisCheck(j) && a.Has("report"))
      throw UsageError("--report is for fit checks; the report of a diagnosis: flywheel diagnose --report");
    if (IsDiagnosisCheck(j)) return RunDiagnosisCheck(a.positional[0], j, a.Get("junit", ""), a.Has("quiet"));
  }
  CheckSpec c = LoadCheckSpec(a.positional[0]);
  if (a.Has("quiet")) c.fit.progress = false;
  OutputPlan plan = Outputs(a);
  if (a.Has("junit")) plan.AddFile("--junit", a.Get("junit"));
  if (a.Has("out")) plan.AddDirectory("--out", a.Get("out"), "fit");
  PlanReport(a, &plan);
  plan.Check();
  FitResult r = RunFit(c.fit);
  r.warnings.insert(r.warnings.begin(), c.fit.load_warnings.begin(), c.fit.load_warnings.end());
  if (!r.ran) {
    std::cerr << "flywheel check: " << r.message << "\n";
    if (a.Has("junit")) {
      std::vector<CheckOutcome> o = {{"fit_ran", false, r.message}};
      WriteFileAtomic(a.Get("junit"), JUnitXml(c, r, o));
    }
    return kNumerical;
  }
  const std::vector<CheckOutcome> o = EvaluateChecks(c, r);
  int fails = 0;
  for (const auto& x : o) {
    std::cout << (x.passed ? "PASS " : "FAIL ") << x.name << ": " << x.detail << "\n";
    fails += !x.passed;
  }
  for (const auto& w : r.warnings) std::cout << "warning: " << w << "\n";
  std::cout << "check " << c.name << ": " << (o.size() - fails) << "/" << o.size() << " passed\n";
  std::cout.flush();
  // The verdict is printed before anything is written; the JUnit file then the fit outputs.
  if (a.Has("junit")) WriteFileAtomic(a.Get("junit"), JUnitXml(c, r, o));
  nlohmann::json cj = {{"format", "flywheel-check-result/1"}, {"name", c.name},
                       {"config", a.positional[0]},           {"fit_config", c.fit.file},
                       {"campaign", c.fit.campaign},          {"passed", fails == 0},
                       {"outcomes", nlohmann::json::array()}, {"warnings", r.warnings}};
  for (const auto& x : o) cj["outcomes"].push_back({{"name", x.name}, {"passed", x.passed}, {"detail", x.detail}});
  if (a.Has("out")) WriteFitOutputs(a.Get("out"), c.fit, r, {{"check.json", cj.dump(1) + "\n"}});
  WriteCommandReport(a, argc, argv, {cj, FitResultJson(c.fit, r)});
  return fails ? kGateFailed : kOk;
}

}  // namespace flywheel::cli
