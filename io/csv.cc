#include "io/csv.h"

#include <cmath>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "io/errors.h"
#include "io/limits.h"
#include "io/paths.h"

namespace flywheel {

AngleSignal ReadAngleSignalCsv(const std::string& file, const std::string& col, const std::string& acol) {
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
  AngleSignal s;
  std::vector<double>& x = s.value;
  std::vector<double>& th = s.angle_deg;
  int lineno = 1;
  auto read_number = [](const std::string& t, double* v) {
    const char* c = t.c_str();
    char* end = nullptr;
    *v = std::strtod(c, &end);
    if (end == c) return false;
    while (*end == ' ' || *end == '\t' || *end == '\r') ++end;
    return *end == '\0';
  };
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
    double xv = 0.0, tv = 0.0;
    if (!read_number(fields[ic], &xv) || !read_number(fields[ia], &tv))
      throw InputError(file, "line " + std::to_string(lineno), "numbers in columns " + col + " and " + acol, line);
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
  s.cycles = static_cast<int>(std::lround(cycles_d));
  if (s.cycles < 1 || std::abs(cycles_d - s.cycles) > 1e-6)
    throw InputError(file, acol, "samples covering whole 720 deg cycles", std::to_string(th.size() * step) + " deg");
  return s;
}

}  // namespace flywheel
