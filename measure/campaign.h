// Synthetic campaigns (measure stage): a truth engine (any model variant), pressure
// synthesised per cylinder and cycle, the motion integrated over consecutive cycles,
// and what each instrument records. No files here: io/dataset writes them.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "measure/instruments.h"
#include "model/combustion.h"
#include "model/engine.h"

namespace flywheel {

struct InstrumentSet {
  bool s6 = true;
  S6Setup s6_setup;
  std::string s6_body = "flywheel";
  bool rotec = false;
  RotecSetup rotec_setup;
  std::string rotec_body = "flywheel";  // the disc where the truth models one
  bool pressure = true;
  PressureChainSetup pressure_setup;
  std::string exhaust_note;  // provenance text
};

struct SynthPoint {
  std::string name;
  double speed_rpm = 1500;
  double load_fraction = 1.0;
  std::map<int, double> fuel_offset_mg;  // per cylinder (1-based), e.g. {5: -50}
  bool motored = false;                  // no fuel; the dynamometer drives the engine
};

struct SynthOptions {
  int cycles = 8;         // recorded cycles
  int warmup_cycles = 2;  // integrated before recording (from the periodic state)
  double motion_step_deg = 0.1;
  CycleVariation variation;
  std::uint64_t seed = 1;
  // The truth's integration: auto with RK4 as its fixed-step scheme (ABM4, auto's own
  // choice, is faster, but RK4's error at the certified step counts is about half ABM4's,
  // and the bundled datasets were made with RK4: `make datasets` reproduces them).
  SolverOptions solver = [] {
    SolverOptions o;
    o.auto_scheme = FixedScheme::kRk4;
    return o;
  }();
};

// Everything one synthesised operating point produced.
struct SynthPointResult {
  SimStatus status;
  SynthPoint point;
  double load_torque = 0.0;       // on the truth's load mass, in its frame [N m]
  double brake_torque = 0.0;      // engine (crank) brake torque [N m]
  double friction_torque = 0.0;   // from the synthesis friction model [N m]
  double exhaust_pressure = 0.0;  // mean-value signal [Pa]
  double boost_pressure = 0.0;    // [Pa]
  std::vector<double> fuel_mg;    // per cylinder, per cycle (nominal)
  double peak_pressure = 0.0;     // nominal, measured cylinder [Pa]
  double friction_scale = 1.0;    // the truth's energy balance
  double mean_speed = 0.0;        // over the recorded cycles [rad/s]
  // Records.
  std::vector<int64_t> s6_ticks;
  RotecRecord rotec;
  PressureRecord pressure;
  // Truth, for tests and datasets' provenance: the cycle-mean interval-mean speed of
  // the true motion at each instrument's mark intervals (perfect wheel, perfect clock),
  // and the cycle-mean true pressure of the measured cylinder over its own angle.
  std::vector<double> truth_s6_speed;     // per 6° interval over one cycle (120)
  std::vector<double> truth_rotec_speed;  // per pulse interval over one cycle
  std::vector<double> truth_pressure;     // on a 0.5° grid (1440 points) [Pa]
  PressureSet mean_pressure;              // nominal traces (no cycle variation)
};

// Synthesises one operating point on the truth model. The truth's geometry drives the
// pressure synthesis; the map's load fraction is of the D12-like full-load curve.
// Numerical failure is reported in status.
SynthPointResult SynthesizePoint(const EngineModel& truth, const std::vector<double>& params, const SynthPoint& pt,
                                 const InstrumentSet& inst, const SynthOptions& opt);

// The truth model's throw (mass) of a cylinder and its phase.
int ThrowOf(const EngineModel& m, int cylinder_1based);

}  // namespace flywheel
