// flywheel orders: order analysis of an angle-domain signal in a CSV file.
#include <cmath>
#include <cstdio>
#include <iostream>

#include "cli/common.h"
#include "io/csv.h"
#include "io/limits.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel orders SIGNAL.csv [options]

Amplitude and phase of orders 0.5, 1, 1.5, ... of a signal sampled uniformly in
crank angle over whole 720 deg cycles: x = mean + sum A_n cos(n theta + phi_n),
theta the encoder body's angle. The CSV has a header; `flywheel simulate --out`
writes one.

options:
  --column NAME      signal column (default speed_rpm)
  --angle NAME       angle column in degrees (default theta_deg)
  --max-order X      highest order (default 12)
  --json             print the result as JSON
  --help             this text
)";
}  // namespace

int RunOrders(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"column", "angle", "max-order"}, {"json", "help"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected one CSV file");
  const std::string file = a.positional[0];
  const double maxo = a.GetDouble("max-order", 12.0);
  if (!(maxo >= 0.5 && maxo <= 1000)) throw UsageError("--max-order must be in [0.5, 1000]");
  const std::string col = a.Get("column", "speed_rpm"), acol = a.Get("angle", "theta_deg");
  const AngleSignal sig = ReadAngleSignalCsv(file, col, acol);
  const std::vector<double>& x = sig.value;
  const std::vector<double>& th = sig.angle_deg;
  const int cycles = sig.cycles;
  OrderSpectrum S;
  try {
    S = ComputeOrders(x, cycles, maxo);
  } catch (const std::invalid_argument& e) {
    throw UsageError(e.what());
  }
  // Phases refer to θ = 0 at the first sample; shift to the file's angle origin.
  for (auto& o : S.orders) {
    o.coefficient *= std::exp(std::complex<double>(0, o.order * th[0] * M_PI / 180.0));
    o.phase = std::arg(o.coefficient);
  }
  if (a.Has("json")) {
    std::cout << OrdersJson(S, col).dump(1) << "\n";
    return kOk;
  }
  std::printf("%s over %d cycle(s): mean %.6g\n%8s %14s %12s\n", col.c_str(), cycles, S.mean, "order", "amplitude",
              "phase_deg");
  for (const auto& o : S.orders) std::printf("%8.1f %14.6g %12.3f\n", o.order, o.amplitude, o.phase * 180.0 / M_PI);
  return kOk;
}

}  // namespace flywheel::cli
