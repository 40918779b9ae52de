// Sensitivity analysis of the flywheel speed's orders (estimator stage): normalised
// derivatives of the complex order coefficients with respect to every registry
// parameter at every operating point, from the exact periodic-steady-state
// sensitivities (model/sensitivity.h), and the thesis's perturbation study
// re-simulated beside the Jacobian's linear prediction.
//
// Conventions (README "Conventions", model/orders.h): the encoder body's speed over one
// cycle, sampled on θ_k = k·Δθ (k = 0..M−1, M·Δθ = 4π), is
//   ω(θ) = ω̄ + Σ_n [a_n cos(nθ) + b_n sin(nθ)],  a_n = (2/M) Σ ω_k cos(nθ_k),
//   b_n = (2/M) Σ ω_k sin(nθ_k),  so c_n = a_n − i b_n = A_n e^{iφ_n} (ComputeOrders).
// Coordinates x (the "normalised" in normalised sensitivities): a log-parametrised
// parameter moves as x = ln p (∂p/∂x = p: a unit of x is an e-fold, ∂/∂x ≈ the change
// per 100 %); a linear one as x = p / scale (∂p/∂x = the registry scale). Derivatives
// are in rpm per unit coordinate.
#pragma once

#include <Eigen/Dense>
#include <complex>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/sensitivity.h"
#include "model/simulator.h"

