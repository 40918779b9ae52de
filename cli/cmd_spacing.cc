// flywheel spacing: wheel spacing errors from a motored record.
#include <iostream>

#include "cli/common.h"
#include "io/dataset.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel spacing MOTORED_RAW.json --engine ENGINE.json --out SPACING.json

Estimates the spacing errors of the Rotec disc (per pulse) and the S6 rim (per bore)
from a motored record: the dynamometer drives the engine without fuel, the cylinders
still compress, and the model driven by the record's own measured pressure predicts
the true speed variation. The measured intervals' excess angle, averaged over the
record's revolutions, is the wheel's error. Pass the result to `flywheel import
--spacing`. Spacing errors repeat every revolution, so they sit on the integer orders
and cannot be told from real speed variation in one fired steady-state record.
A fired record is refused. --force replaces an existing SPACING.json (never an input).
)";
}  // namespace

int RunSpacing(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"engine", "out", "solver"}, {"help", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected one motored raw record");
  if (!a.Has("engine") || !a.Has("out")) throw UsageError("--engine and --out are required");
  const EngineConfig eng = LoadEngineConfig(a.Get("engine"));
  SolverOptions so;
  if (a.Has("solver")) so = LoadSolverOptions(a.Get("solver"));
  const RawRecord raw = ReadRawRecord(a.positional[0]);
  OutputPlan plan = Outputs(a);
  plan.AddFile("--out", a.Get("out"));
  plan.Check();
  SpacingEstimate est;
  try {
    est = EstimateSpacingFromMotored(raw, eng, so);
  } catch (const InputError&) {
    throw;
  } catch (const std::runtime_error& e) {
    std::cerr << "flywheel spacing: numerical failure: " << e.what() << "\n";
    return kNumerical;
  }
  WriteSpacing(a.Get("out"), est.correction,
               "angle correction [rad] added to each mark's nominal angle (mark 0 at angle 0), estimated from a "
               "motored record",
               raw.file);
  for (const auto& [inst, r] : est.rms)
    std::cout << "spacing: " << inst << " rms " << r * 180.0 / M_PI << " deg over " << est.correction[inst].size()
              << " marks\n";
  return kOk;
}

}  // namespace flywheel::cli
