#include "model/simulator.h"

#include <cvodes/cvodes.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunmatrix/sunmatrix_dense.h>
#include <sunnonlinsol/sunnonlinsol_fixedpoint.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstdio>
#include <cstring>
#include <unsupported/Eigen/MatrixFunctions>

#include "ceres/jet.h"
#include "model/cvodes_support.h"
#include "model/dense_inverse_solver.h"
#include "model/fixed_step.h"

namespace flywheel {

namespace {
constexpr int kChunk = 8;
using Jet = ceres::Jet<double, kChunk>;
constexpr double kCycle = 4.0 * M_PI;
}  // namespace

// ---------------------------------------------------------------------------
// CVODES workspace
// ---------------------------------------------------------------------------
struct CycleIntegrator::Impl {
  const EngineModel& model;
  SolverOptions opt;
  SUNContext ctx = nullptr;
  void* mem = nullptr;
  N_Vector y = nullptr, atol = nullptr;
  SUNMatrix A = nullptr;
  SUNLinearSolver LS = nullptr;
  SUNNonlinearSolver NLS = nullptr;
  bool initialised = false;
  // Per-call data.
  const OperatingInputs* in = nullptr;
  Resolved<double> P;
  Resolved<Jet> PJ;
  bool rhs_failed_speed = false;
  // Fixed-step RK4 or ABM4 (0: CVODES).
  int fixed_steps = 0;
  FixedScheme scheme = FixedScheme::kRk4;
  fixed_step::Workspace<double> ws;
  std::vector<double> yfix;
  // The caller's inputs with this workspace's pressure-interval hints (one per cylinder).
  OperatingInputs in_local;
  std::vector<int> hints;

  Impl(const EngineModel& m, const SolverOptions& o) : model(m), opt(o) {}
  ~Impl() {
    if (mem) CVodeFree(&mem);
    if (LS) SUNLinSolFree(LS);
    if (NLS) SUNNonlinSolFree(NLS);
    if (A) SUNMatDestroy(A);
    if (y) N_VDestroy(y);
    if (atol) N_VDestroy(atol);
    if (ctx) SUNContext_Free(&ctx);
  }

  static int Rhs(realtype t, N_Vector yv, N_Vector ydot, void* ud) {
    auto* self = static_cast<Impl*>(ud);
    ++RhsEvaluationCounter();
    return cvodes_support::Rhs(self->model, self->P, *self->in, t, N_VGetArrayPointer(yv), N_VGetArrayPointer(ydot),
                               &self->rhs_failed_speed);
  }

  // Exact Jacobian ∂f/∂y by forward-mode differentiation (ceres::Jet) in chunks.
  static int Jac(realtype t, N_Vector yv, N_Vector, SUNMatrix J, void* ud, N_Vector, N_Vector, N_Vector) {
    auto* self = static_cast<Impl*>(ud);
    return cvodes_support::DenseJacobian(self->model, self->PJ, *self->in, t, N_VGetArrayPointer(yv), J);
  }