namespace flywheel {

// One normalised coordinate of one registry parameter.
struct SensitivityCoordinate {
  int index = -1;  // registry index
  std::string name, unit;
  bool log = true;     // x = ln p (true) or x = p / scale
  double value = 0.0;  // p at the evaluation point
  double step = 0.0;   // ∂p/∂x: p (log) or the registry scale (linear)
};

// Every registry parameter (indices empty) or the given ones, in the given order.
std::vector<SensitivityCoordinate> SensitivityCoordinates(const EngineConfig& engine,
                                                          const std::vector<int>& indices = {});

// Registry indices of names; each name may hold '*' wildcards ("element.*.stiffness").
// Throws std::invalid_argument naming a name that matches nothing.
std::vector<int> MatchParameters(const ParameterRegistry& registry, const std::vector<std::string>& names);

struct SensitivityOptions {
  double max_order = 12.0;           // orders 0.5, 1, …, max_order
  double angle_step = M_PI / 180.0;  // encoder grid step [rad]; must divide 4π
};

// The encoder grid θ_k = k·step, k = 0..M−1 (0 ≤ θ < 4π). Throws std::invalid_argument
// if the step does not divide 4π.
std::vector<double> EncoderGrid(double step);
// Orders 0.5, 1, …, max_order.
std::vector<double> OrderList(double max_order);
// Cosine and sine coefficients (a_n, b_n) of samples on EncoderGrid (rows of `samples`
// are grid points, columns are signals): returns (n_orders × columns) each.
void OrderCoefficients(const Eigen::MatrixXd& samples, const std::vector<double>& orders, Eigen::MatrixXd* cos_part,
                       Eigen::MatrixXd* sin_part);

struct PointSensitivity {
  std::string point;
  SimStatus status;  // not ok: nothing below is filled
  Balance balance = Balance::kFriction;
  double mean_speed_rpm = 0.0;     // time mean (4π / cycle time)
  double load_torque = 0.0;        // [N m] as solved / given
  double friction_scale = 1.0;     // as solved / given
  double cycle_equivalents = 0.0;  // cycles integrated (periodic solve + sensitivities)
  double map_conditioning = 0.0;
  std::vector<double> orders;            // n
  Eigen::VectorXd speed_rpm;             // nominal encoder speed on the grid
  Eigen::VectorXd cos_rpm, sin_rpm;      // nominal a_n, b_n [rpm]
  Eigen::MatrixXd d_speed_rpm;           // grid × coordinates [rpm]
  Eigen::MatrixXd d_cos_rpm, d_sin_rpm;  // orders × coordinates [rpm per unit x]
  Eigen::VectorXd d_balance;             // ∂(friction scale [-] or load [N m])/∂x; 0 for kNone
  Eigen::VectorXd d_mean_rpm;            // ∂(time-mean speed)/∂x [rpm]: 0 when balanced
  Eigen::VectorXd norm_rpm;              // √Σ_n (∂a_n² + ∂b_n²)
  std::vector<int> dominant;             // per coordinate: index into orders of max ∂a²+∂b² (−1: none)
  Eigen::VectorXd dominant_share;        // that order's share of norm² (0..1)
  std::vector<int> ranking;              // coordinates by norm, descending; zero norms last
  double peak_to_peak_rpm = 0.0;
};

// One periodic solve and one sensitivity cycle with a direction per coordinate.
PointSensitivity ComputePointSensitivity(const EngineConfig& engine, const OperatingPoint& op,
                                         const SolverOptions& solver, const std::vector<SensitivityCoordinate>& coords,
                                         const SensitivityOptions& opt);

// Fills norm_rpm, dominant, dominant_share and ranking from d_cos_rpm and d_sin_rpm
// (ties and zero norms keep the coordinates' order; zero norms come last).
void RankSensitivities(PointSensitivity* p);

// Every point, on up to `threads` threads (each point with its own integrators; 0 = the hardware's
// concurrency); results in the order of `ops`. on_done (optional) is called once per
// point as it finishes, serialised, with its index and wall time [s].
std::vector<PointSensitivity> ComputePointSensitivities(
    const EngineConfig& engine, const std::vector<OperatingPoint>& ops, const SolverOptions& solver,
    const std::vector<SensitivityCoordinate>& coords, const SensitivityOptions& opt, int threads = 0,
    const std::function<void(size_t, const PointSensitivity&, double)>& on_done = nullptr);

// What the stacked Jacobian (all points, all orders' cos and sin rows, one column per
// coordinate) can and cannot tell apart.
struct IdentifiabilitySummary {
  int rows = 0, columns = 0;
  std::vector<int> columns_used;     // coordinates with a nonzero column (into coords)
  std::vector<int> zero_columns;     // coordinates whose column is exactly zero
  Eigen::VectorXd stacked_norm_rpm;  // per coordinate, over all points
  Eigen::VectorXd singular_values;   // descending, min(rows, used) values [rpm]
  int structurally_null = 0;         // used columns beyond the number of rows
  int numerically_null = 0;          // σ ≤ 1e-7·σ_max (exact dependencies)
  int weak = 0;                      // σ ≤ weak_fraction·σ_max (incl. the null ones)
  double weak_fraction = 1e-3;
  struct Combination {
    double sigma = 0.0;  // [rpm per unit coordinate norm]
    // (coordinate, weight) of the right singular vector scaled so that its largest
    // weight is +1; weights ≥ 0.005 in magnitude, at most 8, by |weight|.
    std::vector<std::pair<int, double>> weights;
  };
  // The smallest computed singular values first: at least num_weakest, and every
  // numerically null one plus three (at most 12). Directions beyond the number of rows
  // (structurally_null) have no singular vector of their own and are not listed.
  std::vector<Combination> weakest;
  struct Pair {
    int a = -1, b = -1;
    double cosine = 0.0;
  };
  std::vector<Pair> similar;  // |cos| > similarity_threshold, by |cos| descending
  int similar_total = 0;      // before truncation
  double similarity_threshold = 0.99;
};
IdentifiabilitySummary AnalyseIdentifiability(const std::vector<PointSensitivity>& points, int num_weakest = 6,
                                              int max_pairs = 20, double similarity_threshold = 0.99,
                                              double weak_fraction = 1e-3);

// ---- perturbation study (thesis 4.6, at 1900 rpm there) ---------------------------------
struct PerturbationChange {
  int index = -1;         // registry index
  bool relative = false;  // p' = p·(1 + amount) (true) or p' = p + amount (false)
  double amount = 0.0;
};
struct PerturbationCase {
  std::string name, description;
  std::vector<PerturbationChange> changes;
};
// The thesis's cases, for the parameters this engine has: pressure offset −5 bar,
// pressure scale +10 %, pressure shift +1° (later), every element stiffness ±20 %
// together, every mass inertia ±20 % together.
std::vector<PerturbationCase> ThesisPerturbations(const EngineModel& model);

struct SpeedSummary {
  double balance_value = 0.0;  // friction scale [-], or the load [N m] under load balance
  double peak_to_peak_rpm = 0.0;
  std::vector<std::complex<double>> c;  // c_n = a_n − i b_n [rpm] (amplitude, phase)
};
struct PerturbationOutcome {
  PerturbationCase pert;
  std::vector<std::pair<int, double>> dx;    // (registry index, Δx in its coordinate)
  SimStatus status;                          // the re-simulation
  SpeedSummary nonlinear, linear;            // re-simulated; nominal + Jacobian·Δx
  double relative_error = 0.0;               // ‖Δc_lin − Δc_nl‖ / ‖Δc_nl‖ over the study orders
  std::vector<double> order_relative_error;  // per order |Δc_lin − Δc_nl| / |Δc_nl|
  double change_rms_rpm = 0.0;               // ‖Δc_nl‖ / √n_orders
};
struct PerturbationStudy {
  std::string point;
  SimStatus status;  // the nominal solve and its sensitivities
  Balance balance = Balance::kFriction;
  std::vector<double> orders;
  SpeedSummary nominal;
  std::vector<PerturbationOutcome> outcomes;
};
PerturbationStudy RunPerturbationStudy(const EngineConfig& engine, const OperatingPoint& op,
                                       const SolverOptions& solver, const std::vector<PerturbationCase>& cases,
                                       double max_order = 6.0, double angle_step = M_PI / 180.0);

// ---- outputs ---------------------------------------------------------------------------
nlohmann::json SensitivityJson(const EngineConfig& engine, const std::vector<SensitivityCoordinate>& coords,
                               const std::vector<PointSensitivity>& points, const IdentifiabilitySummary* ident,
                               const PerturbationStudy* study);
// Columns: point, parameter, order, d_cos_rpm, d_sin_rpm (one row per point, coordinate, order).
std::string SensitivityOrdersCsv(const std::vector<SensitivityCoordinate>& coords,
                                 const std::vector<PointSensitivity>& points);

}  // namespace flywheel
