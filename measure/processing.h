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
        channel(std::move(channel)),
        index(index),
        detail(std::move(what)) {}
  std::string channel;
  long long index;
  std::string detail;
};

// Time-stamp resolution: the clock period and the spacing of the storage format at
// each stamp (for REAL32: the float's ulp at that value). [s]
double StampResolution(double t, double clock, bool real32);

// Variance of a stamp's rounding error [s²]. A counter of frequency f truncates the true
// time to its period u = 1/f: the error is uniform over one period, variance u²/12. A
// REAL32 export then rounds to the nearest float: uniform over one ulp, variance ulp²/12,
// independent of the first (the ulp is many clock periods). The difference of two stamps
// (an interval) therefore has a triangular error of std u/√6 when both carry u.
double StampVariance(double t, double clock, bool real32);

// A mark sequence with its angles: mark i at angle angle0 + i·pitch (+ spacing
// correction), time t[i].
struct AngleMap {
  std::vector<double> t;           // [s]
  std::vector<double> angle;       // [rad] nominal, absolute, 0 = a TDC of cylinder 1 (labels)
  std::vector<double> resolution;  // per stamp [s]
  std::vector<double> variance;    // per stamp: its rounding error's variance [s²]
                                   // (empty: resolution²/12, a uniform error over one resolution)
  std::vector<double> correction;  // [rad] spacing correction per mark (empty: none);
                                   // the mark's true angle is angle + correction
  double True(size_t i) const { return angle[i] + (correction.empty() ? 0.0 : correction[i]); }
};

// Checks stamps: finite, strictly increasing, no gap larger than gap_factor × the
// median interval (a missing mark). Throws RawDataError naming the sample.
void CheckStamps(const std::vector<double>& t, const std::string& channel, double gap_factor = 1.8);

// Builds the angle map of a pulse train with a once-per-revolution trigger at
// trigger_angle: pulses after the first trigger get angle trigger_angle + k·pitch. Every
// later trigger must fall one whole revolution after the previous one, and the pulses
// may not run on for more than a revolution after the last: a missing trigger is a
// RawDataError on trigger_channel (default: channel + " trigger").
AngleMap MapFromTrigger(const std::vector<double>& pulses, const std::vector<double>& triggers, double pitch,
                        double trigger_angle, double clock, bool real32, const std::string& channel,
                        const std::string& trigger_channel = "");

// Builds the angle map of an S6 record: ticks are differences at `clock`, the first
// from TDC of cylinder 1, 60 bores per revolution.
AngleMap MapFromS6(const std::vector<long long>& ticks, int bores, double clock);

// Applies a spacing correction: correction[k] [rad] added to the angle of mark k mod
// marks_per_rev (marks counted from angle 0).
void ApplySpacingCorrection(AngleMap* map, const std::vector<double>& correction, double pitch);

// Shifts the map by 2π if the synchronised pressure says the first revolution is
// the gas-exchange one: the cylinder (phase ψ) must peak near its firing TDC.
// pressure_time/pressure: raw samples (any offset); returns the shift applied (0 or 2π).
double PhaseFromPressure(AngleMap* map, const std::vector<double>& pressure_time, const std::vector<double>& pressure,
                         double cylinder_phase);

// Interval-mean speed: for each interval, (Δθ/Δt) at mid-angle, the bound on its error
// from the two stamps' resolutions (eq. 3.2 generalised), and the standard deviation of
// that error: δω = −ω δΔt/Δt with var δΔt = var e_a + var e_b (StampVariance), so
// sd = ω √(var e_a + var e_b)/Δt (ω u/(√6 Δt) for two stamps of resolution u).
struct IntervalSpeed {
  std::vector<double> angle;            // mid-interval [rad]
  std::vector<double> speed;            // [rad/s]
  std::vector<double> resolution;       // ± bound from stamp resolution [rad/s]
  std::vector<double> quantisation_sd;  // std of the stamps' rounding error in speed [rad/s]
};
IntervalSpeed SpeedFromMap(const AngleMap& map);

