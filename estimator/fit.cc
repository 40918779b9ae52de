#include "estimator/fit.h"

#include <ceres/ceres.h>
#include <ceres/evaluation_callback.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <exception>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>

#include "estimator/fit_problem.h"
#include "estimator/stats.h"
#include "model/orders.h"

namespace flywheel {

namespace {
constexpr double kCycle = 4.0 * M_PI;
constexpr double kRpm = 30.0 / M_PI;
}  // namespace

FreeParameter FreeParameterFor(const EngineConfig& engine, int index) {
  const ParameterInfo& info = engine.model.registry.info(index);
  FreeParameter f;
  f.name = info.name;
  f.index = index;
  f.param = info.param;
  f.scale = info.scale;
  f.unit = info.unit;
  f.lower = info.lower;
  f.upper = info.upper;
  f.initial = engine.params[index];
  return f;
}

FitLayout MakeLayout(const FitSpec& spec) {
  FitLayout L;
  for (size_t i = 0; i < spec.params.size(); ++i)
    (spec.params[i].per_point ? L.per_point : L.shared).push_back(static_cast<int>(i));
  for (size_t k = 0; k < spec.points.size(); ++k)
    if (!spec.points[k].holdout) L.fit_points.push_back(static_cast<int>(k));
  return L;
}

std::vector<double> ValuesAt(const FitSpec& spec, const FitLayout& L, const std::vector<double>& x, int point) {
  std::vector<double> p = spec.engine.params;
  for (size_t s = 0; s < L.shared.size(); ++s) {
    const FreeParameter& f = spec.params[L.shared[s]];
    p[f.index] = f.FromX(x[s]);
  }
  const auto it = std::find(L.fit_points.begin(), L.fit_points.end(), point);
  for (size_t j = 0; j < L.per_point.size(); ++j) {
    const FreeParameter& f = spec.params[L.per_point[j]];
    if (it == L.fit_points.end()) {
      p[f.index] = f.initial;
    } else {
      const size_t slot = L.shared.size() + (it - L.fit_points.begin()) * L.per_point.size() + j;
      p[f.index] = f.FromX(x[slot]);
    }
  }
  return p;
}

// ---------------------------------------------------------------------------
// SpeedBlock
// ---------------------------------------------------------------------------
SpeedBlock::SpeedBlock(const FitSpec& spec, int point, int signal)
    : spec_(spec), point_(point), signal_(signal), model_(spec.engine.model) {
  const FitPoint& fp = spec.points[point];
  samples_ = fp.signals[signal];
  const int body = model_.mass_index(samples_.body);
  if (body < 0)
    throw InputError(fp.file, "speed[" + std::to_string(signal) + "].body", "a mass of engine '" + model_.name + "'",
                     "\"" + samples_.body + "\"");
  // The instrument's body is the encoder: mark passage times are states at its angles.
  model_.encoder_mass = body;
  model_.Finalize();
  op_ = fp.op;
  op_.balance = spec.balance;
  // Mean speed: the time mean over the samples when they cover the cycle, else the
  // point's nominal.
  const double cover = samples_.interval * samples_.speed.size();
  if (std::abs(cover - kCycle) < 1e-6) {
    double t = 0.0;
    for (double w : samples_.speed) t += samples_.interval / w;
    op_.mean_speed = kCycle / t;
  }
  // Marks: mid-angle ± interval/2, reduced to [0, 4π) with a count of whole cycles.
  std::vector<double> raw;
  std::vector<int> wraps;
  for (double th : samples_.angle) {
    for (double mk : {th - 0.5 * samples_.interval, th + 0.5 * samples_.interval}) {
      double k = std::floor(mk / kCycle);
      double a = mk - k * kCycle;
      if (a > kCycle - 1e-9) {  // rounding just below a cycle end
        a = 0.0;
        k += 1;
      }
      if (a < 1e-12) a = 0.0;
      raw.push_back(a);
      wraps.push_back(static_cast<int>(k));
    }
  }
  angles_ = raw;
  std::sort(angles_.begin(), angles_.end());
  // Merge angles closer than 1e-9 rad (the same mark reached from two intervals).
  std::vector<double> u;
  for (double a : angles_)
    if (u.empty() || a - u.back() > 1e-9) u.push_back(a);
  angles_ = u;
  if (angles_.empty() || angles_.back() < kCycle) angles_.push_back(kCycle);
  auto find = [&](double a) {
    const auto it = std::lower_bound(angles_.begin(), angles_.end(), a - 1e-9);
    return static_cast<int>(it - angles_.begin());
  };
  for (size_t j = 0; j < samples_.angle.size(); ++j) {
    ia_.push_back(find(raw[2 * j]));
    ka_.push_back(wraps[2 * j]);
    ib_.push_back(find(raw[2 * j + 1]));
    kb_.push_back(wraps[2 * j + 1]);
  }
  solver_ = spec.solver;
  cycle_ = std::make_unique<CycleIntegrator>(model_, spec.solver);
  sens_ = std::make_unique<SensitivityIntegrator>(model_, spec.solver);
}

Eigen::VectorXd SpeedBlock::Whiten(const Eigen::VectorXd& r) const {
  const double rho = spec_.whiten ? samples_.lag1 : 0.0;
  if (rho == 0.0) return r;
  Eigen::VectorXd w(r.size());
  const double c = 1.0 / std::sqrt(1.0 - rho * rho);
  w[0] = r[0];
  for (int k = 1; k < r.size(); ++k) w[k] = c * (r[k] - rho * r[k - 1]);
  return w;
}

Eigen::VectorXd SpeedBlock::RawResidual() const {
  Eigen::VectorXd r(num_residuals());
  for (int j = 0; j < num_residuals(); ++j) r[j] = samples_.speed[j] - sim_[j];
  return r;
}

bool SpeedBlock::Evaluate(const std::vector<double>& p, const std::vector<ParameterDirection>* dirs,
                          Eigen::VectorXd* residual, Eigen::MatrixXd* jacobian, std::string* error) {
  ++evaluations_;
  const bool inject = spec_.inject_failure && spec_.inject_failure(point_, evaluations_, dirs != nullptr);
  auto same_dirs = [&](const Cached& c) {
    if (!dirs || dirs->size() != c.dirs.size()) return false;
    for (size_t k = 0; k < dirs->size(); ++k)
      if ((*dirs)[k].dp != c.dirs[k]) return false;
    return true;
  };
  auto serve = [&](const Cached& c) {
    *residual = c.residual;
    if (dirs && jacobian) *jacobian = c.jac;
    sim_ = c.sim;
    current_ = &c;
    cycle_eq_ = 0.0;
    return true;
  };
  const bool at_w = !inject && with_jac_.valid && p == with_jac_.p;
  const bool at_wo = !inject && without_jac_.valid && p == without_jac_.p;
  if (at_w && (!dirs || (jacobian && same_dirs(with_jac_)))) return serve(with_jac_);
  if (at_wo && !dirs) return serve(without_jac_);
  // A periodic solution already found at p (the trial point that was just accepted).
  const PeriodicResult* known = at_wo ? &without_jac_.pss : at_w ? &with_jac_.pss : nullptr;
  PeriodicSensitivity ps;
  if (inject) {
    SolverOptions bad = spec_.solver;
    bad.max_steps = 1;
    ps = SolvePeriodicSensitivity(model_, p, op_, bad, angles_, dirs);
  } else {
    ps = SolvePeriodicSensitivity(model_, p, op_, solver_, angles_, dirs, cycle_.get(), sens_.get(), known,
                                  spec_.warm_start && last_start_.valid() ? &last_start_ : nullptr);
  }
  cycle_eq_ = ps.cycle_equivalents;
  total_cycle_eq_ += cycle_eq_;
  ++(dirs && jacobian ? jacobian_solves_ : residual_solves_);
  if (!ps.status.ok) {
    if (error) *error = ps.status.message;
    return false;
  }
  if (!inject && (ps.pss.method == "rk4" || ps.pss.method == "abm4") && solver_.fixed_steps == 0) {
    // The block keeps the step count and the scheme (auto keeps its fallback to CVODES).
    solver_.fixed_steps = ps.pss.steps_per_cycle;
    solver_.auto_scheme = ps.pss.method == "abm4" ? FixedScheme::kAbm4 : FixedScheme::kRk4;
    solver_.certify = false;
  }
  const int it = model_.time_index();
  const int n = num_residuals();
  const double T = ps.pss.cycle_time;
  auto tm = [&](int idx, int k) { return ps.states(idx, it) + k * T; };
  sim_.resize(n);
  Eigen::VectorXd r(n);
  for (int j = 0; j < n; ++j) {
    const double dt = tm(ib_[j], kb_[j]) - tm(ia_[j], ka_[j]);
    if (!(dt > 0.0)) {
      if (error) *error = "non-increasing mark passage times";
      return false;
    }
    sim_[j] = samples_.interval / dt;
    r[j] = (samples_.speed[j] - sim_[j]) / samples_.sigma[j];
  }
  *residual = Whiten(r);
  if (!inject) last_start_ = ps.pss.as_start;
  Cached& slot = (dirs && jacobian) ? with_jac_ : without_jac_;
  slot.valid = true;
  slot.p = p;
  slot.pss = std::move(ps.pss);
  slot.residual = *residual;
  slot.sim = sim_;
  slot.jac.resize(0, 0);
  slot.dirs.clear();
  if (dirs && jacobian) {
    const int nx = static_cast<int>(dirs->size());
    Eigen::MatrixXd J(n, nx);
    for (int j = 0; j < n; ++j) {
      const double dt = samples_.interval / sim_[j];
      const Eigen::RowVectorXd ddt =
          ps.dstates[ib_[j]].row(it) + kb_[j] * ps.d_cycle_time - ps.dstates[ia_[j]].row(it) - ka_[j] * ps.d_cycle_time;
      // r = (meas − Δθ/Δt)/σ  →  ∂r/∂x = Δθ/(Δt² σ) ∂Δt/∂x
      J.row(j) = (samples_.interval / (dt * dt * samples_.sigma[j])) * ddt;
    }
    jacobian->resize(n, nx);
    for (int c = 0; c < nx; ++c) jacobian->col(c) = Whiten(J.col(c));
    slot.jac = *jacobian;
    for (const auto& d : *dirs) slot.dirs.push_back(d.dp);
  }
  current_ = &slot;
  return true;
}

// ---------------------------------------------------------------------------
// Ceres glue
// ---------------------------------------------------------------------------
namespace {

struct Shared {
  std::atomic<long> failed{0};
  std::mutex mu;
  std::string last_failure;
};

// Every block's outcome at the point of the evaluation Ceres is about to make, worked out
// before Ceres calls the cost functions (Ceres has put the point in the parameter blocks'
// memory); the cost functions then hand the outcomes out. Ceres itself runs on one thread,
// so it sums the blocks' costs and gradients in block order: a fit's numbers do not depend
// on the thread count or on which thread took which block.
class CachedBlocks : public ceres::EvaluationCallback {
 public:
  std::vector<double> x;
  bool jac = false;
  std::vector<BlockOutcome> out;
};

// spec.block_service (issue 14): the service evaluates all blocks at the point.
class RemoteBlocks : public CachedBlocks {
 public:
  RemoteBlocks(BlockService* svc, const std::vector<double>* xs, const std::vector<double>* xpp)
      : svc_(svc), xs_(xs), xpp_(xpp) {}
  void PrepareForEvaluation(bool jacobians, bool) override {
    x.assign(xs_->begin(), xs_->end());
    x.insert(x.end(), xpp_->begin(), xpp_->end());
    jac = jacobians;
    out = svc_->EvaluateBlocks(x, jacobians, false);
  }

