// Reading an angle-domain signal from a CSV file (io stage): a header line naming the
// columns, then one sample per line, comma-separated (what `flywheel simulate --out`
// writes). Strict: InputError naming the file and line.
#pragma once

#include <string>
#include <vector>

namespace flywheel {

struct AngleSignal {
  std::vector<double> value;      // the signal column
  std::vector<double> angle_deg;  // the angle column [deg], uniform steps
  int cycles = 0;                 // whole 720° cycles covered
};

// Reads columns `column` and `angle_column`; requires at least 8 samples, uniform angle
// steps and whole 720° cycles.
AngleSignal ReadAngleSignalCsv(const std::string& file, const std::string& column, const std::string& angle_column);

}  // namespace flywheel
