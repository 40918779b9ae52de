// HTML reports (issue 12), part 1: the JSON results of simulate, modal, fit, check,
// sensitivity and diagnose turned into report sections — Vega-Lite plot specs with their
// data inline, tables and facts. Pure functions of the result JSON (no files, no HTML),
// so that the conversion is unit-tested on its own (tests/report_test.cc).
//
// Units on every axis are the project's: crank angle [deg], speed [rpm], order, Hz.
// Plots that exist once per operating point (or block, case, step) are one chart whose
// data holds every point and whose parameter `sel` is bound to a selector: a 20-point,
// two-instrument fit gives one selector of 40 blocks, not 40 charts.
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

namespace flywheel::report {

struct Plot {
  std::string id;       // unique in a report ("fit-trace"); the HTML element is data-plot=id
  std::string title;    // what it shows (also the spec's title)
  std::string caption;  // how to read it (may be empty)
  nlohmann::json spec;  // Vega-Lite, data inline
};

struct Table {
  std::string id, title;
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> rows;
  std::vector<std::string> row_class;  // per row: "" or "bad" (a failed check, a bound hit)
};

struct Section {
  std::string kind;  // simulate, modal, fit, check, sensitivity, diagnose
  std::string file;  // the result file read ("" for a command's own --report)
  std::string title;
  std::vector<std::pair<std::string, std::string>> facts;  // command, config, campaign, engine, ...
  std::vector<std::string> warnings;
  std::vector<Plot> plots;
  std::vector<Table> tables;
};

// The kind of a result from its "format" key (or, for simulate and modal results written
// before they had one, from its keys). InputError naming the file otherwise.
std::string ResultKind(const nlohmann::json& result, const std::string& file);

// One section per result; InputError (file, key path, expected) when a key the section
// needs is missing or of the wrong type. `id_prefix` keeps plot ids unique when a report
// holds two results of one kind ("" for the first).
Section BuildSection(const nlohmann::json& result, const std::string& file, const std::string& id_prefix = "");

Section SimulateSection(const nlohmann::json& result, const std::string& file, const std::string& id_prefix = "");
Section ModalSection(const nlohmann::json& result, const std::string& file, const std::string& id_prefix = "");
Section FitSection(const nlohmann::json& result, const std::string& file, const std::string& id_prefix = "");
Section CheckSection(const nlohmann::json& result, const std::string& file, const std::string& id_prefix = "");
Section SensitivitySection(const nlohmann::json& result, const std::string& file, const std::string& id_prefix = "");
Section DiagnoseSection(const nlohmann::json& result, const std::string& file, const std::string& id_prefix = "");

// The residual order amplitudes' white-noise unit of a fit block: σ_rms·√(2/N) (the
// standard deviation of a Fourier coefficient of N samples of noise σ); an amplitude A of
// the residual then has χ² = (A/unit)² with 2 degrees of freedom under white noise.
double OrderNoiseUnit(const std::vector<double>& sigma_rpm);

}  // namespace flywheel::report