 private:
  BlockService* svc_;
  const std::vector<double>*xs_, *xpp_;
};

// In this process: the fit's own blocks, side by side on up to `threads` threads (each
// block keeps its own workspaces and warm starts, so its outcome does not depend on the
// thread that evaluates it).
class LocalBlocks : public CachedBlocks {
 public:
  LocalBlocks(const FitProblem& fp, const std::vector<double>* xs, const std::vector<double>* xpp, int threads)
      : fp_(fp), xs_(xs), xpp_(xpp), threads_(std::max(1, threads)) {}
  void PrepareForEvaluation(bool jacobians, bool) override {
    x.assign(xs_->begin(), xs_->end());
    x.insert(x.end(), xpp_->begin(), xpp_->end());
    jac = jacobians;
    const auto& blocks = fp_.blocks();
    const int nb = static_cast<int>(blocks.size());
    out.assign(nb, BlockOutcome{});
    std::atomic<int> next{0};
    std::vector<std::exception_ptr> thrown(nb);
    auto work = [&] {
      for (int i = next++; i < nb; i = next++) {
        try {
          Evaluate(*blocks[i], &out[i]);
        } catch (...) {
          thrown[i] = std::current_exception();
        }
      }
    };
    const int nt = std::min(threads_, nb);
    std::vector<std::thread> pool;
    for (int t = 1; t < nt; ++t) pool.emplace_back(work);
    work();
    for (std::thread& t : pool) t.join();
    for (const std::exception_ptr& e : thrown)
      if (e) std::rethrow_exception(e);
  }

