// Combustion supervision from flywheel speed alone (estimator stage): which cylinder is
// off, by how much, with what confidence (`flywheel cylinders`, config
// `format: flywheel-cylinders/1`, README "Cylinder imbalance").
//
// Per point, with every other engine parameter at its calibrated value, each cylinder's
// deviation gain g_c and optionally its phase δ_c are fitted to the measured interval-mean
// speeds (the fit's residual blocks, exact Jacobians by CVODES forward sensitivities),
// Gauss–Newton with Levenberg damping. The gain scales the part of the pressure a fuel
// change moves, not the whole trace: p_c = p_ref − D + (1 + g_c)·D, D the combustion
// model's pressure increment of a fuel change (shape "fuel") or the trace's own combustion
// part (shape "mirror"). In the registry this is the split engine (SplitEngine): every
// cylinder twice on its throw with half the crank-slider masses, cylinder n carrying
// p_ref − D and cylinder n + N carrying D, whose cylinder.<n+N>.pressure_gain (and
// _shift) are the estimates. At g = 0 it is the original model.
//
// Identifiability. A common gain is nearly the pressure scale s (exactly so for a gain on
// the whole trace), and a common phase exactly the pressure shift δ: neither is usefully
// visible apart from them. So s (and δ with phases) are fitted too, with the point's stated
// systematics as priors, and the gains carry one constraint (the gauge):
//   - "measured_cylinder": g_m = 0 (δ_m = 0) for the measured cylinder m. Exact when the
//     reference trace is that cylinder's own pressure at this point: its level is the
//     reference's by construction, and s is the sensor's scale error.
//   - "mean": Σ g_c = 0 (Σ δ_c = 0), for a reference trace taken elsewhere (a balanced
//     point): s then carries the point's mean level relative to the reference.
// Gauge-free quantities are reported and decide: each cylinder's work relative to the
// mean of the others, (1 + g_k) / mean_{j≠k}(1 + g_j) − 1, and the test of "all gains
// equal" (χ² of the sum-zero projection, 5 dof for 6 cylinders), which is the same
// number in either gauge.
//
// Decision. Balanced unless that χ² exceeds its (1 − α) quantile. Then forward
// selection: the cylinder whose own offset (the others equal) explains most of the χ²
// is named, then the next, while what is left is still significant at α. Each named
// cylinder's offset relative to the unnamed ones, in % of their indicated work (∮p dV of
// the gained trace), and as injected fuel through the combustion model's fuel ↔ work
// relation (FuelForIndicatedWork at the point's speed and load). Misfire: a named
// cylinder whose estimated work is below misfire_work_fraction of the others'.
//
// Fast path. Built once per point at the balanced model (all g = 0): the exact Jacobian
// of the speed's order coefficients 0.5 … max_order (cos, sin) with respect to the
// coordinates, their noise covariance (σ and AR(1) correlation of the samples) and the
// priors give the generalised-least-squares matrix; folded with the order projection, it
// is one small matrix K from a cycle's samples to the gains: θ = K (speed − speed₀).
#pragma once

#include <Eigen/Dense>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "estimator/fit.h"

