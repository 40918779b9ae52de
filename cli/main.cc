// build/flywheel: the command-line front end. Each subcommand lives in cmd_*.cc.
#include <cstring>
#include <filesystem>
#include <iostream>
#include <new>
#include <nlohmann/json.hpp>

#include "cli/common.h"

namespace {
const char* kUsage = R"(flywheel - crankshaft dynamics from cylinder pressure to flywheel speed

usage: flywheel <command> [options]      (flywheel <command> --help for details)

commands:
  simulate       periodic steady state of an engine at an operating point
  modal          natural frequencies, mode shapes and damping ratios
  orders         order analysis (0.5, 1, 1.5, ...) of an angle-domain signal
  print-config   annotated config templates, or the parameter registry of a config
  synth          make a synthetic campaign (raw records, angle-domain data, truth)
  import         raw instrument records to angle-domain operating-point data
  spacing        wheel spacing errors from a motored record
  fit            calibrate model parameters to measured flywheel speed (Ceres)
  check          CI gate: run a fit and test its quality against thresholds
  sensitivity    normalised sensitivities of the speed orders to every parameter
  diagnose       where the model-measurement gap lies and which unmodelled effect causes it
  cylinders      which cylinder is off, by how much, with what confidence, from flywheel speed
  batch          many jobs (fit, check, ...) over MPI ranks, or one after another
  report         a self-contained HTML report (plots) of the JSON results above

exit codes: 0 success, 1 a check gate failed, 2 bad input or usage, 3 numerical failure
)";
}  // namespace

int main(int argc, char** argv) {
  using namespace flywheel::cli;
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h")) {
    std::cout << kUsage;
    return argc < 2 ? kBadInput : kOk;
  }
  const std::string cmd = argv[1];
  try {
    if (cmd == "simulate") return RunSimulate(argc - 1, argv + 1);
    if (cmd == "modal") return RunModal(argc - 1, argv + 1);
    if (cmd == "orders") return RunOrders(argc - 1, argv + 1);
    if (cmd == "print-config") return RunPrintConfig(argc - 1, argv + 1);
    if (cmd == "synth") return RunSynth(argc - 1, argv + 1);
    if (cmd == "import") return RunImport(argc - 1, argv + 1);
    if (cmd == "spacing") return RunSpacing(argc - 1, argv + 1);
    if (cmd == "fit") return RunFit(argc - 1, argv + 1);
    if (cmd == "check") return RunCheck(argc - 1, argv + 1);
    if (cmd == "sensitivity") return RunSensitivity(argc - 1, argv + 1);
    if (cmd == "diagnose") return RunDiagnose(argc - 1, argv + 1);
    if (cmd == "cylinders") return RunCylinders(argc - 1, argv + 1);
    if (cmd == "batch") return RunBatch(argc - 1, argv + 1);
    if (cmd == "report") return RunReport(argc - 1, argv + 1);
    std::cerr << "flywheel: unknown command '" << cmd << "'\n\n" << kUsage;
    return kBadInput;
  } catch (const flywheel::InputError& e) {
    std::cerr << "flywheel: error: " << e.what() << "\n";
    return kBadInput;
  } catch (const UsageError& e) {
    std::cerr << "flywheel " << cmd << ": " << e.what() << " (see --help)\n";
    return kBadInput;
  } catch (const std::bad_alloc&) {
    std::cerr << "flywheel: error: out of memory (an input beyond the limits in the README?)\n";
    return kNumerical;
  } catch (const std::filesystem::filesystem_error& e) {
    std::cerr << "flywheel: error: " << e.path1().string() << ": expected a readable or writable path, found an "
              << "error of the file system (" << e.code().message() << ")\n";
    return kBadInput;
  } catch (const nlohmann::json::exception&) {
    std::cerr << "flywheel: error: an input holds a JSON value of an unexpected type (not caught by its loader; "
                 "please report the file)\n";
    return kBadInput;
  } catch (const std::exception& e) {
    std::cerr << "flywheel: error: " << e.what() << "\n";
    return kBadInput;
  }
}
