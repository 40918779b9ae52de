#include "estimator/sensitivity_report.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <mutex>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <thread>

namespace flywheel {

namespace {

constexpr double kCycle = 4.0 * M_PI;
constexpr double kRpm = 30.0 / M_PI;

// '*' matches any run of characters (dots included).
bool GlobMatch(const std::string& pat, const std::string& s) {
  size_t p = 0, i = 0, star = std::string::npos, mark = 0;
  while (i < s.size()) {
    if (p < pat.size() && pat[p] == '*') {
      star = p++;
      mark = i;
    } else if (p < pat.size() && pat[p] == s[i]) {
      ++p;
      ++i;
    } else if (star != std::string::npos) {
      p = star + 1;
      i = ++mark;
    } else {
      return false;
    }
  }
  while (p < pat.size() && pat[p] == '*') ++p;
  return p == pat.size();
}

double PeakToPeak(const Eigen::VectorXd& v) {
  return v.size() ? v.maxCoeff() - v.minCoeff() : 0.0;
}

// The encoder body's speed [rpm] on the grid and its derivatives with respect to the
// directions (columns), with their order coefficients (a: cosine, b: sine parts).
struct EncoderOrders {
  Eigen::VectorXd w, a, b;
  Eigen::MatrixXd dw, da, db;
};
EncoderOrders EncoderSpeedOrders(const EngineModel& m, const PeriodicSensitivity& R,
                                 const std::vector<double>& orders) {
  const int iw = m.omega_index(m.encoder_mass);
  const int M = static_cast<int>(R.dstates.size()), nx = static_cast<int>(R.d_cycle_time.size());
  EncoderOrders E;
  E.w = R.states.col(iw) * kRpm;
  E.dw.resize(M, nx);
  for (int k = 0; k < M; ++k) E.dw.row(k) = R.dstates[k].row(iw) * kRpm;
  Eigen::MatrixXd a, b;
  OrderCoefficients(E.w, orders, &a, &b);
  E.a = a.col(0);
  E.b = b.col(0);
  OrderCoefficients(E.dw, orders, &E.da, &E.db);
  return E;
}

std::vector<std::complex<double>> Complex(const Eigen::VectorXd& a, const Eigen::VectorXd& b) {
  std::vector<std::complex<double>> c(a.size());
  for (int k = 0; k < a.size(); ++k) c[k] = {a[k], -b[k]};
  return c;
}

nlohmann::json Num(double v) {
  if (!std::isfinite(v)) return nullptr;
  return v;
}

std::vector<double> ToStd(const Eigen::VectorXd& v) {
  return std::vector<double>(v.data(), v.data() + v.size());
}

}  // namespace

std::vector<SensitivityCoordinate> SensitivityCoordinates(const EngineConfig& engine, const std::vector<int>& indices) {
  const ParameterRegistry& reg = engine.model.registry;
  std::vector<int> idx = indices;
  if (idx.empty()) {
    idx.resize(reg.size());
    std::iota(idx.begin(), idx.end(), 0);
  }
  std::vector<SensitivityCoordinate> out;
  for (int i : idx) {
    if (i < 0 || i >= reg.size()) throw std::out_of_range("registry index " + std::to_string(i));
    const ParameterInfo& info = reg.info(i);
    SensitivityCoordinate c;
    c.index = i;
    c.name = info.name;
    c.unit = info.unit;
    c.log = info.param == Parametrisation::kLog;
    c.value = engine.params.at(i);
    c.step = c.log ? c.value : info.scale;
    out.push_back(c);
  }
  return out;
}

std::vector<int> MatchParameters(const ParameterRegistry& reg, const std::vector<std::string>& names) {
  std::vector<int> out;
  for (const std::string& n : names) {
    bool any = false;
    for (int i = 0; i < reg.size(); ++i) {
      if (n.find('*') == std::string::npos ? reg.info(i).name == n : GlobMatch(n, reg.info(i).name)) {
        any = true;
        if (std::find(out.begin(), out.end(), i) == out.end()) out.push_back(i);
      }
    }
    if (!any) throw std::invalid_argument("no registry parameter matches '" + n + "'");
  }
  return out;
}

std::vector<double> EncoderGrid(double step) {
  const double n = kCycle / step;
  const long m = std::lround(n);
  if (!(step > 0) || m < 4 || std::abs(n - m) > 1e-9 * n)
    throw std::invalid_argument("the encoder grid step must divide 720 deg into whole samples (got " +
                                std::to_string(step * 180.0 / M_PI) + " deg)");
  std::vector<double> g(m);
  for (long k = 0; k < m; ++k) g[k] = kCycle * k / m;
  return g;
}

std::vector<double> OrderList(double max_order) {
  std::vector<double> o;
  const int kmax = static_cast<int>(std::floor(2.0 * max_order + 1e-9));
  for (int k = 1; k <= kmax; ++k) o.push_back(0.5 * k);
  return o;
}

void OrderCoefficients(const Eigen::MatrixXd& x, const std::vector<double>& orders, Eigen::MatrixXd* a,
                       Eigen::MatrixXd* b) {
  const int M = static_cast<int>(x.rows());
  Eigen::MatrixXd C(orders.size(), M), S(orders.size(), M);
  for (size_t j = 0; j < orders.size(); ++j)
    for (int m = 0; m < M; ++m) {
      const double th = orders[j] * kCycle * m / M;
      C(j, m) = std::cos(th);
      S(j, m) = std::sin(th);
    }
  *a = (2.0 / M) * C * x;
  *b = (2.0 / M) * S * x;
}

void RankSensitivities(PointSensitivity* p) {
  PointSensitivity& P = *p;
  const int nx = static_cast<int>(P.d_cos_rpm.cols());
  const Eigen::MatrixXd pw = P.d_cos_rpm.array().square() + P.d_sin_rpm.array().square();
  P.norm_rpm = pw.colwise().sum().cwiseSqrt().transpose();
  P.dominant.assign(nx, -1);
  P.dominant_share = Eigen::VectorXd::Zero(nx);
  for (int j = 0; j < nx; ++j) {
    if (!(P.norm_rpm[j] > 0)) continue;
    Eigen::Index r;
    const double mx = pw.col(j).maxCoeff(&r);
    P.dominant[j] = static_cast<int>(r);
    P.dominant_share[j] = mx / (P.norm_rpm[j] * P.norm_rpm[j]);
  }
  P.ranking.resize(nx);
  std::iota(P.ranking.begin(), P.ranking.end(), 0);
  std::stable_sort(P.ranking.begin(), P.ranking.end(), [&](int x, int y) { return P.norm_rpm[x] > P.norm_rpm[y]; });
}

PointSensitivity ComputePointSensitivity(const EngineConfig& engine, const OperatingPoint& op,
                                         const SolverOptions& solver, const std::vector<SensitivityCoordinate>& coords,
                                         const SensitivityOptions& opt) {
  const EngineModel& m = engine.model;
  PointSensitivity P;
  P.point = op.name;
  P.balance = op.balance;
  const std::vector<double> grid = EncoderGrid(opt.angle_step);
  const double nyquist = grid.size() / 4.0;
  if (!(opt.max_order >= 0.5) || opt.max_order >= nyquist)
    throw std::invalid_argument("max order " + std::to_string(opt.max_order) + " must be in [0.5, " +
                                std::to_string(nyquist) + ") for this grid");
  P.orders = OrderList(opt.max_order);
  std::vector<ParameterDirection> dirs(coords.size());
  for (size_t j = 0; j < coords.size(); ++j) dirs[j].dp.push_back({coords[j].index, coords[j].step});
  const PeriodicSensitivity R = SolvePeriodicSensitivity(m, engine.params, op, solver, grid, &dirs);
  P.status = R.status;
  if (R.status.ok && !R.pss.status.ok) P.status = R.pss.status;
  P.cycle_equivalents = R.cycle_equivalents;
  if (!P.status.ok) return P;
  P.mean_speed_rpm = R.pss.mean_speed * kRpm;
  P.load_torque = R.pss.load_torque;
  P.friction_scale = R.pss.friction_scale;
  P.map_conditioning = R.map_conditioning;
  const int nx = static_cast<int>(coords.size());
  EncoderOrders E = EncoderSpeedOrders(m, R, P.orders);
  P.speed_rpm = std::move(E.w);
  P.d_speed_rpm = std::move(E.dw);
  P.cos_rpm = std::move(E.a);
  P.sin_rpm = std::move(E.b);
  P.d_cos_rpm = std::move(E.da);
  P.d_sin_rpm = std::move(E.db);
  P.d_balance = R.d_balance.transpose();
  if (P.d_balance.size() != nx) P.d_balance = Eigen::VectorXd::Zero(nx);
  const double T = R.pss.cycle_time;
  P.d_mean_rpm = (-kCycle / (T * T) * kRpm) * R.d_cycle_time.transpose();
  P.peak_to_peak_rpm = PeakToPeak(P.speed_rpm);
  RankSensitivities(&P);
  return P;
}

std::vector<PointSensitivity> ComputePointSensitivities(
    const EngineConfig& engine, const std::vector<OperatingPoint>& ops, const SolverOptions& solver,
    const std::vector<SensitivityCoordinate>& coords, const SensitivityOptions& opt, int threads,
    const std::function<void(size_t, const PointSensitivity&, double)>& on_done) {
  std::vector<PointSensitivity> out(ops.size());
  if (threads <= 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  threads = std::max(1, std::min<int>(threads, static_cast<int>(ops.size())));
  std::atomic<size_t> next{0};
  std::mutex mu;
  std::exception_ptr error;
  auto work = [&] {
    for (;;) {
      const size_t k = next++;
      if (k >= ops.size()) return;
      try {
        const auto t0 = std::chrono::steady_clock::now();
        PointSensitivity p = ComputePointSensitivity(engine, ops[k], solver, coords, opt);
        const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
        std::lock_guard<std::mutex> lock(mu);
        out[k] = std::move(p);
        if (on_done) on_done(k, out[k], dt);
      } catch (...) {
        std::lock_guard<std::mutex> lock(mu);
        if (!error) error = std::current_exception();
        next = ops.size();
        return;
      }
    }
  };
  if (threads == 1) {
    work();
  } else {
    std::vector<std::thread> pool;
    for (int t = 0; t < threads; ++t) pool.emplace_back(work);
    for (auto& t : pool) t.join();
  }
  if (error) std::rethrow_exception(error);
  return out;
}

IdentifiabilitySummary AnalyseIdentifiability(const std::vector<PointSensitivity>& points, int num_weakest,
                                              int max_pairs, double similarity_threshold, double weak_fraction) {
  IdentifiabilitySummary S;
  S.similarity_threshold = similarity_threshold;
  S.weak_fraction = weak_fraction;
  int rows = 0, nx = -1;
  for (const auto& p : points) {
    if (!p.status.ok) continue;
    if (nx < 0) nx = static_cast<int>(p.d_cos_rpm.cols());
    if (p.d_cos_rpm.cols() != nx) throw std::invalid_argument("points with different coordinates");
    rows += 2 * static_cast<int>(p.d_cos_rpm.rows());
  }
  if (nx <= 0) return S;
  Eigen::MatrixXd J(rows, nx);
  int r = 0;
  for (const auto& p : points) {
    if (!p.status.ok) continue;
    const int no = static_cast<int>(p.d_cos_rpm.rows());
    J.middleRows(r, no) = p.d_cos_rpm;
    J.middleRows(r + no, no) = p.d_sin_rpm;
    r += 2 * no;
  }
  S.rows = rows;
  S.columns = nx;
  S.stacked_norm_rpm = J.colwise().norm().transpose();
  for (int j = 0; j < nx; ++j) (S.stacked_norm_rpm[j] > 0 ? S.columns_used : S.zero_columns).push_back(j);
  const int nu = static_cast<int>(S.columns_used.size());
  if (nu == 0) return S;
  Eigen::MatrixXd Ju(rows, nu);
  for (int j = 0; j < nu; ++j) Ju.col(j) = J.col(S.columns_used[j]);
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(Ju, Eigen::ComputeFullV);
  S.singular_values = svd.singularValues();
  const Eigen::MatrixXd& V = svd.matrixV();
  const double smax = S.singular_values.size() ? S.singular_values[0] : 0.0;
  S.structurally_null = std::max(0, nu - rows);
  S.numerically_null = S.structurally_null;
  S.weak = S.structurally_null;
  for (int k = 0; k < S.singular_values.size(); ++k) {
    if (S.singular_values[k] <= 1e-7 * smax) ++S.numerically_null;
    if (S.singular_values[k] <= weak_fraction * smax) ++S.weak;
  }
  const int computed = static_cast<int>(S.singular_values.size());
  const int listed =
      std::min(computed, std::max(num_weakest, std::min(12, S.numerically_null - S.structurally_null + 3)));
  for (int k = computed - 1; k >= computed - listed; --k) {
    IdentifiabilitySummary::Combination c;
    c.sigma = S.singular_values[k];
    Eigen::VectorXd v = V.col(k);
    Eigen::Index imax;
    v.cwiseAbs().maxCoeff(&imax);
    v /= v[imax];
    std::vector<int> order(nu);
    std::iota(order.begin(), order.end(), 0);
    std::stable_sort(order.begin(), order.end(), [&](int x, int y) { return std::abs(v[x]) > std::abs(v[y]); });
    for (int j : order) {
      if (std::abs(v[j]) < 0.005 || c.weights.size() >= 8) break;
      c.weights.push_back({S.columns_used[j], v[j]});
    }
    S.weakest.push_back(c);
  }
  for (int x = 0; x < nu; ++x)
    for (int y = x + 1; y < nu; ++y) {
      const int a = S.columns_used[x], b = S.columns_used[y];
      const double cs = J.col(a).dot(J.col(b)) / (S.stacked_norm_rpm[a] * S.stacked_norm_rpm[b]);
      if (std::abs(cs) > similarity_threshold) S.similar.push_back({a, b, cs});
    }
  std::stable_sort(S.similar.begin(), S.similar.end(),
                   [](const auto& p, const auto& q) { return std::abs(p.cosine) > std::abs(q.cosine); });
  S.similar_total = static_cast<int>(S.similar.size());
  if (static_cast<int>(S.similar.size()) > max_pairs) S.similar.resize(max_pairs);
  return S;
}

std::vector<PerturbationCase> ThesisPerturbations(const EngineModel& m) {
  const ParameterRegistry& reg = m.registry;
  std::vector<PerturbationCase> out;
  auto single = [&](const std::string& name, const std::string& desc, const std::string& param, bool rel,
                    double amount) {
    const int i = reg.Find(param);
    if (i < 0) return;
    out.push_back({name, desc, {{i, rel, amount}}});
  };
  single("pressure_offset_-5bar", "pressure.offset -5 bar", "pressure.offset", false, -5e5);
  single("pressure_scale_+10%", "pressure.scale x1.1", "pressure.scale", true, 0.1);
  single("pressure_shift_+1deg", "pressure.shift +1 deg (trace 1 deg later)", "pressure.shift", false, M_PI / 180.0);
  auto group = [&](const std::string& name, const std::string& desc, const std::string& prefix,
                   const std::string& suffix, double amount) {
    PerturbationCase c{name, desc, {}};
    for (int i = 0; i < reg.size(); ++i) {
      const std::string& n = reg.info(i).name;
      if (n.size() > prefix.size() + suffix.size() && n.compare(0, prefix.size(), prefix) == 0 &&
          n.compare(n.size() - suffix.size(), suffix.size(), suffix) == 0 &&
          n.find('.', prefix.size()) == n.size() - suffix.size())
        c.changes.push_back({i, true, amount});
    }
    if (!c.changes.empty()) out.push_back(c);
  };
  group("stiffness_+20%", "every element.*.stiffness x1.2", "element.", ".stiffness", 0.2);
  group("stiffness_-20%", "every element.*.stiffness x0.8", "element.", ".stiffness", -0.2);
  group("inertia_+20%", "every mass.*.inertia x1.2", "mass.", ".inertia", 0.2);
  group("inertia_-20%", "every mass.*.inertia x0.8", "mass.", ".inertia", -0.2);
  return out;
}

PerturbationStudy RunPerturbationStudy(const EngineConfig& engine, const OperatingPoint& op,
                                       const SolverOptions& solver, const std::vector<PerturbationCase>& cases,
                                       double max_order, double angle_step) {
  const EngineModel& m = engine.model;
  const ParameterRegistry& reg = m.registry;
  PerturbationStudy St;
  St.point = op.name;
  St.balance = op.balance;
  const std::vector<double> grid = EncoderGrid(angle_step);
  if (!(max_order >= 0.5) || max_order >= grid.size() / 4.0)
    throw std::invalid_argument("study max order " + std::to_string(max_order) + " out of range for the grid");
  St.orders = OrderList(max_order);
  const int no = static_cast<int>(St.orders.size());
  // Each case's Δx and the perturbed parameter vectors; one direction per case whose unit
  // is the whole perturbation, so the linear prediction is nominal + column.
  std::vector<ParameterDirection> dirs(cases.size());
  std::vector<std::vector<double>> perturbed(cases.size(), engine.params);
  St.outcomes.resize(cases.size());
  for (size_t c = 0; c < cases.size(); ++c) {
    PerturbationOutcome& O = St.outcomes[c];
    O.pert = cases[c];
    for (const PerturbationChange& ch : cases[c].changes) {
      if (ch.index < 0 || ch.index >= reg.size()) throw std::out_of_range("perturbation of an unknown parameter");
      const ParameterInfo& info = reg.info(ch.index);
      const double p = engine.params[ch.index];
      const double p1 = ch.relative ? p * (1.0 + ch.amount) : p + ch.amount;
      double dx;
      if (info.param == Parametrisation::kLog) {
        if (!(p > 0) || !(p1 > 0))
          throw std::invalid_argument("perturbation " + cases[c].name + " takes " + info.name + " to " +
                                      std::to_string(p1) + ": a log-parametrised value must stay positive");
        dx = std::log(p1 / p);
        dirs[c].dp.push_back({ch.index, p * dx});
      } else {
        dx = (p1 - p) / info.scale;
        dirs[c].dp.push_back({ch.index, p1 - p});
      }
      O.dx.push_back({ch.index, dx});
      perturbed[c][ch.index] = p1;
    }
  }
  const PeriodicSensitivity R = SolvePeriodicSensitivity(m, engine.params, op, solver, grid, &dirs);
  St.status = R.status.ok ? R.pss.status : R.status;
  if (!St.status.ok) return St;
  const int iw = m.omega_index(m.encoder_mass);
  const int nc = static_cast<int>(cases.size());
  auto balance_of = [&](const PeriodicResult& r) {
    return op.balance == Balance::kLoad ? r.load_torque : r.friction_scale;
  };
  const EncoderOrders E = EncoderSpeedOrders(m, R, St.orders);
  const Eigen::VectorXd& w0 = E.w;
  St.nominal.balance_value = balance_of(R.pss);
  St.nominal.peak_to_peak_rpm = PeakToPeak(w0);
  St.nominal.c = Complex(E.a, E.b);
  CycleIntegrator integ(m, solver);
  for (int c = 0; c < nc; ++c) {
    PerturbationOutcome& O = St.outcomes[c];
    const PeriodicResult r = SolvePeriodic(m, perturbed[c], op, solver, &integ, &grid);
    O.status = r.status;
    // Linear prediction.
    O.linear.balance_value = St.nominal.balance_value + (R.d_balance.size() > c ? R.d_balance[c] : 0.0);
    O.linear.peak_to_peak_rpm = PeakToPeak(w0 + E.dw.col(c));
    O.linear.c = Complex(E.a + E.da.col(c), E.b + E.db.col(c));
    if (!r.status.ok) continue;
    const Eigen::VectorXd w1 = r.extra_states.col(iw) * kRpm;
    Eigen::MatrixXd a1, b1;
    OrderCoefficients(w1, St.orders, &a1, &b1);
    O.nonlinear.balance_value = balance_of(r);
    O.nonlinear.peak_to_peak_rpm = PeakToPeak(w1);
    O.nonlinear.c = Complex(a1.col(0), b1.col(0));
    double num = 0.0, den = 0.0;
    O.order_relative_error.resize(no);
    for (int k = 0; k < no; ++k) {
      const std::complex<double> dn = O.nonlinear.c[k] - St.nominal.c[k];
      const std::complex<double> dl = O.linear.c[k] - St.nominal.c[k];
      num += std::norm(dl - dn);
      den += std::norm(dn);
      O.order_relative_error[k] =
          std::abs(dn) > 0 ? std::abs(dl - dn) / std::abs(dn) : (std::abs(dl) > 0 ? HUGE_VAL : 0.0);
    }
    O.relative_error = den > 0 ? std::sqrt(num / den) : (num > 0 ? HUGE_VAL : 0.0);
    O.change_rms_rpm = std::sqrt(den / no);
  }
  return St;
}

// ---- outputs ---------------------------------------------------------------------------

namespace {

nlohmann::json SummaryJson(const SpeedSummary& s, const std::vector<double>& orders, const char* balance_key) {
  nlohmann::json j;
  j[balance_key] = Num(s.balance_value);
  j["peak_to_peak_rpm"] = Num(s.peak_to_peak_rpm);
  nlohmann::json o = nlohmann::json::array();
  for (size_t k = 0; k < s.c.size() && k < orders.size(); ++k)
    o.push_back({{"order", orders[k]},
                 {"amplitude_rpm", Num(std::abs(s.c[k]))},
                 {"phase_rad", Num(std::arg(s.c[k]))},
                 {"cos_rpm", Num(s.c[k].real())},
                 {"sin_rpm", Num(-s.c[k].imag())}});
  j["orders"] = o;
  return j;
}

const char* BalanceKey(Balance b) {
  return b == Balance::kLoad ? "load_torque" : "friction_scale";
}

}  // namespace

nlohmann::json SensitivityJson(const EngineConfig& engine, const std::vector<SensitivityCoordinate>& coords,
                               const std::vector<PointSensitivity>& points, const IdentifiabilitySummary* ident,
                               const PerturbationStudy* study) {
  using nlohmann::json;
  json j;
  j["engine"] = engine.model.name;
  j["engine_file"] = engine.file;
  j["encoder_body"] = engine.model.masses.at(engine.model.encoder_mass).name;
  j["conventions"] =
      "speed = mean + sum_n (cos_rpm cos(n theta) + sin_rpm sin(n theta)), theta the encoder angle; "
      "derivatives in rpm per unit coordinate: x = ln p (log) or x = p / scale (linear)";
  json pc = json::array();
  for (const auto& c : coords)
    pc.push_back({{"name", c.name},
                  {"unit", c.unit},
                  {"value", c.value},
                  {"coordinate", c.log ? "log" : "linear"},
                  {"dp_dx", c.step}});
  j["parameters"] = pc;
  json pts = json::array();
  for (const auto& p : points) {
    json q;
    q["point"] = p.point;
    q["ok"] = p.status.ok;
    if (!p.status.ok) {
      q["message"] = p.status.message;
      q["cvode_flag"] = p.status.cvode_flag;
      pts.push_back(q);
      continue;
    }
    q["balance"] = BalanceName(p.balance);
    q["mean_speed_rpm"] = p.mean_speed_rpm;
    q["load_torque"] = p.load_torque;
    q["friction_scale"] = p.friction_scale;
    q["cycle_equivalents"] = p.cycle_equivalents;
    q["map_conditioning"] = p.map_conditioning;
    q["peak_to_peak_rpm"] = p.peak_to_peak_rpm;
    q["orders"] = p.orders;
    q["nominal_cos_rpm"] = ToStd(p.cos_rpm);
    q["nominal_sin_rpm"] = ToStd(p.sin_rpm);
    json s = json::array();
    for (int j2 : p.ranking) {
      json e;
      e["parameter"] = coords[j2].name;
      e["norm_rpm"] = p.norm_rpm[j2];
      e["dominant_order"] = p.dominant[j2] >= 0 ? json(p.orders[p.dominant[j2]]) : json(nullptr);
      e["dominant_share"] = p.dominant_share[j2];
      e[std::string("d_") + BalanceKey(p.balance)] = p.d_balance[j2];
      e["d_mean_speed_rpm"] = p.d_mean_rpm[j2];
      e["d_cos_rpm"] = ToStd(p.d_cos_rpm.col(j2));
      e["d_sin_rpm"] = ToStd(p.d_sin_rpm.col(j2));
      s.push_back(e);
    }
    q["sensitivities"] = s;  // ranked by norm, descending
    pts.push_back(q);
  }
  j["points"] = pts;
  if (ident && ident->columns > 0) {
    const IdentifiabilitySummary& I = *ident;
    json id;
    id["rows"] = I.rows;
    id["columns"] = I.columns;
    id["singular_values_rpm"] = ToStd(I.singular_values);
    id["structurally_null"] = I.structurally_null;
    id["numerically_null"] = I.numerically_null;
    id["weak"] = I.weak;
    id["weak_fraction"] = I.weak_fraction;
    json z = json::array();
    for (int c : I.zero_columns) z.push_back(coords[c].name);
    id["no_effect"] = z;
    json sn = json::object();
    for (int c = 0; c < I.columns; ++c) sn[coords[c].name] = I.stacked_norm_rpm[c];
    id["stacked_norm_rpm"] = sn;
    json w = json::array();
    for (const auto& c : I.weakest) {
      json comb = json::array();
      for (auto [k, v] : c.weights) comb.push_back({{"parameter", coords[k].name}, {"weight", v}});
      w.push_back({{"sigma_rpm", c.sigma}, {"combination", comb}});
    }
    id["weakest"] = w;
    json sp = json::array();
    for (const auto& pr : I.similar)
      sp.push_back({{"a", coords[pr.a].name}, {"b", coords[pr.b].name}, {"cosine", pr.cosine}});
    id["similar_pairs"] = sp;
    id["similar_pairs_total"] = I.similar_total;
    id["similarity_threshold"] = I.similarity_threshold;
    j["identifiability"] = id;
  }
  if (study) {
    const PerturbationStudy& S = *study;
    const char* bk = BalanceKey(S.balance);
    json st;
    st["point"] = S.point;
    st["ok"] = S.status.ok;
    st["balance"] = BalanceName(S.balance);
    if (S.status.ok) {
      st["nominal"] = SummaryJson(S.nominal, S.orders, bk);
      json cs = json::array();
      for (const auto& O : S.outcomes) {
        json c;
        c["name"] = O.pert.name;
        c["description"] = O.pert.description;
        json dx = json::array();
        for (auto [i, v] : O.dx) dx.push_back({{"parameter", engine.model.registry.info(i).name}, {"dx", v}});
        c["dx"] = dx;
        c["ok"] = O.status.ok;
        if (!O.status.ok)
          c["message"] = O.status.message;
        else
          c["nonlinear"] = SummaryJson(O.nonlinear, S.orders, bk);
        c["linear"] = SummaryJson(O.linear, S.orders, bk);
        if (O.status.ok) {
          c["relative_error"] = Num(O.relative_error);
          json e = json::array();
          for (double v : O.order_relative_error) e.push_back(Num(v));
          c["order_relative_error"] = e;
          c["change_rms_rpm"] = O.change_rms_rpm;
        }
        cs.push_back(c);
      }
      st["cases"] = cs;
    } else {
      st["message"] = S.status.message;
    }
    j["perturbation_study"] = st;
  }
  return j;
}

std::string SensitivityOrdersCsv(const std::vector<SensitivityCoordinate>& coords,
                                 const std::vector<PointSensitivity>& points) {
  std::ostringstream o;
  o.precision(10);
  o << "point,parameter,order,d_cos_rpm,d_sin_rpm\n";
  for (const auto& p : points) {
    if (!p.status.ok) continue;
    for (size_t j = 0; j < coords.size(); ++j)
      for (size_t k = 0; k < p.orders.size(); ++k)
        o << p.point << ',' << coords[j].name << ',' << p.orders[k] << ',' << p.d_cos_rpm(k, j) << ','
          << p.d_sin_rpm(k, j) << '\n';
  }
  return o.str();
}

}  // namespace flywheel
