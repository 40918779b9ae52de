// Instrument models, forward direction (measure stage): the true motion in, what the
// instrument records out. Chapter 3 of the thesis; every assumption the thesis could
// not publish is stated here and in datasets/README.md.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include "model/pressure.h"
#include "model/simulator.h"

namespace flywheel {

// The motion of the instrumented bodies over consecutive cycles, sampled on a fine
// uniform grid of the encoder angle. For each body: its absolute angle [rad] and
// speed [rad/s]; t [s] from the record's start.
struct MotionRecord {
  std::vector<double> t;                   // per grid point
  std::vector<std::string> bodies;         // mass names
  std::vector<std::vector<double>> angle;  // [body][point]
  std::vector<std::vector<double>> speed;  // [body][point]
  int cycles = 0;
  int Body(const std::string& name) const;  // index, throws std::out_of_range
  // Time at which body b passes absolute angle a (cubic Hermite in the body's angle
  // with exact slopes dt/dθ = 1/ω; the angle must be monotone, which it is while the
  // body turns forward). Angles outside the record throw std::out_of_range.
  double TimeAt(int b, double a) const;
  // Angle of body b at time t (cubic Hermite in time with slopes ω).
  double AngleAt(int b, double t) const;
};

// Integrates `cycles` consecutive cycles from y0, cycle c driven by pressure[c]
// (cycle-to-cycle variation), recording the named bodies every `step` rad of encoder
// angle. Returns false with the status on numerical failure.
bool RecordMotion(const EngineModel& m, const std::vector<double>& params, const std::vector<PressureSet>& pressure,
                  double load_torque, double friction_scale, const Eigen::VectorXd& y0, double step,
                  const std::vector<std::string>& bodies, const SolverOptions& opt, MotionRecord* rec,
                  SimStatus* status);

// A toothed wheel or bored rim read by a sensor: `teeth` marks per revolution at
// nominal angles zero + 2πk/teeth of the body, each displaced by spacing_error[k] [rad]
// (fixed in the body, so it repeats every revolution).
struct ToothWheel {
  int teeth = 60;
  double zero = 0.0;                    // body angle of mark 0 (0 = TDC of cylinder 1)
  std::vector<double> spacing_error;    // size teeth, or empty for a perfect wheel
  double MarkAngle(long long k) const;  // absolute body angle of the k-th mark from 0
};

// True passage times of the wheel's marks from the first mark at or after the
// record's start to the last one inside it; first_mark receives the index k of the first.
std::vector<double> MarkTimes(const MotionRecord& rec, int body, const ToothWheel& w, long long* first_mark);

// Quantises time stamps to a counter clock: floor(t·f)/f (a time-stamp counter).
std::vector<double> QuantiseToClock(const std::vector<double>& t, double frequency);

// S6 (thesis 3.1.2): 60 bores 6° apart in the flywheel rim, bore 0 virtual at TDC of
// cylinder 1, a 5 MHz counter. Records the time differences between consecutive bore
// positions in counter ticks, the first from TDC of cylinder 1 to the bore 6° later.
// Assumption (not published): the virtual bore's time is the mean of its neighbours'
// (the hardware bridges the gap by halving the 12° interval).
struct S6Setup {
  double clock = 5e6;
  ToothWheel rim{60, 0.0, {}};
};
// Returns ticks; the record starts at the first firing TDC of cylinder 1 in the motion
// (assumption: S6 gets the cycle phase from the engine control unit's cam signal).
std::vector<int64_t> RecordS6(const MotionRecord& rec, int flywheel_body, const S6Setup& s);

// The test-bed disc read by Rotec (3.1.2, 3.3.4): 720 teeth plus a trigger tooth. A
// frequency scaler turns the teeth into 1800 pulses per revolution in real time.
// Its algorithm is not published; modelled (switchable) as:
//   kExtrapolate: pulse m (nominal angle m·360°/1800) is placed by extrapolating the
//     last tooth interval: t = t_k + (α_m − α_k)/(α_k − α_{k−1})·(t_k − t_{k−1}), k the last
//     tooth passed. Acceleration therefore shows up as timing error (noisy speed).
//   kIdeal: pulses at the true passage times of their nominal angles.
//   kTeeth: no scaler; the 720 teeth themselves.
// Time stamps at `clock` (up to 1 GHz); the export to DIAdem REAL32 relative to the
// record's start is the writer's job (it is what produces the cancellation of fig. 3.6).
enum class Scaler { kExtrapolate, kIdeal, kTeeth };
struct RotecSetup {
  double clock = 1e9;
  int pulses_per_rev = 1800;
  Scaler scaler = Scaler::kExtrapolate;
  ToothWheel disc{720, 0.0, {}};
  double trigger_angle = 0.0;  // disc angle of the trigger tooth (from TDC 1)
};
struct RotecRecord {
  std::vector<double> pulse_times;    // [s] from the record's start (clock-quantised)
  std::vector<double> trigger_times;  // [s]
  double pulse_pitch = 0.0;           // nominal angle between pulses [rad]
  long long first_pulse = 0;          // index of the first pulse (angle = index · pitch)
};
RotecRecord RecordRotec(const MotionRecord& rec, int disc_body, const RotecSetup& s);

// Indiscope (3.2): the disc's teeth at 1° with 500 kHz time stamps.
struct IndiscopeSetup {
  double clock = 5e5;
  ToothWheel disc{360, 0.0, {}};
};
std::vector<double> RecordIndiscope(const MotionRecord& rec, int disc_body, const IndiscopeSetup& s);

// Pressure chain (3.3.1): sensor q = a·p + b, charge amplifier u = k·q + m with m
// drifting slowly: u = k·a·p + k·b + m0 + drift·t + noise, sampled at `rate` with its
// own time stamps, quantised by an ADC of `bits` over ±range.
struct PressureChainSetup {
  double gain = 1e-6;    // k·a [V/Pa]: 1 V per 10 bar
  double offset = 0.5;   // k·b + m0 [V]
  double drift = 0.02;   // [V/s]
  double noise = 0.002;  // [V rms]
  double rate = 50e3;    // [Hz]
  int bits = 16;
  double range = 10.0;  // [V]
  int cylinder = 5;     // which cylinder is measured (1-based)
};
struct PressureRecord {
  std::vector<double> time;     // [s]
  std::vector<double> voltage;  // [V]
};
// throw_body: the measured cylinder's throw in the record (crank ratio 1); phase: its ψ;
// per_cycle: the pressure sets RecordMotion drove each encoder cycle with.
PressureRecord RecordPressure(const MotionRecord& rec, int throw_body, double phase,
                              const std::vector<PressureSet>& per_cycle, int cylinder_index,
                              const PressureChainSetup& s, std::mt19937_64* rng);

// Speed-uncertainty bound of eq. (3.2): the peak-to-peak spread of Δθ/Δt when each of
// two time stamps may be off by up to T_s:  Δω = 2 Δθ T_s ω² / (Δθ² − T_s² ω²).
// Δθ [rad], T_s [s], ω [rad/s]; result [rad/s]. A bound, not a standard deviation.
double SpeedUncertaintyBound(double dtheta, double ts, double omega);

}  // namespace flywheel
