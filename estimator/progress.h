// One progress style for the estimator's long runs (fit, sensitivity, diagnosis): a
// callback that receives one line of text per step (an iteration, a point, a stage). The
// library never prints itself; with no callback set, a run whose `progress` flag is on
// writes the line to stderr prefixed with its stage ("fit: …"), as the CLI shows it.
#pragma once

#include <cstdio>
#include <functional>
#include <string>

namespace flywheel {

using ProgressCallback = std::function<void(const std::string& line)>;

inline void ReportProgress(const ProgressCallback& cb, bool on, const char* stage, const std::string& line) {
  if (cb)
    cb(line);
  else if (on)
    std::fprintf(stderr, "%s: %s\n", stage, line.c_str());
}

}  // namespace flywheel