  void Setup(const Eigen::VectorXd& y0, double theta0) {
    const int n = model.num_states();
    if (!initialised) {
      SUNContext_Create(nullptr, &ctx);
      y = N_VNew_Serial(n, ctx);
      UseFastSerialOps(y);
      atol = N_VNew_Serial(n, ctx);
      std::memcpy(N_VGetArrayPointer(y), y0.data(), sizeof(double) * n);
      mem = CVodeCreate(opt.adams ? CV_ADAMS : CV_BDF, ctx);
      CVodeInit(mem, Rhs, theta0, y);
      cvodes_support::FillAbsTol(model, opt, N_VGetArrayPointer(atol));
      CVodeSVtolerances(mem, opt.rtol, atol);
      if (opt.adams) {
        NLS = SUNNonlinSol_FixedPoint(y, 0, ctx);
        CVodeSetNonlinearSolver(mem, NLS);
      } else {
        A = SUNDenseMatrix(n, n, ctx);
        LS = NewDenseInverseSolver(n, ctx);
        CVodeSetLinearSolver(mem, LS, A);
        CVodeSetJacFn(mem, Jac);
      }
      CVodeSetUserData(mem, this);
      cvodes_support::SetLimits(mem, opt);
      initialised = true;
    } else {
      std::memcpy(N_VGetArrayPointer(y), y0.data(), sizeof(double) * n);
      CVodeReInit(mem, theta0, y);
    }
  }
};

CycleIntegrator::CycleIntegrator(const EngineModel& model, const SolverOptions& opt)
    : impl_(std::make_unique<Impl>(model, opt)) {}
CycleIntegrator::~CycleIntegrator() = default;
const char* FixedSchemeName(FixedScheme s) {
  return s == FixedScheme::kAbm4 ? "abm4" : "rk4";
}

void CycleIntegrator::SetFixedSteps(int steps_per_cycle, FixedScheme scheme) {
  impl_->fixed_steps = std::max(0, steps_per_cycle);
  impl_->scheme = scheme;
}
int CycleIntegrator::fixed_steps() const {
  return impl_->fixed_steps;
}
FixedScheme CycleIntegrator::fixed_scheme() const {
  return impl_->scheme;
}

SimStatus CycleIntegrator::Integrate(const std::vector<double>& params, const OperatingInputs& in,
                                     const Eigen::VectorXd& y0, double theta0, double theta_end,
                                     const std::vector<double>* grid, Eigen::MatrixXd* out, Eigen::VectorXd* y_end) {
  Impl& I = *impl_;
  const EngineModel& m = I.model;
  const int n = m.num_states();
  SimStatus st;
  st.theta = theta0;
  if (y0.size() != n) {
    st.ok = false;
    st.message = "initial state has wrong size";
    return st;
  }
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(y0[i])) {
      st.ok = false;
      st.message = "initial state is not finite";
      return st;
    }
  if (y0[m.omega_index(m.encoder_mass)] <= 0.0) {
    st.ok = false;
    st.message = "encoder speed must be positive";
    return st;
  }
  I.in_local = in;
  I.hints.assign(m.cylinders.size(), 0);
  I.in_local.pressure_hint = I.hints.empty() ? nullptr : I.hints.data();
  I.in = &I.in_local;
  I.P = Resolve(m, params.data(), in);
  if (I.fixed_steps > 0) {
    const int steps = std::max(1, static_cast<int>(std::llround(I.fixed_steps * (theta_end - theta0) / kCycle)));
    if (steps > I.opt.max_steps) {  // the same budget as CVODES's steps per call
      st.ok = false;
      st.message = std::string("fixed-step ") + (I.scheme == FixedScheme::kAbm4 ? "ABM4" : "RK4") + " needs " +
                   std::to_string(steps) + " steps, more than max_steps " + std::to_string(I.opt.max_steps);
      return st;
    }
    I.yfix.assign(y0.data(), y0.data() + n);
    const int ng = (grid && out) ? static_cast<int>(grid->size()) : 0;
    if (ng) out->resize(ng, n);
    auto put = [&](int k, const double* yy) {
      for (int i = 0; i < n; ++i) (*out)(k, i) = yy[i];
    };
    const double* g = ng ? grid->data() : nullptr;
    const fixed_step::Outcome o =
        I.scheme == FixedScheme::kAbm4
            ? fixed_step::Abm4(m, I.P, I.in_local, I.yfix.data(), theta0, theta_end, steps, g, ng, put, &I.ws)
            : fixed_step::Rk4(m, I.P, I.in_local, I.yfix.data(), theta0, theta_end, steps, g, ng, put, &I.ws);
    stats_.steps += o.steps;
    stats_.rhs_evals += o.rhs;
    st.theta = o.theta;
    if (!o.ok) {
      st.ok = false;
      st.message = o.message;
      return st;
    }
    if (y_end) *y_end = Eigen::Map<const Eigen::VectorXd>(I.yfix.data(), n);
    return st;
  }
  {
    std::vector<Jet> pj(params.begin(), params.end());
    I.PJ = Resolve(m, pj.data(), I.in_local);
  }
  I.rhs_failed_speed = false;
  I.Setup(y0, theta0);
  CVodeSetStopTime(I.mem, theta_end);
  if (grid && out) out->resize(grid->size(), n);
  double t = theta0;
  size_t k = 0;
  int flag = 0;
  auto fail = [&](int f) { st = cvodes_support::Failure("CVODES", f, t, I.rhs_failed_speed); };
  // Grid points at theta0 are the initial state.
  if (grid && out) {
    while (k < grid->size() && (*grid)[k] <= theta0 + 1e-14) {
      out->row(k) = y0.transpose();
      ++k;
    }
  }
  while (true) {
    const double target = (grid && out && k < grid->size()) ? (*grid)[k] : theta_end;
    flag = CVode(I.mem, target, I.y, &t, CV_NORMAL);
    if (flag < 0) {
      fail(flag);
      break;
    }
    const double* yd = N_VGetArrayPointer(I.y);
    if (grid && out && k < grid->size()) {
      out->row(k) = Eigen::Map<const Eigen::VectorXd>(yd, n).transpose();
      ++k;
    }
    if (!(grid && out && k < grid->size()) && t >= theta_end - 1e-12 * std::max(1.0, theta_end)) break;
  }
  const SolverStats s = cvodes_support::ReadStats(I.mem, !I.opt.adams);
  stats_.Add(s);
  if (!st.ok) return st;
  const double* yd = N_VGetArrayPointer(I.y);
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(yd[i])) {
      st.ok = false;
      st.cvode_flag = 0;
      st.theta = t;
      st.message = "non-finite state at encoder angle " + std::to_string(t * 180.0 / M_PI) + " deg";
      return st;
    }
  if (y_end) *y_end = Eigen::Map<const Eigen::VectorXd>(yd, n);
  st.theta = t;
  return st;
}

// ---------------------------------------------------------------------------
// Linear model and helpers
// ---------------------------------------------------------------------------
std::vector<ElementTangent> OrbitTangents(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in,
                                          const std::vector<double>& grid, const Eigen::MatrixXd& states) {
  using J1 = ceres::Jet<double, 2>;
  const int n = m.num_masses();
  const Resolved<double> P = Resolve(m, p.data(), in);
  std::vector<ElementTangent> eff(m.elements.size());
  std::vector<double> th(n), om(n);
  for (size_t e = 0; e < m.elements.size(); ++e) {
    const Element& el = m.elements[e];
    const double a = el.a(), b = el.b();
    double ks = 0, cs = 0;
    for (int k = 0; k < states.rows(); ++k) {
      const Eigen::VectorXd y = states.row(k).transpose();
      Unpack(m, grid[k], y.data(), th.data(), om.data());
      J1 d(a * th[el.from] - b * th[el.to], 0), dd(a * om[el.from] - b * om[el.to], 1);
      const J1 t = ElementTorque(m, P, static_cast<int>(e), d, dd);
      ks += t.v[0];
      cs += t.v[1];
    }
    eff[e].stiffness = ks / states.rows();
    eff[e].damping = cs / states.rows();
  }
  return eff;
}

LinearModel Linearise(const EngineModel& m, const std::vector<double>& p, double friction_scale,
                      const std::vector<ElementTangent>* eff) {
  const int n = m.num_masses();
  LinearModel L;
  const auto J = MeanInertias(m, p);
  L.J = Eigen::Map<const Eigen::VectorXd>(J.data(), n);
  L.K = Eigen::MatrixXd::Zero(n, n);
  L.C = Eigen::MatrixXd::Zero(n, n);
  L.C_abs = Eigen::MatrixXd::Zero(n, n);
  for (const Element& e : m.elements) {
    const int ei = static_cast<int>(&e - m.elements.data());
    // The element's tangent stiffness (the families' terms: a nonlinear damper's
    // k1 + k2/√ε at Δ = 0, a staged curve's slope at its linearisation torque).
    double k = ElementTangentStiffness(m, p, ei), c = p[e.damping];
    if (eff) {
      k = (*eff)[ei].stiffness;
      c = (*eff)[ei].damping;
    }
    const int a = e.from, b = e.to;
    // Δ = α θ_a − β θ_b: K block [[α²k, −αβk], [−αβk, β²k]] (from V = ½kΔ²).
    const double al = e.a(), be = e.b();
    L.K(a, a) += al * al * k;
    L.K(a, b) -= al * be * k;
    L.K(b, a) -= al * be * k;
    L.K(b, b) += be * be * k;
    L.C(a, a) += al * al * c;
    L.C(a, b) -= al * be * c;
    L.C(b, a) -= al * be * c;
    L.C(b, b) += be * be * c;
  }
  for (int i = 0; i < n; ++i) L.C_abs(i, i) = p[m.masses[i].absolute_damping];
  L.C += friction_scale * L.C_abs;
  return L;
}

