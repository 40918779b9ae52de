#include "model/sensitivity.h"

#include <cvodes/cvodes.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunmatrix/sunmatrix_dense.h>

#include <algorithm>
#include <cmath>
#include <cstring>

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

struct SensitivityIntegrator::Impl {
  const EngineModel& model;
  SolverOptions opt;
  SUNContext ctx = nullptr;
  void* mem = nullptr;
  N_Vector y = nullptr, atol = nullptr;
  N_Vector* yS = nullptr;
  N_Vector* atolS = nullptr;
  int ns = 0;
  SUNMatrix A = nullptr;
  SUNLinearSolver LS = nullptr;
  // Per call.
  const OperatingInputs* in = nullptr;
  Resolved<double> P;
  Resolved<Jet> PJ0;              // Jet parameters with zero derivative parts
  std::vector<Resolved<Jet>> PJ;  // per chunk: parameters seeded with the directions
  bool rhs_failed_speed = false;
  bool sens_initialised = false;
  // Augmented mode (SolverOptions::sens_augmented): the state and its sensitivities as
  // one CVODES vector [y; s_1; …; s_Ns] with a block-diagonal Newton matrix and the
  // block-max error norm.
  void* amem = nullptr;
  N_Vector Y = nullptr;
  SUNMatrix AB = nullptr;
  SUNLinearSolver LSB = nullptr;
  int ans = -1;
  std::vector<double> atol_state;

  // Fixed-step RK4 or ABM4 on Jets (0: CVODES).
  int fixed_steps = 0;
  FixedScheme scheme = FixedScheme::kRk4;
  fixed_step::Workspace<Jet> ws;

  Impl(const EngineModel& m, const SolverOptions& o) : model(m), opt(o) {}
  ~Impl() { Free(); }
  void FreeAug() {
    if (amem) CVodeFree(&amem);
    if (LSB) SUNLinSolFree(LSB);
    if (AB) SUNMatDestroy(AB);
    if (Y) N_VDestroy(Y);
    amem = nullptr;
    LSB = nullptr;
    AB = nullptr;
    Y = nullptr;
    ans = -1;
  }
  void Free() {
    FreeAug();
    if (mem) CVodeFree(&mem);
    if (LS) SUNLinSolFree(LS);
    if (A) SUNMatDestroy(A);
    if (yS) N_VDestroyVectorArray(yS, ns);
    if (atolS) N_VDestroyVectorArray(atolS, ns);
    if (y) N_VDestroy(y);
    if (atol) N_VDestroy(atol);
    if (ctx) SUNContext_Free(&ctx);
    mem = nullptr;
    LS = nullptr;
    A = nullptr;
    yS = nullptr;
    atolS = nullptr;
    y = nullptr;
    atol = nullptr;
    ctx = nullptr;
    sens_initialised = false;
  }

  static int Rhs(realtype t, N_Vector yv, N_Vector ydot, void* ud) {
    auto* self = static_cast<Impl*>(ud);
    return cvodes_support::Rhs(self->model, self->P, *self->in, t, N_VGetArrayPointer(yv), N_VGetArrayPointer(ydot),
                               &self->rhs_failed_speed);
  }

  static int Jac(realtype t, N_Vector yv, N_Vector, SUNMatrix J, void* ud, N_Vector, N_Vector, N_Vector) {
    auto* self = static_cast<Impl*>(ud);
    return cvodes_support::DenseJacobian(self->model, self->PJ0, *self->in, t, N_VGetArrayPointer(yv), J);
  }

  // ṡ_k = ∂f/∂y s_k + ∂f/∂p d_k for every direction, 8 at a time in one Jet pass.
  int SensBlocks(double t, const double* yd, int Ns, const double* const* s, double* const* sdot) {
    const int n = model.num_states();
    yj.resize(n);
    fj.resize(n);
    for (int c0 = 0, chunk = 0; c0 < Ns; c0 += kChunk, ++chunk) {
      const int cn = std::min(Ns, c0 + kChunk) - c0;
      for (int i = 0; i < n; ++i) {
        yj[i] = Jet(yd[i]);
        for (int k = 0; k < cn; ++k) yj[i].v[k] = s[c0 + k][i];
      }
      if (!AngleRhs(model, PJ[chunk], *in, t, yj.data(), fj.data())) return 1;
      for (int k = 0; k < cn; ++k) {
        double* sd = sdot[c0 + k];
        for (int r = 0; r < n; ++r) {
          sd[r] = fj[r].v[k];
          if (!std::isfinite(sd[r])) return 1;
        }
      }
    }
    return 0;
  }
  std::vector<Jet> yj, fj;
  std::vector<const double*> sp;
  std::vector<double*> sdp;

