// Calibration of model parameters to measured flywheel speed (estimator stage).
//
// One residual block per operating point and speed instrument. Its residual is the
// measured interval-mean speed minus the simulation passed through the same
// instrument: the periodic steady state is integrated with the instrument's body as
// the encoder (the independent variable), so the passage time of every mark is a
// state at a known angle and the simulated sample is Δθ / (t_b − t_a), exactly what
// the instrument computes — never instantaneous speed. Residuals are divided by the
// sample's σ and whitened for the correlation between neighbouring samples (AR(1)
// with the signal's lag-1 correlation ρ: w_1 = r_1, w_k = (r_k − ρ r_{k−1})/√(1 − ρ²)).
//
// Free coordinates x: log p for positive parameters with no zero null, p / scale for
// null-able ones (the registry's parametrisation); bounds; optional priors (a
// residual (x − x_prior)/σ_prior); each parameter shared by all points or one per
// point. The Jacobian is exact: periodic-steady-state forward sensitivities
// (model/sensitivity.h). Ceres (Levenberg–Marquardt) solves; blocks are evaluated in
// parallel (num_threads), each block with its own CVODES workspaces.
#pragma once

#include <Eigen/Dense>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "estimator/pressure_mapping.h"
#include "estimator/progress.h"
#include "io/config.h"
#include "io/errors.h"
#include "model/sensitivity.h"

namespace flywheel {

struct FreeParameter {
  std::string name;
  int index = -1;  // registry index
  Parametrisation param = Parametrisation::kLog;
  double scale = 1.0;  // linear: x = value / scale
  bool per_point = false;
  double initial = 0.0;             // start value [SI]
  double lower = 0.0, upper = 0.0;  // bounds [SI]
  bool has_prior = false;
  double prior_value = 0.0;  // [SI]
  double prior_sigma = 0.0;  // in x (log: relative spread; linear: in units of scale)
  std::string unit;

