// CVODES simulator in the crank-angle domain and the periodic-steady-state solver
// (model stage).
//
// The independent variable is the encoder body's angle θ_e (see engine.h), so a
// cycle is exactly θ_e ∈ [0, 4π], output lands on a uniform crank-angle grid
// without resampling, and time t is a state (the passage time of any angle is
// known, which is what speed instruments record).
//
// Numerical outcomes are values: every call returns a SimStatus with the CVODES
// flag and the encoder angle where it stopped; nothing throws for a numerical
// failure and no partial trace is returned as if it were whole.
#pragma once

#include <Eigen/Dense>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "model/engine.h"

namespace flywheel {

// The fixed-step schemes of the cycle integration (model/fixed_step.h).
enum class FixedScheme { kRk4, kAbm4 };
const char* FixedSchemeName(FixedScheme s);  // "rk4", "abm4"

struct SolverOptions {
  double rtol = 1e-8;
  double atol_angle = 1e-10;  // [rad]
  double atol_speed = 1e-7;   // [rad/s]
  double atol_time = 1e-11;   // [s]
  long max_steps = 500000;    // per call to the integrator
  int max_error_test_failures = 20;
  // Linear multistep family: BDF with Newton and the exact dense Jacobian (default), or
  // Adams–Moulton with fixed-point iteration (no Jacobian, no linear solves).
  bool adams = false;
  double max_step = M_PI / 180.0;     // [rad] of encoder angle; 0 = no cap
  double output_step = M_PI / 180.0;  // [rad] of encoder angle
  // Periodic steady state (cycle-map) tolerances: |Φ(z) − z| per component.
  double pss_tol_speed = 1.0e-3 * M_PI / 30.0;  // [rad/s] (0.001 rpm, as print-config solver shows)
  double pss_tol_angle = 1.0e-7;                // [rad]
  int pss_max_iterations = 25;
  // Forward sensitivities (model/sensitivity.h), error-controlled with these
  // tolerances: relative (never tighter than rtol) and the states' absolute ones
  // times a factor.
  double sens_rtol = 1e-6;
  double sens_atol_factor = 100.0;
  // How CVODES integrates them: as one augmented system [y; s_1; …] with the
  // block-diagonal Newton matrix and the largest of the per-block error norms
  // (default), or through CVODES's staggered sensitivity module (CVodeSensInit,
  // CV_STAGGERED, CVodeSetSensErrCon). The two agree within the tolerances; the
  // augmented one does the per-direction vector work in long vector operations.
  bool sens_augmented = true;
  // Cycle integration (issue 13). kCvodes: CVODES (BDF, or Adams with `adams`). kRk4:
  // classical RK4 in equal steps of encoder angle, the step count chosen from |λ|max of
  // the mean-inertia linear model and certified on the converged cycle by step doubling
  // (PeriodicResult::error_estimate), refined while the estimate exceeds trace_tol_speed.
  // kAbm4: the same with the Adams–Bashforth–Moulton PECE predictor–corrector (2
  // right-hand sides per step, RK4 start; smaller stability region, its step count from
  // the linear model's eigenvalues). kAuto (default): the fixed-step scheme below where
  // its steps are stable within max_fixed_steps and the estimate converges, CVODES BDF
  // otherwise (the result names the method and why).
  enum class Method { kCvodes, kRk4, kAbm4, kAuto };
  Method method = Method::kAuto;
  // kAuto's fixed-step scheme (not a config key; a fit's block keeps its first solve's).
  // Unset: ABM4 where its stable count is within max_fixed_steps and its first-guess step
  // count costs fewer right-hand sides per cycle than RK4's (2 n_ABM4 < 4 n_RK4), RK4
  // otherwise; RK4 where fixed_steps is given.
  std::optional<FixedScheme> auto_scheme;
  double trace_tol_speed = 0.01 * M_PI / 30.0;  // [rad/s] (trace_tol_rpm 0.01)
  int fixed_steps = 0;         // fixed steps per cycle as given (estimated, not refined); 0 = chosen and certified
  bool certify = true;         // estimate the fixed-step trace error (step doubling)
  int max_fixed_steps = 6000;  // per cycle; beyond it kAuto falls back to CVODES BDF
};

struct SimStatus {
  bool ok = true;
  int cvode_flag = 0;   // CVODES return flag (0 = success)
  double theta = 0.0;   // encoder angle [rad] reached (where it failed)
  std::string message;  // human-readable reason
};

struct SolverStats {
  long steps = 0, rhs_evals = 0, jac_evals = 0, error_test_fails = 0, nonlin_iters = 0;
  long nonlin_conv_fails = 0;
  void Add(const SolverStats& o) {
    steps += o.steps;
    rhs_evals += o.rhs_evals;
    jac_evals += o.jac_evals;
    error_test_fails += o.error_test_fails;
    nonlin_iters += o.nonlin_iters;
    nonlin_conv_fails += o.nonlin_conv_fails;
  }
};

// How the mean speed is held at the operating point's value.
enum class Balance {
  kFriction,  // absolute dampings scaled by one factor (energy balance, the thesis's method)
  kLoad,      // load torque solved, absolute dampings as given
  kNone,      // nothing solved: mean speed is an output
};

struct OperatingPoint {
  std::string name;
  double mean_speed = 0.0;   // ω̄ [rad/s], time mean over a cycle (4π / cycle time)
  double load_torque = 0.0;  // T_L [N m], > 0 brakes
  Balance balance = Balance::kFriction;
  double friction_scale = 1.0;  // used as given when balance != kFriction
  PressureSet pressure;
};

// One integration workspace (CVODES memory, vectors, Jacobian). Not thread-safe:
// use one per thread; the EngineModel it refers to is shared read-only.
class CycleIntegrator {
 public:
  CycleIntegrator(const EngineModel& model, const SolverOptions& opt);
  ~CycleIntegrator();
  CycleIntegrator(const CycleIntegrator&) = delete;
  CycleIntegrator& operator=(const CycleIntegrator&) = delete;