StepChoice ChooseFixedSteps(const EngineModel& m, const std::vector<double>& p, double friction_scale, double w,
                            FixedScheme scheme) {
  const int n = m.num_masses();
  const LinearModel L = Linearise(m, p, friction_scale);
  Eigen::MatrixXd Ac = Eigen::MatrixXd::Zero(2 * n, 2 * n);
  Ac.block(0, n, n, n).setIdentity();
  const Eigen::VectorXd Jinv = L.J.cwiseInverse();
  Ac.block(n, 0, n, n) = -(Jinv.asDiagonal() * L.K);
  Ac.block(n, n, n, n) = -(Jinv.asDiagonal() * L.C);
  Eigen::EigenSolver<Eigen::MatrixXd> es(Ac, false);
  double lam = 0.0;
  for (int i = 0; i < 2 * n; ++i) lam = std::max(lam, std::abs(es.eigenvalues()[i]));
  StepChoice c;
  c.lambda_max = lam / std::max(w, 1e-12);  // d/dθ_e = (1/ω) d/dt
  auto steps = [&](double hl) {
    const double s = std::ceil(kCycle * c.lambda_max / hl);
    return s > 1e9 ? 1000000000 : static_cast<int>(s);
  };
  if (scheme == FixedScheme::kRk4) {
    c.stable_steps = steps(2.5);
    // At least 2° per step so that the pressure trace's features are resolved before
    // the estimate is asked; a multiple of 8.
    c.steps = std::max(360, steps(1.0));
  } else {
    // ABM4 PECE: per eigenvalue (per rad of encoder angle), the largest h·|λ_i| along its
    // ray with the step's spectral radius below 1, found on a grid of 1/256 and refined by
    // bisection; the stable count keeps a factor 0.85 below the tightest.
    double hmax = std::numeric_limits<double>::infinity();
    for (int i = 0; i < 2 * n; ++i) {
      const std::complex<double> l = es.eigenvalues()[i] / std::max(w, 1e-12);
      const double r = std::abs(l);
      if (!(r > 1e-9 * c.lambda_max) || l.imag() < 0.0) continue;  // the rigid mode; conjugates
      const std::complex<double> dir = l / r;
      double lo = 0.0, hi = 0.0;
      for (int k = 1; k <= 512; ++k) {  // |z| up to 2 (the region ends at 1.29 on the real axis)
        hi = k / 256.0;
        if (!fixed_step::Abm4StableWithin(hi * dir, 1.0)) break;
        lo = hi;
      }
      for (int it = 0; it < 30 && lo < hi; ++it) {
        const double mid = 0.5 * (lo + hi);
        (fixed_step::Abm4StableWithin(mid * dir, 1.0) ? lo : hi) = mid;
      }
      hmax = std::min(hmax, lo / r);
    }
    // No oscillating or decaying mode: no bound; a mode with no stable step: none.
    const double s = !std::isfinite(hmax) ? 1.0 : hmax > 0.0 ? std::ceil(kCycle / (0.85 * hmax)) : 1e10;
    c.stable_steps = s > 1e9 ? 1000000000 : static_cast<int>(s);
    c.steps = std::max({360, steps(0.75), c.stable_steps});
  }
  c.steps = std::min(1000000000, (c.steps + 7) / 8 * 8);
  return c;
}

Eigen::VectorXd RigidState(const EngineModel& m, double w) {
  Eigen::VectorXd y = Eigen::VectorXd::Zero(m.num_states());
  for (int i = 0; i < m.num_masses(); ++i) y[m.omega_index(i)] = m.rho(i) * w;
  return y;
}

namespace {

std::vector<double> CycleGrid(double step) {
  const int npts = static_cast<int>(std::llround(kCycle / step));
  std::vector<double> g(npts);
  for (int k = 0; k < npts; ++k) g[k] = kCycle * k / npts;
  return g;
}

// Torques on each mass along rigid rotation at speed w, at encoder angle th
// (everything in the model: gas, mass torque −m_A s' s'' ω², extensions, load, friction).
void RigidTorques(const EngineModel& m, const Resolved<double>& P, const OperatingInputs& in, double th, double w,
                  double* tau) {
  const int n = m.num_masses();
  std::vector<double> t(n), o(n), jd(n);
  for (int i = 0; i < n; ++i) {
    t[i] = m.rho(i) * th;
    o[i] = m.rho(i) * w;
  }
  Torques(m, P, in, t.data(), o.data(), tau, jd.data());
}

// Linear harmonic response x(θ_e) of J̄ẍ + Cẋ + Kx = τ_rigid(θ_e) (harmonic balance),
// returned as the section state z (q and ω) at θ_e = 0.
Eigen::VectorXd HarmonicStart(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in, double w) {
  const int n = m.num_masses();
  const LinearModel L = Linearise(m, p, in.friction_scale);
  const Resolved<double> P = Resolve(m, p.data(), in);
  const int M = 1440;  // samples per cycle (0.5°)
  Eigen::MatrixXd tau(M, n);
  std::vector<double> buf(n);
  for (int s = 0; s < M; ++s) {
    RigidTorques(m, P, in, kCycle * s / M, w, buf.data());
    for (int i = 0; i < n; ++i) tau(s, i) = buf[i];
  }
  // Zero harmonic: static deflection (pseudo-inverse: rigid and neutral directions 0).
  Eigen::VectorXd x0 = Eigen::VectorXd::Zero(n), v0 = Eigen::VectorXd::Zero(n);
  Eigen::VectorXd mean = tau.colwise().mean().transpose();
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod;
  cod.setThreshold(1e-10);
  cod.compute(L.K);
  x0 = cod.solve(mean);
  // Harmonics k = 1..M/2−1, order k/2, frequency ν = k w / 2 (time), θ_e = w t.
  using cd = std::complex<double>;
  const int kmax = std::min(M / 2 - 1, 96);  // up to order 48
  std::vector<cd> phasor(M);
  for (int k = 1; k <= kmax; ++k) {
    for (int s = 0; s < M; ++s) phasor[s] = std::exp(cd(0, -2.0 * M_PI * k * s / M));
    Eigen::VectorXcd F(n);
    for (int i = 0; i < n; ++i) {
      cd acc = 0.0;
      for (int s = 0; s < M; ++s) acc += tau(s, i) * phasor[s];
      F[i] = 2.0 * acc / double(M);  // x(θ) = Re Σ X_k e^{i k θ/2}
    }
    const double nu = 0.5 * k * w;
    Eigen::MatrixXcd D =
        L.K.cast<cd>() - nu * nu * L.J.asDiagonal().toDenseMatrix().cast<cd>() + cd(0, nu) * L.C.cast<cd>();
    Eigen::VectorXcd X = D.colPivHouseholderQr().solve(F);
    for (int i = 0; i < n; ++i) {
      x0[i] += X[i].real();                // at θ = 0
      v0[i] += (cd(0, nu) * X[i]).real();  // time derivative at θ = 0
    }
  }
  Eigen::VectorXd z(2 * n - 1);
  const int e = m.encoder_mass;
  for (int i = 0; i < n; ++i) {
    if (m.q_index(i) >= 0) z[m.q_index(i)] = x0[i] - m.rho(i) * x0[e];
    z[m.omega_index(i)] = m.rho(i) * w + v0[i];
  }
  return z;
}

}  // namespace