  double ToX(double v) const { return param == Parametrisation::kLog ? std::log(v) : v / scale; }
  double FromX(double x) const { return param == Parametrisation::kLog ? std::exp(x) : x * scale; }
  double DValueDX(double v) const { return param == Parametrisation::kLog ? v : scale; }
};

// A free parameter with the registry's name, parametrisation, scale, unit and bounds,
// starting at the engine config's value (no prior, shared by all points).
FreeParameter FreeParameterFor(const EngineConfig& engine, int registry_index);

// One instrument's angle-domain samples at one point (interval means at mid-angles).
struct SpeedSamples {
  std::string instrument, body;
  double interval = 0.0;             // [rad]
  std::vector<double> angle;         // mid-angles [rad], body's angle, 0 = TDC cylinder 1
  std::vector<double> speed, sigma;  // [rad/s]
  double lag1 = 0.0;
};

struct FitPoint {
  std::string name, file;
  OperatingPoint op;  // pressure and load; mean speed from the samples
  std::vector<SpeedSamples> signals;
  bool holdout = false;
  // The measured pressure's cylinder (1-based; 0: none) and the body whose tooth times put
  // it on angle (the Rotec signal's body; "" = the engine's encoder mass).
  int pressure_cylinder = 0;
  std::string pressure_timebase;
  // The pressure as measured (on the timebase's angle), kept where op.pressure was mapped
  // to the throw's angle, so that a remapping at other parameters starts from the data.
  PressureSet measured_pressure;
};

// Evaluation of the fit's blocks somewhere else (issue 14: `fit --distributed`, the blocks
// spread over MPI ranks; estimator/block_server.h does the evaluating). One outcome per
// block, in FitProblem order: the fitted blocks, then (report) the held-out ones.
struct BlockOutcome {
  bool evaluated = false;  // false: a coordinate was not finite, the block was not run
  bool ok = false;
  std::string error;
  Eigen::VectorXd residual, simulated;  // whitened; simulated interval means [rad/s]
  Eigen::MatrixXd jacobian;             // columns: the block's coordinates (empty without)
  double friction_scale = 0.0;
  double total_cycle_equivalents = 0.0;  // the block's totals after this evaluation
  long residual_solves = 0, jacobian_solves = 0;
};
class BlockService {
 public:
  virtual ~BlockService() = default;
  // The fitted blocks at coordinates x (with their Jacobians when asked); with `report`
  // the fitted and then the held-out blocks, residuals only, as RunFit's report does.
  virtual std::vector<BlockOutcome> EvaluateBlocks(const std::vector<double>& x, bool jacobian, bool report) = 0;
  // Remaps every point's pressure at coordinates x (RemapFitPressures) where the blocks
  // are, and rebuilds them; false where the service cannot (the fit then keeps the mapping).
  virtual bool RemapPressures(const std::vector<double>& x) {
    (void)x;
    return false;
  }
};

struct FitSpec {
  std::string name, file, description;
  std::string campaign;  // data.campaign, resolved (empty for data.files)
  EngineConfig engine;
  SolverOptions solver;
  std::vector<FreeParameter> params;
  std::vector<FitPoint> points;
  Balance balance = Balance::kFriction;  // friction by energy balance, or none (fitted)
  // Instruments whose data body the engine lacks, taken as rigidly on its encoder mass
  // ("unmodelled_bodies": "rigid"): instrument → the data's body name.
  std::map<std::string, std::string> unmodelled_bodies;
  // Covariance scaling: kStated scales by max(1, σ̂²) (the stated σ are a floor: a fit
  // better than its noise does not shrink its intervals below what σ supports), kEstimated
  // by σ̂² (config "sigma": "stated" | "estimated").
  enum class Sigma { kStated, kEstimated } sigma = Sigma::kStated;
  // The pressure's uncertainty in the fit (config "pressure_uncertainty"): "nuisance"
  // (default) adds pressure.offset (per point), pressure.scale and pressure.shift as free
  // parameters with priors of the points' stated systematics; "off" leaves them out and
  // the report says so. pressure_nuisances names what was added, and why not, if not.
  bool pressure_nuisance = true;
  std::vector<std::string> pressure_nuisances;
  // The pressure's angle (config "pressure_angle"): kThrow (default) maps each point's
  // measured pressure from the timebase body's angle to the measured throw's own angle at
  // the start values (estimator/pressure_mapping.h); kTimebase takes it as measured.
  enum class PressureAngle { kThrow, kTimebase } pressure_angle = PressureAngle::kThrow;
  std::vector<PressureMapping> pressure_mapping;  // one per point mapped (or tried)
  // RunFit remaps at the estimate and fits again from there until the mapped pressure moves
  // less than pressure_mapping_tolerance [Pa] anywhere, at most this many times (0: the
  // mapping at the start values is kept; config "options": {"pressure_remaps": n}).
  int pressure_remaps = 3;
  double pressure_mapping_tolerance = 500.0;  // 0.005 bar
  bool whiten = true;
  int threads = 2;
  int max_iterations = 50;
  // Wall-clock limit of the optimiser [s] (options.max_seconds; 0: none). Checked between
  // iterations: a fit that reaches it stops unconverged and says so.
  double max_seconds = 0.0;
  double function_tolerance = 1e-5, gradient_tolerance = 1e-10, parameter_tolerance = 1e-8;
  bool progress = true;          // one line per iteration on stderr (without on_progress)
  ProgressCallback on_progress;  // one line per iteration (estimator/progress.h)
  // Each block starts its periodic solve from its previous solution instead of the
  // harmonic start (options.warm_start; the result agrees within the periodic tolerances).
  bool warm_start = true;
  // Start coordinates in layout order (empty: every parameter's initial value), e.g. a
  // refit started from an earlier solution with its per-point values.
  std::vector<double> start_x;
  // Found while loading, for the result's warnings (e.g. a point recorded on another engine).
  std::vector<std::string> load_warnings;
  // Fault injection for tests: when it returns true for (point index, the block's
  // evaluation count, whether a Jacobian is asked for), that evaluation runs CVODES
  // with max_steps = 1 per output interval, so the integrator genuinely fails (CV_TOO_MUCH_WORK) as a
  // hard case would.
  std::function<bool(int point, long evaluation, bool jacobian)> inject_failure;
  // When set, RunFit's blocks are evaluated by this service (every evaluation Ceres asks
  // for, through a ceres::EvaluationCallback) instead of in this process.
  std::shared_ptr<BlockService> block_service;
};

// Coordinates of the fit: shared parameters first, then per-point parameters for each
// fitted (non-held-out) point in order.
struct FitLayout {
  std::vector<int> shared;      // indices into spec.params
  std::vector<int> per_point;   // indices into spec.params
  std::vector<int> fit_points;  // indices into spec.points
  int num_coordinates() const { return static_cast<int>(shared.size() + per_point.size() * fit_points.size()); }
};
FitLayout MakeLayout(const FitSpec& spec);

// One residual block (point, instrument), usable on its own (tests, benchmarks).
class SpeedBlock {
 public:
  SpeedBlock(const FitSpec& spec, int point, int signal);
  int num_residuals() const { return static_cast<int>(samples_.speed.size()); }
  const SpeedSamples& samples() const { return samples_; }
  const EngineModel& model() const { return model_; }
  int point() const { return point_; }
  int signal() const { return signal_; }  // index into the point's signals
  double mean_speed() const { return op_.mean_speed; }