// Cycle averaging of interval speed over the whole cycles in the record: samples at
// the same angle mod 4π are averaged.
struct CycleAverage {
  std::vector<double> angle;  // [rad] in [0, 4π), mid-interval
  std::vector<double> mean;   // [rad/s]
  std::vector<double> sigma;  // std of the cycle mean [rad/s], floored (see below)
  std::vector<double> floor;  // resolution floor used [rad/s]
  int cycles = 0;
  double lag1_correlation = 0;           // of cycle-to-cycle deviations between neighbours
  long long low_resolution_samples = 0;  // samples whose stamp resolution dominates
};
// floor per sample: the standard deviation of the cycle mean that the stamps' rounding
// alone gives, √(Σ_k sd_k²)/K over the K cycles' quantisation_sd (rounding errors of
// different cycles are independent) — never zero.
CycleAverage AverageCycles(const IntervalSpeed& s, int samples_per_cycle);

// Pressure from the chain's voltage: p = (u − offset)/gain, mapped to angle by
// interpolating between the marks (eqs. 3.5–3.7), pegged so that each cycle's lowest
// pressure equals p_exhaust (3.3.1), and averaged over cycles on a uniform grid of
// `step` [rad] over the cylinder's own angle (0 = its firing TDC).
// Pegging, robust to noise and drift:
//   - the lowest pressure is taken at one angle for all cycles, the median over the
//     cycles of the centre of each one's lowest ±kPegHalfWidth window; each cycle's value
//     there is a least-squares quadratic in angle over that window, evaluated at its centre
//     (unbiased by the noise: not the lowest sample, whose noise extreme biases the curve
//     up by ≈ 3.5 σ_noise, nor a minimum the noise chooses);
//   - the chain's offset is taken at that time, and between the pegs of consecutive
//     cycles it is interpolated linearly in time (extrapolated by the nearest segment):
//     a linear drift leaves no ramp within a cycle.
// peg_sigma: the standard error of the common offset of the cycle mean from the pegs'
// fits, √(Σ se_c²)/K.
inline constexpr double kPegHalfWidthDeg = 15.0;
struct AnglePressure {
  std::vector<double> angle;       // own angle [rad], uniform, [0, 4π)
  std::vector<double> pressure;    // cycle mean [Pa]
  std::vector<double> sigma;       // std of the cycle mean [Pa]
  std::vector<double> peg_offset;  // per cycle: the offset pegging removed, at its peg [Pa]
  std::vector<double> peg_angle;   // per cycle: own angle of the peg (the minimum) [rad]
  double peg_sigma = 0.0;          // standard error of the pegs' common offset [Pa]
  double map_phase_error = 0.0;    // bound on the angle map's interpolation error [rad]
  int cycles = 0;
};
AnglePressure PressureToAngle(const AngleMap& map, const std::vector<double>& time, const std::vector<double>& voltage,
                              double gain, double cylinder_phase, double p_exhaust, double step);

// Spacing-error estimate from a record whose true interval-mean speed is known
// (motored record simulated by the model): per whole revolution (mark 0 to mark 0), the
// model's increments ω_true Δt are scaled so that they sum to 2π (the revolution is
// closed: whatever the model's mean speed, the stated speed's error and the angle- vs
// time-mean difference leave no ramp), ε_k = Σ_{i≤k} (s·ω_true Δt − Δθ) is the mark's
// displacement from mark 0, averaged over the revolutions; returns the correction [rad]
// per mark position (Σ = 0). Marks outside whole revolutions are not used.
// virtual_mark (≥ 0): a mark that is not measured but bridged (S6's bore 0, its time the
// mean of its neighbours'): revolutions then run from the mark after it, and its
// correction is the mean of its neighbours' (its bridged time puts it there).
std::vector<double> EstimateSpacing(const AngleMap& map, const std::vector<double>& true_speed_at_mid,
                                    int marks_per_rev, int virtual_mark = -1);

}  // namespace flywheel
