// flywheel diagnose: where the residual of a calibrated model lies, which unmodelled effect
// causes it, and how far it shrinks once that effect is added.
#include <glog/logging.h>

#include <filesystem>
#include <iostream>

#include "cli/common.h"
#include "estimator/diagnose.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel diagnose DIAG.json [options]

Diagnoses the gap between a calibrated model and its measurements (format
flywheel-diagnose/1, see README "Diagnosing the sim-to-real gap"):
  1. baseline: the fit of DIAG.json's "fit" config;
  2. gap map: each point x instrument x order (0.5 ... 12) and crank-angle
     window tested against its noise floor through the fit's residual maker,
     Holm-corrected over the map;
  3. candidates: score tests of every library effect at its null, at the fitted
     point, against the span of the fitted parameters (one augmented sensitivity
     solve per block for all of them; structural effects by a sup-score over
     effect shapes), then refits of the best classes (likelihood ratio, AIC, BIC,
     held-out change);
  4. forward selection: add the winner, refit, test again, until nothing is
     significant, the held-out points get worse, or max_effects.
Progress goes to stderr, one line per stage and refit; a summary to stdout.

options:
  --out DIR          write diagnosis.json, diagnosis_gap.csv,
                     diagnosis_candidates.csv, diagnosis_steps.csv
  --campaign FILE    use this campaign instead of the fit config's data
  --report FILE      write a self-contained HTML report (plots) of the result
  --json             print diagnosis.json on stdout instead of the summary
  --quiet            no progress lines
  --force            replace an existing DIR that flywheel diagnose did not write
  --help             this text

DIR must be new, empty, or a folder flywheel diagnose wrote; it is replaced as a
whole (all four files or none), after the summary is printed.

exit codes: 0 the diagnosis ran, 2 bad input, 3 it could not run
)";
}  // namespace

int RunDiagnose(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out", "campaign", "report"}, {"json", "quiet", "help", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  FLAGS_minloglevel = google::GLOG_FATAL;
  if (a.positional.size() != 1) throw UsageError("expected one diagnosis configuration");
  DiagnoseSpec spec = LoadDiagnoseSpec(a.positional[0], a.Get("campaign", ""));
  spec.progress = !a.Has("quiet");
  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddDirectory("--out", a.Get("out"), "diagnose");
  PlanReport(a, &plan);
  plan.Check();
  const Diagnosis d = RunDiagnosis(spec);
  if (!d.ok) {
    std::cerr << "flywheel diagnose: " << d.message << "\n";
    return kNumerical;
  }
  const nlohmann::json j = DiagnosisJson(spec, d);
  if (a.Has("json"))
    std::cout << j.dump(1) << "\n";
  else
    std::cout << DiagnosisSummaryText(spec, d);
  std::cout.flush();
  if (a.Has("out"))
    WriteDirectoryAtomic(a.Get("out"), "diagnose",
                         {{"diagnosis_gap.csv", DiagnosisGapCsv(d)},
                          {"diagnosis_candidates.csv", DiagnosisCandidatesCsv(d)},
                          {"diagnosis_steps.csv", DiagnosisStepsCsv(d)},
                          {"diagnosis.json", j.dump(1) + "\n"}});
  WriteCommandReport(a, argc, argv, {j});
  return kOk;
}

}  // namespace flywheel::cli