namespace flywheel {

struct CylindersSpec {
  std::string name, file, description;
  FitSpec fit;                          // split engine (calibrated), points, instruments, solver
  int cylinders = 0;                    // of the engine (the split engine has twice as many)
  std::string engine_source;            // engine config, or "fit.json (engine X)"
  std::vector<std::string> calibrated;  // "name = value" applied from a fit.json
  // Reference pressure: "own" (each point's own measured cylinder) or a point dataset
  // whose measured trace (a balanced point) every point uses.
  std::string reference = "own";
  std::string reference_file;
  std::string gauge;  // "measured_cylinder" or "mean"
  bool estimate_shift = false;
  // Shape of a cylinder's deviation: "fuel" (the combustion model's pressure increment of
  // a fuel change at the point's speed and load) or "mirror" (the measured trace's own
  // combustion part: the trace minus its compression mirrored over the expansion stroke).
  std::string shape = "fuel";
  double alpha = 0.01;  // false-alarm probability of the balanced test
  // The balanced engine's cylinder-to-cylinder spread of indicated work [% , 1 sigma]:
  // cylinder tolerances and the cycle-to-cycle variation left in the averaged cycles.
  double spread_pct = 1.0;
  double misfire_work_fraction = 0.2;
  double max_order = 6.0;  // fast path orders 0.5 … max_order
  int max_iterations = 20;
  int threads = 2;
  bool fast_path = true;
  bool progress = true;
};

CylindersSpec LoadCylindersSpec(const std::string& path);

// Work ↔ fuel at one point (the combustion model at its speed and load fraction).
struct FuelMap {
  double speed_rpm = 0.0, load_fraction = -1.0;
  double bore = 0.0, stroke = 0.0, conrod = 0.0;
  bool ok() const { return load_fraction >= 0.0; }
  // Fuel [mg per cycle] for an indicated work [J]; 0 at or below the motored work.
  double FuelMg(double work) const;
};

struct NamedCylinder {
  int cylinder = 0;                                                // 1-based
  double delta = 0.0, delta_sd = 0.0;                              // gain offset relative to the unnamed cylinders
  double work_pct = 0.0, work_pct_low = 0.0, work_pct_high = 0.0;  // % of their work
  bool fuel_ok = false;
  double fuel_mg = 0.0, fuel_mg_low = 0.0, fuel_mg_high = 0.0;
  bool misfire = false;
};

struct Decision {
  double statistic = 0.0;  // χ² of "all gains equal"
  int dof = 0;
  double threshold = 0.0;  // its (1 − α) quantile
  double p = 1.0;
  bool imbalanced = false;
  std::vector<NamedCylinder> named;
  std::vector<double> remaining;  // χ² left after each named cylinder
  double balanced_gain = 0.0;     // mean gain of the unnamed cylinders (gauge)
  bool fuel_ok = false;
  double balanced_fuel_mg = 0.0;  // the unnamed cylinders' equivalent fuel
  double balanced_work_J = 0.0;
  std::string summary;
};

struct CylinderEstimate {
  int cylinder = 0;
  double gain = 0.0, gain_sd = 0.0;
  double contrast = 0.0, contrast_sd = 0.0;  // work vs mean of the others, relative
  double shift = 0.0, shift_sd = 0.0;        // [rad]
  double shift_contrast = 0.0, shift_contrast_sd = 0.0;
};

struct FastPath {
  bool ok = false;
  std::string error;
  int orders = 0, samples = 0;
  Eigen::MatrixXd K;                   // gains × stacked samples: g = K (speed − speed0)
  Eigen::VectorXd speed0;              // stacked simulated speeds at the balanced model [rad/s]
  Eigen::MatrixXd cov_gain;            // of the gains (no sigma scaling)
  std::vector<double> gains, gain_sd;  // the estimate at this point's measured speeds
  Decision decision;
  double max_abs_diff = 0.0;     // max_c |g_fast − g_nonlinear|
  double max_diff_sigmas = 0.0;  // max_c |g_fast − g_nonlinear| / sd_nonlinear
};

struct PointCylinders {
  std::string point, file;
  bool ok = false;
  std::string error;
  int measured_cylinder = 0;  // 1-based
  double speed_rpm = 0.0, load_fraction = -1.0;
  int cycles_averaged = 1;  // cycles behind the first signal's means (its "cycles")
  bool converged = false;
  int iterations = 0, evaluations = 0;
  double chi2 = 0.0, chi2_start = 0.0;
  int num_residuals = 0, dof = 0;
  double sigma2_hat = 0.0, covariance_scale = 1.0;
  bool misfit = false;
  double pressure_scale = 1.0, pressure_scale_sd = 0.0;
  double pressure_shift = 0.0, pressure_shift_sd = 0.0;
  std::vector<CylinderEstimate> cylinders;
  Eigen::MatrixXd cov_gain;         // of g (gauge)
  Eigen::VectorXd singular_values;  // of the whitened Jacobian in the free coordinates
  Decision decision;
  FastPath fast;
  double seconds = 0.0;
  std::vector<std::string> warnings;
};

struct CylindersResult {
  std::vector<PointCylinders> points;
  bool all_ok = true;
  std::vector<std::string> constraints;
};

CylindersResult RunCylinders(const CylindersSpec& spec);

// The decision from gains g (gauge) and their covariance; W_trace the reference trace's
// indicated work [J] times the fitted pressure scale (≤ 0: no work or fuel figures).
// share: the combustion part's share of the reference's work (a cylinder's work is
// 1 + share·g_c times the reference's).
Decision Decide(const Eigen::VectorXd& g, const Eigen::MatrixXd& cov, double alpha, double misfire_fraction,
                double trace_work, double share, double spread, const FuelMap* fuel);

// The reference trace split into a motored part (trace 0, cylinders 1..N) and a
// combustion part (trace 1, cylinders N+1..2N of the split engine).
// increment: the fuel-increment shape (trace 0 = in − increment, trace 1 = increment);
// null: the mirrored split.
// Trace 1 is the deviation D alone (no crankcase pressure), so that a gain scales D only.
PressureSet SplitPressure(const PressureSet& in, int num_cylinders, const PeriodicHermite* increment);

// The split of `whole` as the pressure of fs's one point, and the split engine's combustion
// cylinders' offsets set to the point's crankcase pressure less the common offset, so that
// cylinder n + N's gas pressure is exactly s (1 + g_n) D and the pair at g = 0 is cylinder n.
void SplitPointPressure(FitSpec* fs, int num_cylinders, const PressureSet& whole, const PeriodicHermite* increment);

// The fast path's gains from one set of stacked samples [rad/s].
Eigen::VectorXd FastEstimate(const FastPath& f, const Eigen::VectorXd& speed);

nlohmann::json CylindersJson(const CylindersSpec& spec, const CylindersResult& r);
std::string CylindersSummaryText(const CylindersSpec& spec, const CylindersResult& r);
std::string CylindersEstimatesCsv(const CylindersResult& r);
std::string CylindersDecisionsCsv(const CylindersResult& r);

}  // namespace flywheel