  static int SensRhs(int Ns, realtype t, N_Vector yv, N_Vector, N_Vector* ySv, N_Vector* ySdot, void* ud, N_Vector,
                     N_Vector) {
    auto* self = static_cast<Impl*>(ud);
    self->sp.resize(Ns);
    self->sdp.resize(Ns);
    for (int k = 0; k < Ns; ++k) {
      self->sp[k] = N_VGetArrayPointer(ySv[k]);
      self->sdp[k] = N_VGetArrayPointer(ySdot[k]);
    }
    return self->SensBlocks(t, N_VGetArrayPointer(yv), Ns, self->sp.data(), self->sdp.data());
  }

  // Augmented right-hand side: the state's, then every direction's.
  static int AugRhs(realtype t, N_Vector Yv, N_Vector Ydot, void* ud) {
    auto* self = static_cast<Impl*>(ud);
    const int n = self->model.num_states();
    const int Ns = self->ans;
    double* yd = N_VGetArrayPointer(Yv);
    double* fd = N_VGetArrayPointer(Ydot);
    const int r = cvodes_support::Rhs(self->model, self->P, *self->in, t, yd, fd, &self->rhs_failed_speed);
    if (r) return r;
    self->sp.resize(Ns);
    self->sdp.resize(Ns);
    for (int k = 0; k < Ns; ++k) {
      self->sp[k] = yd + static_cast<long>(n) * (k + 1);
      self->sdp[k] = fd + static_cast<long>(n) * (k + 1);
    }
    return self->SensBlocks(t, yd, Ns, self->sp.data(), self->sdp.data());
  }
  // ∂f/∂y of the state block: the one block of the block-diagonal Newton matrix.
  static int AugJac(realtype t, N_Vector Yv, N_Vector, SUNMatrix J, void* ud, N_Vector, N_Vector, N_Vector) {
    auto* self = static_cast<Impl*>(ud);
    return cvodes_support::DenseJacobianInto(self->model, self->PJ0, *self->in, t, N_VGetArrayPointer(Yv),
                                             BlockDiagData(J));
  }
  // Error weights: the state's tolerances on the first block, the sensitivities' on the
  // others (as CVodeSensSVtolerances sets them in the staggered mode).
  static int AugEwt(N_Vector Yv, N_Vector ewt, void* ud) {
    auto* self = static_cast<Impl*>(ud);
    const int n = self->model.num_states();
    const long len = N_VGetLength_Serial(Yv);
    const double* yd = N_VGetArrayPointer(Yv);
    double* w = N_VGetArrayPointer(ewt);
    const double rs = std::max(self->opt.rtol, self->opt.sens_rtol);
    const double* at = self->atol_state.data();
    for (long b0 = 0; b0 < len; b0 += n) {
      const double rt = b0 == 0 ? self->opt.rtol : rs;
      const double af = b0 == 0 ? 1.0 : self->opt.sens_atol_factor;
      for (int c = 0; c < n; ++c) {
        const double tol = rt * std::abs(yd[b0 + c]) + af * at[c];
        if (!(tol > 0.0)) return -1;
        w[b0 + c] = 1.0 / tol;
      }
    }
    return 0;
  }

  void SetupAug(const Eigen::VectorXd& Y0, double theta0, int nsens) {
    const int n = model.num_states();
    const long L = static_cast<long>(n) * (1 + nsens);
    if (!ctx) SUNContext_Create(nullptr, &ctx);
    if (!amem || nsens != ans) {
      FreeAug();
      ans = nsens;
      atol_state.resize(n);
      cvodes_support::FillAbsTol(model, opt, atol_state.data());
      Y = N_VNew_Serial(L, ctx);
      UseFastSerialOps(Y);
      UseBlockMaxNorm(Y);  // clones (CVODES's internal vectors) inherit it
      std::memcpy(N_VGetArrayPointer(Y), Y0.data(), sizeof(double) * L);
      amem = CVodeCreate(CV_BDF, ctx);
      CVodeInit(amem, AugRhs, theta0, Y);
      CVodeSetUserData(amem, this);
      CVodeWFtolerances(amem, AugEwt);
      AB = NewBlockDiagMatrix(n, 1 + nsens, ctx);
      LSB = NewDenseInverseSolver(n, ctx);
      CVodeSetLinearSolver(amem, LSB, AB);
      CVodeSetJacFn(amem, AugJac);
      cvodes_support::SetLimits(amem, opt);
    } else {
      std::memcpy(N_VGetArrayPointer(Y), Y0.data(), sizeof(double) * L);
      CVodeReInit(amem, theta0, Y);
    }
  }