 private:
  // As BlockCost's own evaluation: the block's coordinates alone, the others zero.
  void Evaluate(SpeedBlock& b, BlockOutcome* o) const {
    const FitLayout& L = fp_.layout();
    const int ns = static_cast<int>(L.shared.size()), npp = static_cast<int>(L.per_point.size());
    const int slot = fp_.Slot(b.point());
    std::vector<double> xb(L.num_coordinates(), 0.0);
    for (int i = 0; i < ns; ++i) xb[i] = x[i];
    for (int i = 0; i < npp; ++i) xb[ns + slot * npp + i] = x[ns + slot * npp + i];
    for (int i = 0; i < ns + npp; ++i)
      if (!std::isfinite(i < ns ? xb[i] : xb[ns + slot * npp + (i - ns)])) return;  // not evaluated
    const std::vector<double> p = fp_.Values(xb, b.point());
    std::vector<ParameterDirection> dirs;
    if (jac) dirs = fp_.Directions(b.point(), p);
    o->evaluated = true;
    Eigen::MatrixXd J;
    o->ok = b.Evaluate(p, jac ? &dirs : nullptr, &o->residual, jac ? &o->jacobian : &J, &o->error);
  }
  const FitProblem& fp_;
  const std::vector<double>*xs_, *xpp_;
  int threads_;
};

class BlockCost : public ceres::CostFunction {
 public:
  BlockCost(const FitProblem& fp, SpeedBlock* block, int slot, Shared* sh, const CachedBlocks* remote, int index = -1)
      : fp_(fp), L_(fp.layout()), block_(block), slot_(slot), sh_(sh), remote_(remote), index_(index) {
    set_num_residuals(block->num_residuals());
    if (!L_.shared.empty()) mutable_parameter_block_sizes()->push_back(static_cast<int>(L_.shared.size()));
    if (!L_.per_point.empty()) mutable_parameter_block_sizes()->push_back(static_cast<int>(L_.per_point.size()));
  }
  bool Evaluate(double const* const* params, double* residuals, double** jacobians) const override {
    std::vector<double> x(L_.num_coordinates(), 0.0);
    int b = 0;
    const int ns = static_cast<int>(L_.shared.size()), npp = static_cast<int>(L_.per_point.size());
    if (ns) {
      for (int i = 0; i < ns; ++i) x[i] = params[b][i];
      ++b;
    }
    if (npp)
      for (int i = 0; i < npp; ++i) x[ns + slot_ * npp + i] = params[b][i];
    for (int i = 0; i < ns + npp; ++i) {
      const double v = i < ns ? x[i] : x[ns + slot_ * npp + (i - ns)];
      if (!std::isfinite(v)) return false;
    }
    const bool want = jacobians && ((ns && jacobians[0]) || (npp && jacobians[ns ? 1 : 0]));
    Eigen::VectorXd r;
    Eigen::MatrixXd J;
    std::string err;
    bool ok = false;
    // The outcome evaluated for this point (checked: the same coordinates, a Jacobian
    // if one is wanted), worked out by CachedBlocks before Ceres asked.
    bool same = index_ < static_cast<int>(remote_->out.size()) && (!want || remote_->jac);
    for (int i = 0; same && i < ns + npp; ++i) {
      const int c = i < ns ? i : ns + slot_ * npp + (i - ns);
      same = remote_->x[c] == x[c];
    }
    if (!same) {
      std::lock_guard<std::mutex> lk(sh_->mu);
      sh_->last_failure = "block evaluation out of step with the solver";
      ++sh_->failed;
      return false;
    }
    const BlockOutcome& o = remote_->out[index_];
    if (!o.evaluated) return false;
    ok = o.ok && (!want || o.jacobian.rows() == o.residual.size());
    r = o.residual;
    J = o.jacobian;
    err = o.ok ? "no Jacobian in the block's outcome" : o.error;
    if (!ok) {
      ++sh_->failed;
      std::lock_guard<std::mutex> lk(sh_->mu);
      sh_->last_failure = fp_.spec().points[block_->point()].name + "/" + block_->samples().instrument + ": " + err;
      return false;  // Ceres rejects the step and shrinks the trust region
    }
    const int m = block_->num_residuals();
    for (int k = 0; k < m; ++k) residuals[k] = r[k];
    if (want) {
      b = 0;
      if (ns) {
        if (jacobians[0])
          for (int k = 0; k < m; ++k)
            for (int i = 0; i < ns; ++i) jacobians[0][k * ns + i] = J(k, i);
        ++b;
      }
      if (npp && jacobians[b])
        for (int k = 0; k < m; ++k)
          for (int i = 0; i < npp; ++i) jacobians[b][k * npp + i] = J(k, ns + i);
    }
    return true;
  }

