// HTML reports (issue 12), part 2: one self-contained HTML file from report sections.
// The plotting library (Vega and Vega-Lite, embedded in the binary at build time) and
// every plot's spec and data are inlined: the file opens offline, from a file.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "report/plot_specs.h"

namespace flywheel::report {

// Who made the report: shown at its top.
struct Provenance {
  std::string command;              // the command line that wrote the report
  std::vector<std::string> inputs;  // the result files read (empty for a command's --report)
};

// The whole page. Plot ids must be unique across sections (std::invalid_argument otherwise).
std::string RenderHtml(const std::vector<Section>& sections, const Provenance& prov);

// Versions built in: "0.12.0", "6.4.0", "6.5.0".
const char* ProjectVersion();
const char* VegaVersion();
const char* VegaLiteVersion();
// Bytes of the inlined library (both bundles) in every report.
std::size_t LibraryBytes();

// "flywheel" and argv[0..argc) (a subcommand's argv: argv[0] is its name) as one string,
// arguments with spaces or shell characters single-quoted.
std::string CommandLine(int argc, char** argv, const std::string& program = "flywheel");

// Writes the report for a command's --report FILE (atomically; the caller has checked
// FILE with its OutputPlan before any work).
void WriteReport(const std::string& path, const std::vector<Section>& sections, const Provenance& prov);

}  // namespace flywheel::report