TraceSignals ComputeSignals(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in,
                            const CycleTrace& tr) {
  const int n = m.num_masses(), ne = static_cast<int>(m.elements.size());
  const int np = static_cast<int>(tr.theta.size());
  TraceSignals s;
  s.theta.resize(np, n);
  s.omega.resize(np, n);
  s.element_torque.resize(np, ne);
  s.time.resize(np);
  const Resolved<double> P = Resolve(m, p.data(), in);
  std::vector<double> th(n), om(n), acc(n), et(std::max(ne, 1));
  for (int k = 0; k < np; ++k) {
    const Eigen::VectorXd y = tr.y.row(k).transpose();
    Unpack(m, tr.theta[k], y.data(), th.data(), om.data());
    Accelerations(m, P, in, th.data(), om.data(), acc.data(), static_cast<double*>(nullptr), et.data());
    for (int i = 0; i < n; ++i) {
      s.theta(k, i) = th[i];
      s.omega(k, i) = om[i];
    }
    for (int e = 0; e < ne; ++e) s.element_torque(k, e) = et[e];
    s.time[k] = y[m.time_index()];
  }
  return s;
}

// ---------------------------------------------------------------------------
// Periodic steady state, in named stages: balance (the rigid-rotation energy balance),
// start (the first orbit guess and the output grids), chord iteration, energy
// bookkeeping, output.
// ---------------------------------------------------------------------------
namespace {

// What the stages share.
struct PeriodicProblem {
  const EngineModel& m;
  const std::vector<double>& p;
  const OperatingPoint& op;
  const SolverOptions& opt;
  int n = 0, nz = 0, nu = 0;  // masses, section states, unknowns (section + balance)
  bool has_u = false;         // the balance unknown u (friction scale or load) is solved
  OperatingInputs in;         // the current inputs (u included)
  OperatingInputs in_rigid;   // the rigid estimate's inputs (the harmonic start's)
  double w = 0.0;             // mean speed [rad/s]
  double u = 0.0, u_rigid = 0.0;
  Eigen::VectorXd sx;  // unknowns' scales (tolerances; u's set by the chord)
  Eigen::VectorXd z, harmonic;
  // Grids: the internal cycle grid (no coarser than 0.25°, for the bookkeeping), every
  // sub-th point of it the output; merged with the caller's extra angles.
  int sub = 1;
  std::vector<double> grid, merged;
  std::vector<int> grid_pos, extra_pos;
  bool has_extra = false;

