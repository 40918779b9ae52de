// Processing (measure stage): raw instrument records to angle-domain signals, as
// chapter 3 of the thesis does, with its pitfalls handled:
//   - mark time stamps → crank angle ↔ time map (trigger / virtual bore located; the
//     cycle's phase from the synchronised pressure, since speed alone cannot tell the
//     two revolutions apart);
//   - speed as Δθ/Δt placed at mid-angle (eqs. 3.8–3.10): the MEAN speed over each
//     interval, labelled so (a fit must average its simulation the same way);
//   - pressure samples mapped to angle by interpolating between mark times (3.5–3.7),
//     converted with the chain's gain, pegged to the exhaust pressure, resampled;
//   - spacing errors of the wheel estimated from a record whose true motion the model
//     computes (a motored record), and compensated;
//   - the resolution of the time stamps (clock and storage format, e.g. REAL32 late in
//     a record) carried into the uncertainty, never silently differenced;
//   - cycle averaging with the standard deviation of the cycle mean per sample,
//     floored at the resolution bound, and the lag-1 correlation of neighbours.
#pragma once

#include <stdexcept>
#include <string>
#include <vector>

namespace flywheel {

// Bad raw data (backwards or repeated stamps, gaps, missing trigger, too short, NaN,
// pressure never near the exhaust pressure). Carries the sample position; the io layer
// adds the file and turns it into an InputError.
struct RawDataError : std::runtime_error {
  RawDataError(std::string channel, long long index, std::string what)
      : std::runtime_error(channel + " sample " + std::to_string(index) + ": " + what),
        channel(std::move(channel)), index(index), detail(std::move(what)) {}
  std::string channel;
  long long index;
  std::string detail;
};

// Time-stamp resolution: the clock period and the spacing of the storage format at
// each stamp (for REAL32: the float's ulp at that value). [s]
double StampResolution(double t, double clock, bool real32);

// A mark sequence with its angles: mark i at angle angle0 + i·pitch (+ spacing
// correction), time t[i].
struct AngleMap {
  std::vector<double> t;        // [s]
  std::vector<double> angle;    // [rad] nominal, absolute, 0 = a TDC of cylinder 1 (labels)
  std::vector<double> resolution;  // per stamp [s]
  std::vector<double> correction;  // [rad] spacing correction per mark (empty: none);
                                   // the mark's true angle is angle + correction
  double True(size_t i) const { return angle[i] + (correction.empty() ? 0.0 : correction[i]); }
};

// Checks stamps: finite, strictly increasing, no gap larger than gap_factor × the
// median interval (a missing mark). Throws RawDataError naming the sample.
void CheckStamps(const std::vector<double>& t, const std::string& channel, double gap_factor = 1.8);

// Builds the angle map of a pulse train with a once-per-revolution trigger at
// trigger_angle: pulses after the first trigger get angle trigger_angle + k·pitch.
AngleMap MapFromTrigger(const std::vector<double>& pulses, const std::vector<double>& triggers,
                        double pitch, double trigger_angle, double clock, bool real32,
                        const std::string& channel);

// Builds the angle map of an S6 record: ticks are differences at `clock`, the first
// from TDC of cylinder 1, 60 bores per revolution.
AngleMap MapFromS6(const std::vector<long long>& ticks, int bores, double clock);

// Applies a spacing correction: correction[k] [rad] added to the angle of mark k mod
// marks_per_rev (marks counted from angle 0).
void ApplySpacingCorrection(AngleMap* map, const std::vector<double>& correction, double pitch);

// Shifts the map by 2π if the synchronised pressure says the first revolution is
// the gas-exchange one: the cylinder (phase ψ) must peak near its firing TDC.
// pressure_time/pressure: raw samples (any offset); returns the shift applied (0 or 2π).
double PhaseFromPressure(AngleMap* map, const std::vector<double>& pressure_time,
                         const std::vector<double>& pressure, double cylinder_phase);

// Interval-mean speed: for each interval, (Δθ/Δt) at mid-angle, and the bound on its
// error from the two stamps' resolutions (eq. 3.2 generalised).
struct IntervalSpeed {
  std::vector<double> angle;   // mid-interval [rad]
  std::vector<double> speed;   // [rad/s]
  std::vector<double> resolution;  // ± bound from stamp resolution [rad/s]
};
IntervalSpeed SpeedFromMap(const AngleMap& map);

// Cycle averaging of interval speed over the whole cycles in the record: samples at
// the same angle mod 4π are averaged.
struct CycleAverage {
  std::vector<double> angle;   // [rad] in [0, 4π), mid-interval
  std::vector<double> mean;    // [rad/s]
  std::vector<double> sigma;   // std of the cycle mean [rad/s], floored (see below)
  std::vector<double> floor;   // resolution floor used [rad/s]
  int cycles = 0;
  double lag1_correlation = 0; // of cycle-to-cycle deviations between neighbours
  long long low_resolution_samples = 0;  // samples whose stamp resolution dominates
};
// floor per sample: the stamp-resolution bound divided by √(3·cycles) (a uniform error of
// half-width b has std b/√3; averaged over K cycles) — never zero.
CycleAverage AverageCycles(const IntervalSpeed& s, int samples_per_cycle);

// Pressure from the chain's voltage: p = (u − offset)/gain, mapped to angle by
// interpolating between the marks (eqs. 3.5–3.7), pegged per cycle so that its
// lowest value equals p_exhaust (3.3.1), and averaged over cycles on a uniform grid
// of `step` [rad] over the cylinder's own angle (0 = its firing TDC).
struct AnglePressure {
  std::vector<double> angle;      // own angle [rad], uniform, [0, 4π)
  std::vector<double> pressure;   // cycle mean [Pa]
  std::vector<double> sigma;      // std of the cycle mean [Pa]
  std::vector<double> peg_offset; // per cycle: the offset pegging removed [Pa]
  int cycles = 0;
};
AnglePressure PressureToAngle(const AngleMap& map, const std::vector<double>& time,
                              const std::vector<double>& voltage, double gain,
                              double cylinder_phase, double p_exhaust, double step);

// Spacing-error estimate from a record whose true interval-mean speed is known
// (motored record simulated by the model): ε_k = (ω_true Δt − Δθ) per mark, averaged
// over revolutions; returns correction [rad] per mark position (Σ = 0).
std::vector<double> EstimateSpacing(const AngleMap& map, const std::vector<double>& true_speed_at_mid,
                                    int marks_per_rev);

}  // namespace flywheel
