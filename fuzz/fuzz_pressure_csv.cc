// libFuzzer: the pressure CSV reader (LoadPressureTrace). First byte: delimiter, closure,
// units and scaling; the rest is the CSV text. The trace found is evaluated over a cycle.
#include <cmath>
#include <cstdint>
#include <string>

#include "fuzz/fuzz_util.h"
#include "io/config.h"
#include "io/errors.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1 || size > (1 << 20)) return 0;
  const uint8_t o = data[0];
  const std::string f = fuzz::Scratch() + "/p.csv";
  fuzz::Write(f, std::string(reinterpret_cast<const char*>(data + 1), size - 1));
  flywheel::TraceOptions t;
  t.file = f;
  t.config_file = "op.json";
  t.key_path = "pressure";
  t.delimiter = ",;\t "[o & 3];
  t.closure = (o >> 2) % 3 == 0 ? "none" : (o >> 2) % 3 == 1 ? "mean" : "drift";
  t.angle_unit = (o & 32) ? "rad" : "deg";
  t.pressure_unit = (o & 64) ? "MPa" : "bar";
  t.peak = (o & 128) ? 170e5 : 0.0;
  t.firing_tdc = (o & 16) ? 360.0 : 0.0;
  try {
    const flywheel::PeriodicHermite h = flywheel::LoadPressureTrace(t);
    double s = 0;
    for (int k = 0; k < 720; ++k) s += h(k * M_PI / 180.0);
    if (!std::isfinite(s)) __builtin_trap();  // a trace that loads must be finite
  } catch (const flywheel::InputError&) {
  }
  return 0;
}