 private:
  const FitProblem& fp_;
  const FitLayout& L_;
  SpeedBlock* block_;
  int slot_;
  Shared* sh_;
  const CachedBlocks* remote_;
  int index_;
};

class PriorCost : public ceres::CostFunction {
 public:
  PriorCost(int size, int i, double x0, double sigma) : i_(i), x0_(x0), s_(sigma) {
    set_num_residuals(1);
    mutable_parameter_block_sizes()->push_back(size);
  }
  bool Evaluate(double const* const* params, double* residuals, double** jacobians) const override {
    residuals[0] = (params[0][i_] - x0_) / s_;
    if (jacobians && jacobians[0]) {
      for (int k = 0; k < parameter_block_sizes()[0]; ++k) jacobians[0][k] = 0.0;
      jacobians[0][i_] = 1.0 / s_;
    }
    return true;
  }

 private:
  int i_;
  double x0_, s_;
};

class Progress : public ceres::IterationCallback {
 public:
  Progress(bool on, const ProgressCallback& cb) : on_(on), cb_(cb) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary& s) override {
    if (!on_ && !cb_) return ceres::SOLVER_CONTINUE;
    char b[200];
    std::snprintf(b, sizeof b, "iter %3d  cost %.6e  change %+.3e  |step| %.3e  |grad| %.3e  radius %.2e  %s  %.1f s",
                  s.iteration, s.cost, -s.cost_change, s.step_norm, s.gradient_max_norm, s.trust_region_radius,
                  s.step_is_successful ? "accepted" : "rejected", s.cumulative_time_in_seconds);
    ReportProgress(cb_, on_, "fit", b);
    return ceres::SOLVER_CONTINUE;
  }

 private:
  bool on_;
  ProgressCallback cb_;
};

BlockReport Report(const FitSpec& spec, SpeedBlock& b, const Eigen::VectorXd& w, bool ok, const std::string& err,
                   const Eigen::VectorXd& sim, double friction_scale) {
  BlockReport R;
  const FitPoint& fp = spec.points[b.point()];
  R.point = fp.name;
  R.instrument = b.samples().instrument;
  R.body = b.samples().body;
  R.holdout = fp.holdout;
  R.ok = ok;
  R.error = err;
  R.samples = b.num_residuals();
  R.mean_speed_rpm = b.mean_speed() * kRpm;
  if (!ok) return R;
  R.friction_scale = friction_scale;
  R.chi2 = w.squaredNorm();
  R.rms_whitened = std::sqrt(R.chi2 / std::max(1, R.samples));
  Eigen::VectorXd e(R.samples);
  for (int k = 0; k < R.samples; ++k) e[k] = (b.samples().speed[k] - sim[k]) * kRpm;
  R.rms_rpm = std::sqrt(e.squaredNorm() / std::max(1, R.samples));
  R.max_abs_rpm = e.cwiseAbs().maxCoeff();
  const auto& s = b.samples();
  // The samples are uniform over the cycle (interval means, one per interval): the
  // order amplitudes do not depend on where the grid starts.
  const OrderSpectrum spec_e =
      ComputeOrders(std::vector<double>(e.data(), e.data() + e.size()), 1, std::min(12.0, 0.25 * R.samples));
  for (const auto& c : spec_e.orders) {
    R.orders.push_back(c.order);
    R.order_residual_rpm.push_back(c.amplitude);
  }
  for (int wdw = 0; wdw < 12; ++wdw) {
    const double lo = wdw * 60.0, hi = lo + 60.0;
    double acc = 0.0;
    int cnt = 0;
    for (int k = 0; k < R.samples; ++k) {
      const double d = s.angle[k] * 180.0 / M_PI;
      if (d >= lo && d < hi) {
        acc += e[k] * e[k];
        ++cnt;
      }
    }
    R.window_start_deg.push_back(lo);
    R.window_rms_rpm.push_back(cnt ? std::sqrt(acc / cnt) : 0.0);
  }
  for (int k = 0; k < R.samples; ++k) {
    R.theta_deg.push_back(s.angle[k] * 180.0 / M_PI);
    R.measured_rpm.push_back(s.speed[k] * kRpm);
    R.simulated_rpm.push_back(sim[k] * kRpm);
    R.sigma_rpm.push_back(s.sigma[k] * kRpm);
    R.residual_rpm.push_back(e[k]);
  }
  return R;
}

std::string Combination(const FitSpec& spec, const FitLayout& L, const Eigen::VectorXd& v) {
  std::vector<std::pair<double, int>> c;
  for (int i = 0; i < v.size(); ++i)
    if (std::abs(v[i]) > 0.05) c.push_back({v[i], i});
  std::sort(c.begin(), c.end(), [](auto a, auto b) { return std::abs(a.first) > std::abs(b.first); });
  std::ostringstream os;
  os.precision(2);
  for (size_t k = 0; k < c.size(); ++k) {
    const int i = c[k].second;
    std::string nm;
    const int ns = static_cast<int>(L.shared.size()), npp = static_cast<int>(L.per_point.size());
    if (i < ns) {
      nm = spec.params[L.shared[i]].name;
    } else {
      const int slot = (i - ns) / npp, j = (i - ns) % npp;
      nm = spec.params[L.per_point[j]].name + "@" + spec.points[L.fit_points[slot]].name;
    }
    const bool lg =
        (i < ns ? spec.params[L.shared[i]] : spec.params[L.per_point[(i - ns) % npp]]).param == Parametrisation::kLog;
    os << (k ? (c[k].first < 0 ? " - " : " + ") : (c[k].first < 0 ? "-" : "")) << std::fixed << std::abs(c[k].first)
       << "*" << (lg ? "log(" + nm + ")" : nm);
  }
  return os.str();
}

}  // namespace