  PeriodicProblem(const EngineModel& model, const std::vector<double>& params, const OperatingPoint& point,
                  const SolverOptions& o)
      : m(model), p(params), op(point), opt(o) {
    n = m.num_masses();
    nz = 2 * n - 1;
    has_u = op.balance != Balance::kNone;
    nu = nz + (has_u ? 1 : 0);
    in.pressure = &op.pressure;
    in.load_torque = op.load_torque;
    in.friction_scale = op.friction_scale;
  }
};

// Stage "balance": rigid-rotation energy balance Σ ρ_i τ̄_i = ρ_L T_L + s Σ c_i ρ_i² ω̄
// (τ̄ the cycle-mean torques of gas and every family): the balance unknown's first
// estimate (friction scale or load), or the mean speed (balance none).
SimStatus RigidBalance(PeriodicProblem* P) {
  const EngineModel& m = P->m;
  const OperatingPoint& op = P->op;
  const auto tg = MeanRigidTorque(m, P->p, P->in, op.mean_speed);
  double gas_power = 0.0, cabs = 0.0;
  for (int i = 0; i < P->n; ++i) {
    gas_power += m.rho(i) * tg[i];
    cabs += P->p[m.masses[i].absolute_damping] * m.rho(i) * m.rho(i);
  }
  const double rl = m.rho(m.load_mass);
  P->w = op.mean_speed;
  const double w = P->w;
  if (op.balance == Balance::kFriction) {
    const double excess = gas_power - rl * op.load_torque;
    if (!(cabs > 0.0)) return {false, 0, 0.0, "energy balance needs absolute damping on at least one mass"};
    if (!(excess > 0.0))
      return {false, 0, 0.0,
              "energy balance: indicated torque " + std::to_string(gas_power) + " N m does not exceed the load " +
                  std::to_string(rl * op.load_torque) + " N m, friction would be zero or negative"};
    P->in.friction_scale = excess / (cabs * w);
  } else if (op.balance == Balance::kLoad) {
    P->in.load_torque = (gas_power - P->in.friction_scale * cabs * w) / rl;
  } else {
    if (!(cabs * P->in.friction_scale > 0.0))
      return {false, 0, 0.0, "no absolute damping: the mean speed is undetermined"};
    P->w = (gas_power - rl * op.load_torque) / (cabs * P->in.friction_scale);
    if (!(P->w > 0.0)) return {false, 0, 0.0, "load exceeds indicated torque: no positive mean speed"};
  }
  return SimStatus{};
}

// Stage "start": the unknowns' scales, the balance unknown (from an earlier solution,
// rescaled by the rigid estimates, where given), the first orbit (the linear model's
// harmonic response, or an earlier orbit plus its change: the harmonic response follows
// the parameters exactly to first order in the linear model; the nonlinear part of the
// orbit, start->z − start->harmonic, changes slowly) and the grids.
SimStatus StartOrbit(PeriodicProblem* P, const PeriodicStart* start, const std::vector<double>* extra_angles) {
  const EngineModel& m = P->m;
  const OperatingPoint& op = P->op;
  P->sx.resize(P->nu);
  for (int i = 0; i < P->n; ++i) {
    if (m.q_index(i) >= 0) P->sx[m.q_index(i)] = P->opt.pss_tol_angle;
    P->sx[m.omega_index(i)] = P->opt.pss_tol_speed;
  }
  if (P->has_u) P->u = (op.balance == Balance::kFriction) ? P->in.friction_scale : P->in.load_torque;
  P->u_rigid = P->u;
  P->in_rigid = P->in;  // the harmonic start is always taken at the rigid estimate
  const bool warm = start && start->valid() && start->z.size() == P->nz;
  if (warm && P->has_u) {
    if (op.balance == Balance::kFriction && start->u > 0.0 && start->u_rigid > 0.0) {
      P->u = start->u * (P->u_rigid / start->u_rigid);
      P->in.friction_scale = P->u;
    } else if (op.balance == Balance::kLoad) {
      P->u = start->u + (P->u_rigid - start->u_rigid);
      P->in.load_torque = P->u;
    }
  }
  P->harmonic = HarmonicStart(m, P->p, P->in_rigid, P->w);
  P->z = P->harmonic;
  if (warm && start->harmonic.size() == P->nz) P->z = start->z + (P->harmonic - start->harmonic);
  const SolverOptions& opt = P->opt;
  P->sub = std::max(1, static_cast<int>(std::ceil(opt.output_step / (0.25 * M_PI / 180.0) - 1e-9)));
  P->grid = CycleGrid(opt.output_step / P->sub);
  // Extra output angles merged into the grid (dense output: the steps do not change).
  P->merged = P->grid;
  P->grid_pos.assign(P->grid.size(), 0);
  P->has_extra = extra_angles && !extra_angles->empty();
  if (P->has_extra) {
    for (double a : *extra_angles) {
      if (!(a >= 0.0 && a <= kCycle)) return {false, 0, 0.0, "extra output angle outside [0, 720] deg"};
      P->merged.push_back(a);
    }
    std::vector<double>& mg = P->merged;
    std::sort(mg.begin(), mg.end());
    mg.erase(std::unique(mg.begin(), mg.end()), mg.end());
    auto pos = [&](double a) { return static_cast<int>(std::lower_bound(mg.begin(), mg.end(), a) - mg.begin()); };
    for (size_t k = 0; k < P->grid.size(); ++k) P->grid_pos[k] = pos(P->grid[k]);
    for (double a : *extra_angles) P->extra_pos.push_back(pos(a));
  }
  return SimStatus{};
}

// The chord matrix: the monodromy of the mean-inertia linear model over one cycle
// (nonlinear families enter with their tangent at rest first, then with their tangent
// averaged over the last cycle), augmented by the balance unknown and the mean-speed
// condition, scaled by the unknowns' tolerances and factorised by COD.
class Chord {
 public:
  explicit Chord(PeriodicProblem* P) : P_(*P) {}
  void Build(const std::vector<ElementTangent>* eff) {
    const EngineModel& m = P_.m;
    const int n = P_.n, nz = P_.nz, nu = P_.nu;
    const bool has_u = P_.has_u;
    const double w = P_.w, T = kCycle / w;
    const LinearModel L = Linearise(m, P_.p, P_.in.friction_scale, eff);
    Eigen::MatrixXd Ac = Eigen::MatrixXd::Zero(2 * n + 1, 2 * n + 1);
    Ac.block(0, n, n, n).setIdentity();
    const Eigen::VectorXd Jinv = L.J.cwiseInverse();
    Ac.block(n, 0, n, n) = -(Jinv.asDiagonal() * L.K);
    Ac.block(n, n, n, n) = -(Jinv.asDiagonal() * L.C);
    Eigen::VectorXd b = Eigen::VectorXd::Zero(n);
    if (P_.op.balance == Balance::kFriction)
      for (int i = 0; i < n; ++i) b[i] = -L.C_abs(i, i) * m.rho(i) * w;
    else if (P_.op.balance == Balance::kLoad)
      b[m.load_mass] = -1.0;
    Ac.block(n, 2 * n, n, 1) = Jinv.asDiagonal() * b;
    const Eigen::MatrixXd Phi = (Ac * T).exp();
    Eigen::MatrixXd E = Eigen::MatrixXd::Zero(2 * n + 1, nu);  // unknowns → full state
    for (int i = 0; i < n; ++i) {
      if (m.q_index(i) >= 0) E(i, m.q_index(i)) = 1.0;
      E(n + i, m.omega_index(i)) = 1.0;
    }
    if (has_u) E(2 * n, nz) = 1.0;
    Eigen::MatrixXd Pr = Eigen::MatrixXd::Zero(nu, 2 * n + 1);  // full state → residual
    const int e = m.encoder_mass;
    for (int i = 0; i < n; ++i) {
      if (m.q_index(i) >= 0) {
        Pr(m.q_index(i), i) = 1.0;
        Pr(m.q_index(i), e) = -m.rho(i);
      }
      Pr(m.omega_index(i), n + i) = 1.0;
    }
    if (has_u) Pr(nz, e) = 1.0 / T;
    Eigen::MatrixXd A = Pr * Phi * E;
    A.topLeftCorner(nz, nz) -= Eigen::MatrixXd::Identity(nz, nz);
    Eigen::VectorXd& sx = P_.sx;
    if (has_u) {
      // Unit of u: the change that moves the mean speed by one speed tolerance.
      const double dwdu = std::abs(A(nz, nz));
      sx[nz] = dwdu > 0 ? P_.opt.pss_tol_speed / dwdu : 1.0;
    }
    const Eigen::MatrixXd As = sx.cwiseInverse().asDiagonal() * A * sx.asDiagonal();
    // The threshold must be set before compute(): the rank is fixed there.
    cod_.setThreshold(1e-10);
    cod_.compute(As);
  }
  // The step toward the fixed point for residual res.
  Eigen::VectorXd Step(const Eigen::VectorXd& res) const {
    return P_.sx.asDiagonal() * cod_.solve(P_.sx.cwiseInverse().asDiagonal() * res);
  }

