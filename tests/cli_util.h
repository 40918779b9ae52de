// Helpers for tests that run the flywheel command line (shared by the CLI tests).
#pragma once

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <sstream>
#include <string>

namespace flywheel_test {

inline std::string Src(const std::string& rel) { return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel; }
inline std::string Q(const std::string& s) { return "'" + s + "'"; }  // paths here hold no quotes

struct CliResult {
  int code = -1;
  std::string out;  // stdout
  std::string err;  // stderr
};

// Runs `flywheel ARGS` from the source root; returns exit code, stdout and stderr.
inline CliResult RunFlywheel(const std::string& args) {
  static int counter = 0;
  namespace fs = std::filesystem;
  const std::string errfile = (fs::temp_directory_path() / ("flywheel_cli_err_" + std::to_string(::getpid()) + "_" +
                                                            std::to_string(counter++)))
                                  .string();
  const std::string cmd =
      "cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + Q(FLYWHEEL_CLI) + " " + args + " 2>" + Q(errfile);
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

inline std::string ReadText(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

}  // namespace flywheel_test