bool SimulateMeasurements(FitSpec* spec, const std::vector<double>& p, std::string* error) {
  for (size_t k = 0; k < spec->points.size(); ++k)
    for (size_t s = 0; s < spec->points[k].signals.size(); ++s) {
      SpeedBlock b(*spec, static_cast<int>(k), static_cast<int>(s));
      Eigen::VectorXd r;
      if (!b.Evaluate(p, nullptr, &r, nullptr, error)) return false;
      auto& sig = spec->points[k].signals[s];
      for (size_t j = 0; j < sig.speed.size(); ++j) sig.speed[j] = b.simulated()[j];
    }
  return true;
}

std::vector<std::string> RemapFitPressures(FitSpec* S, const std::vector<double>& x, double* max_change) {
  std::vector<std::string> warnings;
  *max_change = 0.0;
  const EngineModel& m = S->engine.model;
  const FitLayout L = MakeLayout(*S);
  std::vector<double> p0 = S->engine.params;
  for (const FreeParameter& f : S->params) p0[f.index] = f.initial;
  std::vector<PressureMapping> infos;
  for (size_t k = 0; k < S->points.size(); ++k) {
    FitPoint& fp = S->points[k];
    if (fp.pressure_cylinder < 1 || fp.pressure_cylinder > static_cast<int>(m.cylinders.size())) continue;
    if (fp.measured_pressure.traces.empty()) fp.measured_pressure = fp.op.pressure;
    if (fp.measured_pressure.traces.size() != 1) continue;
    PressureMapping info;
    info.point = fp.name;
    int tb = m.mass_index(fp.pressure_timebase);
    if (tb < 0) tb = m.encoder_mass;
    OperatingPoint op = fp.op;
    op.pressure = fp.measured_pressure;
    const std::vector<double> p = x.empty() ? p0 : ValuesAt(*S, L, x, static_cast<int>(k));
    std::string err;
    if (!MapPressureToThrow(m, p, &op, 0, fp.pressure_cylinder - 1, tb, S->solver, &info, &err)) {
      info.note = err;
      warnings.push_back("point " + fp.name + ": its pressure is left as it was (" + err + ")");
    } else {
      const PeriodicHermite& now = fp.op.pressure.traces[0];
      const PeriodicHermite& next = op.pressure.traces[0];
      if (now.y().size() == next.y().size())
        for (size_t j = 0; j < now.y().size(); ++j)
          *max_change = std::max(*max_change, std::abs(now.y()[j] - next.y()[j]));
      else
        *max_change = std::numeric_limits<double>::infinity();
      fp.op.pressure = op.pressure;
    }
    infos.push_back(info);
  }
  S->pressure_mapping = infos;
  return warnings;
}

FitSpec WithFitPressure(const FitSpec& spec, const FitResult& r) {
  FitSpec s = spec;
  if (r.mapped_pressure.size() == s.points.size())
    for (size_t k = 0; k < s.points.size(); ++k)
      if (!r.mapped_pressure[k].traces.empty()) s.points[k].op.pressure = r.mapped_pressure[k];
  if (!r.pressure_mapping.empty()) s.pressure_mapping = r.pressure_mapping;
  return s;
}

namespace {
FitResult RunFitPass(const FitSpec& spec);
}  // namespace

// The fit, and where the pressure was mapped to the throw's angle at the start values, the
// remapping at the estimate with a fit again from there, until the mapping stands still.
FitResult RunFit(const FitSpec& spec) {
  bool mapped = false;
  for (const PressureMapping& m : spec.pressure_mapping) mapped = mapped || m.mapped;
  FitResult R = RunFitPass(spec);
  auto keep = [](const FitSpec& s, FitResult* r) {
    r->pressure_mapping = s.pressure_mapping;
    r->mapped_pressure.clear();
    for (const FitPoint& fp : s.points)
      r->mapped_pressure.push_back(fp.measured_pressure.traces.empty() ? PressureSet{} : fp.op.pressure);
  };
  keep(spec, &R);
  if (!mapped || spec.pressure_remaps <= 0 || !R.ran || R.x.empty()) return R;
  FitSpec cur = spec;
  for (int pass = 1; pass <= spec.pressure_remaps; ++pass) {
    FitSpec next = cur;
    double change = 0.0;
    const std::vector<std::string> w = RemapFitPressures(&next, R.x, &change);
    R.pressure_mapping_change = change;
    if (!w.empty()) {
      R.warnings.insert(R.warnings.end(), w.begin(), w.end());
      break;
    }
    if (change < spec.pressure_mapping_tolerance) break;
    if (spec.block_service && !spec.block_service->RemapPressures(R.x)) {
      R.warnings.push_back(
          "the pressure's mapping to the throw's angle was not redone at the estimate (the block "
          "service cannot remap); the result stands on the mapping at the start values");
      break;
    }
    next.start_x = R.x;
    // max_iterations and options.max_seconds bound the whole fit, remaps included.
    if (R.iterations >= spec.max_iterations) {
      R.warnings.push_back("the pressure's mapping was not redone at the estimate: max_iterations (" +
                           std::to_string(spec.max_iterations) + ") was reached");
      break;
    }
    next.max_iterations = spec.max_iterations - R.iterations;
    if (spec.max_seconds > 0) {
      const double left = spec.max_seconds - R.wall_seconds;
      if (left <= 0) {
        R.warnings.push_back("the pressure's mapping was not redone at the estimate: options.max_seconds (" +
                             std::to_string(spec.max_seconds) + " s) was reached");
        break;
      }
      next.max_seconds = left;
    }
    FitResult Rn = RunFitPass(next);
    if (!Rn.ran) {
      R.warnings.push_back("the refit after remapping the pressure at the estimate could not run (" + Rn.message +
                           "); the result stands on the earlier mapping");
      break;
    }
    Rn.iterations += R.iterations;
    Rn.wall_seconds += R.wall_seconds;
    Rn.cycle_equivalents += R.cycle_equivalents;
    Rn.residual_solves += R.residual_solves;
    Rn.jacobian_solves += R.jacobian_solves;
    Rn.failed_evaluations += R.failed_evaluations;
    Rn.initial_cost = R.initial_cost;
    Rn.pressure_remaps = R.pressure_remaps + 1;
    Rn.pressure_mapping_change = change;
    R = std::move(Rn);
    keep(next, &R);
    cur = std::move(next);
  }
  if (R.pressure_mapping_change >= spec.pressure_mapping_tolerance)
    R.warnings.push_back("the pressure's mapping to the throw's angle still moved by " +
                         std::to_string(R.pressure_mapping_change / 1e5) + " bar after " +
                         std::to_string(R.pressure_remaps) + " remaps (options.pressure_remaps)");
  return R;
}

