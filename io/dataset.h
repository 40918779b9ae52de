// Datasets (io stage): raw records, angle-domain operating points, campaigns and the
// synthesis configs that make them. Formats documented in datasets/README.md.
#pragma once

#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "measure/campaign.h"
#include "measure/processing.h"

namespace flywheel {

// ---- angle-domain operating point ------------------------------------------------------
struct SpeedSignal {
  std::string instrument;                          // "s6", "rotec", "indiscope"
  std::string body;                                // the mass that carries the marks
  std::string kind = "interval_mean";              // the mean speed over each mark interval, at mid-angle
  double interval = 0.0;                           // mark interval [rad]
  std::vector<double> angle, speed, sigma, floor;  // [rad], [rad/s]
  int cycles = 0;
  double lag1_correlation = 0.0;
  long long low_resolution_samples = 0;
  double bound = 0.0;  // eq. (3.2) peak-to-peak bound at the mean speed [rad/s]
  std::string note;
};
struct PressureSignal {
  int cylinder = 0;                     // 1-based
  double step = 0.0;                    // [rad], own angle 0 = its firing TDC
  std::vector<double> pressure, sigma;  // [Pa]
  int cycles = 0;
  double peg_offset_mean = 0.0;  // [Pa]
  // Systematic uncertainties common to the whole curve (standard uncertainties, what a fit
  // takes as its pressure nuisances' prior σ; 0 = not stated): of the pegged offset [Pa]
  // (the pegging assumption and the pegs' own error), of the chain's gain (relative) and
  // of the pressure-to-angle phase [rad].
  double systematic = 0.0, systematic_scale_rel = 0.0, systematic_phase = 0.0;
};
struct PointDataset {
  std::string file;  // where it was read from ("" when built in memory); not written
  std::string name, engine;
  double speed_rpm = 0, load_torque = 0, load_fraction = -1;
  double exhaust_pressure = 0, boost_pressure = 0;
  std::vector<double> fuel_mg;
  std::vector<PressureSignal> pressure;
  std::vector<SpeedSignal> speed;
  nlohmann::json provenance = nlohmann::json::object();
};
nlohmann::json PointToJson(const PointDataset& d);
PointDataset PointFromJson(const nlohmann::json& j, const std::string& file);
PointDataset ReadPoint(const std::string& path);

// A PressureSet from a dataset's measured cylinder, replicated to all cylinders.
PressureSet PressureFromPoint(const PointDataset& d, int num_cylinders, int cylinder = 0);

// The operating point a dataset describes: its mean speed, load and measured pressure
// (replicated to all cylinders), friction by energy balance.
OperatingPoint OperatingPointFromDataset(const PointDataset& d, int num_cylinders);

// One point of a campaign index (campaign.json, written by WriteCampaign): its name,
// dataset file (resolved against the index's folder), speed, load fraction and whether
// it is motored.
struct CampaignEntry {
  std::string name, file;
  double speed_rpm = 0.0, load_fraction = -1.0;
  bool motored = false;
};
// The points of a campaign index, in its order (possibly none).
std::vector<CampaignEntry> ReadCampaignIndex(const std::string& path);

// ---- raw records -----------------------------------------------------------------------
// Stated allowances of the pressure chain where the raw record states none (its pressure
// section's peg_uncertainty_bar, gain_uncertainty_rel, phase_uncertainty_deg): the
// pegging assumption (lowest pressure = exhaust pressure, thesis 3.3.1: "close to"),
// the charge amplifier's calibration, the TDC / crank-twist phase of the mapping.
inline constexpr double kDefaultPegUncertaintyBar = 0.2;
inline constexpr double kDefaultGainUncertaintyRel = 0.01;
inline constexpr double kDefaultPhaseUncertaintyDeg = 0.1;

// A channel's values and whether they were stored as REAL32 (resolution matters).
struct RawChannel {
  std::vector<double> values;
  bool real32 = false;
  std::string where;  // "file:channel" for messages
};
struct RawRecord {
  std::string file;     // the record's JSON
  nlohmann::json meta;  // the whole metadata object
  bool has_s6 = false, has_rotec = false, has_pressure = false;
  RawChannel s6_ticks, rotec_pulses, rotec_trigger, pressure_time, pressure_voltage;
};
RawRecord ReadRawRecord(const std::string& path);

// Raw records to the angle domain (`flywheel import`). The engine config gives the
// cylinder phases; spacing: optional per-instrument corrections (rad per mark).
struct ImportOptions {
  std::map<std::string, std::vector<double>> spacing;  // instrument → correction
  std::string spacing_file;                            // where spacing came from (messages)
  double pressure_step_deg = 0.5;
  // Rotec with the extrapolating scaler: keep every n-th pulse, those that coincide with
  // a tooth (5 for 1800 pulses on 720 teeth). 1 keeps all, extrapolation error included.
  int rotec_decimate = 5;
};
PointDataset ImportRecord(const RawRecord& raw, const EngineModel& engine, const ImportOptions& opt);

// ---- synthesis (`flywheel synth`) --------------------------------------------------------
struct SynthConfig {
  std::string file, name, description;
  std::string truth_engine;  // absolute path
  InstrumentSet instruments;
  SynthOptions options;
  std::vector<SynthPoint> points;
  bool write_raw = true;                                 // raw records (DAT) besides the angle-domain points
  std::string raw_format = "dat";                        // dat | csv
  double rotec_spacing_rms = 0.0, s6_spacing_rms = 0.0;  // [rad], drawn from the seed
  int reference_pressure_cylinder = 0;                   // no pressure chain: carry this cylinder's synthesised trace
  // If set: the engine config with which the campaign's motored point is modelled to
  // estimate the wheels' spacing errors (written to spacing.json); the fired points are
  // then imported with that compensation, as a user would.
  std::string spacing_model;
};
SynthConfig LoadSynthConfig(const std::string& path);

// Writes a campaign into out_dir (created): campaign.json, points/<name>.json,
// raw/<name>.json + DAT/CSV files, truth/<name>.json. Every file is written to a
// staging folder and the folder renamed into place, so a failure leaves nothing.
// Returns the number of points; throws InputError / std::runtime_error.
int WriteCampaign(const SynthConfig& cfg, const std::string& out_dir, bool verbose);

}  // namespace flywheel