  // Residuals (whitened) at registry values p; with directions, the Jacobian
  // (num_residuals × directions) too. Returns false with *error on a numerical failure.
  bool Evaluate(const std::vector<double>& p, const std::vector<ParameterDirection>* dirs, Eigen::VectorXd* residual,
                Eigen::MatrixXd* jacobian, std::string* error);
  // After a successful Evaluate: simulated interval means [rad/s], unwhitened
  // residuals (measured − simulated) [rad/s], the periodic solution.
  const Eigen::VectorXd& simulated() const { return sim_; }
  Eigen::VectorXd RawResidual() const;
  const PeriodicResult& last_periodic() const { return current_ ? current_->pss : none_; }
  double cycle_equivalents() const { return cycle_eq_; }
  // Totals over the block's life: cycle-equivalents integrated, and evaluations that
  // integrated anything (cache hits excluded), with and without a Jacobian.
  double total_cycle_equivalents() const { return total_cycle_eq_; }
  long residual_solves() const { return residual_solves_; }
  long jacobian_solves() const { return jacobian_solves_; }
  // The whitening operator applied to a vector of σ-normalised residuals.
  Eigen::VectorXd Whiten(const Eigen::VectorXd& r) const;

 private:
  const FitSpec& spec_;
  int point_ = -1, signal_ = -1;
  EngineModel model_;
  OperatingPoint op_;
  SpeedSamples samples_;
  std::vector<double> angles_;          // unique mark angles in [0, 4π], 4π last
  std::vector<int> ia_, ib_, ka_, kb_;  // per sample: angle index and wraps of each mark
  std::unique_ptr<CycleIntegrator> cycle_;
  std::unique_ptr<SensitivityIntegrator> sens_;
  // The spec's solver settings; where the first periodic solve chose fixed RK4 steps
  // (certified there), that step count is kept for the rest of the fit, so that the
  // residual is a smooth function of the parameters and the discrete scheme's
  // sensitivities are its exact derivative.
  SolverOptions solver_;
  PeriodicStart last_start_;  // the last periodic solution, to start the next from
  // Two cached evaluations: the last one with a Jacobian and the last without (Ceres
  // evaluates a trial point, then the Jacobian at an accepted one; the final report
  // and the covariance ask again at the solution, which may not be the last trial).
  struct Cached {
    bool valid = false;
    std::vector<double> p;
    PeriodicResult pss;
    Eigen::VectorXd residual, sim;
    Eigen::MatrixXd jac;  // empty without a Jacobian
    std::vector<std::vector<std::pair<int, double>>> dirs;
  };
  Cached with_jac_, without_jac_;
  const Cached* current_ = nullptr;  // the entry last returned
  PeriodicResult none_;
  Eigen::VectorXd sim_;
  double cycle_eq_ = 0.0, total_cycle_eq_ = 0.0;
  long evaluations_ = 0, residual_solves_ = 0, jacobian_solves_ = 0;
};

struct EstimateRow {
  std::string name, unit, point;  // point empty for shared parameters
  int param = -1;                 // index into spec.params
  double initial = 0.0, value = 0.0, x = 0.0;
  double sd_x = 0.0;                   // standard deviation in x (σ̂²-scaled)
  double ci_low = 0.0, ci_high = 0.0;  // 95 % interval [SI] (x ± 1.96 sd_x mapped)
  double sd_value = 0.0;               // linearised [SI]
  std::string at_bound;                // "lower", "upper" or empty
  bool has_prior = false;
  std::string label() const { return point.empty() ? name : name + "@" + point; }  // name@point
};

struct BlockReport {
  std::string point, instrument, body;
  bool holdout = false;
  bool ok = false;
  std::string error;
  int samples = 0;
  double chi2 = 0.0;  // Σ w² (whitened)
  double rms_whitened = 0.0;
  double rms_rpm = 0.0, max_abs_rpm = 0.0;
  double mean_speed_rpm = 0.0, friction_scale = 0.0;
  std::vector<double> orders, order_residual_rpm;        // amplitude of the residual's orders
  std::vector<double> window_start_deg, window_rms_rpm;  // per 60° crank-angle window
  std::vector<double> theta_deg, measured_rpm, simulated_rpm, sigma_rpm, residual_rpm;
};

// Where a row of the fit's residual vector comes from.
struct ResidualRow {
  int point = -1;   // index into spec.points (for a per-point prior: its point; else −1)
  int signal = -1;  // index into the point's signals (−1 for a prior)
  int sample = -1;  // sample within the signal (−1 for a prior)
  int prior = -1;   // index into spec.params for a prior row, else −1
  bool is_prior() const { return prior >= 0; }
};

struct FitResult {
  bool ran = false;  // the solver ran (false: could not start)
  bool converged = false;
  std::string message, termination;
  int iterations = 0;
  double initial_cost = 0.0, final_cost = 0.0;  // ½ Σ r² (Ceres convention)
  double wall_seconds = 0.0;
  long failed_evaluations = 0;  // simulations that failed inside the fit
  // Work of the optimisation (fitted blocks, summed; the final report excluded):
  // cycle-equivalents (a cycle with N_s sensitivity directions counts 1 + N_s) and the
  // block evaluations that integrated, without and with a Jacobian.
  double cycle_equivalents = 0.0;
  long residual_solves = 0, jacobian_solves = 0;
  int num_residuals = 0, num_coordinates = 0, dof = 0;
  double sigma2_hat = 0.0;        // Σ r² / (m − n)
  double covariance_scale = 0.0;  // what the covariance was scaled by
  std::string sigma_scaling;      // "stated" (max(1, σ̂²)) or "estimated" (σ̂²)
  double chi2_limit = 0.0;        // 99.9 % quantile of χ² with dof degrees of freedom
  bool misfit = false;            // χ² beyond it, overall or in a block
  std::vector<EstimateRow> estimates;
  Eigen::MatrixXd covariance_x, correlation;
  bool covariance_ok = false;
  Eigen::VectorXd singular_values;        // of the whitened Jacobian in x
  std::vector<std::string> undetermined;  // combinations of x the data cannot determine
  std::vector<std::string> warnings;
  std::vector<BlockReport> blocks;  // fitted blocks, then held-out ones
  std::vector<double> x;            // final coordinates
  // The optimiser's cost (½ Σ r²) after each iteration (0: the start) and whether its step
  // was accepted (HTML report, issue 12).
  std::vector<double> cost_history;
  std::vector<bool> step_accepted;
  // At the solution, for diagnostics (empty if the Jacobian could not be evaluated): the
  // whitened residual vector of the fitted blocks followed by the priors' rows, the
  // Jacobian in x, the row map, and the hat-matrix ingredients (thin SVD J = U S Vᵀ:
  // singular_values above, svd_u, svd_v; H = U Uᵀ over the non-zero singular values).
  Eigen::VectorXd residual;
  Eigen::MatrixXd jacobian;
  std::vector<ResidualRow> rows;
  Eigen::MatrixXd svd_u, svd_v;
  // The pressure mapping the result stands on (spec.pressure_angle kThrow): per point, and
  // the mapped pressures themselves (FitSpec::points order; empty where not mapped), the
  // remaps done after the first fit and the largest move of the mapped pressure in the last.
  std::vector<PressureMapping> pressure_mapping;
  std::vector<PressureSet> mapped_pressure;
  int pressure_remaps = 0;
  double pressure_mapping_change = 0.0;  // [Pa]
};

// The spec with the points' pressures the fit ended on (a result of RunFit on that spec):
// for consumers that evaluate the model at the result (diagnosis, reports).
FitSpec WithFitPressure(const FitSpec& spec, const FitResult& r);

// Maps every point's measured pressure (FitPoint::measured_pressure, or op.pressure the
// first time) from its timebase body's angle to its measured throw's angle
// (estimator/pressure_mapping.h) at coordinates x (empty: every parameter's initial value),
// into op.pressure and spec->pressure_mapping. *max_change: the largest move of any mapped
// pressure against what op.pressure held [Pa]. Returns warnings for points whose solve
// failed (their pressure is left as it was).
std::vector<std::string> RemapFitPressures(FitSpec* spec, const std::vector<double>& x, double* max_change);

// Runs the fit. Never throws for numerical problems: they are in the result.
FitResult RunFit(const FitSpec& spec);

// Registry values for coordinates x (layout order), for point `point` (per-point
// parameters of a held-out point stay at their initial values).
std::vector<double> ValuesAt(const FitSpec& spec, const FitLayout& layout, const std::vector<double>& x, int point);

// Simulated interval-mean speeds of every signal of every point at registry values
// (for synthesising campaigns from a known truth): replaces each sample's speed.
// Returns false with *error on failure.
bool SimulateMeasurements(FitSpec* spec, const std::vector<double>& p, std::string* error);

}  // namespace flywheel