  void Setup(const Eigen::VectorXd& y0, double theta0, int nsens) {
    const int n = model.num_states();
    const bool rebuild = !mem || nsens != ns;
    if (rebuild) {
      Free();
      ns = nsens;
      SUNContext_Create(nullptr, &ctx);
      y = N_VNew_Serial(n, ctx);
      // Fused and vectorised vector operations (the sensitivity vectors are clones).
      UseFastSerialOps(y);
      atol = N_VNew_Serial(n, ctx);
      std::memcpy(N_VGetArrayPointer(y), y0.data(), sizeof(double) * n);
      mem = CVodeCreate(CV_BDF, ctx);
      CVodeInit(mem, Rhs, theta0, y);
      cvodes_support::FillAbsTol(model, opt, N_VGetArrayPointer(atol));
      CVodeSVtolerances(mem, opt.rtol, atol);
      A = SUNDenseMatrix(n, n, ctx);
      LS = NewDenseInverseSolver(n, ctx);
      CVodeSetLinearSolver(mem, LS, A);
      CVodeSetJacFn(mem, Jac);
      CVodeSetUserData(mem, this);
      cvodes_support::SetLimits(mem, opt);
      yS = N_VCloneVectorArray(ns, y);
      atolS = N_VCloneVectorArray(ns, y);
      for (int k = 0; k < ns; ++k) N_VScale(opt.sens_atol_factor, atol, atolS[k]);
    } else {
      std::memcpy(N_VGetArrayPointer(y), y0.data(), sizeof(double) * n);
      CVodeReInit(mem, theta0, y);
    }
  }
};

SensitivityIntegrator::SensitivityIntegrator(const EngineModel& model, const SolverOptions& opt)
    : impl_(std::make_unique<Impl>(model, opt)) {}
SensitivityIntegrator::~SensitivityIntegrator() = default;