 private:
  PeriodicProblem& P_;
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod_;
};

// Stage "chord iteration": one cycle per iteration from z (and u), the residual of the
// cycle map and the mean-speed condition, the chord step. The chord step estimates the
// distance to the fixed point (the residual alone understates it by the slow modes'
// 1/(1 − μ)): converged when both the residual and the step are within tolerance. Fills
// R's converged cycle (or the failure) and returns the fine-grid cycle.
CycleTrace ChordIteration(PeriodicProblem* P, CycleIntegrator* integrator, PeriodicResult* R) {
  const EngineModel& m = P->m;
  const OperatingPoint& op = P->op;
  const SolverOptions& opt = P->opt;
  const int n = P->n, nz = P->nz, nu = P->nu;
  const bool has_u = P->has_u, has_extra = P->has_extra;
  Chord chord(P);
  chord.Build(nullptr);
  const bool nonlinear = HasNonlinearFamily(m);
  Eigen::VectorXd& z = P->z;
  double& u = P->u;
  OperatingInputs& in = P->in;
  Eigen::VectorXd y0(2 * n), y_end;
  Eigen::MatrixXd out, out_merged;
  CycleTrace fine;
  int friction_clamps = 0;
  for (int it = 0; it < opt.pss_max_iterations; ++it) {
    if (op.balance == Balance::kFriction) in.friction_scale = u;
    if (op.balance == Balance::kLoad) in.load_torque = u;
    y0.head(nz) = z;
    y0[m.time_index()] = 0.0;
    SimStatus st = integrator->Integrate(P->p, in, y0, 0.0, kCycle, has_extra ? &P->merged : &P->grid,
                                         has_extra ? &out_merged : &out, &y_end);
    if (st.ok && has_extra) {
      out.resize(P->grid.size(), out_merged.cols());
      for (size_t k = 0; k < P->grid.size(); ++k) out.row(k) = out_merged.row(P->grid_pos[k]);
    }
    R->iterations = it + 1;
    if (!st.ok) {
      R->status = st;
      R->status.message = "periodic solve, cycle " + std::to_string(it + 1) + ": " + st.message;
      break;
    }
    Eigen::VectorXd res(nu);
    res.head(nz) = y_end.head(nz) - z;
    const double tc = y_end[m.time_index()];
    if (has_u) res[nz] = kCycle / tc - op.mean_speed;
    double rmax_speed = 0.0, rmax_angle = 0.0;
    for (int i = 0; i < n; ++i) {
      if (m.q_index(i) >= 0) rmax_angle = std::max(rmax_angle, std::abs(res[m.q_index(i)]));
      rmax_speed = std::max(rmax_speed, std::abs(res[m.omega_index(i)]));
    }
    if (has_u) rmax_speed = std::max(rmax_speed, std::abs(res[nz]));
    R->residual_history.push_back(rmax_speed);
    if (nonlinear) {
      std::vector<ElementTangent> eff = OrbitTangents(m, P->p, in, P->grid, out);
      chord.Build(&eff);
    }
    Eigen::VectorXd du = chord.Step(res);
    double step_speed = 0.0, step_angle = 0.0;
    for (int i = 0; i < n; ++i) {
      if (m.q_index(i) >= 0) step_angle = std::max(step_angle, std::abs(du[m.q_index(i)]));
      step_speed = std::max(step_speed, std::abs(du[m.omega_index(i)]));
    }
    const bool converged = rmax_speed <= opt.pss_tol_speed && rmax_angle <= opt.pss_tol_angle &&
                           step_speed <= 10.0 * opt.pss_tol_speed && step_angle <= 10.0 * opt.pss_tol_angle;
    if (converged || it + 1 == opt.pss_max_iterations) {
      R->y0 = y0;
      R->trace.theta = P->grid;
      R->trace.y = out;
      R->trace.y_end = y_end;
      fine.theta = P->grid;
      fine.y = out;
      R->cycle_time = tc;
      R->mean_speed = kCycle / tc;
      if (has_extra) {
        R->extra_states.resize(P->extra_pos.size(), out_merged.cols());
        for (size_t j = 0; j < P->extra_pos.size(); ++j) R->extra_states.row(j) = out_merged.row(P->extra_pos[j]);
      }
      R->friction_scale = in.friction_scale;
      R->load_torque = in.load_torque;
      R->as_start.z = z;
      R->as_start.u = u;
      R->as_start.u_rigid = P->u_rigid;
      R->as_start.harmonic = P->harmonic;
      if (!converged) {
        R->status = {false, 0, kCycle,
                     "periodic solve did not converge in " + std::to_string(R->iterations) +
                         " cycles (max speed residual " + std::to_string(rmax_speed) + " rad/s)"};
      }
      break;
    }
    // A friction scale is positive: a chord step (its Jacobian is the first cycle's) that
    // would take it to zero or below is shortened to halve it instead. Only a scale that
    // keeps being pushed there, the gas work not covering the load, is a failure.
    double alpha = 1.0;
    if (has_u && op.balance == Balance::kFriction && !(u - du[nz] > 0.0)) {
      if (++friction_clamps > 8 || !(u > 0.0)) {
        R->status = {false, 0, 0.0,
                     "energy balance drove the friction scale to zero or below (the gas work does not cover the load "
                     "and the damping at this operating point)"};
        break;
      }
      alpha = 0.5 * u / du[nz];
    }
    z -= alpha * du.head(nz);
    if (has_u) u -= alpha * du[nz];
  }
  return fine;
}

// Stage "energy bookkeeping": the work per cycle of absolute and relative dampers, the
// load, the gas and the families (each family's power as it reports it), by the
// trapezoidal rule in time on the fine grid of the converged cycle.
void EnergyBookkeeping(const PeriodicProblem& Pb, const CycleTrace& fine, PeriodicResult* R) {
  const EngineModel& m = Pb.m;
  const OperatingInputs& in = Pb.in;
  const int n = Pb.n;
  const TraceSignals s = ComputeSignals(m, Pb.p, in, fine);
  const Resolved<double> P = Resolve(m, Pb.p.data(), in);
  const int np = static_cast<int>(fine.theta.size());
  std::vector<double> thv(n), omv(n);
  Eigen::MatrixXd pw(np, 5);
  for (int k = 0; k < np; ++k) {
    for (int i = 0; i < n; ++i) {
      thv[i] = s.theta(k, i);
      omv[i] = s.omega(k, i);
    }
    double pa = 0, pr = 0, pgas = 0;
    for (int i = 0; i < n; ++i) pa += P.friction_scale * P.c_abs[i] * omv[i] * omv[i];
    for (size_t ei = 0; ei < m.elements.size(); ++ei) {
      const Element& el = m.elements[ei];
      const double dd = el.a() * omv[el.from] - el.b() * omv[el.to];
      pr += P.c[ei] * dd * dd;
    }
    for (size_t c = 0; c < m.cylinders.size(); ++c) {
      const Cylinder& cy = m.cylinders[c];
      const double phi = thv[cy.mass] - cy.phase - P.angle_offset;
      const auto kin = SliderKinematics::Eval(phi, P.r, P.l);
      const PeriodicHermite& tr = in.pressure->Trace(c, thv[cy.mass] / m.rho(cy.mass), cy.phase);
      pgas += P.area * kin.ds * GasPressure(P, *in.pressure, tr, static_cast<int>(c), phi) * omv[cy.mass];
    }
    const double pext = ExtensionPower(m, P, in, thv.data(), omv.data());
    pw.row(k) << pa, pr, P.load * omv[m.load_mass], pgas, pext;
  }
  Eigen::Vector<double, 5> work = Eigen::Vector<double, 5>::Zero();
  for (int k = 0; k < np; ++k) {
    const double t1 = (k + 1 < np) ? s.time[k + 1] : R->cycle_time;
    work += 0.5 * (pw.row(k) + pw.row((k + 1) % np)).transpose() * (t1 - s.time[k]);
  }
  R->dissipated_absolute = work[0];
  R->dissipated_relative = work[1];
  R->load_work = work[2];
  R->gas_work = work[3];
  R->extension_work = work[4];
}

// Stage "output": the trace on the output grid (every sub-th point of the fine grid).
void FillOutput(const PeriodicProblem& P, const CycleTrace& fine, PeriodicResult* R) {
  if (P.sub <= 1) return;
  const int np = static_cast<int>(fine.theta.size());
  const int no = np / P.sub;
  R->trace.theta.resize(no);
  Eigen::MatrixXd yo(no, fine.y.cols());
  for (int k = 0; k < no; ++k) {
    R->trace.theta[k] = fine.theta[k * P.sub];
    yo.row(k) = fine.y.row(k * P.sub);
  }
  R->trace.y = yo;
}

}  // namespace