namespace flywheel {

// Spacing errors of each instrument's wheel from a motored record (`flywheel spacing`):
// the model, driven by the record's own measured pressure at the record's measured mean
// speed (over its whole cycles; the stated speed_rpm does not enter) and
// load (energy balance for friction), predicts the true interval-mean speed at every mark
// interval; the measured intervals' excess angle, averaged over the record's
// revolutions, is the wheel's spacing error (fixed in the body, so it repeats every
// revolution and cannot be told from real motion in a fired record). Returns the
// correction per instrument (rad per mark, Σ = 0) to pass to ImportRecord.
struct SpacingEstimate {
  std::map<std::string, std::vector<double>> correction;
  std::map<std::string, double> rms;  // [rad]
};
SpacingEstimate EstimateSpacingFromMotored(const RawRecord& raw, const EngineConfig& engine,
                                           const SolverOptions& solver);

// The spacing file (format "flywheel-spacing/1"): per instrument ("s6", "rotec") the
// angle correction [rad] added to each mark's nominal angle (mark 0 at angle 0), with
// the number of marks per revolution and the record it was estimated from; a note.
using SpacingCorrection = std::map<std::string, std::vector<double>>;
nlohmann::json SpacingToJson(const SpacingCorrection& correction, const std::string& note, const std::string& source);
// Writes it atomically.
void WriteSpacing(const std::string& file, const SpacingCorrection& correction, const std::string& note,
                  const std::string& source);
// Reads it strictly (InputError naming the file and key).
SpacingCorrection ReadSpacing(const std::string& file);

}  // namespace flywheel
