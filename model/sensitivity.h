// Parameter sensitivities of the periodic steady state (model stage): exact
// derivatives of the converged cycle with respect to any registry parameters, by
// CVODES forward sensitivities (sensitivity error control on) through the cycle map.
//
// With the section state z (q and ω at θ_e = 0), the balance unknown u (friction
// scale or load) and parameters x, the periodic steady state solves
//   G(z, u, x) = [ z(4π; z, u, x) − z ;  4π / t(4π; z, u, x) − ω̄ ] = 0.
// One cycle integrated from the converged state with sensitivities in every
// direction of z, u and x gives ∂G/∂(z, u) (the exact monodromy, augmented) and ∂G/∂x;
// then d(z, u)/dx = −[∂G/∂(z, u)]⁺ ∂G/∂x (complete orthogonal decomposition, so a
// neutral direction keeps its value as it does in the periodic solve), and the total
// derivative of the state at any angle is S_{z,u}(θ)·d(z, u)/dx + S_x(θ).
// The cost is one cycle with 2N + n_x sensitivities (N masses) after the periodic
// solve; the states (and hence every residual) come from the periodic solve itself,
// so they are identical whether or not derivatives were asked for.
#pragma once

#include <Eigen/Dense>
#include <memory>
#include <utility>
#include <vector>

#include "model/simulator.h"

namespace flywheel {

// One free coordinate x: ∂p/∂x for the registry entries it moves (a log-parametrised
// parameter gives {(index, p)}, a linear one {(index, scale)}; shared couplings may
// move several entries).
struct ParameterDirection {
  std::vector<std::pair<int, double>> dp;
};

struct PeriodicSensitivity {
  SimStatus status;
  PeriodicResult pss;          // the periodic solution (states, balance, energies)
  std::vector<double> angles;  // requested encoder angles [rad] in [0, 4π]
  Eigen::MatrixXd states;      // rows: angles; state layout of engine.h
  // Only when directions were given: total derivatives through the periodic steady
  // state, balance re-solved: dstates[k] is (2N × n_x) at angles[k].
  std::vector<Eigen::MatrixXd> dstates;
  Eigen::RowVectorXd d_cycle_time;  // ∂T/∂x [s]
  Eigen::RowVectorXd d_balance;     // ∂u/∂x (friction scale [-] or load [N m])
  double cycle_equivalents = 0.0;   // periodic solve + (1 + N_s) for the sensitivity cycle
  SolverStats sens_stats;           // the sensitivity cycle's integrator statistics
  // Smallest singular value / largest of the scaled augmented cycle-map Jacobian, and
  // its numerical rank deficiency (neutral directions).
  double map_conditioning = 0.0;
  int map_rank_deficiency = 0;
};

// Forward-sensitivity integration workspace (CVODES with N_s sensitivities, BDF with
// the exact dense Newton matrix; or, after SetFixedSteps, fixed-step RK4 on Jets, 8
// directions per pass. The CVODES sensitivity right-hand side is one forward-mode
// Jet pass per 8 directions: ∂f/∂y·s + ∂f/∂p·d, never a dense ∂f/∂p). One per thread.
class SensitivityIntegrator {
 public:
  SensitivityIntegrator(const EngineModel& model, const SolverOptions& opt);
  ~SensitivityIntegrator();
  SensitivityIntegrator(const SensitivityIntegrator&) = delete;
  SensitivityIntegrator& operator=(const SensitivityIntegrator&) = delete;

  // A direction seeds the initial state (dy0, size 2N), the registry parameters (dp)
  // and the balance inputs (friction scale, load torque).
  struct Direction {
    Eigen::VectorXd dy0;
    std::vector<std::pair<int, double>> dp;
    double d_friction_scale = 0.0;
    double d_load = 0.0;
  };
  // Integrates one stretch θ_e ∈ [theta0, theta_end] from y0 with the directions;
  // at each grid angle stores the state (row of *states) and the sensitivities
  // ((*sens)[k], 2N × N_s). The end state and sensitivities go to *y_end, *s_end.
  SimStatus Integrate(const std::vector<double>& params, const OperatingInputs& in, const Eigen::VectorXd& y0,
                      const std::vector<Direction>& dirs, double theta0, double theta_end,
                      const std::vector<double>& grid, Eigen::MatrixXd* states, std::vector<Eigen::MatrixXd>* sens,
                      Eigen::VectorXd* y_end, Eigen::MatrixXd* s_end);
  // Fixed-step RK4 or ABM4 with this many steps per 4π (0: CVODES): the same steps as
  // the cycle integrator's, run on Jets, so the sensitivities are the exact derivatives
  // of the discrete scheme's states (its tangent-linear), not an approximation of the
  // ODE's.
  void SetFixedSteps(int steps_per_cycle, FixedScheme scheme = FixedScheme::kRk4);
  const SolverStats& stats() const { return stats_; }            // over the integrator's life
  const SolverStats& last_stats() const { return last_stats_; }  // of the last Integrate

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
  SolverStats stats_, last_stats_;
};

// The periodic steady state with its states at `angles` and, if `directions` is not
// null, their total derivatives with respect to the directions' coordinates.
// Integrators may be passed for reuse (one pair per thread), or null.
PeriodicSensitivity SolvePeriodicSensitivity(const EngineModel& model, const std::vector<double>& params,
                                             const OperatingPoint& op, const SolverOptions& opt,
                                             const std::vector<double>& angles,
                                             const std::vector<ParameterDirection>* directions,
                                             CycleIntegrator* cycle = nullptr, SensitivityIntegrator* sens = nullptr,
                                             const PeriodicResult* known = nullptr,
                                             const PeriodicStart* start = nullptr);
// `known`: the periodic solution already found for these parameters, operating point,
// options and angles (a cache); it is used as is instead of solving again.
// `start`: where no solution is known, the periodic solve starts from this earlier
// solution (SolvePeriodic).

}  // namespace flywheel