namespace {

// One periodic solve with the integrator as it is set (CVODES or fixed steps): the chord
// iteration from the prepared problem (balance and start done once), or from an earlier
// attempt's converged orbit (step doubling, refinement). The caller finishes the chosen
// one (bookkeeping, output).
struct Attempt {
  std::unique_ptr<PeriodicProblem> P;
  PeriodicResult R;
  CycleTrace fine;
};
Attempt SolveFrom(const PeriodicProblem& base, CycleIntegrator* integrator, const PeriodicResult* prev) {
  Attempt a;
  a.P = std::make_unique<PeriodicProblem>(base);
  if (prev && prev->as_start.valid()) {
    a.P->z = prev->as_start.z;
    a.P->u = prev->as_start.u;
  }
  a.fine = ChordIteration(a.P.get(), integrator, &a.R);
  a.R.cycle_equivalents = a.R.iterations;
  return a;
}

// Max |encoder speed| difference between two fine traces of the same grid [rad/s].
double TraceDifference(const EngineModel& m, const CycleTrace& a, const CycleTrace& b) {
  const int c = m.omega_index(m.encoder_mass);
  if (a.y.rows() != b.y.rows() || a.y.rows() == 0) return std::numeric_limits<double>::infinity();
  return (a.y.col(c) - b.y.col(c)).cwiseAbs().maxCoeff();
}

}  // namespace

