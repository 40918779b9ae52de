// flywheel orders: order analysis of an angle-domain signal in a CSV file.
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>

#include "cli/common.h"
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
  std::istringstream f(ReadInputFile(file, "a readable CSV file", kMaxTextFileBytes));
  std::string line;
  if (!std::getline(f, line)) throw InputError(file, "line 1", "a header line", "an empty file");
  std::vector<std::string> hdr;
  {
    std::stringstream ss(line);
    std::string h;
    while (std::getline(ss, h, ',')) hdr.push_back(h);
  }
  int ic = -1, ia = -1;
  for (size_t i = 0; i < hdr.size(); ++i) {
    if (hdr[i] == col) ic = static_cast<int>(i);
    if (hdr[i] == acol) ia = static_cast<int>(i);
  }
  if (ic < 0) throw InputError(file, "line 1", "a column named \"" + col + "\"", "columns " + line);
  if (ia < 0) throw InputError(file, "line 1", "an angle column named \"" + acol + "\"", "columns " + line);
  std::vector<double> x, th;
  int lineno = 1;
  while (std::getline(f, line)) {
    ++lineno;
    if (line.empty()) continue;
    std::stringstream ss(line);
    std::string v;
    std::vector<std::string> fields;
    while (std::getline(ss, v, ',')) fields.push_back(v);
    if (fields.size() != hdr.size())
      throw InputError(file, "line " + std::to_string(lineno), std::to_string(hdr.size()) + " fields",
                       std::to_string(fields.size()));
    auto read_number = [](const std::string& s, double* v) {
      const char* c = s.c_str();
      char* end = nullptr;
      *v = std::strtod(c, &end);
      if (end == c) return false;
      while (*end == ' ' || *end == '\t' || *end == '\r') ++end;
      return *end == '\0';
    };
    double xv = 0.0, tv = 0.0;
    if (!read_number(fields[ic], &xv) || !read_number(fields[ia], &tv))
      throw InputError(file, "line " + std::to_string(lineno),
                       "numbers in columns " + col + " and " + acol, line);
    if (!std::isfinite(xv) || !std::isfinite(tv))
      throw InputError(file, "line " + std::to_string(lineno), "finite numbers", line);
    x.push_back(xv);
    th.push_back(tv);
  }
  if (th.size() < 8) throw InputError(file, "", "at least 8 samples", std::to_string(th.size()));
  const double step = th[1] - th[0];
  for (size_t k = 1; k < th.size(); ++k)
    if (std::abs(th[k] - th[k - 1] - step) > 1e-6 * std::abs(step) + 1e-9)
      throw InputError(file, "line " + std::to_string(k + 2), "uniform angle steps of " + std::to_string(step) + " deg",
                       std::to_string(th[k] - th[k - 1]));
  const double cycles_d = th.size() * step / 720.0;
  const int cycles = static_cast<int>(std::lround(cycles_d));
  if (cycles < 1 || std::abs(cycles_d - cycles) > 1e-6)
    throw InputError(file, acol, "samples covering whole 720 deg cycles",
                     std::to_string(th.size() * step) + " deg");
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
  std::printf("%s over %d cycle(s): mean %.6g\n%8s %14s %12s\n", col.c_str(), cycles, S.mean, "order",
              "amplitude", "phase_deg");
  for (const auto& o : S.orders)
    std::printf("%8.1f %14.6g %12.3f\n", o.order, o.amplitude, o.phase * 180.0 / M_PI);
  return kOk;
}

}  // namespace flywheel::cli