  // Integrates from θ_e = theta0 (state y0, size 2N) to theta_end. If grid is given
  // (increasing encoder angles in [theta0, theta_end]) the state at each is stored
  // as a row of *out. The final state goes to *y_end.
  SimStatus Integrate(const std::vector<double>& params, const OperatingInputs& in, const Eigen::VectorXd& y0,
                      double theta0, double theta_end, const std::vector<double>* grid, Eigen::MatrixXd* out,
                      Eigen::VectorXd* y_end);

  const SolverStats& stats() const { return stats_; }
  void ResetStats() { stats_ = SolverStats(); }
  // Steps per 4π of encoder angle for fixed-step RK4 or ABM4 (model/fixed_step.h); 0 =
  // CVODES. An interval of length L takes round(steps · L / 4π) steps (at least one).
  void SetFixedSteps(int steps_per_cycle, FixedScheme scheme = FixedScheme::kRk4);
  int fixed_steps() const;
  FixedScheme fixed_scheme() const;

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
  SolverStats stats_;
};

// One cycle of the angle-domain solution on the output grid.
struct CycleTrace {
  std::vector<double> theta;  // encoder angle grid [rad], [0, 4π) step output_step
  Eigen::MatrixXd y;          // rows: grid points; columns: state layout (engine.h)
  Eigen::VectorXd y_end;      // state at 4π
};

// A start for the chord iteration taken from an earlier periodic solution of the same
// model and operating point (at nearby parameters): its section state and balance
// unknown, the rigid-rotation estimate of that unknown and the harmonic start it was
// found with. The new solve rescales the unknown by the ratio of the rigid estimates at
// the new and old parameters (so that a change of the indicated work carries over) and
// adds the change of the harmonic start to the orbit.
struct PeriodicStart {
  Eigen::VectorXd z;         // section state (2N − 1)
  double u = 0.0;            // friction scale (kFriction) or load torque (kLoad) as solved
  double u_rigid = 0.0;      // the rigid-rotation estimate of u at those parameters
  Eigen::VectorXd harmonic;  // the harmonic start at those parameters (2N − 1)
  bool valid() const { return z.size() > 0; }
};

struct PeriodicResult {
  SimStatus status;
  Eigen::VectorXd y0;           // periodic initial state at θ_e = 0 (t = 0)
  double friction_scale = 1.0;  // as solved (kFriction) or as given
  double load_torque = 0.0;     // as solved (kLoad) or as given
  double mean_speed = 0.0;      // 4π / cycle time [rad/s]
  double cycle_time = 0.0;      // [s]
  int iterations = 0;           // cycles integrated
  double cycle_equivalents = 0.0;
  std::vector<double> residual_history;  // max |Φ(z) − z| speed part per iteration [rad/s]
  CycleTrace trace;                      // the last (converged) cycle
  SolverStats stats;
  double dissipated_absolute = 0.0;  // energy per cycle in absolute dampers [J]
  double dissipated_relative = 0.0;  // energy per cycle in relative dampers [J]
  double gas_work = 0.0;             // indicated work per cycle [J]
  double load_work = 0.0;            // load work per cycle [J]
  // Net work of the extensions per cycle [J]: auxiliary and turbo-compound torques
  // (input, > 0) and non-viscous friction and nonlinear damping (< 0). The balance:
  // gas_work + extension_work = load_work + dissipated_absolute + dissipated_relative.
  double extension_work = 0.0;
  // States at the caller's extra encoder angles (rows, in the order given), from the
  // same converged cycle as `trace` (output points do not change the integration).
  Eigen::MatrixXd extra_states;
  // The converged solution as a start for a later solve at nearby parameters.
  PeriodicStart as_start;
  // The cycle integration used: "rk4", "abm4", "cvodes_bdf" or "cvodes_adams"; for the
  // fixed-step ones their steps per cycle and the certified estimate of the encoder speed trace's error [rad/s]
  // (|trace(n) − trace(2n)|∞ · 16/15 on the converged cycles; NaN when not estimated);
  // method_note says why a fallback was taken. lambda_max: |λ|max of the mean-inertia
  // linear model per rad of encoder angle (0 where not computed).
  std::string method = "cvodes_bdf";
  std::string method_note;
  int steps_per_cycle = 0;
  double error_estimate = std::numeric_limits<double>::quiet_NaN();
  double lambda_max = 0.0;
};

// Finds the periodic steady state by a chord iteration on the cycle map (Poincaré
// section θ_e = 0 mod 4π). The chord matrix is the monodromy of the model
// linearised with mean inertias (one matrix exponential), augmented by the
// balance unknown (friction scale or load) and the mean-speed condition; it is
// solved by complete orthogonal decomposition so that neutral directions (an
// element with damping but no stiffness) keep their value instead of failing.
// The start is the linear model's harmonic response to the torques along rigid
// rotation; where `start` is given (a fit's previous solution at nearby parameters),
// it is that orbit plus the change of the harmonic response since (about one cycle
// fewer). The converged solution is the same within the periodic tolerances either way.
PeriodicResult SolvePeriodic(const EngineModel& model, const std::vector<double>& params, const OperatingPoint& op,
                             const SolverOptions& opt, CycleIntegrator* integrator = nullptr,
                             const std::vector<double>* extra_angles = nullptr, const PeriodicStart* start = nullptr);

// Initial state for rigid rotation at mean speed w (angles zero, ω_i = ρ_i w).
Eigen::VectorXd RigidState(const EngineModel& model, double w);

// Runs `cycles` cycles of transient from y0 with the given friction scale and load;
// returns the state at the start of each cycle (cycles+1 rows) and the last cycle's
// trace.
struct TransientResult {
  SimStatus status;
  Eigen::MatrixXd section_states;
  CycleTrace last_cycle;
  SolverStats stats;
};
TransientResult SimulateTransient(const EngineModel& model, const std::vector<double>& params,
                                  const OperatingInputs& in, const Eigen::VectorXd& y0, int cycles,
                                  const SolverOptions& opt);

// |λ|max of the mean-inertia linear model (friction_scale applied) per rad of encoder
// angle at mean encoder speed w [rad/s], and the step counts per cycle that it asks for.
// RK4: stability h|λ| ≤ 2.5 (inside RK4's region: 2.83 on the imaginary axis, 2.79 on the
// real one) and a first accuracy guess h|λ| ≤ 1 (at least 360 steps; certified
// afterwards). ABM4 PECE: its region depends on each eigenvalue's damping angle (it is
// weakly unstable on the imaginary axis itself), so stability is checked per eigenvalue:
// the fewest steps with every hλ_i · 1/0.85 inside the region (the spectral radius of the
// PECE step below 1; fixed_step::Abm4StableWithin), and the first guess is h|λ| ≤ 0.75
// (its error constant 19/720 is 3.2× RK4's 1/120: 3.2^(1/4) ≈ 1.33× RK4's steps for the
// same error), at least the stable count and 360.
struct StepChoice {
  double lambda_max = 0.0;
  int stable_steps = 0;
  int steps = 0;
};
StepChoice ChooseFixedSteps(const EngineModel& model, const std::vector<double>& params, double friction_scale,
                            double w, FixedScheme scheme = FixedScheme::kRk4);

// Derived signals on a trace: absolute angles, speeds, element torques per grid point.
struct TraceSignals {
  Eigen::MatrixXd theta;           // [rad] rows: grid points, cols: masses
  Eigen::MatrixXd omega;           // [rad/s]
  Eigen::MatrixXd element_torque;  // [N m]
  Eigen::VectorXd time;            // [s]
};
TraceSignals ComputeSignals(const EngineModel& model, const std::vector<double>& params, const OperatingInputs& in,
                            const CycleTrace& trace);

// Mean-inertia linear model: J̄ (diagonal), K, C (C includes friction_scale·C_abs).
struct LinearModel {
  Eigen::VectorXd J;
  Eigen::MatrixXd K, C, C_abs;
};
// Optional per-element tangent (∂T/∂Δ, ∂T/∂Δ̇) replacing each element's own in K and C.
struct ElementTangent {
  double stiffness = 0.0, damping = 0.0;
};
LinearModel Linearise(const EngineModel& model, const std::vector<double>& params, double friction_scale,
                      const std::vector<ElementTangent>* tangents = nullptr);
// Each element's tangent averaged over the states of a trace (rows of `states` at `grid`).
std::vector<ElementTangent> OrbitTangents(const EngineModel& model, const std::vector<double>& params,
                                          const OperatingInputs& in, const std::vector<double>& grid,
                                          const Eigen::MatrixXd& states);

}  // namespace flywheel