PeriodicResult SolvePeriodic(const EngineModel& m, const std::vector<double>& p, const OperatingPoint& op,
                             const SolverOptions& opt, CycleIntegrator* integrator,
                             const std::vector<double>* extra_angles, const PeriodicStart* start) {
  std::unique_ptr<CycleIntegrator> own;
  if (!integrator) {
    own = std::make_unique<CycleIntegrator>(m, opt);
    integrator = own.get();
  }
  // Stages "balance" and "start", once for every attempt below.
  PeriodicProblem base(m, p, op, opt);
  {
    PeriodicResult R;
    R.status = RigidBalance(&base);
    if (R.status.ok) R.status = StartOrbit(&base, start, extra_angles);
    if (!R.status.ok) return R;
  }
  const std::string cvodes_name = opt.adams ? "cvodes_adams" : "cvodes_bdf";
  auto finish = [&](Attempt& a, const std::string& method) {
    PeriodicResult& R = a.R;
    R.method = method;
    R.stats = integrator->stats();
    if (R.status.ok) {
      EnergyBookkeeping(*a.P, a.fine, &R);
      FillOutput(*a.P, a.fine, &R);
    }
    return std::move(R);
  };
  auto cvodes = [&](const std::string& note, double lambda) {
    integrator->SetFixedSteps(0);
    Attempt a = SolveFrom(base, integrator, nullptr);
    a.R.method_note = note;
    a.R.lambda_max = lambda;
    return finish(a, cvodes_name);
  };
  if (opt.method == SolverOptions::Method::kCvodes) return cvodes("", 0.0);

  const bool autom = opt.method == SolverOptions::Method::kAuto;
  // The scheme, and its step count from the linear model at the start's balance
  // (friction scale).
  FixedScheme scheme = FixedScheme::kRk4;
  if (opt.method == SolverOptions::Method::kAbm4) scheme = FixedScheme::kAbm4;
  if (autom && opt.auto_scheme) scheme = *opt.auto_scheme;
  StepChoice choice = ChooseFixedSteps(m, p, base.in.friction_scale, base.w, scheme);
  if (autom && !opt.auto_scheme && opt.fixed_steps <= 0) {
    // The cheaper of the two by their first guesses (both are certified the same way).
    const StepChoice ab = ChooseFixedSteps(m, p, base.in.friction_scale, base.w, FixedScheme::kAbm4);
    if (ab.stable_steps <= opt.max_fixed_steps && 2.0 * ab.steps < 4.0 * choice.steps) {
      scheme = FixedScheme::kAbm4;
      choice = ab;
    }
  }
  const std::string name = FixedSchemeName(scheme);
  // The accuracy asked: the trace tolerance, and no looser than ten periodic tolerances
  // (a solve asked to converge to pss_tol wants an orbit that good).
  const double tol = std::min(opt.trace_tol_speed, 10.0 * opt.pss_tol_speed);
  int n = opt.fixed_steps > 0 ? opt.fixed_steps : choice.steps;
  auto give_up = [&](const std::string& why) {
    if (autom) return cvodes("fallback from " + name + ": " + why, choice.lambda_max);
    PeriodicResult R;
    R.status = {false, 0, 0.0, name + ": " + why + " (use \"method\": \"bdf\")"};
    R.method = name;
    R.lambda_max = choice.lambda_max;
    return R;
  };
  if (opt.fixed_steps <= 0 && choice.stable_steps > opt.max_fixed_steps) {
    char b[200];
    std::snprintf(b, sizeof b, "|lambda|max %.4g per rad of encoder angle needs %d steps per cycle for stability",
                  choice.lambda_max, choice.stable_steps);
    return give_up(std::string(b) + ", more than max_fixed_steps " + std::to_string(opt.max_fixed_steps));
  }
  // Work in steps; reported as cycle-equivalents at the returned step count.
  double work = 0.0;
  integrator->SetFixedSteps(n, scheme);
  Attempt a = SolveFrom(base, integrator, nullptr);
  work += a.R.cycle_equivalents * n;
  auto done = [&](Attempt& x, double est) {
    integrator->SetFixedSteps(n, scheme);
    x.R.steps_per_cycle = n;
    x.R.error_estimate = est;
    x.R.lambda_max = choice.lambda_max;
    x.R.cycle_equivalents = work / n;
    return finish(x, name);
  };
  for (int refine = 0;; ++refine) {
    if (!a.R.status.ok) {
      const std::string why =
          "periodic solve at " + std::to_string(n) + " steps per cycle failed: " + a.R.status.message;
      if (autom) return give_up(why);
      a.R.status.message = name + ": " + why;
      return done(a, std::numeric_limits<double>::quiet_NaN());
    }
    if (!opt.certify) return done(a, std::numeric_limits<double>::quiet_NaN());
    // Step doubling on the converged cycle: the solve at 2n starts from this one's orbit.
    integrator->SetFixedSteps(2 * n, scheme);
    Attempt b = SolveFrom(base, integrator, &a.R);
    work += b.R.cycle_equivalents * 2.0 * n;
    if (!b.R.status.ok)
      return give_up("step-doubling solve at " + std::to_string(2 * n) + " steps failed: " + b.R.status.message);
    // RK4 and ABM4 are fourth order: e(n) ≈ (y_n − y_2n) · 2⁴/(2⁴ − 1).
    const double est = TraceDifference(m, a.fine, b.fine) * 16.0 / 15.0;
    if (est <= tol || opt.fixed_steps > 0) return done(a, est);  // a given step count is estimated, not refined
    // Refine: e ∝ n⁻⁴, aiming at half the tolerance; at least the doubled count (whose
    // solve is at hand).
    const double want = n * std::pow(est / (0.5 * tol), 0.25);
    const int n_new = std::max(2 * n, static_cast<int>(std::ceil(want / 8.0)) * 8);
    char why[200];
    std::snprintf(why, sizeof why, "error estimate %.3g rpm at %d steps per cycle exceeds the trace tolerance %.3g rpm",
                  est * 30.0 / M_PI, n, tol * 30.0 / M_PI);
    if (n_new > opt.max_fixed_steps || refine >= 4)
      return give_up(std::string(why) + " and refining would exceed max_fixed_steps " +
                     std::to_string(opt.max_fixed_steps));
    if (n_new == 2 * n) {
      n = n_new;
      a = std::move(b);
      continue;
    }
    n = n_new;
    integrator->SetFixedSteps(n, scheme);
    a = SolveFrom(base, integrator, &b.R);
    work += a.R.cycle_equivalents * n;
  }
}

TransientResult SimulateTransient(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in,
                                  const Eigen::VectorXd& y0, int cycles, const SolverOptions& opt) {
  TransientResult R;
  CycleIntegrator integ(m, opt);
  const int ns = m.num_states();
  R.section_states.resize(cycles + 1, ns);
  Eigen::VectorXd y = y0;
  y[m.time_index()] = 0.0;
  R.section_states.row(0) = y.transpose();
  const std::vector<double> grid = CycleGrid(opt.output_step);
  for (int c = 0; c < cycles; ++c) {
    Eigen::VectorXd ye;
    Eigen::MatrixXd out;
    const bool last = (c + 1 == cycles);
    // Each cycle restarts at θ_e = 0: the model is 4π-periodic in θ_e and the
    // q coordinates are relative, so shifting the origin is exact.
    SimStatus st = integ.Integrate(p, in, y, 0.0, kCycle, last ? &grid : nullptr, last ? &out : nullptr, &ye);
    if (!st.ok) {
      R.status = st;
      R.status.message = "transient, cycle " + std::to_string(c + 1) + ": " + st.message;
      break;
    }
    if (last) {
      R.last_cycle.theta = grid;
      R.last_cycle.y = out;
      R.last_cycle.y_end = ye;
    }
    y = ye;
    y[m.time_index()] = 0.0;
    R.section_states.row(c + 1) = y.transpose();
  }
  R.stats = integ.stats();
  return R;
}

}  // namespace flywheel
