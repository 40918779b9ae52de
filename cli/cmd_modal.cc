// flywheel modal: natural frequencies and mode shapes with mean inertias.
#include <cstdio>
#include <iostream>

#include "cli/common.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel modal ENGINE.json [options]

Natural frequencies and mode shapes of the model linearised with mean inertias
(throw inertia plus the cycle mean of the crank-slider's), and the damped
frequencies and damping ratios with the config's relative and absolute damping.

options:
  --friction-scale X  multiply every absolute damping by X (default 1)
  --out FILE          write the result as JSON, atomically
  --report FILE       write a self-contained HTML report (plots) of the result
  --json              print the result as JSON on stdout
  --force             replace an existing output file (never an input)
  --help              this text
)";
}  // namespace

int RunModal(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"friction-scale", "out", "report"}, {"json", "help", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected one engine config file");
  const EngineConfig cfg = LoadEngineConfig(a.positional[0]);
  const double fs = a.GetDouble("friction-scale", 1.0);
  if (!(fs >= 0)) throw UsageError("--friction-scale must be >= 0");
  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddFile("--out", a.Get("out"));
  PlanReport(a, &plan);
  plan.Check();
  const ModalResult r = ComputeModes(cfg.model, cfg.params, fs);
  const auto j = ModalJson(cfg, r);
  if (a.Has("out")) WriteFileAtomic(a.Get("out"), j.dump(1) + "\n");
  WriteCommandReport(a, argc, argv, {j});
  if (a.Has("json")) {
    std::cout << j.dump(1) << "\n";
    return kOk;
  }
  const EngineModel& m = cfg.model;
  std::printf("modes of %s (mean inertias, undamped)\n", m.name.c_str());
  std::printf("%4s %12s   shape:", "mode", "freq_Hz");
  for (const Mass& ms : m.masses) std::printf(" %9.9s", ms.name.c_str());
  std::printf("\n");
  for (size_t k = 0; k < r.modes.size(); ++k) {
    std::printf("%4zu %12.2f         ", k, r.modes[k].frequency_hz);
    for (int i = 0; i < r.modes[k].shape.size(); ++i) std::printf(" %9.4f", r.modes[k].shape[i]);
    std::printf("\n");
  }
  std::printf("damped modes (friction scale %.4g)\n%4s %12s %12s %10s\n", fs, "mode", "damped_Hz", "natural_Hz",
              "zeta");
  for (size_t k = 0; k < r.damped_modes.size(); ++k)
    std::printf("%4zu %12.2f %12.2f %10.4f\n", k, r.damped_modes[k].frequency_hz, r.damped_modes[k].natural_hz,
                r.damped_modes[k].damping_ratio);
  return kOk;
}

}  // namespace flywheel::cli
