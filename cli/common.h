// Shared helpers for the thin CLI subcommands: argument parsing, exit codes, loading.
#pragma once

#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/errors.h"
#include "io/paths.h"

namespace flywheel::cli {

enum ExitCode { kOk = 0, kGateFailed = 1, kBadInput = 2, kNumerical = 3 };

// Thrown for usage errors (exit 2).
struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// --key value / --flag parser. `flags` take no value.
struct Args {
  std::vector<std::string> positional;
  std::map<std::string, std::string> options;
  bool Has(const std::string& k) const { return options.count(k) > 0; }
  std::string Get(const std::string& k, const std::string& d = "") const {
    auto it = options.find(k);
    return it == options.end() ? d : it->second;
  }
  double GetDouble(const std::string& k, double d) const;
  // A whole number in [lo, hi]; UsageError otherwise (2.5 is not truncated).
  long long GetInt(const std::string& k, long long d, long long lo, long long hi) const;
};
Args ParseArgs(int argc, char** argv, const std::vector<std::string>& value_options,
               const std::vector<std::string>& flags);

// Loads the engine, the operating point (--op, else the engine's default) and the
// solver settings (--solver, else defaults; --step-deg overrides the output step).
struct Loaded {
  EngineConfig engine;
  OperatingPoint op;
  SolverOptions solver;
};
Loaded LoadCase(const Args& a, bool need_op);

// The outputs of a command, checked before any work (see io/paths.h); --force lifts the
// no-clobber rule, never the others.
OutputPlan Outputs(const Args& a);
// PREFIX + ext, or "" when the prefix names no file (empty, a folder, ".").
std::string PrefixFile(const std::string& prefix, const std::string& ext);

int RunSimulate(int argc, char** argv);
int RunModal(int argc, char** argv);
int RunOrders(int argc, char** argv);
int RunPrintConfig(int argc, char** argv);
int RunSynth(int argc, char** argv);
int RunImport(int argc, char** argv);
int RunSpacing(int argc, char** argv);
int RunFit(int argc, char** argv);
int RunCheck(int argc, char** argv);
int RunSensitivity(int argc, char** argv);
int RunDiagnose(int argc, char** argv);
int RunCylinders(int argc, char** argv);  // cli/cmd_cylinders.cc (issue 15)
int RunBatch(int argc, char** argv);
// flywheel report, and the --report FILE option of simulate, modal, fit, check, sensitivity
// and diagnose (cli/cmd_report.cc): PlanReport adds FILE to the plan; WriteCommandReport
// writes the HTML report of the command's JSON results (nothing without --report).
int RunReport(int argc, char** argv);
void PlanReport(const Args& a, OutputPlan* plan);
void WriteCommandReport(const Args& a, int argc, char** argv, const std::vector<nlohmann::json>& results);
// flywheel check on a flywheel-diagnose/1 config (cli/cmd_check_diagnosis.cc).
bool IsDiagnosisCheck(const nlohmann::json& j);
int RunDiagnosisCheck(const std::string& path, const nlohmann::json& j, const std::string& junit, bool quiet);

}  // namespace flywheel::cli
