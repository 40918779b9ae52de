// flywheel synth: make a campaign from a truth engine, an operating map and instruments.
#include <filesystem>
#include <iostream>

#include "cli/common.h"
#include "io/dataset.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel synth SYNTH.json --out DIR [--seed N] [--quiet]

Makes a synthetic campaign, deterministically from the config's seed: for every point
of the operating map, pressure synthesised per cylinder and cycle (single zone, double
Wiebe, cycle-to-cycle variation, injected-fuel offsets), the truth engine integrated
over consecutive cycles, and what S6, Rotec and the pressure chain record. Writes
DIR/campaign.json, DIR/raw/ (DIAdem DAT records + metadata), DIR/points/ (the same
records through `flywheel import`), DIR/truth/ (what the records should give back)
The folder is written aside and put in place by one rename only when everything
has been written. DIR must be new, empty, or a campaign folder flywheel synth wrote
(its marker .flywheel-output.json, or a campaign.json it generated); --force
replaces any other folder (never one holding an input, nor the current folder).

--seed N replaces the config's seed (a seed study from one config, e.g. in a batch).

The bundled sets: configs/synth/*.json; `make datasets` regenerates them.
)";
}  // namespace

int RunSynth(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out", "seed"}, {"help", "quiet", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected one synthesis config");
  if (!a.Has("out")) throw UsageError("--out DIR is required");
  SynthConfig cfg = LoadSynthConfig(a.positional[0]);
  if (a.Has("seed")) cfg.options.seed = static_cast<std::uint64_t>(a.GetInt("seed", 0, 0, 2147483647));
  // The engines it reads, so that the output check knows every input.
  LoadEngineConfig(cfg.truth_engine);
  if (!cfg.spacing_model.empty()) LoadEngineConfig(cfg.spacing_model);
  OutputPlan plan = Outputs(a);
  plan.AddDirectory("--out", a.Get("out"), "synth");
  plan.Check();
  try {
    const int n = WriteCampaign(cfg, a.Get("out"), !a.Has("quiet"));
    std::cout << "synth: wrote " << n << " operating points of " << cfg.name << " to " << a.Get("out") << "\n";
  } catch (const InputError&) {
    throw;
  } catch (const std::filesystem::filesystem_error& e) {
    throw InputError(a.Get("out"), "--out", "a writable output folder",
                     "an error of the file system at " + e.path1().string() + " (" + e.code().message() + ")");
  } catch (const std::exception& e) {
    std::cerr << "flywheel synth: numerical failure: " << e.what() << "\n";
    return kNumerical;
  }
  return kOk;
}

}  // namespace flywheel::cli