namespace {
FitResult RunFitPass(const FitSpec& spec) {
  FitResult R;
  const auto t0 = std::chrono::steady_clock::now();
  const FitLayout L = MakeLayout(spec);
  const int ns = static_cast<int>(L.shared.size()), npp = static_cast<int>(L.per_point.size());
  R.num_coordinates = L.num_coordinates();
  if (L.fit_points.empty()) {
    R.message = "no operating points to fit (all held out)";
    return R;
  }
  if (R.num_coordinates == 0) {
    R.message = "no free parameters";
    return R;
  }
  // Blocks and coordinates.
  const FitProblem fp(spec);
  const auto& blocks = fp.blocks();
  const auto& held = fp.held();
  std::vector<double> xs(ns), xpp(npp * L.fit_points.size());
  {
    const std::vector<double> x0 =
        static_cast<int>(spec.start_x.size()) == R.num_coordinates ? spec.start_x : fp.InitialX();
    std::copy(x0.begin(), x0.begin() + ns, xs.begin());
    std::copy(x0.begin() + ns, x0.end(), xpp.begin());
  }
  ceres::Problem::Options po;
  std::unique_ptr<RemoteBlocks> remote;
  std::unique_ptr<LocalBlocks> local;
  if (spec.block_service) {
    remote = std::make_unique<RemoteBlocks>(spec.block_service.get(), &xs, &xpp);
    po.evaluation_callback = remote.get();
  } else {
    local = std::make_unique<LocalBlocks>(fp, &xs, &xpp, spec.threads);
    po.evaluation_callback = local.get();
  }
  const CachedBlocks* cached = remote ? static_cast<const CachedBlocks*>(remote.get()) : local.get();
  ceres::Problem problem(po);
  Shared sh;
  std::vector<double*> pblocks;
  if (ns) pblocks.push_back(xs.data());
  for (const auto& b : blocks) {
    const int slot = fp.Slot(b->point());
    std::vector<double*> pb;
    if (ns) pb.push_back(xs.data());
    if (npp) pb.push_back(xpp.data() + slot * npp);
    problem.AddResidualBlock(new BlockCost(fp, b.get(), slot, &sh, cached, &b - &blocks[0]), nullptr, pb);
  }
  if (npp)
    for (size_t k = 0; k < L.fit_points.size(); ++k) pblocks.push_back(xpp.data() + k * npp);
  // Bounds and priors.
  auto bound = [&](double* blk, int i, const FreeParameter& f) {
    const bool lg = f.param == Parametrisation::kLog;
    if (!lg || f.lower > 0) problem.SetParameterLowerBound(blk, i, f.ToX(f.lower));
    problem.SetParameterUpperBound(blk, i, f.ToX(f.upper));
  };
  int n_priors = 0;
  std::vector<ResidualRow> prior_rows;
  for (int i = 0; i < ns; ++i) {
    const FreeParameter& f = spec.params[L.shared[i]];
    bound(xs.data(), i, f);
    if (f.has_prior) {
      problem.AddResidualBlock(new PriorCost(ns, i, f.ToX(f.prior_value), f.prior_sigma), nullptr, xs.data());
      prior_rows.push_back({-1, -1, -1, L.shared[i]});
      ++n_priors;
    }
  }
  for (size_t k = 0; k < L.fit_points.size(); ++k)
    for (int j = 0; j < npp; ++j) {
      const FreeParameter& f = spec.params[L.per_point[j]];
      bound(xpp.data() + k * npp, j, f);
      if (f.has_prior) {
        problem.AddResidualBlock(new PriorCost(npp, j, f.ToX(f.prior_value), f.prior_sigma), nullptr,
                                 xpp.data() + k * npp);
        prior_rows.push_back({L.fit_points[k], -1, -1, L.per_point[j]});
        ++n_priors;
      }
    }
  ceres::Solver::Options so;
  so.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
  so.linear_solver_type = ceres::DENSE_QR;
  // One thread: the blocks are evaluated side by side before Ceres asks (CachedBlocks), and
  // Ceres' own threads would sum their costs in an order that depends on scheduling.
  so.num_threads = 1;
  // With bounds, Ceres would follow each trust-region step with a projected line search
  // that evaluates Jacobians (a sensitivity cycle per block) at trial points; the
  // step's projection onto the bounds is enough here.
  so.max_num_line_search_step_size_iterations = 0;
  so.max_num_iterations = spec.max_iterations;
  if (spec.max_seconds > 0) so.max_solver_time_in_seconds = spec.max_seconds;
  so.function_tolerance = spec.function_tolerance;
  so.gradient_tolerance = spec.gradient_tolerance;
  so.parameter_tolerance = spec.parameter_tolerance;
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;
  Progress progress(spec.progress, spec.on_progress);
  so.callbacks.push_back(&progress);
  ceres::Solver::Summary sum;
  ceres::Solve(so, &problem, &sum);
  R.ran = sum.termination_type != ceres::FAILURE;
  R.failed_evaluations = sh.failed.load();
  for (const auto& b : blocks) {
    R.cycle_equivalents += b->total_cycle_equivalents();
    R.residual_solves += b->residual_solves();
    R.jacobian_solves += b->jacobian_solves();
  }
  if (remote)
    for (const BlockOutcome& o : remote->out) {
      R.cycle_equivalents += o.total_cycle_equivalents;
      R.residual_solves += o.residual_solves;
      R.jacobian_solves += o.jacobian_solves;
    }
  R.iterations = static_cast<int>(sum.iterations.size()) - 1;
  for (const ceres::IterationSummary& it : sum.iterations) {
    R.cost_history.push_back(it.cost);
    R.step_accepted.push_back(it.step_is_successful);
  }
  R.initial_cost = sum.initial_cost;
  R.final_cost = sum.final_cost;
  R.termination = ceres::TerminationTypeToString(sum.termination_type);
  R.message = sum.message;
  R.converged = sum.termination_type == ceres::CONVERGENCE;
  if (spec.max_seconds > 0 && !R.converged && sum.total_time_in_seconds >= spec.max_seconds) {
    char b[160];
    std::snprintf(b, sizeof b, "the time limit of %g s (options.max_seconds) was reached after %d iteration(s)",
                  spec.max_seconds, static_cast<int>(sum.iterations.size()) - 1);
    R.message = b;
    R.warnings.push_back(b);
  }
  if (!R.ran) {
    R.message = "the fit could not run: " + sum.message + (sh.last_failure.empty() ? "" : " (" + sh.last_failure + ")");
    R.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return R;
  }
  if (R.failed_evaluations > 0)
    R.warnings.push_back(
        std::to_string(R.failed_evaluations) +
        " simulation(s) failed during the fit and their steps were rejected; last: " + sh.last_failure);
  // Final coordinates.
  R.x.assign(xs.begin(), xs.end());
  R.x.insert(R.x.end(), xpp.begin(), xpp.end());
  const int n = R.num_coordinates;
  // Jacobian at the solution (residual blocks and priors), in x.
  double cost = 0.0;
  std::vector<double> res;
  ceres::CRSMatrix crs;
  ceres::Problem::EvaluateOptions eo;
  eo.parameter_blocks = pblocks;
  eo.num_threads = so.num_threads;
  const bool eval_ok = problem.Evaluate(eo, &cost, &res, nullptr, &crs);
  R.num_residuals = static_cast<int>(res.size());
  R.dof = R.num_residuals - n;
  Eigen::MatrixXd J = Eigen::MatrixXd::Zero(crs.num_rows, crs.num_cols);
  if (eval_ok) {
    for (int r = 0; r < crs.num_rows; ++r)
      for (int k = crs.rows[r]; k < crs.rows[r + 1]; ++k) J(r, crs.cols[k]) = crs.values[k];
    R.sigma2_hat = R.dof > 0 ? 2.0 * cost / R.dof : 0.0;
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(J, Eigen::ComputeThinU | Eigen::ComputeThinV);
    R.singular_values = svd.singularValues();
    R.svd_u = svd.matrixU();
    R.svd_v = svd.matrixV();
    R.residual = Eigen::Map<const Eigen::VectorXd>(res.data(), static_cast<int>(res.size()));
    R.jacobian = J;
    for (const auto& b : blocks)
      for (int k = 0; k < b->num_residuals(); ++k) R.rows.push_back({b->point(), b->signal(), k, -1});
    R.rows.insert(R.rows.end(), prior_rows.begin(), prior_rows.end());
    const double smax = R.singular_values.size() ? R.singular_values[0] : 0.0;
    for (int i = 0; i < R.singular_values.size(); ++i)
      if (R.singular_values[i] <= 1e-6 * smax)
        R.undetermined.push_back(Combination(spec, L, svd.matrixV().col(i)) + " (singular value " +
                                 std::to_string(R.singular_values[i]) + ")");
  } else {
    R.warnings.push_back("the Jacobian at the solution could not be evaluated");
  }
  // Covariance: the pseudo-inverse of JᵀJ over the determinable directions, from the SVD of
  // the Jacobian at the solution above (singular values below 1e-6 of the largest, i.e.
  // eigenvalues of JᵀJ below 1e-12 of the largest, are dropped: the rule of Ceres' DENSE_SVD
  // covariance with automatic truncation), σ̂²-scaled. Computed here rather than by
  // ceres::Covariance, which evaluates the problem again and whose off-diagonal entries
  // differed in the last bit between reruns with 2 threads.
  R.covariance_x = Eigen::MatrixXd::Zero(n, n);
  const int nsv = static_cast<int>(R.singular_values.size());
  if (eval_ok && nsv > 0 && R.svd_v.rows() == n && R.svd_v.cols() == nsv && J.allFinite() && R.singular_values[0] > 0) {
    Eigen::VectorXd inv = Eigen::VectorXd::Zero(nsv);
    const double smax = R.singular_values[0];
    for (int i = 0; i < nsv; ++i) {
      const double sv = R.singular_values[i];
      if (!(sv / smax >= 1e-6)) break;
      inv[i] = 1.0 / (sv * sv);
    }
    const Eigen::MatrixXd C = R.svd_v * inv.asDiagonal() * R.svd_v.transpose();
    const bool stated = spec.sigma == FitSpec::Sigma::kStated;
    R.sigma_scaling = stated ? "stated" : "estimated";
    R.covariance_scale = stated ? std::max(1.0, R.sigma2_hat) : R.sigma2_hat;
    R.covariance_x = C * R.covariance_scale;
    R.covariance_ok = R.covariance_x.allFinite();
    if (!R.covariance_ok) R.covariance_x.setZero();
  }
  if (!R.covariance_ok) R.warnings.push_back("covariance could not be computed");
  R.correlation = Eigen::MatrixXd::Zero(n, n);
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const double d = std::sqrt(R.covariance_x(i, i) * R.covariance_x(j, j));
      R.correlation(i, j) = d > 0 ? R.covariance_x(i, j) / d : (i == j ? 1.0 : 0.0);
    }
  // Estimates.
  auto add_row = [&](int coord, int pidx, const std::string& point) {
    const FreeParameter& f = spec.params[pidx];
    EstimateRow e;
    e.name = f.name;
    e.unit = f.unit;
    e.point = point;
    e.param = pidx;
    e.initial = f.initial;
    e.x = R.x[coord];
    e.value = f.FromX(e.x);
    e.sd_x = std::sqrt(std::max(0.0, R.covariance_x(coord, coord)));
    e.ci_low = f.FromX(e.x - 1.96 * e.sd_x);
    e.ci_high = f.FromX(e.x + 1.96 * e.sd_x);
    e.sd_value = e.sd_x * f.DValueDX(e.value);
    e.has_prior = f.has_prior;
    const double lx = (f.param == Parametrisation::kLog && f.lower <= 0) ? -INFINITY : f.ToX(f.lower);
    const double ux = f.ToX(f.upper);
    const double tol = 1e-6 * std::max(1.0, std::abs(ux - lx) < INFINITY ? std::abs(ux - lx) : 1.0);
    if (e.x - lx <= tol) e.at_bound = "lower";
    if (ux - e.x <= tol) e.at_bound = "upper";
    if (!e.at_bound.empty())
      R.warnings.push_back(e.label() + " is at its " + e.at_bound + " bound: its interval is not meaningful");
    R.estimates.push_back(e);
  };
  for (int i = 0; i < ns; ++i) add_row(i, L.shared[i], "");
  for (size_t k = 0; k < L.fit_points.size(); ++k)
    for (int j = 0; j < npp; ++j)
      add_row(ns + static_cast<int>(k) * npp + j, L.per_point[j], spec.points[L.fit_points[k]].name);
  // Correlated groups: the connected sets of estimates linked by |correlation| > 0.95,
  // each reported once with the combination its data determine least (the principal
  // direction of its block of the covariance, in x, normalised).
  for (const CorrelatedGroup& G : CorrelatedGroups(R.correlation, R.covariance_x, 0.95)) {
    std::string names;
    for (size_t a = 0; a < G.members.size(); ++a) names += (a ? ", " : "") + R.estimates[G.members[a]].label();
    char b[96];
    std::snprintf(b, sizeof b,
                  " are correlated (|r| up to %.4f); sd of the least determined combination %.3g: ", G.max_abs_r, G.sd);
    R.warnings.push_back("estimates " + names + b + Combination(spec, L, G.direction));
  }
  // Block reports at the solution: fitted, then held out (per-point parameters of a
  // held-out point at their initial values).
  std::vector<BlockOutcome> reported;
  if (remote) reported = spec.block_service->EvaluateBlocks(R.x, false, true);
  for (const auto* list : {&blocks, &held})
    for (const auto& b : *list) {
      if (remote) {
        const BlockOutcome& o = reported.at(R.blocks.size());
        R.blocks.push_back(Report(spec, *b, o.residual, o.ok, o.error, o.simulated, o.friction_scale));
        continue;
      }
      const std::vector<double> p = ValuesAt(spec, L, R.x, b->point());
      Eigen::VectorXd w;
      std::string err;
      const bool ok = b->Evaluate(p, nullptr, &w, nullptr, &err);
      R.blocks.push_back(Report(spec, *b, w, ok, err, b->simulated(), b->last_periodic().friction_scale));
    }
  // Misfit: χ² beyond its 99.9 % quantile, overall (dof = m − n) or in a fitted block
  // (dof = its samples; the block's share of the parameters is not known), says the model
  // does not describe the data within the stated noise.
  if (R.dof > 0) {
    R.chi2_limit = ChiSquareQuantile(0.999, R.dof);
    const double chi2 = 2.0 * R.final_cost;
    std::vector<std::string> bad;
    for (const BlockReport& b : R.blocks) {
      if (b.holdout || !b.ok || b.samples < 1) continue;
      const double lim = ChiSquareQuantile(0.999, b.samples);
      if (b.chi2 > lim) {
        char buf[200];
        std::snprintf(buf, sizeof buf, "%s/%s (chi2/n %.3g, limit %.3g)", b.point.c_str(), b.instrument.c_str(),
                      b.chi2 / b.samples, lim / b.samples);
        bad.push_back(buf);
      }
    }
    if (chi2 > R.chi2_limit || !bad.empty()) {
      R.misfit = true;
      char buf[200];
      std::snprintf(buf, sizeof buf, "misfit: chi2/dof = %.3g (99.9 %% limit %.3g for %d dof)", chi2 / R.dof,
                    R.chi2_limit / R.dof, R.dof);
      std::string w = buf;
      if (!bad.empty()) {
        w += "; blocks beyond their 99.9 % limit:";
        for (const auto& x : bad) w += " " + x;
      }
      w += ". The model does not describe the data within the stated noise: the estimates and their intervals "
           "are not to be trusted (a missing effect is absorbed by the parameters).";
      R.warnings.push_back(w);
    }
  }
  R.wall_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return R;
}
}  // namespace

}  // namespace flywheel