SimStatus SensitivityIntegrator::Integrate(const std::vector<double>& params, const OperatingInputs& in,
                                           const Eigen::VectorXd& y0, const std::vector<Direction>& dirs, double theta0,
                                           double theta_end, const std::vector<double>& grid, Eigen::MatrixXd* states,
                                           std::vector<Eigen::MatrixXd>* sens, Eigen::VectorXd* y_end,
                                           Eigen::MatrixXd* s_end) {
  Impl& I = *impl_;
  const EngineModel& m = I.model;
  const int n = m.num_states();
  const int ns = static_cast<int>(dirs.size());
  SimStatus st;
  st.theta = theta0;
  if (ns == 0 || y0.size() != n) {
    st.ok = false;
    st.message = ns == 0 ? "no sensitivity directions" : "initial state has wrong size";
    return st;
  }
  I.in = &in;
  I.P = Resolve(m, params.data(), in);
  {
    std::vector<Jet> pj(params.begin(), params.end());
    I.PJ0 = Resolve(m, pj.data(), in);
    I.PJ.clear();
    for (int c0 = 0; c0 < ns; c0 += kChunk) {
      std::vector<Jet> q(params.begin(), params.end());
      Jet fs(in.friction_scale), ld(in.load_torque);
      for (int k = 0; k < std::min(kChunk, ns - c0); ++k) {
        const Direction& d = dirs[c0 + k];
        for (auto [idx, coef] : d.dp) q[idx].v[k] += coef;
        fs.v[k] = d.d_friction_scale;
        ld.v[k] = d.d_load;
      }
      Resolved<Jet> R = Resolve(m, q.data(), in);
      R.friction_scale = fs;
      R.load = ld;
      I.PJ.push_back(std::move(R));
    }
  }
  I.rhs_failed_speed = false;
  for (int k = 0; k < ns; ++k) {
    if (dirs[k].dy0.size() != n) {
      st.ok = false;
      st.message = "sensitivity direction has wrong initial-state size";
      return st;
    }
  }
  if (I.fixed_steps > 0) {
    // The discrete scheme's tangent-linear: the cycle integrator's RK4 or ABM4 steps and
    // interpolant on Jets whose derivative parts carry 8 directions at a time.
    const int steps = std::max(1, static_cast<int>(std::llround(I.fixed_steps * (theta_end - theta0) / kCycle)));
    const int ng = static_cast<int>(grid.size());
    states->resize(ng, n);
    sens->assign(ng, Eigen::MatrixXd(n, ns));
    s_end->resize(n, ns);
    y_end->resize(n);
    std::vector<int> hints(m.cylinders.size(), 0);
    OperatingInputs inl = in;
    inl.pressure_hint = hints.empty() ? nullptr : hints.data();
    std::vector<Jet> yj(n);
    SolverStats s;
    for (int c0 = 0, chunk = 0; c0 < ns; c0 += kChunk, ++chunk) {
      const int w = std::min(kChunk, ns - c0);
      for (int i = 0; i < n; ++i) {
        yj[i] = Jet(y0[i]);
        for (int k = 0; k < w; ++k) yj[i].v[k] = dirs[c0 + k].dy0[i];
      }
      auto put = [&](int g, const Jet* yy) {
        for (int i = 0; i < n; ++i) {
          (*states)(g, i) = yy[i].a;
          for (int k = 0; k < w; ++k) (*sens)[g](i, c0 + k) = yy[i].v[k];
        }
      };
      const fixed_step::Outcome o =
          I.scheme == FixedScheme::kAbm4
              ? fixed_step::Abm4(m, I.PJ[chunk], inl, yj.data(), theta0, theta_end, steps, grid.data(), ng, put, &I.ws)
              : fixed_step::Rk4(m, I.PJ[chunk], inl, yj.data(), theta0, theta_end, steps, grid.data(), ng, put, &I.ws);
      s.steps += o.steps;
      s.rhs_evals += o.rhs;
      if (!o.ok) {
        st.ok = false;
        st.theta = o.theta;
        st.message = "sensitivity " + o.message;
        break;
      }
      for (int i = 0; i < n; ++i) {
        (*y_end)[i] = yj[i].a;
        for (int k = 0; k < w; ++k) (*s_end)(i, c0 + k) = yj[i].v[k];
      }
    }
    last_stats_ = s;
    stats_.Add(s);
    if (st.ok && (!y_end->allFinite() || !s_end->allFinite())) {
      st.ok = false;
      st.message = "non-finite state or sensitivity at the end of the cycle";
    }
    if (st.ok) st.theta = theta_end;
    return st;
  }
  const bool aug = I.opt.sens_augmented;
  if (aug) {
    // The state and the directions as one CVODES vector (see Impl::AugRhs): the same
    // equations, error weights and error norm as the staggered module, without its
    // per-direction bookkeeping.
    const long L = static_cast<long>(n) * (1 + ns);
    Eigen::VectorXd Y0(L);
    Y0.head(n) = y0;
    for (int k = 0; k < ns; ++k) Y0.segment(static_cast<long>(n) * (k + 1), n) = dirs[k].dy0;
    I.SetupAug(Y0, theta0, ns);
    SetNormBlockLength(n);
  } else {
    I.Setup(y0, theta0, ns);
    for (int k = 0; k < ns; ++k) std::memcpy(N_VGetArrayPointer(I.yS[k]), dirs[k].dy0.data(), sizeof(double) * n);
    // (Re)initialise the sensitivities. Error control on, with their own tolerances
    // (SolverOptions::sens_rtol, sens_atol_factor × the states' atol): at the states'
    // tolerances the sensitivities' small components force about 4× the steps.
    static_assert(sizeof(realtype) == sizeof(double));
    if (!I.sens_initialised) {
      CVodeSensInit(I.mem, ns, CV_STAGGERED, Impl::SensRhs, I.yS);
      I.sens_initialised = true;
    } else {
      CVodeSensReInit(I.mem, CV_STAGGERED, I.yS);
    }
    CVodeSensSVtolerances(I.mem, std::max(I.opt.rtol, I.opt.sens_rtol), I.atolS);
    CVodeSetSensErrCon(I.mem, SUNTRUE);
  }
  void* mem = aug ? I.amem : I.mem;
  N_Vector yv = aug ? I.Y : I.y;
  CVodeSetStopTime(mem, theta_end);
  // Current state and sensitivities (after CVode and, staggered, CVodeGetSens).
  auto read = [&](Eigen::Ref<Eigen::RowVectorXd, 0, Eigen::InnerStride<>> state, Eigen::MatrixXd& S) {
    const double* yd = N_VGetArrayPointer(yv);
    state = Eigen::Map<const Eigen::RowVectorXd>(yd, n);
    S.resize(n, ns);
    if (aug)
      S = Eigen::Map<const Eigen::MatrixXd>(yd + n, n, ns);
    else
      for (int j = 0; j < ns; ++j) S.col(j) = Eigen::Map<const Eigen::VectorXd>(N_VGetArrayPointer(I.yS[j]), n);
  };
  states->resize(grid.size(), n);
  sens->assign(grid.size(), Eigen::MatrixXd(n, ns));
  double t = theta0;
  size_t k = 0;
  auto fail = [&](int f) { st = cvodes_support::Failure("CVODES (sensitivities)", f, t, I.rhs_failed_speed); };
  while (k < grid.size() && grid[k] <= theta0 + 1e-14) {
    states->row(k) = y0.transpose();
    for (int j = 0; j < ns; ++j) (*sens)[k].col(j) = dirs[j].dy0;
    ++k;
  }
  while (true) {
    const double target = k < grid.size() ? grid[k] : theta_end;
    int flag = CVode(mem, target, yv, &t, CV_NORMAL);
    if (flag >= 0 && !aug) flag = CVodeGetSens(mem, &t, I.yS);
    if (flag < 0) {
      fail(flag);
      break;
    }
    if (k < grid.size()) {
      read(states->row(k), (*sens)[k]);
      ++k;
    }
    if (k >= grid.size() && t >= theta_end - 1e-12 * std::max(1.0, theta_end)) break;
  }
  last_stats_ = cvodes_support::ReadStats(mem, true);
  stats_.Add(last_stats_);
  if (!st.ok) return st;
  Eigen::RowVectorXd ye(n);
  read(ye, *s_end);  // (a contiguous row: inner stride 1)
  *y_end = ye.transpose();
  if (!y_end->allFinite() || !s_end->allFinite()) {
    st.ok = false;
    st.message = "non-finite state or sensitivity at the end of the cycle";
  }
  st.theta = t;
  return st;
}

