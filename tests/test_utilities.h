// Helpers shared by the tests: source paths, the flywheel command-line runner, and the
// tight solver settings of the model-equivalence tests.
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <string>

#include "model/simulator.h"

namespace flywheel_test {

// A path in the source tree.
inline std::string Src(const std::string& rel) {
  return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel;
}
inline std::string Q(const std::string& s) {
  return "'" + s + "'";
}  // paths here hold no quotes

struct CliResult {
  int code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};

#ifdef FLYWHEEL_CLI
// Runs `flywheel ARGS` from the source root; returns exit code, stdout and stderr.
inline CliResult RunFlywheel(const std::string& args) {
  static int counter = 0;
  namespace fs = std::filesystem;
  const std::string errfile =
      (fs::temp_directory_path() / ("flywheel_cli_err_" + std::to_string(::getpid()) + "_" + std::to_string(counter++)))
          .string();
  const std::string cmd = "cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + Q(FLYWHEEL_CLI) + " " + args + " 2>" + Q(errfile);
  CliResult r;
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return r;
  char buf[8192];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.out.append(buf, n);
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  std::ifstream e(errfile);
  std::stringstream ss;
  ss << e.rdbuf();
  r.err = ss.str();
  std::error_code ec;
  fs::remove(errfile, ec);
  return r;
}
#endif

inline std::string ReadText(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// Solver settings for comparisons of model variants at the rounding level. The periodic
// solver's residual cannot go below the cycle map's integration noise (measured on
// d12_simple: ≈ 2e-5 rad/s at rtol 1e-8, 4e-7 at 1e-10, 5e-8 at 1e-11), so rtol is 1e-11
// (absolute tolerances scaled alike) and the speed tolerance 1e-7 rad/s ≈ 1e-6 rpm, angle
// 1e-9 rad. Two solves that take different chord paths to the same orbit then agree to
// ~1e-6 rpm, and bit-identical ones exactly.
inline flywheel::SolverOptions TightOptions() {
  flywheel::SolverOptions o;
  o.rtol = 1e-11;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-13;
  o.atol_speed = 1e-10;
  o.atol_time = 1e-14;
  o.pss_tol_speed = 1e-7;
  o.pss_tol_angle = 1e-9;
  return o;
}

}  // namespace flywheel_test
