// libFuzzer: the JSON config loaders (engine, operating point, solver, fit, check). The
// first byte picks the loader; the rest is the file's text. The virtual file sits in the
// source tree's configs/ so that the relative paths of the seeds resolve. The fit and check
// loaders run without their pressure mapping (a periodic solve per point: numerics, not
// parsing; at about 14 s per input under ASan it held the harness to 16 inputs/s).
#include <cstdint>
#include <string>

#include "estimator/fit_config.h"
#include "fuzz/fuzz_util.h"
#include "io/config.h"
#include "io/json_reader.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1 || size > (1 << 20)) return 0;
  const std::string text(reinterpret_cast<const char*>(data + 1), size - 1);
  try {
    switch (data[0] % 5) {
      case 0: {
        const std::string f = fuzz::Src("configs/fuzz_engine.json");
        flywheel::ParseEngineConfig(flywheel::ParseJsonText(text, f), f);
        break;
      }
      case 1: {
        const std::string f = fuzz::Src("configs/operating_points/fuzz_op.json");
        flywheel::ParseOperatingPoint(flywheel::ParseJsonText(text, f), f, 6);
        break;
      }
      case 2: {
        const std::string f = fuzz::Src("configs/fuzz_solver.json");
        flywheel::ParseSolverOptions(flywheel::ParseJsonText(text, f), f);
        break;
      }
      case 3: {
        const std::string f = fuzz::Src("configs/fits/fuzz_fit.json");
        flywheel::ParseFitSpec(flywheel::ParseJsonText(text, f), f, /*map_pressures=*/false);
        break;
      }
      case 4: {
        const std::string f = fuzz::Src("configs/checks/fuzz_check.json");
        flywheel::ParseCheckSpec(flywheel::ParseJsonText(text, f), f, /*map_pressures=*/false);
        break;
      }
    }
  } catch (const flywheel::InputError&) {
  }
  return 0;
}