void SensitivityIntegrator::SetFixedSteps(int steps_per_cycle, FixedScheme scheme) {
  impl_->fixed_steps = std::max(0, steps_per_cycle);
  impl_->scheme = scheme;
}

PeriodicSensitivity SolvePeriodicSensitivity(const EngineModel& m, const std::vector<double>& p,
                                             const OperatingPoint& op, const SolverOptions& opt,
                                             const std::vector<double>& angles,
                                             const std::vector<ParameterDirection>* directions, CycleIntegrator* cycle,
                                             SensitivityIntegrator* sens, const PeriodicResult* known,
                                             const PeriodicStart* start) {
  PeriodicSensitivity R;
  R.angles = angles;
  if (known && known->status.ok && known->extra_states.rows() == static_cast<long>(angles.size())) {
    R.pss = *known;
    R.pss.cycle_equivalents = 0.0;  // nothing integrated for it here
  } else {
    R.pss = SolvePeriodic(m, p, op, opt, cycle, &angles, start);
  }
  R.cycle_equivalents = R.pss.cycle_equivalents;
  if (!R.pss.status.ok) {
    R.status = R.pss.status;
    return R;
  }
  R.states = R.pss.extra_states;
  if (!directions) return R;

  const int n = m.num_masses();
  const int nz = 2 * n - 1, ns_state = 2 * n;
  const bool has_u = op.balance != Balance::kNone;
  const int nu = nz + (has_u ? 1 : 0);
  const int nx = static_cast<int>(directions->size());
  // Direction scales: a unit of each unknown comparable to the periodic tolerances'
  // ratio (angles 1e-3 rad, speeds 1 rad/s), the balance 1 % of its value.
  Eigen::VectorXd sz(nu);
  for (int i = 0; i < n; ++i) {
    if (m.q_index(i) >= 0) sz[m.q_index(i)] = 1e-7;
    sz[m.omega_index(i)] = 1e-4;
  }
  const double u0 = op.balance == Balance::kFriction ? R.pss.friction_scale : R.pss.load_torque;
  if (has_u) sz[nz] = 0.01 * std::max(std::abs(u0), 1e-6);
  std::vector<SensitivityIntegrator::Direction> dirs(nu + nx);
  for (int j = 0; j < nu + nx; ++j) dirs[j].dy0 = Eigen::VectorXd::Zero(ns_state);
  for (int j = 0; j < nz; ++j) dirs[j].dy0[j] = sz[j];
  if (has_u) {
    if (op.balance == Balance::kFriction)
      dirs[nz].d_friction_scale = sz[nz];
    else
      dirs[nz].d_load = sz[nz];
  }
  for (int j = 0; j < nx; ++j) dirs[nu + j].dp = (*directions)[j].dp;

  OperatingInputs in;
  in.pressure = &op.pressure;
  in.load_torque = R.pss.load_torque;
  in.friction_scale = R.pss.friction_scale;
  std::unique_ptr<SensitivityIntegrator> own;
  if (!sens) {
    own = std::make_unique<SensitivityIntegrator>(m, opt);
    sens = own.get();
  }
  Eigen::MatrixXd st_unused;
  std::vector<Eigen::MatrixXd> S;
  Eigen::VectorXd y_end;
  Eigen::MatrixXd S_end;
  // Sensitivities at the requested angles; 4π (the end) is always available.
  std::vector<double> grid = angles;
  std::vector<int> order(grid.size());
  for (size_t k = 0; k < order.size(); ++k) order[k] = static_cast<int>(k);
  std::sort(order.begin(), order.end(), [&](int a, int b) { return grid[a] < grid[b]; });
  std::vector<double> sorted(grid.size());
  for (size_t k = 0; k < order.size(); ++k) sorted[k] = grid[order[k]];
  // The periodic solve's own scheme: with fixed steps its tangent-linear (the exact
  // derivative of the residual it gives), otherwise CVODES sensitivities.
  sens->SetFixedSteps(R.pss.method == "rk4" || R.pss.method == "abm4" ? R.pss.steps_per_cycle : 0,
                      R.pss.method == "abm4" ? FixedScheme::kAbm4 : FixedScheme::kRk4);
  SimStatus st = sens->Integrate(p, in, R.pss.y0, dirs, 0.0, kCycle, sorted, &st_unused, &S, &y_end, &S_end);
  R.sens_stats = sens->last_stats();
  R.cycle_equivalents += 1 + nu + nx;
  if (!st.ok) {
    R.status = st;
    R.status.message = "sensitivity cycle: " + st.message;
    return R;
  }
  // Augmented cycle-map Jacobian in scaled unknowns, rows scaled by the tolerances.
  const int it = m.time_index();
  const double tc = y_end[it];
  Eigen::VectorXd row_scale(nu);
  for (int i = 0; i < n; ++i) {
    if (m.q_index(i) >= 0) row_scale[m.q_index(i)] = 1.0 / opt.pss_tol_angle;
    row_scale[m.omega_index(i)] = 1.0 / opt.pss_tol_speed;
  }
  if (has_u) row_scale[nz] = 1.0 / opt.pss_tol_speed;
  Eigen::MatrixXd G(nu, nu + nx);
  G.topRows(nz) = S_end.topRows(nz);
  for (int j = 0; j < nz; ++j) G(j, j) -= sz[j];
  if (has_u) G.row(nz) = (-kCycle / (tc * tc)) * S_end.row(it);
  G = row_scale.asDiagonal() * G;
  Eigen::CompleteOrthogonalDecomposition<Eigen::MatrixXd> cod;
  cod.setThreshold(1e-10);
  cod.compute(G.leftCols(nu));
  R.map_rank_deficiency = nu - static_cast<int>(cod.rank());
  {
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(G.leftCols(nu));
    const auto& sv = svd.singularValues();
    R.map_conditioning = sv[0] > 0 ? sv[sv.size() - 1] / sv[0] : 0.0;
  }
  const Eigen::MatrixXd D = -cod.solve(G.rightCols(nx));  // scaled d(z, u)/dx
  R.dstates.assign(angles.size(), Eigen::MatrixXd());
  for (size_t k = 0; k < sorted.size(); ++k) R.dstates[order[k]] = S[k].leftCols(nu) * D + S[k].rightCols(nx);
  const Eigen::MatrixXd dend = S_end.leftCols(nu) * D + S_end.rightCols(nx);
  R.d_cycle_time = dend.row(it);
  R.d_balance = Eigen::RowVectorXd::Zero(nx);
  if (has_u) R.d_balance = sz[nz] * D.row(nz);
  return R;
}

}  // namespace flywheel
