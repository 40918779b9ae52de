// Pieces both CVODES workspaces share (model stage, internal): the angle-domain
// right-hand side with its failure checks, the exact dense Jacobian by forward-mode
// Jets, the absolute tolerances of the state layout, the statistics and the failure
// message. Used by simulator.cc (CycleIntegrator) and sensitivity.cc
// (SensitivityIntegrator).
#pragma once

#include <cvodes/cvodes.h>
#include <nvector/nvector_serial.h>
#include <sunmatrix/sunmatrix_dense.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <string>
#include <vector>

#include "ceres/jet.h"
#include "model/simulator.h"

namespace flywheel::cvodes_support {

using Jet8 = ceres::Jet<double, 8>;

// CVODES's right-hand side contract: 0 ok, 1 recoverable (a non-finite state or
// derivative, or the encoder speed fell to zero: CVODES retries a smaller step).
inline int Rhs(const EngineModel& m, const Resolved<double>& P, const OperatingInputs& in, double t, const double* y,
               double* dy, bool* speed_failed) {
  const int n = m.num_states();
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(y[i])) return 1;
  if (!AngleRhs(m, P, in, t, y, dy)) {
    *speed_failed = true;
    return 1;
  }
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(dy[i])) return 1;
  return 0;
}

// Exact ∂f/∂y into a column-major n × n array (leading dimension n), 8 columns per Jet
// pass (P has zero derivative parts).
inline int DenseJacobianInto(const EngineModel& m, const Resolved<Jet8>& P, const OperatingInputs& in, double t,
                             const double* y, double* J) {
  const int n = m.num_states();
  std::vector<Jet8> yj(n), fj(n);
  for (int c0 = 0; c0 < n; c0 += 8) {
    for (int i = 0; i < n; ++i) {
      yj[i] = Jet8(y[i]);
      if (i >= c0 && i < c0 + 8) yj[i].v[i - c0] = 1.0;
    }
    if (!AngleRhs(m, P, in, t, yj.data(), fj.data())) return 1;
    for (int c = c0; c < std::min(n, c0 + 8); ++c)
      for (int r = 0; r < n; ++r) J[static_cast<long>(c) * n + r] = fj[r].v[c - c0];
  }
  return 0;
}

// The same into a dense SUNMatrix (column-major, n rows).
inline int DenseJacobian(const EngineModel& m, const Resolved<Jet8>& P, const OperatingInputs& in, double t,
                         const double* y, SUNMatrix J) {
  return DenseJacobianInto(m, P, in, t, y, SM_DATA_D(J));
}

// Absolute tolerances for the state layout (angles, speeds, time) into a[num_states].
inline void FillAbsTol(const EngineModel& m, const SolverOptions& opt, double* a) {
  for (int i = 0; i < m.num_masses(); ++i) {
    if (m.q_index(i) >= 0) a[m.q_index(i)] = opt.atol_angle;
    a[m.omega_index(i)] = opt.atol_speed;
  }
  a[m.time_index()] = opt.atol_time;
}

// The limits every workspace sets: steps per call, error-test failures, the largest
// step (no step jumps over a pressure feature: at most 1° of crank angle by default),
// and a silent error handler (failures are reported through the return flags).
inline void ErrHandlerSilent(int, const char*, const char*, char*, void*) {}
inline void SetLimits(void* mem, const SolverOptions& opt) {
  CVodeSetMaxNumSteps(mem, opt.max_steps);
  CVodeSetMaxErrTestFails(mem, opt.max_error_test_failures);
  CVodeSetErrHandlerFn(mem, ErrHandlerSilent, nullptr);
  if (opt.max_step > 0) CVodeSetMaxStep(mem, opt.max_step);
}

inline SolverStats ReadStats(void* mem, bool with_jacobian) {
  long v;
  SolverStats s;
  CVodeGetNumSteps(mem, &v);
  s.steps = v;
  CVodeGetNumRhsEvals(mem, &v);
  s.rhs_evals = v;
  if (with_jacobian) {
    CVodeGetNumJacEvals(mem, &v);
    s.jac_evals = v;
  }
  CVodeGetNumErrTestFails(mem, &v);
  s.error_test_fails = v;
  CVodeGetNumNonlinSolvIters(mem, &v);
  s.nonlin_iters = v;
  CVodeGetNumNonlinSolvConvFails(mem, &v);
  s.nonlin_conv_fails = v;
  return s;
}

inline SimStatus Failure(const std::string& who, int flag, double t, bool speed_failed) {
  SimStatus st;
  st.ok = false;
  st.cvode_flag = flag;
  st.theta = t;
  // CVodeGetReturnFlagName returns a string it allocated with malloc, the caller's to free
  // (SUNDIALS' CVODES guide; LeakSanitizer found it in `make sanitize`).
  char* name = CVodeGetReturnFlagName(flag);
  const std::string flag_name = name ? name : "?";
  std::free(name);
  st.message =
      who + " failed with " + flag_name + " at encoder angle " + std::to_string(t * 180.0 / M_PI) + " deg";
  if (speed_failed) st.message += " (encoder speed fell to zero or below)";
  return st;
}

}  // namespace flywheel::cvodes_support
