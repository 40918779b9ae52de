#include "estimator/diagnose.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <limits>
#include <memory>
#include <set>
#include <sstream>

#include "estimator/fit_config.h"
#include "estimator/fit_problem.h"
#include "estimator/stats.h"
#include "io/json_reader.h"
#include "model/engine.h"

namespace flywheel {

namespace {
using json = nlohmann::json;
constexpr double kRpm = 30.0 / M_PI;
constexpr double kDeg = M_PI / 180.0;
constexpr double kCycleDeg = 720.0;

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

std::string Fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

// The engine config's layer rule (io/config.h), an entry added twice kept once.
json MergeOverlay(const json& a, const json& b) {
  return MergeConfigLayer(a, b, true);
}

// ---------------------------------------------------------------------------
// The candidate library
// ---------------------------------------------------------------------------
struct GridPoint {
  std::string label;
  std::map<std::string, double> values;  // registry values [SI]
};

struct Entry {
  std::string name, cls, applies, method = "score";
  json overlay = json::object();              // adds the effect (score: at its null)
  std::vector<std::string> params;            // registry names freed in a refit
  std::map<std::string, double> values;       // registry values the overlay starts at (refit start)
  std::vector<GridPoint> grid;                // structural: effect shapes for the sup-score
  std::map<std::string, std::string> bodies;  // instrument → body (encoder mount)
  std::string error;                          // method "not_evaluated": why
};

// The current model of the selection: what has been added to the baseline.
struct State {
  json overlay = json::object();
  std::map<std::string, double> values;                // registry values by name (fitted, shared)
  std::vector<FreeParameter> free;                     // in the spec's order
  std::map<std::string, double> x_shared;              // coordinate by name
  std::map<std::pair<std::string, int>, double> x_pp;  // (name, point index) → coordinate
  std::map<std::string, std::string> bodies;
  std::set<std::string> added;
  FitResult fit;
};

const char* kClasses[] = {"driveline",      "encoder_mount",      "damper_law",     "sensor_offset",
                          "aux_torque",     "cylinder_deviation", "conrod",         "friction",
                          "turbo_compound", "clutch_stage",       "parameter_error"};

bool IsClass(const std::string& s) {
  for (const char* c : kClasses)
    if (s == c) return true;
  return false;
}

std::string OrderTag(double order) {
  std::ostringstream os;
  os << order;
  return os.str();
}

// Entries that apply to the model `S` (built from the baseline engine plus the state's
// overlay) and its data. The engine's own masses are classified by role: the front-end
// mass (the first mass), the encoder (flywheel) and the load mass.
std::vector<Entry> BuildLibrary(const FitSpec& S, const State& st) {
  std::vector<Entry> L;
  const EngineModel& m = S.engine.model;
  const ParameterRegistry& reg = m.registry;
  const auto value = [&](const std::string& n) { return S.engine.params[reg.Index(n)]; };
  const std::vector<double> Jm = MeanInertias(m, S.engine.params);
  double Je = 0.0;
  for (double j : Jm) Je += j;
  // Driveline: a downstream inertia on a compliant, damped coupling at the load mass, the
  // load moved onto it (a dynamometer or a vehicle driveline).
  if (!st.added.count("driveline")) {
    Entry e;
    e.name = "driveline";
    e.cls = "driveline";
    e.method = "sup_score_grid";
    const std::string load = m.masses[m.load_mass].name;
    e.applies = "the load mass (" + load + ")";
    e.overlay = {{"masses", json::array({{{"name", "diag_downstream"}, {"inertia", 1.0}}})},
                 {"elements", json::array({{{"name", "diag_coupling"},
                                            {"from", load},
                                            {"to", "diag_downstream"},
                                            {"stiffness", 1e4},
                                            {"damping", 1.0},
                                            {"null", "rigid"}}})},
                 {"load_mass", "diag_downstream"}};
    e.params = {"mass.diag_downstream.inertia", "element.diag_coupling.stiffness", "element.diag_coupling.damping"};
    // Shapes: a small downstream inertia (1 % of the engine's) resonant at 6 … 24 Hz,
    // damping ratio 0.05: the effect is linear in the inertia there, its shape set by
    // the frequency, which the null leaves unidentified.
    for (double f : {6.0, 9.0, 12.5, 17.0, 24.0}) {
      const double jd = 0.01 * Je, jr = jd * Je / (jd + Je), w = 2 * M_PI * f;
      const double k = w * w * jr, c = 2 * 0.05 * std::sqrt(k * jr);
      e.grid.push_back({Fmt("%.1f Hz", f),
                        {{"mass.diag_downstream.inertia", jd},
                         {"element.diag_coupling.stiffness", k},
                         {"element.diag_coupling.damping", c}}});
    }
    L.push_back(e);
  }
  // Compliant encoder mount: an instrument whose body the engine lacks (taken as rigid on
  // the encoder mass) gets that body on a compliant, lightly damped element.
  for (const auto& [inst, body] : S.unmodelled_bodies) {
    if (st.bodies.count(inst)) continue;
    Entry e;
    e.name = "encoder_mount." + inst;
    e.cls = "encoder_mount";
    e.method = "sup_score_grid";
    const std::string host = m.masses[m.encoder_mass].name;
    e.applies = "instrument " + inst + "'s body " + body + " (taken as rigid on " + host + ")";
    const std::string el = "diag_mount_" + inst;
    const double jd = 0.02;  // a measurement disc's inertia [kg m²]: only the mount's frequency shapes the signal
    e.overlay = {
        {"masses", json::array({{{"name", body}, {"inertia", jd}}})},
        {"elements",
         json::array(
             {{{"name", el}, {"from", host}, {"to", body}, {"stiffness", 1e5}, {"damping", 1.0}, {"null", "rigid"}}})}};
    e.params = {"element." + el + ".stiffness", "element." + el + ".damping"};
    e.bodies[inst] = body;
    for (double f : {250.0, 350.0, 500.0, 800.0}) {
      const double w = 2 * M_PI * f, k = w * w * jd, c = 2 * 0.02 * std::sqrt(k * jd);
      e.grid.push_back({Fmt("%.0f Hz", f), {{"element." + el + ".stiffness", k}, {"element." + el + ".damping", c}}});
    }
    e.values = e.grid[1].values;
    L.push_back(e);
  }
  // Damper law: k2, c2 on every element attached to a mass called *damper* that has a
  // linear law.
  for (const Element& el : m.elements) {
    if (el.law != ElementLaw::kLinear) continue;
    const std::string a = m.masses[el.from].name, b = m.masses[el.to].name;
    if (a.find("damper") == std::string::npos && b.find("damper") == std::string::npos) continue;
    if (st.added.count("damper_law." + el.name)) continue;
    Entry e;
    e.name = "damper_law." + el.name;
    e.cls = "damper_law";
    e.applies = "element " + el.name;
    e.overlay = {{"elements", json::array({{{"name", el.name},
                                            {"law", {{"type", "nonlinear_damper"}, {"k2", 0.0}, {"c2", 0.0}}}}})}};
    e.params = {"element." + el.name + ".k2", "element." + el.name + ".c2"};
    e.values = {{e.params[0], 0.0}, {e.params[1], 0.0}};
    L.push_back(e);
  }
  // Clutch-damper stage gain, where the engine has a staged law.
  for (const Element& el : m.elements)
    if (el.law == ElementLaw::kStaged && el.curve_gain >= 0 && !st.added.count("clutch_stage." + el.name)) {
      Entry e;
      e.name = "clutch_stage." + el.name;
      e.cls = "clutch_stage";
      e.applies = "element " + el.name;
      e.params = {reg.info(el.curve_gain).name};
      L.push_back(e);
    }
  // Sensor angle offset (one encoder zero for the forcing).
  if (FamilyData<SensorOffsetFamily>(m).offset < 0 && !st.added.count("sensor_offset")) {
    Entry e;
    e.name = "sensor_offset";
    e.cls = "sensor_offset";
    e.applies = "the encoder's zero";
    e.overlay = {{"extensions", json::array({{{"type", "sensor_offset"}, {"offset_deg", 0.0}}})}};
    e.params = {"sensor.angle_offset"};
    e.values = {{"sensor.angle_offset", 0.0}};
    L.push_back(e);
  }
  // Accessory torque at orders 0.5 … 6 on the front-end mass and on the encoder mass.
  std::vector<int> aux_masses = {0};
  if (m.encoder_mass != 0) aux_masses.push_back(m.encoder_mass);
  for (int mi : aux_masses)
    for (int o2 = 1; o2 <= 12; ++o2) {
      const double order = 0.5 * o2;
      const std::string mass = m.masses[mi].name;
      const std::string nm = "aux." + mass + "." + OrderTag(order);
      if (st.added.count(nm)) continue;
      const std::string x = "diag_" + mass + "_o" + std::to_string(o2);
      Entry e;
      e.name = nm;
      e.cls = "aux_torque";
      e.applies = "mass " + mass + ", order " + OrderTag(order);
      e.overlay = {
          {"extensions", json::array({{{"type", "aux_torque"}, {"name", x}, {"mass", mass}, {"order", order}}})}};
      e.params = {"aux." + x + ".cos", "aux." + x + ".sin"};
      e.values = {{e.params[0], 0.0}, {e.params[1], 0.0}};
      L.push_back(e);
    }
  // Cylinder-to-cylinder deviation: gain and shift per cylinder; all gains together.
  const int nc = static_cast<int>(m.cylinders.size());
  for (int c = 1; c <= nc; ++c) {
    const std::string nm = "cylinder_deviation." + std::to_string(c);
    if (st.added.count(nm)) continue;
    Entry e;
    e.name = nm;
    e.cls = "cylinder_deviation";
    e.applies = "cylinder " + std::to_string(c);
    e.params = {"cylinder." + std::to_string(c) + ".pressure_gain",
                "cylinder." + std::to_string(c) + ".pressure_shift"};
    L.push_back(e);
  }
  if (nc > 1 && !st.added.count("cylinder_deviation.gains")) {
    Entry e;
    e.name = "cylinder_deviation.gains";
    e.cls = "cylinder_deviation";
    e.applies = "every cylinder's pressure gain";
    for (int c = 1; c <= nc; ++c) e.params.push_back("cylinder." + std::to_string(c) + ".pressure_gain");
    L.push_back(e);
  }
  // Dynamically equivalent connecting rod at ΔJ = 0 (a rod whose inertia equals its
  // two-point-mass value, the statically equivalent split kept).
  if (nc > 0 && FamilyData<ConrodFamily>(m).inertia_excess < 0 && !st.added.count("conrod")) {
    const double mb = value("geometry.rotating_mass"), ma = value("geometry.reciprocating_mass");
    const double l = value("geometry.conrod_length");
    for (double a : {0.3, 0.2, 0.1}) {
      const double mr = mb / (1.0 - a);
      if (!(ma > a * mr)) continue;
      Entry e;
      e.name = "conrod";
      e.cls = "conrod";
      e.applies = "every cylinder's connecting rod";
      e.overlay = {{"extensions", json::array({{{"type", "conrod_dynamic"},
                                                {"rod_mass", mr},
                                                {"cog_fraction", a},
                                                {"rod_inertia", mr * a * (1.0 - a) * l * l}}})}};
      e.params = {"conrod.inertia_excess"};
      e.values = {{"conrod.inertia_excess", 0.0}};
      L.push_back(e);
      break;
    }
  }
  // Friction beyond viscous, and a turbo-compound torque.
  if (FamilyData<FrictionFamily>(m).coulomb < 0 && !st.added.count("friction.coulomb") &&
      !st.added.count("friction.quadratic") && !st.added.count("friction.piston")) {
    const json ov = {{"extensions", json::array({{{"type", "friction"}}})}};
    for (const auto& [nm, ps] : std::vector<std::pair<std::string, std::vector<std::string>>>{
             {"friction.coulomb", {"friction.coulomb"}},
             {"friction.quadratic", {"friction.quadratic"}},
             {"friction.piston", {"friction.piston_force", "friction.piston_pressure"}}}) {
      if (nc == 0 && nm == "friction.piston") continue;
      Entry e;
      e.name = nm;
      e.cls = "friction";
      e.applies = nm == "friction.piston" ? "every piston" : "every mass, like the absolute damping";
      e.overlay = ov;
      e.params = ps;
      for (const auto& p : ps) e.values[p] = 0.0;
      L.push_back(e);
    }
  }
  const bool has_tc = FamilyData<TurboCompoundFamily>(m).torque >= 0;
  if (!has_tc && !st.added.count("turbo_compound")) {
    Entry e;
    e.name = "turbo_compound";
    e.cls = "turbo_compound";
    const std::string mass = m.masses[m.encoder_mass].name;
    e.applies = "mass " + mass;
    e.overlay = {{"extensions", json::array({{{"type", "turbo_compound"}, {"mass", mass}, {"torque", 0.0}}})}};
    e.params = {"turbo_compound.torque"};
    e.values = {{"turbo_compound.torque", 0.0}};
    L.push_back(e);
  }
  // Parameter errors: every registry parameter the fit keeps fixed that is a structural
  // value of the model (inertias, stiffnesses, relative dampings, geometry, pressure).
  std::set<int> freed;
  for (const FreeParameter& f : S.params) freed.insert(f.index);
  std::set<int> abs_damping;
  for (const Mass& ms : m.masses) abs_damping.insert(ms.absolute_damping);
  for (int i = 0; i < reg.size(); ++i) {
    const ParameterInfo& info = reg.info(i);
    const std::string& n = info.name;
    if (freed.count(i) || abs_damping.count(i)) continue;
    const bool structural =
        n.rfind("mass.", 0) == 0 || n.rfind("geometry.", 0) == 0 || n.rfind("pressure.", 0) == 0 ||
        (n.rfind("element.", 0) == 0 &&
         (n.size() > 10 && (n.substr(n.size() - 10) == ".stiffness" || n.substr(n.size() - 8) == ".damping")));
    if (!structural || n.find("diag_") != std::string::npos) continue;
    if (info.param == Parametrisation::kLog && !(S.engine.params[i] > 0)) continue;
    if (st.added.count("parameter_error." + n)) continue;
    Entry e;
    e.name = "parameter_error." + n;
    e.cls = "parameter_error";
    e.applies = n;
    e.params = {n};
    L.push_back(e);
  }
  return L;
}

// ---------------------------------------------------------------------------
// Specs for the current model plus a candidate
// ---------------------------------------------------------------------------
std::unique_ptr<FitSpec> MakeSpec(const DiagnoseSpec& D, const State& st, const json& extra,
                                  const std::map<std::string, double>& extra_values,
                                  const std::vector<std::string>& extra_free,
                                  const std::map<std::string, std::string>& extra_bodies) {
  // The pressure as the current fit mapped it at its estimate, not remapped: a candidate at
  // its null then reproduces the current fit's residual, and the ranking refits' likelihood
  // ratios compare fits of the same data. (The winner's refit, continued to the fit's own
  // tolerance, is remapped at its estimate before it becomes the current model.)
  auto S = std::make_unique<FitSpec>(WithFitPressure(D.fit, st.fit));
  S->pressure_remaps = 0;
  S->progress = false;
  S->inject_failure = nullptr;
  const json ov = MergeOverlay(st.overlay, extra);
  if (!ov.empty()) S->engine = LoadEngineConfigWith(D.fit.engine.file, ov);
  const ParameterRegistry& reg = S->engine.model.registry;
  const ParameterRegistry& reg0 = D.fit.engine.model.registry;
  for (int i = 0; i < reg0.size(); ++i) {
    const int j = reg.Find(reg0.info(i).name);
    if (j >= 0) S->engine.params[j] = D.fit.engine.params[i];
  }
  auto set = [&](const std::string& n, double v) {
    const int j = reg.Find(n);
    if (j < 0) throw std::logic_error("diagnosis: the model has no parameter " + n);
    S->engine.params[j] = v;
  };
  for (const auto& [n, v] : st.values) set(n, v);
  for (const auto& [n, v] : extra_values) set(n, v);
  S->params.clear();
  for (FreeParameter f : st.free) {
    f.index = reg.Index(f.name);
    if (!f.per_point) f.initial = S->engine.params[f.index];
    S->params.push_back(f);
  }
  for (const std::string& n : extra_free) {
    FreeParameter f = FreeParameterFor(S->engine, reg.Index(n));
    const ParameterInfo& info = reg.info(f.index);
    if (f.param == Parametrisation::kLog) {
      // Structural couplings: bounds wide around the start (the registry's are generic).
      f.lower = std::max(info.lower, f.initial * 1e-3);
      f.upper = std::min(info.upper > 0 ? info.upper : f.initial * 1e3, f.initial * 1e3);
    }
    S->params.push_back(f);
  }
  for (auto& pt : S->points)
    for (auto& sig : pt.signals) {
      auto it = st.bodies.find(sig.instrument);
      if (it != st.bodies.end()) sig.body = it->second;
      auto jt = extra_bodies.find(sig.instrument);
      if (jt != extra_bodies.end()) sig.body = jt->second;
    }
  // Start coordinates: the state's, then the new parameters at their start values.
  const FitLayout L = MakeLayout(*S);
  S->start_x.clear();
  for (int i : L.shared) {
    const FreeParameter& f = S->params[i];
    auto it = st.x_shared.find(f.name);
    S->start_x.push_back(it != st.x_shared.end() ? it->second : f.ToX(f.initial));
  }
  for (int k : L.fit_points)
    for (int j : L.per_point) {
      const FreeParameter& f = S->params[j];
      auto it = st.x_pp.find({f.name, k});
      S->start_x.push_back(it != st.x_pp.end() ? it->second : f.ToX(f.initial));
    }
  return S;
}

// The state's coordinate maps and values from a fit of spec S.
void AbsorbFit(const FitSpec& S, const FitResult& R, State* st) {
  const FitLayout L = MakeLayout(S);
  st->free = S.params;
  st->x_shared.clear();
  st->x_pp.clear();
  const int ns = static_cast<int>(L.shared.size()), npp = static_cast<int>(L.per_point.size());
  for (int i = 0; i < ns; ++i) {
    const FreeParameter& f = S.params[L.shared[i]];
    st->x_shared[f.name] = R.x[i];
    st->values[f.name] = f.FromX(R.x[i]);
  }
  for (size_t k = 0; k < L.fit_points.size(); ++k)
    for (int j = 0; j < npp; ++j) st->x_pp[{S.params[L.per_point[j]].name, L.fit_points[k]}] = R.x[ns + k * npp + j];
  st->fit = R;
}

// ---------------------------------------------------------------------------
// Linear algebra of the tests
// ---------------------------------------------------------------------------
// Orthonormal basis of range(A): left singular vectors with singular value above `tol`
// (absolute; the callers normalise columns before projecting, so tol is the fraction of a
// direction left after the fitted span is removed).
Eigen::MatrixXd RangeBasis(const Eigen::MatrixXd& A, double tol) {
  if (A.cols() == 0 || A.rows() == 0) return Eigen::MatrixXd(A.rows(), 0);
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeThinU);
  const Eigen::VectorXd& s = svd.singularValues();
  int r = 0;
  while (r < s.size() && s[r] > tol) ++r;
  return svd.matrixU().leftCols(r);
}

// Columns scaled to unit norm (zero columns left zero).
Eigen::MatrixXd Normalised(Eigen::MatrixXd Z) {
  for (int c = 0; c < Z.cols(); ++c) {
    const double n = Z.col(c).norm();
    if (n > 0) Z.col(c) /= n;
  }
  return Z;
}

Eigen::MatrixXd ProjectOut(const Eigen::MatrixXd& U, const Eigen::MatrixXd& Z) {
  return U.cols() ? Eigen::MatrixXd(Z - U * (U.transpose() * Z)) : Z;
}

// vᵀ C⁺ v with the numerical rank of C (symmetric, positive semi-definite).
double QuadraticPinv(const Eigen::MatrixXd& C, const Eigen::VectorXd& v, int* rank) {
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(C);
  const Eigen::VectorXd& ev = es.eigenvalues();
  const double top = ev.size() ? ev.maxCoeff() : 0.0;
  const Eigen::VectorXd c = es.eigenvectors().transpose() * v;
  double q = 0.0;
  int r = 0;
  for (int i = 0; i < ev.size(); ++i)
    if (ev[i] > 1e-10 * top && top > 0) {
      q += c[i] * c[i] / ev[i];
      ++r;
    }
  if (rank) *rank = r;
  return q;
}

// W⁻¹ of the AR(1) whitening, times σ, in rpm: the map from a block's whitened residual
// to its interval-mean speed residual [rpm].
Eigen::MatrixXd Unwhiten(const SpeedSamples& s, bool whiten) {
  const int m = static_cast<int>(s.speed.size());
  const double rho = whiten ? s.lag1 : 0.0, c = std::sqrt(1.0 - rho * rho);
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(m, m);
  // r_0 = w_0, r_k = c w_k + ρ r_{k−1}.
  for (int k = 0; k < m; ++k) {
    if (k == 0)
      A(0, 0) = 1.0;
    else {
      A.row(k) = rho * A.row(k - 1);
      A(k, k) = c;
    }
  }
  for (int k = 0; k < m; ++k) A.row(k) *= s.sigma[k] * kRpm;
  return A;
}

struct BlockData {
  const SpeedBlock* block = nullptr;
  std::string point, instrument;
  int point_index = -1;
  bool holdout = false;
  int offset = 0, size = 0;  // rows in the fit's (or the held-out) residual
};

// One augmented evaluation at the current fit: every block's whitened residual, the
// coordinates' Jacobian and every extra direction.
struct Evaluated {
  bool ok = false;
  std::string error;
  Eigen::VectorXd r;     // fit rows: blocks, then priors
  Eigen::MatrixXd J, Z;  // fit rows × coordinates, × extra directions
  Eigen::VectorXd rh;    // held-out rows
  Eigen::MatrixXd Jh, Zh;
  Eigen::MatrixXd U;      // orthonormal basis of range(J)
  Eigen::MatrixXd Sigma;  // (JᵀJ)⁺ [x]
  int block_rows = 0;
  std::vector<BlockData> blocks;
};

Evaluated EvaluateAt(const FitSpec& S, const FitProblem& P, const State& st,
                     const std::vector<ParameterDirection>& extra, int threads) {
  Evaluated E;
  const FitProblem::Evaluation ev = P.Evaluate(S.start_x, true, extra, true, threads);
  if (!ev.ok) {
    E.error = ev.error;
    return E;
  }
  int fit_rows = 0;
  for (size_t b = 0; b < ev.block.size(); ++b) {
    const SpeedBlock* blk = ev.block[b];
    BlockData d;
    d.block = blk;
    d.point_index = blk->point();
    d.point = S.points[blk->point()].name;
    d.instrument = blk->samples().instrument;
    d.holdout = S.points[blk->point()].holdout;
    d.size = blk->num_residuals();
    d.offset = ev.block_offset[b];
    if (!d.holdout) fit_rows = d.offset + d.size;
    E.blocks.push_back(d);
  }
  // Prior rows from the current fit (they depend on x alone).
  std::vector<int> prior_rows;
  for (size_t k = 0; k < st.fit.rows.size(); ++k)
    if (st.fit.rows[k].is_prior()) prior_rows.push_back(static_cast<int>(k));
  const int n = P.num_coordinates(), ne = static_cast<int>(extra.size()), np = static_cast<int>(prior_rows.size());
  const bool priors_ok = st.fit.jacobian.cols() == n;
  const int npr = priors_ok ? np : 0;
  E.block_rows = fit_rows;
  E.r.resize(fit_rows + npr);
  E.J.resize(fit_rows + npr, n);
  E.Z = Eigen::MatrixXd::Zero(fit_rows + npr, ne);
  E.r.head(fit_rows) = ev.residual.head(fit_rows);
  E.J.topRows(fit_rows) = ev.jacobian.topRows(fit_rows);
  if (ne) E.Z.topRows(fit_rows) = ev.extra.topRows(fit_rows);
  for (int k = 0; k < npr; ++k) {
    E.r[fit_rows + k] = st.fit.residual[prior_rows[k]];
    E.J.row(fit_rows + k) = st.fit.jacobian.row(prior_rows[k]);
  }
  const int nh = static_cast<int>(ev.residual.size()) - fit_rows;
  E.rh = ev.residual.tail(nh);
  E.Jh = ev.jacobian.bottomRows(nh);
  E.Zh = ne ? Eigen::MatrixXd(ev.extra.bottomRows(nh)) : Eigen::MatrixXd(nh, 0);
  for (auto& d : E.blocks)
    if (d.holdout) d.offset -= fit_rows;
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(E.J, Eigen::ComputeThinU | Eigen::ComputeThinV);
  const Eigen::VectorXd& s = svd.singularValues();
  int r = 0;
  while (r < s.size() && s[r] > 1e-9 * s[0]) ++r;
  const Eigen::MatrixXd V = svd.matrixV().leftCols(r);
  E.Sigma = V * s.head(r).cwiseInverse().cwiseAbs2().asDiagonal() * V.transpose();
  // The fitted span: the coordinates' columns and, per fitted block, its mean speed. A block
  // holds the time mean of its own samples, so the residual has lost that direction too:
  // a uniform speed offset, in σ units and whitened (a nuisance of every block).
  int nfb = 0;
  for (const auto& d : E.blocks) nfb += !d.holdout;
  Eigen::MatrixXd Jm = Eigen::MatrixXd::Zero(E.J.rows(), r + nfb);
  Jm.leftCols(r) = svd.matrixU().leftCols(r);
  int col = r;
  for (const auto& d : E.blocks) {
    if (d.holdout) continue;
    const SpeedSamples& smp = d.block->samples();
    Eigen::VectorXd u(d.size);
    for (int k = 0; k < d.size; ++k) u[k] = 1.0 / smp.sigma[k];
    Jm.block(d.offset, col++, d.size, 1) = d.block->Whiten(u);
  }
  E.U = RangeBasis(Normalised(Jm), 1e-6);
  E.ok = true;
  return E;
}

// ---------------------------------------------------------------------------
// Stage 2: the gap map
// ---------------------------------------------------------------------------
GapMap ComputeGap(const FitSpec& S, const Evaluated& E, double alpha) {
  GapMap G;
  const EngineModel& m = S.engine.model;
  std::vector<double> firing;
  for (const Cylinder& c : m.cylinders) firing.push_back(std::fmod(c.phase / kDeg + kCycleDeg, kCycleDeg));
  std::sort(firing.begin(), firing.end());
  for (const BlockData& d : E.blocks) {
    const SpeedSamples& s = d.block->samples();
    const int mb = d.size;
    const Eigen::MatrixXd A = Unwhiten(s, S.whiten);
    Eigen::VectorXd w = d.holdout ? E.rh.segment(d.offset, mb) : E.r.segment(d.offset, mb);
    const Eigen::VectorXd e = A * w;  // rpm
    // Noise covariance of the block's speed residual [rpm²].
    Eigen::MatrixXd C = A * A.transpose();
    GapBlock gb{d.point, d.instrument, d.holdout};
    if (!d.holdout) {
      const Eigen::MatrixXd Ub = E.U.middleRows(d.offset, mb);
      const Eigen::MatrixXd AU = A * Ub;
      C -= AU * AU.transpose();
      gb.chi2 = w.squaredNorm();
      gb.dof = mb - Ub.squaredNorm();
    } else {
      const Eigen::MatrixXd Jb = E.Jh.middleRows(d.offset, mb);
      const Eigen::MatrixXd AJ = A * Jb;
      C += AJ * E.Sigma * AJ.transpose();
      Eigen::MatrixXd Cw = Eigen::MatrixXd::Identity(mb, mb) + Jb * E.Sigma * Jb.transpose();
      gb.chi2 = w.dot(Cw.ldlt().solve(w));
      gb.dof = mb;
    }
    gb.p = ChiSquareSf(gb.chi2, std::max(gb.dof, 1e-9));
    G.blocks.push_back(gb);
    // Orders.
    for (int o2 = 1; o2 <= 24; ++o2) {
      const double order = 0.5 * o2;
      if (2 * order >= 0.5 * mb) break;  // two periods per 720° per order; below Nyquist
      Eigen::MatrixXd F(2, mb);
      for (int k = 0; k < mb; ++k) {
        F(0, k) = 2.0 / mb * std::cos(order * s.angle[k]);
        F(1, k) = 2.0 / mb * std::sin(order * s.angle[k]);
      }
      const Eigen::Vector2d v = F * e;
      const Eigen::Matrix2d Cv = F * C * F.transpose();
      int rank = 0;
      GapCell c;
      c.point = d.point;
      c.instrument = d.instrument;
      c.holdout = d.holdout;
      c.kind = "order";
      c.order = order;
      c.cos_rpm = v[0];
      c.sin_rpm = v[1];
      c.amplitude_rpm = v.norm();
      c.floor_rpm = std::sqrt(std::max(0.0, Cv.trace()));
      c.chi2 = QuadraticPinv(Cv, v, &rank);
      c.dof = rank;
      c.p = rank ? ChiSquareSf(c.chi2, rank) : 1.0;
      G.orders.push_back(c);
    }
    // Crank-angle windows: 60° windows and the firing intervals.
    auto window = [&](const std::string& kind, double lo, double width) {
      std::vector<int> idx;
      for (int k = 0; k < mb; ++k) {
        const double a = std::fmod(s.angle[k] / kDeg - lo + 2 * kCycleDeg, kCycleDeg);
        if (a < width) idx.push_back(k);
      }
      if (idx.empty()) return;
      Eigen::VectorXd ew(idx.size());
      Eigen::MatrixXd Cw(idx.size(), idx.size());
      for (size_t i = 0; i < idx.size(); ++i) {
        ew[i] = e[idx[i]];
        for (size_t j = 0; j < idx.size(); ++j) Cw(i, j) = C(idx[i], idx[j]);
      }
      int rank = 0;
      GapCell c;
      c.point = d.point;
      c.instrument = d.instrument;
      c.holdout = d.holdout;
      c.kind = kind;
      c.order = lo;
      c.amplitude_rpm = std::sqrt(ew.squaredNorm() / idx.size());
      c.floor_rpm = std::sqrt(std::max(0.0, Cw.trace() / idx.size()));
      c.chi2 = QuadraticPinv(Cw, ew, &rank);
      c.dof = rank;
      c.p = rank ? ChiSquareSf(c.chi2, rank) : 1.0;
      G.windows.push_back(c);
    };
    for (int wdw = 0; wdw < 12; ++wdw) window("window_60", 60.0 * wdw, 60.0);
    if (!firing.empty())
      for (double f : firing) window("firing_interval", f, kCycleDeg / firing.size());
  }
  // Holm over the whole map (orders), and separately over the windows.
  for (auto* cells : {&G.orders, &G.windows}) {
    std::vector<double> p;
    for (const auto& c : *cells) p.push_back(c.p);
    const std::vector<double> adj = HolmAdjust(p);
    for (size_t i = 0; i < cells->size(); ++i) (*cells)[i].p_adjusted = adj[i];
  }
  std::vector<const GapCell*> sig;
  for (const auto& c : G.orders)
    if (c.p_adjusted < alpha) sig.push_back(&c);
  G.significant = static_cast<int>(sig.size());
  if (sig.empty()) {
    G.summary = "no order cell is significant at family-wise alpha " + Fmt("%g", alpha) + " (" +
                std::to_string(G.orders.size()) + " cells over " + std::to_string(G.blocks.size()) + " blocks)";
    return G;
  }
  // Group by order, strongest orders first.
  std::map<double, std::vector<const GapCell*>> by;
  for (const GapCell* c : sig) by[c->order].push_back(c);
  std::vector<std::pair<double, double>> rank;  // (best chi2, order)
  for (auto& [o, v] : by) {
    double best = 0;
    for (auto* c : v) best = std::max(best, c->chi2);
    rank.push_back({best, o});
  }
  std::sort(rank.rbegin(), rank.rend());
  std::ostringstream os;
  const size_t shown = std::min<size_t>(4, rank.size());
  for (size_t i = 0; i < shown; ++i) {
    const double o = rank[i].second;
    std::set<std::string> pts, ins;
    for (auto* c : by[o]) {
      pts.insert(c->point + (c->holdout ? " (held out)" : ""));
      ins.insert(c->instrument);
    }
    os << (i ? "; " : "") << "order " << OrderTag(o) << " at ";
    size_t k = 0;
    for (const auto& p : pts) {
      if (k == 4) {
        os << " and " << pts.size() - 4 << " more";
        break;
      }
      os << (k++ ? ", " : "") << p;
    }
    os << " (";
    k = 0;
    for (const auto& x : ins) os << (k++ ? ", " : "") << x;
    os << ")";
  }
  if (rank.size() > shown) os << "; " << rank.size() - shown << " further orders";
  os << "; nothing significant elsewhere (" << sig.size() << " of " << G.orders.size() << " order cells significant)";
  G.summary = os.str();
  return G;
}

// ---------------------------------------------------------------------------
// Stage 3 helpers
// ---------------------------------------------------------------------------
ParameterDirection UnitDirection(const FitSpec& S, int index) {
  const ParameterInfo& info = S.engine.model.registry.info(index);
  const double v = S.engine.params[index];
  return {{{index, info.param == Parametrisation::kLog ? v : info.scale}}};
}

void HoldoutScore(const Evaluated& E, const Eigen::MatrixXd& Zf, const Eigen::MatrixXd& Zh, CandidateResult* c) {
  if (E.rh.size() == 0 || Zh.cols() == 0) return;
  // The effect on the held-out points after the fitted parameters absorb what they can.
  const Eigen::MatrixXd B = E.Sigma * (E.J.transpose() * Zf);
  const Eigen::MatrixXd Zt = Zh - E.Jh * B;
  const Eigen::VectorXd s = Zt.transpose() * E.rh;
  const Eigen::MatrixXd Cov = Zt.transpose() * Zt + (Zt.transpose() * E.Jh) * E.Sigma * (E.Jh.transpose() * Zt);
  int rank = 0;
  c->holdout_score = QuadraticPinv(Cov, s, &rank);
  c->holdout_p = rank ? ChiSquareSf(c->holdout_score, rank) : 1.0;
}

double HoldoutChi2(const FitResult& R) {
  double h = 0;
  for (const auto& b : R.blocks)
    if (b.holdout) h += b.chi2;
  return h;
}

bool HasHoldout(const FitResult& R) {
  for (const auto& b : R.blocks)
    if (b.holdout) return true;
  return false;
}

}  // namespace

HoldoutChange CompareHoldout(const FitSpec& spec, const FitResult& before, const FitResult& after, double alpha) {
  HoldoutChange h;
  h.delta = HoldoutChi2(after) - HoldoutChi2(before);
  double n2 = 0.0;
  for (const BlockReport& a : after.blocks) {
    if (!a.holdout) continue;
    const BlockReport* b = nullptr;
    for (const BlockReport& c : before.blocks)
      if (c.holdout && c.point == a.point && c.instrument == a.instrument) b = &c;
    double rho = 0.0;
    for (const FitPoint& fp : spec.points)
      if (fp.name == a.point)
        for (const SpeedSamples& sg : fp.signals)
          if (sg.instrument == a.instrument) rho = spec.whiten ? sg.lag1 : 0.0;
    const size_t n = a.residual_rpm.size();
    if (!b || b->residual_rpm.size() != n || a.sigma_rpm.size() != n) {
      h.sd = std::numeric_limits<double>::infinity();  // cannot compare: no tolerance
      continue;
    }
    const double c = 1.0 / std::sqrt(1.0 - rho * rho);
    double prev = 0.0;
    for (size_t k = 0; k < n; ++k) {
      const double d = (a.residual_rpm[k] - b->residual_rpm[k]) / a.sigma_rpm[k];
      const double w = k == 0 ? d : c * (d - rho * prev);
      n2 += w * w;
      prev = d;
    }
  }
  if (std::isfinite(h.sd)) h.sd = 2.0 * std::sqrt(n2);
  const double z = std::sqrt(ChiSquareQuantile(1.0 - 2.0 * alpha, 1.0));
  h.worse = !std::isfinite(h.sd) ? h.delta > 0.0 : h.delta > z * h.sd;
  return h;
}

double ScoreStatistic(const Eigen::VectorXd& r, const Eigen::MatrixXd& U, const Eigen::MatrixXd& Z, int* rank) {
  // A direction that keeps less than 1e-4 of its norm outside the fitted span is absorbed.
  const Eigen::MatrixXd Q = RangeBasis(ProjectOut(U, Normalised(Z)), 1e-4);
  if (rank) *rank = static_cast<int>(Q.cols());
  return Q.cols() ? (Q.transpose() * r).squaredNorm() : 0.0;
}

double LargestPrincipalCosine(const Eigen::MatrixXd& U, const Eigen::MatrixXd& A, const Eigen::MatrixXd& B) {
  const Eigen::MatrixXd Qa = RangeBasis(ProjectOut(U, Normalised(A)), 1e-4);
  const Eigen::MatrixXd Qb = RangeBasis(ProjectOut(U, Normalised(B)), 1e-4);
  if (!Qa.cols() || !Qb.cols()) return 0.0;
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(Qa.transpose() * Qb);
  return std::min(1.0, svd.singularValues()[0]);
}

// ---------------------------------------------------------------------------
// Config
// ---------------------------------------------------------------------------
namespace {
const char* kFamilies[] = {"driveline",     "encoder_mount", "damper_law",     "clutch_stage",
                           "sensor_offset", "aux",           "aux_torque",     "cylinder_deviation",
                           "conrod",        "friction",      "turbo_compound", "parameter_error"};

// Entries of the library that a request selects (an entry name, or a class label).
bool Selects(const std::string& req, const Entry& e) {
  return req == e.name || req == e.cls;
}
}  // namespace

DiagnoseSpec LoadDiagnoseSpec(const std::string& path, const std::string& campaign) {
  const json j = ReadJsonFile(path);
  DiagnoseSpec D;
  D.file = path;
  JsonNode root(j, path, "");
  root.ExpectObject({"format", "name", "description", "note", "fit", "candidates", "alpha", "max_effects", "holdout",
                     "refit_classes", "refit_max_iterations", "refit_rank_tolerance"});
  const std::string fmt = root.String("format");
  if (fmt != "flywheel-diagnose/1") root.Fail("format", "\"flywheel-diagnose/1\"", "\"" + fmt + "\"");
  D.name = root.String("name", "diagnosis");
  D.description = root.String("description", "");
  // The fit: a file or an inline object (whose relative paths resolve against this file).
  if (!root.Has("fit")) root.Fail("fit", "a fit config (file name or inline flywheel-fit/1 object)", "missing");
  const json& fj0 = j.at("fit");
  std::string fit_file;
  json fj;
  if (fj0.is_string()) {
    fit_file = ResolvePath(path, fj0.get<std::string>());
    fj = ReadJsonFile(fit_file);
  } else if (fj0.is_object()) {
    fit_file = path;
    fj = fj0;
  } else {
    root.Fail("fit", "a fit config file name or an inline flywheel-fit/1 object", Describe(fj0));
  }
  if (!fj.is_object()) throw InputError(fit_file, "", "a flywheel-fit/1 object", Describe(fj));
  if (!campaign.empty()) {
    json data = {{"campaign", std::filesystem::absolute(campaign).lexically_normal().string()}};
    fj["data"] = data;
  }
  if (!fj.contains("unmodelled_bodies")) fj["unmodelled_bodies"] = "rigid";
  D.fit = ParseFitSpec(fj, fit_file);
  D.fit.progress = false;
  if (root.Has("holdout")) {
    JsonNode h = root.Child("holdout");
    std::set<std::string> names;
    for (size_t i = 0; i < h.ArraySize(); ++i) {
      const json& v = h.At(i).json();
      if (!v.is_string()) h.Fail("[" + std::to_string(i) + "]", "a point name of the fit's data", Describe(v));
      bool found = false;
      for (const auto& p : D.fit.points) found |= p.name == v.get<std::string>();
      if (!found)
        h.Fail("[" + std::to_string(i) + "]", "a point of the fit's data", "\"" + v.get<std::string>() + "\"");
      names.insert(v.get<std::string>());
    }
    for (auto& p : D.fit.points) p.holdout = names.count(p.name) > 0;
    bool any_fit = false;
    for (const auto& p : D.fit.points) any_fit |= !p.holdout;
    if (!any_fit) root.Fail("holdout", "at least one point left to fit", "every point held out");
  }
  D.alpha = root.Number("alpha", 0.01);
  if (!(D.alpha > 0.0 && D.alpha <= 0.5)) root.Fail("alpha", "a probability in (0, 0.5]", Fmt("%g", D.alpha));
  D.max_effects = root.Integer("max_effects", 3);
  if (D.max_effects < 0 || D.max_effects > 10)
    root.Fail("max_effects", "an integer 0 .. 10", std::to_string(D.max_effects));
  D.refit_max_iterations = root.Integer("refit_max_iterations", D.refit_max_iterations);
  if (D.refit_max_iterations < 1 || D.refit_max_iterations > 1000)
    root.Fail("refit_max_iterations", "an integer 1 .. 1000", std::to_string(D.refit_max_iterations));
  D.refit_rank_tolerance =
      root.Has("refit_rank_tolerance") ? root.NonNegative("refit_rank_tolerance", 0.0) : D.refit_rank_tolerance;
  if (D.refit_rank_tolerance >= 0.1)
    root.Fail("refit_rank_tolerance", "a relative cost change in [0, 0.1)", Fmt("%g", D.refit_rank_tolerance));
  D.refit_classes = root.Integer("refit_classes", 3);
  if (D.refit_classes < 1 || D.refit_classes > 11)
    root.Fail("refit_classes", "an integer 1 .. 11", std::to_string(D.refit_classes));
  if (root.Has("candidates")) {
    const json& c = j.at("candidates");
    if (c.is_string()) {
      if (c.get<std::string>() != "all")
        root.Fail("candidates", "\"all\" or a list of entry names", "\"" + c.get<std::string>() + "\"");
    } else if (c.is_array()) {
      JsonNode cn = root.Child("candidates");
      State st;
      const std::vector<Entry> lib = BuildLibrary(D.fit, st);
      for (size_t i = 0; i < cn.ArraySize(); ++i) {
        JsonNode e = cn.At(i);
        std::string nm;
        if (e.json().is_string())
          nm = e.json().get<std::string>();
        else if (e.json().is_object()) {
          e.ExpectObject({"name", "note"});
          nm = e.String("name");
        } else {
          cn.Fail("[" + std::to_string(i) + "]", "an entry name or {\"name\": ...}", Describe(e.json()));
        }
        bool any = false;
        for (const Entry& x : lib) any |= Selects(nm, x);
        if (!any) {
          const std::string fam = nm.substr(0, nm.find('.'));
          bool known = false;
          for (const char* f : kFamilies) known |= fam == f;
          std::string names;
          for (const Entry& x : lib)
            if (x.name.rfind(fam, 0) == 0) names += (names.empty() ? "" : ", ") + x.name;
          if (known)
            cn.Fail("[" + std::to_string(i) + "]",
                    "a candidate that applies to this engine and data" +
                        (names.empty() ? std::string(" (no entry of family ") + fam + " applies)" : " (" + names + ")"),
                    "\"" + nm + "\"");
          cn.Fail("[" + std::to_string(i) + "]", "\"all\", a class label or an entry name of the candidate library",
                  "\"" + nm + "\"");
        }
        D.candidates.push_back(nm);
      }
      if (D.candidates.empty()) root.Fail("candidates", "\"all\" or at least one entry", "an empty list");
    } else {
      root.Fail("candidates", "\"all\" or a list of entry names", Describe(c));
    }
  }
  return D;
}

// ---------------------------------------------------------------------------
// The diagnosis
// ---------------------------------------------------------------------------
namespace {

struct Scored {
  Entry entry;
  CandidateResult res;
  double log_p = 0.0;                   // ln p of the score (ranking where p underflows)
  Eigen::MatrixXd Zf;                   // fit-row columns (score) or the best grid direction (structural)
  std::shared_ptr<FitSpec> refit_spec;  // the refit, kept for the selection
  std::shared_ptr<FitResult> refit;
};

double Chi2Of(const FitResult& R) {
  return 2.0 * R.final_cost;
}

}  // namespace

Diagnosis RunDiagnosis(const DiagnoseSpec& D) {
  Diagnosis out;
  const auto t_all = std::chrono::steady_clock::now();
  auto say = [&](const std::string& s) { ReportProgress(D.on_progress, D.progress, "diagnose", s); };
  double t_base = 0, t_gap = 0, t_score = 0, t_refit = 0;
  // Cycle equivalents per stage (the score stage's problems are fresh: their blocks' totals
  // are the one evaluation's).
  double w_base = 0, w_score = 0, w_refit = 0;
  // The winner's refit is remapped at its estimate, as a fit is (see MakeSpec).
  bool remap_winner = false;
  for (const PressureMapping& pm : D.fit.pressure_mapping)
    remap_winner = remap_winner || (pm.mapped && D.fit.pressure_remaps > 0);
  // Stage 1: the baseline.
  auto t0 = std::chrono::steady_clock::now();
  FitSpec base = D.fit;
  base.progress = false;
  FitResult R = RunFit(base);
  if (!R.ran) {
    out.message = "the baseline fit could not run: " + R.message;
    return out;
  }
  // Everything after the baseline stands on the pressure mapping of the current fit (a
  // candidate's evaluation at its null must reproduce the current fit's residual): the
  // baseline's, then each added effect's refit's (see MakeSpec).
  base = WithFitPressure(base, R);
  base.pressure_remaps = 0;
  out.fit_wall_seconds = R.wall_seconds;
  out.fit_cycle_equivalents = R.cycle_equivalents;
  w_base = R.cycle_equivalents;
  if (!R.converged) {
    say("baseline did not converge after " + std::to_string(R.iterations) + " iterations (" + R.termination +
        "); continuing from where it stopped");
    FitSpec more = base;
    more.start_x = R.x;
    more.max_iterations = 2 * base.max_iterations;
    FitResult R2 = RunFit(more);
    w_base += R2.cycle_equivalents;
    if (R2.ran && R2.final_cost <= R.final_cost) R = R2;
    if (!R.converged)
      out.warnings.push_back("the baseline fit has not converged (" + R.termination +
                             "): scores are taken at a point that is not the optimum and may be biased");
  }
  t_base = Seconds(t0);
  say("baseline: chi2/dof " + Fmt("%.3f", R.dof > 0 ? 2 * R.final_cost / R.dof : 0.0) + ", " +
      std::to_string(R.iterations) + " iterations, " + Fmt("%.1f s", R.wall_seconds));
  if (R.jacobian.size() == 0) {
    out.message = "the baseline's Jacobian at the solution could not be evaluated";
    return out;
  }
  State st;
  AbsorbFit(base, R, &st);
  st.free = base.params;
  out.initial_chi2 = Chi2Of(R);
  std::map<std::string, double> base_sig;  // significant baseline cells: key → χ²
  // A pair look-ahead that took its first effect: the partner's joint refit, to start the
  // partner's refit from at the next step (same free set, so the same coordinates).
  struct PairStart {
    std::string partner;
    std::vector<std::string> names;
    std::vector<double> x;
  } pair_start;
  for (int step = 0;; ++step) {
    DiagnosisStep S;
    S.step = step;
    S.converged = st.fit.converged;
    S.chi2 = Chi2Of(st.fit);
    S.dof = st.fit.dof;
    S.holdout_chi2 = HoldoutChi2(st.fit);
    // The candidate library for the current model, and one augmented evaluation.
    t0 = std::chrono::steady_clock::now();
    std::unique_ptr<FitSpec> cur = MakeSpec(D, st, json::object(), {}, {}, {});
    std::vector<Entry> lib = BuildLibrary(*cur, st);
    if (!D.candidates.empty()) {
      std::vector<Entry> keep;
      for (const Entry& e : lib)
        for (const auto& req : D.candidates)
          if (Selects(req, e)) {
            keep.push_back(e);
            break;
          }
      lib = keep;
    }
    // One augmented evaluation: the current model with the given score entries added at
    // their nulls, one extra direction per registry parameter they use (shared by the
    // entries that use it). cols[c] are entry c's columns of E.Z.
    struct Augmented {
      std::unique_ptr<FitSpec> spec;
      std::unique_ptr<FitProblem> problem;  // E's blocks point into it
      Evaluated E;
      std::vector<std::vector<int>> cols;
      std::string error;
    };
    auto augment = [&](const std::vector<size_t>& members) {
      Augmented A;
      A.cols.resize(lib.size());
      json ov = json::object();
      std::map<std::string, double> vals;
      for (size_t c : members) {
        ov = MergeOverlay(ov, lib[c].overlay);
        for (const auto& [n, v] : lib[c].values) vals[n] = v;
      }
      try {
        A.spec = MakeSpec(D, st, ov, vals, {}, {});
      } catch (const std::exception& e) {
        A.error = std::string("the candidate could not be added to the model: ") + e.what();
        return A;
      }
      std::vector<ParameterDirection> extra;
      std::map<int, int> column_of;
      for (size_t c : members)
        for (const std::string& n : lib[c].params) {
          const int idx = A.spec->engine.model.registry.Index(n);
          auto it = column_of.find(idx);
          if (it == column_of.end()) {
            it = column_of.emplace(idx, static_cast<int>(extra.size())).first;
            extra.push_back(UnitDirection(*A.spec, idx));
          }
          A.cols[c].push_back(it->second);
        }
      A.problem = std::make_unique<FitProblem>(*A.spec);
      A.E = EvaluateAt(*A.spec, *A.problem, st, extra, D.fit.threads);
      for (const auto& bd : A.E.blocks) w_score += bd.block->total_cycle_equivalents();
      if (!A.E.ok) A.error = A.E.error;
      return A;
    };
    std::vector<size_t> score_entries;
    for (size_t c = 0; c < lib.size(); ++c)
      if (lib[c].method == "score") score_entries.push_back(c);
    Augmented all = augment(score_entries);
    if (!all.E.ok) {
      // Some candidate, added at its null, makes the current model fail to evaluate (or
      // evaluate differently). Evaluate the current model with the candidates that need no
      // new terms, then the others family by family, and one by one within a family that
      // fails; a candidate that cannot be evaluated is reported as such and not scored.
      say("step " + std::to_string(step) + ": the joint augmented evaluation failed (" + all.error +
          "); evaluating the candidates family by family");
      std::vector<size_t> plain;
      std::map<std::string, std::vector<size_t>> families;
      for (size_t c : score_entries) {
        if (lib[c].overlay.empty())
          plain.push_back(c);
        else
          families[lib[c].cls].push_back(c);
      }
      Augmented base_eval = augment(plain);
      if (!base_eval.E.ok) {
        out.message =
            "the augmented sensitivity evaluation failed at step " + std::to_string(step) + ": " + base_eval.error;
        return out;
      }
      const Eigen::VectorXd r0 = base_eval.E.r;
      const double r0n = r0.head(base_eval.E.block_rows).norm();
      auto append = [&](Augmented& g, const std::vector<size_t>& members) {
        Evaluated& B = base_eval.E;
        const double dr = (g.E.r.head(B.block_rows) - r0.head(B.block_rows)).norm();
        if (dr > 1e-3 * r0n + 1e-6)
          out.warnings.push_back("step " + std::to_string(step) + ": with " + lib[members[0]].cls +
                                 " candidates added at their null the residual moves by " + Fmt("%.3g", dr) + " (of " +
                                 Fmt("%.3g", r0n) + "): the null is not the current model");
        const int off = static_cast<int>(B.Z.cols()), ne = static_cast<int>(g.E.Z.cols());
        Eigen::MatrixXd Z(B.Z.rows(), off + ne), Zh(B.Zh.rows(), off + ne);
        Z << B.Z, g.E.Z;
        Zh << B.Zh, g.E.Zh;
        B.Z = Z;
        B.Zh = Zh;
        for (size_t c : members)
          for (int k : g.cols[c]) base_eval.cols[c].push_back(off + k);
      };
      for (auto& [cls, members] : families) {
        Augmented g = augment(members);
        if (g.E.ok) {
          append(g, members);
          continue;
        }
        for (size_t c : members) {
          Augmented one = augment({c});
          if (one.E.ok) {
            append(one, {c});
          } else {
            lib[c].method = "not_evaluated";
            lib[c].error = one.error;
            out.warnings.push_back("step " + std::to_string(step) + ": candidate " + lib[c].name +
                                   " could not be evaluated at its null and is not scored: " + one.error);
          }
        }
      }
      all = std::move(base_eval);
    }
    std::unique_ptr<FitSpec> aug = std::move(all.spec);
    const std::unique_ptr<FitProblem> aug_problem = std::move(all.problem);
    const Evaluated E = std::move(all.E);
    const std::vector<std::vector<int>> cols = std::move(all.cols);
    const double t_eval = Seconds(t0);
    auto tg = std::chrono::steady_clock::now();
    S.gap = ComputeGap(*aug, E, D.alpha);
    t_gap += Seconds(tg);
    say("step " + std::to_string(step) + ": gap map: " + S.gap.summary);
    if (step == 0) {
      for (const auto& c : S.gap.orders)
        if (c.p_adjusted < D.alpha) base_sig[c.point + "/" + c.instrument + "/" + OrderTag(c.order)] = c.chi2;
    }
    // Scores.
    auto ts = std::chrono::steady_clock::now();
    std::vector<Scored> sc;
    for (size_t c = 0; c < lib.size(); ++c) {
      Scored x;
      x.entry = lib[c];
      CandidateResult& cr = x.res;
      cr.name = lib[c].name;
      cr.cls = lib[c].cls;
      cr.applies = lib[c].applies;
      cr.method = lib[c].method;
      cr.params = lib[c].params;
      if (lib[c].method == "not_evaluated") {
        cr.refit_message = lib[c].error;
      } else if (lib[c].method == "score") {
        Eigen::MatrixXd Zf(E.Z.rows(), cols[c].size()), Zh(E.Zh.rows(), cols[c].size());
        for (size_t k = 0; k < cols[c].size(); ++k) {
          Zf.col(k) = E.Z.col(cols[c][k]);
          Zh.col(k) = E.Zh.col(cols[c][k]);
        }
        int rank = 0;
        cr.score = ScoreStatistic(E.r, E.U, Zf, &rank);
        cr.dof = rank;
        cr.p = rank ? ChiSquareSf(cr.score, rank) : 1.0;
        x.log_p = rank ? ChiSquareLogSf(cr.score, rank) : 0.0;
        HoldoutScore(E, Zf, Zh, &cr);
        x.Zf = Zf;
      } else {
        // Sup-score over the grid of effect shapes (finite effects of a small strength).
        double best = -1;
        for (const GridPoint& g : lib[c].grid) {
          std::map<std::string, double> vals = g.values;
          std::unique_ptr<FitSpec> gs;
          FitProblem::Evaluation ge;
          try {
            gs = MakeSpec(D, st, lib[c].overlay, vals, {}, lib[c].bodies);
            const FitProblem GP(*gs);
            ge = GP.Evaluate(gs->start_x, false, {}, true, D.fit.threads);
            for (const SpeedBlock* b : ge.block) w_score += b->total_cycle_equivalents();
          } catch (const std::exception& e) {
            ge.ok = false;
            ge.error = e.what();
          }
          if (!ge.ok) {
            cr.refit_message += "grid " + g.label + " failed: " + ge.error + "; ";
            continue;
          }
          Eigen::VectorXd d = Eigen::VectorXd::Zero(E.r.size());
          d.head(E.block_rows) = E.r.head(E.block_rows) - ge.residual.head(E.block_rows);
          const Eigen::VectorXd dt = ProjectOut(E.U, d);
          const double nn = dt.squaredNorm();
          const double stat = nn > 0 ? std::pow(E.r.dot(dt), 2) / nn : 0.0;
          if (stat > best) {
            best = stat;
            cr.grid_best = g.label;
            x.Zf = d;
            x.entry.values = g.values;
            const int nh = static_cast<int>(E.rh.size());
            if (nh) {
              Eigen::MatrixXd Zh = ge.residual.tail(nh);
              Zh = E.rh - Zh;
              HoldoutScore(E, x.Zf, Zh, &cr);
            }
          }
        }
        const int G = static_cast<int>(lib[c].grid.size());
        cr.score = std::max(0.0, best);
        cr.dof = best >= 0 ? 1 : 0;
        cr.p = best >= 0 ? std::min(1.0, G * ChiSquareSf(cr.score, 1)) : 1.0;
        x.log_p = best >= 0 ? std::min(0.0, std::log(static_cast<double>(G)) + ChiSquareLogSf(cr.score, 1)) : 0.0;
      }
      sc.push_back(std::move(x));
    }
    {
      std::vector<double> p;
      for (const auto& x : sc) p.push_back(x.res.p);
      const std::vector<double> adj = HolmAdjust(p);
      for (size_t i = 0; i < sc.size(); ++i) sc[i].res.p_adjusted = adj[i];
    }
    // Ranked by p, in log space: on a large gap every p underflows to 0, and a tie broken
    // by score per dof would rank a six-parameter candidate behind one-parameter ones that
    // explain less than a third of what it does.
    std::stable_sort(sc.begin(), sc.end(), [](const Scored& a, const Scored& b) {
      if (a.res.p != b.res.p) return a.res.p < b.res.p;
      return a.log_p < b.log_p;
    });
    t_score += Seconds(ts) + t_eval;
    int n_sig = 0;
    for (const auto& x : sc) n_sig += x.res.p_adjusted < D.alpha;
    say("step " + std::to_string(step) + ": " + std::to_string(sc.size()) + " candidates scored, " +
        std::to_string(n_sig) + " significant" +
        (sc.empty() ? ""
                    : "; best " + sc[0].res.name + " (" + sc[0].res.cls + ", p_adj " +
                          Fmt("%.2g", sc[0].res.p_adjusted) + ")"));
    if (step == 0) out.significant_gap = S.gap.significant > 0 || n_sig > 0;
    // Classes that cannot be told apart: principal angles between the top candidates.
    {
      std::vector<const Scored*> top;
      for (const auto& x : sc)
        if (top.size() < 8 && x.res.dof > 0 && x.Zf.cols() > 0) top.push_back(&x);
      for (size_t a = 0; a < top.size(); ++a)
        for (size_t b = a + 1; b < top.size(); ++b) {
          if (top[a]->res.cls == top[b]->res.cls) continue;
          const double cs = LargestPrincipalCosine(E.U, top[a]->Zf, top[b]->Zf);
          if (cs <= 0.95) continue;
          Indistinguishable ind;
          ind.a = top[a]->res.name;
          ind.b = top[b]->res.name;
          ind.cosine = cs;
          ind.reason =
              "their sensitivity subspaces, with the fitted parameters projected out, nearly coincide on "
              "this data (largest principal cosine " +
              Fmt("%.3f", cs) + ")";
          // Which existing point, alone, separates them best (the same machinery restricted
          // to that point's rows)?
          double best = 1.0;
          std::string where;
          const Eigen::MatrixXd Pa = ProjectOut(E.U, top[a]->Zf), Pb = ProjectOut(E.U, top[b]->Zf);
          std::set<int> pts;
          for (const auto& bd : E.blocks)
            if (!bd.holdout) pts.insert(bd.point_index);
          for (int pi : pts) {
            std::vector<int> rows;
            for (const auto& bd : E.blocks)
              if (!bd.holdout && bd.point_index == pi)
                for (int k = 0; k < bd.size; ++k) rows.push_back(bd.offset + k);
            Eigen::MatrixXd A(rows.size(), Pa.cols()), B(rows.size(), Pb.cols());
            for (size_t k = 0; k < rows.size(); ++k) {
              A.row(k) = Pa.row(rows[k]);
              B.row(k) = Pb.row(rows[k]);
            }
            const double c1 = LargestPrincipalCosine(Eigen::MatrixXd(rows.size(), 0), A, B);
            if (c1 < best) {
              best = c1;
              where = aug->points[pi].name;
            }
          }
          if (best < 0.9)
            ind.proposal = "the fitted point " + where + " alone separates them (cosine " + Fmt("%.2f", best) +
                           "): weight or repeat measurements at its operating conditions";
          else
            ind.proposal = "no measured point separates them (best single point " + where + ", cosine " +
                           Fmt("%.2f", best) +
                           "); measure at another load at the same speeds (a pressure-borne "
                           "effect scales with load, a mechanical one does not) or measure a second cylinder's pressure"
                           " — not checked: no such point in the data";
          S.indistinguishable.push_back(ind);
        }
    }
    if (step >= D.max_effects) {
      S.stop_reason = step == 0 ? "max_effects is 0: no candidates added" : "max_effects reached";
      for (auto& x : sc) S.candidates.push_back(x.res);
      out.steps.push_back(std::move(S));
      break;
    }
    // Refits of the best candidate of each of the top classes (plus every significant
    // structural candidate's best, which a score cannot size).
    auto tr = std::chrono::steady_clock::now();
    std::vector<size_t> pick;
    std::set<std::string> classes;
    // Nothing to explain (no significant cell and no significant score): no refits.
    const bool anything = S.gap.significant > 0 || n_sig > 0;
    for (size_t i = 0; anything && i < sc.size(); ++i) {
      if (sc[i].res.method == "not_evaluated" || classes.count(sc[i].res.cls)) continue;
      if (static_cast<int>(classes.size()) >= D.refit_classes) break;
      classes.insert(sc[i].res.cls);
      pick.push_back(i);
    }
    const bool have_holdout = HasHoldout(st.fit);
    const int m_rows = static_cast<int>(E.r.size());
    // LR, its p-values, ΔAIC and ΔBIC of a refit whose χ² is in cr->refit_chi2.
    auto set_lr = [&](const Entry& e, CandidateResult* cr) {
      const int k = static_cast<int>(e.params.size());
      cr->lr = std::max(0.0, S.chi2 - cr->refit_chi2);
      const double g = e.method == "sup_score_grid" ? static_cast<double>(e.grid.size()) : 1.0;
      cr->lr_p = std::min(1.0, g * ChiSquareSf(cr->lr, k));
      cr->lr_p_adjusted = std::min(1.0, cr->lr_p * static_cast<double>(sc.size()));
      cr->delta_aic = -cr->lr + 2.0 * k;
      cr->delta_bic = -cr->lr + k * std::log(static_cast<double>(m_rows));
    };
    // The current state with a refitted candidate's effect in it, at its refit's estimate.
    auto with_effect = [&](const Scored& x) {
      State t = st;
      t.overlay = MergeOverlay(st.overlay, x.entry.overlay);
      for (const auto& [n, v] : x.entry.values) t.values[n] = v;
      for (const auto& [i2, b2] : x.entry.bodies) t.bodies[i2] = b2;
      AbsorbFit(*x.refit_spec, *x.refit, &t);
      return t;
    };
    const PairStart prev_pair = pair_start;  // the previous step's, used once
    pair_start = PairStart{};
    for (size_t i : pick) {
      Scored& x = sc[i];
      CandidateResult& cr = x.res;
      const Entry& e = x.entry;
      std::map<std::string, double> start = e.values;
      if (e.cls == "driveline") {
        // Start from the best shape with a realistic downstream inertia (equal to the
        // engine's mean inertia), the frequency kept.
        const double jd0 = start["mass.diag_downstream.inertia"], k0 = start["element.diag_coupling.stiffness"];
        double Je = 0;
        for (double v : MeanInertias(cur->engine.model, cur->engine.params)) Je += v;
        const double w2 = k0 / (jd0 * Je / (jd0 + Je));
        const double jd = Je, jr = jd * Je / (jd + Je), k = w2 * jr;
        start = {{"mass.diag_downstream.inertia", jd},
                 {"element.diag_coupling.stiffness", k},
                 {"element.diag_coupling.damping", 2 * 0.05 * std::sqrt(k * jr)}};
      }
      std::shared_ptr<FitSpec> rs;
      try {
        rs = MakeSpec(D, st, e.overlay, start, e.params, e.bodies);
      } catch (const std::exception& ex) {
        cr.refitted = true;
        cr.refit_message = ex.what();
        continue;
      }
      say("step " + std::to_string(step) + ": refit with " + cr.name + " (" + cr.cls + ")");
      rs->max_iterations = D.refit_max_iterations;
      rs->function_tolerance = std::max(rs->function_tolerance, D.refit_rank_tolerance);
      if (!prev_pair.partner.empty() && prev_pair.partner == cr.name) {
        std::vector<std::string> names;
        for (const FreeParameter& f : rs->params) names.push_back(f.name + (f.per_point ? "@" : ""));
        if (names == prev_pair.names && MakeLayout(*rs).num_coordinates() == static_cast<int>(prev_pair.x.size())) {
          rs->start_x = prev_pair.x;
          say("step " + std::to_string(step) + ": " + cr.name + "'s refit starts from the previous step's joint refit");
        }
      }
      const FitResult rr = RunFit(*rs);
      w_refit += rr.cycle_equivalents;
      cr.refitted = true;
      cr.refit_ok = rr.ran;
      cr.refit_message = rr.message;
      cr.refit_iterations = rr.iterations;
      cr.refit_cycle_equivalents = rr.cycle_equivalents;
      cr.refit_initial_chi2 = 2.0 * rr.initial_cost;
      cr.refit_converged = rr.converged;
      if (!rr.ran) continue;
      cr.refit_chi2 = Chi2Of(rr);
      set_lr(e, &cr);
      cr.holdout_chi2_before = S.holdout_chi2;
      cr.holdout_chi2_after = HoldoutChi2(rr);
      if (have_holdout) {
        const HoldoutChange hc = CompareHoldout(*rs, st.fit, rr, D.alpha);
        cr.holdout_change_sd = hc.sd;
        cr.holdout_worse = hc.worse;
      }
      for (const auto& est : rr.estimates)
        for (const auto& pn : e.params)
          if (est.name == pn) cr.estimates.push_back(est);
      x.entry.values = start;
      x.refit_spec = rs;
      x.refit = std::make_shared<FitResult>(rr);
      say("step " + std::to_string(step) + ": refit with " + cr.name + ": chi2 " + Fmt("%.1f", S.chi2) + " -> " +
          Fmt("%.1f", cr.refit_chi2) + " (LR " + Fmt("%.1f", cr.lr) + ", " + std::to_string(rr.iterations) +
          " iterations" + (rr.converged ? "" : ", not converged") + ")");
    }
    t_refit += Seconds(tr);
    // The winner: the refit with the largest BIC gain among the significant ones whose
    // held-out points do not get worse.
    int win = -1;
    for (size_t i : pick) {
      const CandidateResult& cr = sc[i].res;
      if (!cr.refit_ok || !(cr.lr_p_adjusted < D.alpha)) continue;
      if (have_holdout && cr.holdout_worse) continue;
      if (win < 0 || cr.delta_bic < sc[win].res.delta_bic) win = static_cast<int>(i);
    }
    // Effects that only show together: when the best significant refit fails the held-out
    // rule alone, the held-out points are judged with the next significant refit's effect
    // added on top of it (one joint refit per partner, best partner first). If the pair
    // does not make them worse, the best one is taken at this step (its partner comes up
    // at the next step on its own merits). With one effect of a pair missing, the other's
    // parameters absorb part of it at the fitted points, and the held-out points see that.
    int best_rejected = -1;
    for (size_t i : pick) {
      const CandidateResult& cr = sc[i].res;
      if (!cr.refit_ok || !(cr.lr_p_adjusted < D.alpha) || !cr.holdout_worse) continue;
      if (best_rejected < 0 || cr.delta_bic < sc[best_rejected].res.delta_bic) best_rejected = static_cast<int>(i);
    }
    if (have_holdout && best_rejected >= 0 && (win < 0 || sc[best_rejected].res.delta_bic < sc[win].res.delta_bic) &&
        step + 2 <= D.max_effects) {
      Scored& a = sc[best_rejected];
      std::vector<size_t> partners;
      for (size_t i : pick)
        if (static_cast<int>(i) != best_rejected && sc[i].res.refit_ok && sc[i].res.lr_p_adjusted < D.alpha &&
            sc[i].res.cls != a.res.cls)
          partners.push_back(i);
      std::stable_sort(partners.begin(), partners.end(),
                       [&](size_t x, size_t y) { return sc[x].res.delta_bic < sc[y].res.delta_bic; });
      if (partners.size() > 2) partners.resize(2);
      for (size_t j : partners) {
        const Scored& b = sc[j];
        const State with_a = with_effect(a);
        std::shared_ptr<FitSpec> ps;
        try {
          ps = MakeSpec(D, with_a, b.entry.overlay, b.entry.values, b.entry.params, b.entry.bodies);
        } catch (const std::exception&) {
          continue;
        }
        say("step " + std::to_string(step) + ": " + a.res.name + " makes the held-out points worse alone; refit with " +
            b.res.name + " added to it");
        ps->max_iterations = D.refit_max_iterations;
        ps->function_tolerance = std::max(ps->function_tolerance, D.refit_rank_tolerance);
        auto tp = std::chrono::steady_clock::now();
        const FitResult pr = RunFit(*ps);
        t_refit += Seconds(tp);
        w_refit += pr.cycle_equivalents;
        if (!pr.ran) continue;
        const HoldoutChange hc = CompareHoldout(*ps, st.fit, pr, D.alpha);
        a.res.pair_partner = b.res.name;
        a.res.pair_chi2 = Chi2Of(pr);
        a.res.pair_holdout_chi2 = HoldoutChi2(pr);
        a.res.pair_holdout_worse = hc.worse;
        say("step " + std::to_string(step) + ": with " + b.res.name + " as well: chi2 " + Fmt("%.1f", Chi2Of(pr)) +
            ", held-out chi2 " + Fmt("%.1f", S.holdout_chi2) + " -> " + Fmt("%.1f", HoldoutChi2(pr)) +
            (hc.worse ? " (worse)" : " (not worse)"));
        if (!hc.worse) {
          win = best_rejected;
          pair_start.partner = b.res.name;
          pair_start.names.clear();
          for (const FreeParameter& f : ps->params) pair_start.names.push_back(f.name + (f.per_point ? "@" : ""));
          pair_start.x = pr.x;
          break;
        }
      }
    }
    // The winner's ranking refit stopped at the looser ranking tolerance: continue it at the
    // fit's own before it becomes the current model (its reported LR is the continued one).
    if (win >= 0 && sc[win].refit_spec &&
        (sc[win].refit_spec->function_tolerance > cur->function_tolerance || remap_winner)) {
      Scored& w = sc[win];
      FitSpec more = WithFitPressure(*w.refit_spec, *w.refit);
      more.function_tolerance = cur->function_tolerance;
      more.pressure_remaps = D.fit.pressure_remaps;
      more.start_x = w.refit->x;
      say("step " + std::to_string(step) + ": continuing " + w.res.name + "'s refit to function_tolerance " +
          Fmt("%g", more.function_tolerance) + (remap_winner ? ", the pressure remapped at its estimate" : ""));
      auto tc = std::chrono::steady_clock::now();
      const FitResult rc = RunFit(more);
      t_refit += Seconds(tc);
      w_refit += rc.cycle_equivalents;
      // (A remapped fit's cost is of slightly different data: it is kept as a fit's would be.)
      if (rc.ran && (rc.final_cost <= w.refit->final_cost || rc.pressure_remaps > 0)) {
        CandidateResult& cr = w.res;
        cr.refit_iterations += rc.iterations;
        cr.refit_cycle_equivalents += rc.cycle_equivalents;
        cr.refit_converged = rc.converged;
        cr.refit_chi2 = Chi2Of(rc);
        set_lr(w.entry, &cr);
        cr.holdout_chi2_after = HoldoutChi2(rc);
        cr.estimates.clear();
        for (const auto& est : rc.estimates)
          for (const auto& pn : w.entry.params)
            if (est.name == pn) cr.estimates.push_back(est);
        w.refit_spec = std::make_shared<FitSpec>(more);
        w.refit = std::make_shared<FitResult>(rc);
      }
    }
    // Report order: refitted by their refit ranking (BIC), then the rest by p.
    std::vector<size_t> order;
    for (size_t i : pick) order.push_back(i);
    std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) {
      const auto& A = sc[a].res;
      const auto& B = sc[b].res;
      if (A.refit_ok != B.refit_ok) return A.refit_ok;
      return A.delta_bic < B.delta_bic;
    });
    for (size_t i : order) S.candidates.push_back(sc[i].res);
    for (size_t i = 0; i < sc.size(); ++i)
      if (std::find(pick.begin(), pick.end(), i) == pick.end()) S.candidates.push_back(sc[i].res);
    if (win < 0) {
      bool any_sig = false;
      for (size_t i : pick) any_sig |= sc[i].res.refit_ok && sc[i].res.lr_p_adjusted < D.alpha;
      S.stop_reason = !anything ? "no significant gap cell and no significant candidate score"
                      : any_sig ? "the significant refits make the held-out points worse"
                                : "no refitted candidate is significant at family-wise alpha " + Fmt("%g", D.alpha);
      out.steps.push_back(std::move(S));
      break;
    }
    // Add the winner and refit (the refit is the new current model).
    const Scored& w = sc[win];
    S.winner = w.res.name;
    say("step " + std::to_string(step) + ": adding " + w.res.name + " (" + w.res.cls + ")");
    out.selected.push_back({w.res.name, w.res.cls});
    // The winner's refit is the new current model.
    {
      State tmp = with_effect(w);
      tmp.added.insert(w.res.name);
      if (w.res.cls == "driveline") tmp.added.insert("driveline");
      st = tmp;
    }
    out.steps.push_back(std::move(S));
  }
  // Shrinkage of the baseline's significant cells.
  const DiagnosisStep& last = out.steps.back();
  double before = 0, after = 0;
  for (const auto& c : last.gap.orders) {
    auto it = base_sig.find(c.point + "/" + c.instrument + "/" + OrderTag(c.order));
    if (it != base_sig.end()) {
      before += it->second;
      after += c.chi2;
    }
  }
  out.fraction_explained = before > 0 ? 1.0 - after / before : 0.0;
  out.final_chi2 = last.chi2;
  out.final_dof = last.dof;
  out.timings["baseline_s"] = t_base;
  out.timings["gap_s"] = t_gap;
  out.timings["score_s"] = t_score;
  out.timings["refit_s"] = t_refit;
  out.timings["total_s"] = Seconds(t_all);
  out.work["baseline"] = w_base;
  out.work["score"] = w_score;
  out.work["refit"] = w_refit;
  out.work["total"] = w_base + w_score + w_refit;
  out.ok = true;
  return out;
}

// ---------------------------------------------------------------------------
// Outputs
// ---------------------------------------------------------------------------
namespace {
json CellJson(const GapCell& c) {
  return {{"point", c.point},
          {"instrument", c.instrument},
          {"holdout", c.holdout},
          {"kind", c.kind},
          {c.kind == "order" ? "order" : "start_deg", c.order},
          {"cos_rpm", c.cos_rpm},
          {"sin_rpm", c.sin_rpm},
          {"amplitude_rpm", c.amplitude_rpm},
          {"floor_rpm", c.floor_rpm},
          {"chi2", c.chi2},
          {"dof", c.dof},
          {"p", c.p},
          {"p_adjusted", c.p_adjusted}};
}
json CandJson(const CandidateResult& c) {
  json j = {{"name", c.name},
            {"class", c.cls},
            {"applies", c.applies},
            {"method", c.method},
            {"parameters", c.params},
            {"dof", c.dof},
            {"score", c.score},
            {"p", c.p},
            {"p_adjusted", c.p_adjusted},
            {"holdout_score", c.holdout_score},
            {"holdout_p", c.holdout_p}};
  if (!c.grid_best.empty()) j["grid_best"] = c.grid_best;
  if (c.refitted) {
    json r = {{"ok", c.refit_ok},
              {"chi2", c.refit_chi2},
              {"lr", c.lr},
              {"lr_p", c.lr_p},
              {"lr_p_adjusted", c.lr_p_adjusted},
              {"delta_aic", c.delta_aic},
              {"delta_bic", c.delta_bic},
              {"holdout_chi2_before", c.holdout_chi2_before},
              {"holdout_chi2_after", c.holdout_chi2_after},
              {"holdout_change_noise_sd", c.holdout_change_sd},
              {"holdout_worse", c.holdout_worse},
              {"iterations", c.refit_iterations},
              {"cycle_equivalents", c.refit_cycle_equivalents},
              {"initial_chi2", c.refit_initial_chi2},
              {"converged", c.refit_converged},
              {"message", c.refit_message}};
    if (!c.pair_partner.empty())
      r["pair"] = {{"partner", c.pair_partner},
                   {"chi2", c.pair_chi2},
                   {"holdout_chi2", c.pair_holdout_chi2},
                   {"holdout_worse", c.pair_holdout_worse},
                   {"note",
                    "this candidate made the held-out points worse alone; refitted with the partner's effect added "
                    "as well, the held-out points are judged with both"}};
    json est = json::array();
    for (const auto& e : c.estimates)
      est.push_back({{"name", e.name},
                     {"unit", e.unit},
                     {"value", e.value},
                     {"ci_low", e.ci_low},
                     {"ci_high", e.ci_high},
                     {"sd", e.sd_value}});
    r["estimates"] = est;
    j["refit"] = r;
  } else {
    j["refit"] = nullptr;
  }
  return j;
}
}  // namespace

json DiagnosisJson(const DiagnoseSpec& spec, const Diagnosis& d) {
  json j;
  j["format"] = "flywheel-diagnosis/1";
  j["name"] = spec.name;
  j["config"] = spec.file;
  j["fit_config"] = spec.fit.file;
  j["campaign"] = spec.fit.campaign;
  j["ok"] = d.ok;
  j["message"] = d.message;
  j["warnings"] = d.warnings;
  j["alpha"] = spec.alpha;
  j["max_effects"] = spec.max_effects;
  if (!d.steps.empty()) {
    const DiagnosisStep& b = d.steps.front();
    j["baseline"] = {{"converged", b.converged},
                     {"chi2", b.chi2},
                     {"dof", b.dof},
                     {"chi2_per_dof", b.dof > 0 ? b.chi2 / b.dof : 0.0},
                     {"holdout_chi2", b.holdout_chi2},
                     {"wall_seconds", d.fit_wall_seconds}};
    json cells = json::array(), windows = json::array(), blocks = json::array();
    for (const auto& c : b.gap.orders) cells.push_back(CellJson(c));
    for (const auto& c : b.gap.windows) windows.push_back(CellJson(c));
    for (const auto& g : b.gap.blocks)
      blocks.push_back({{"point", g.point},
                        {"instrument", g.instrument},
                        {"holdout", g.holdout},
                        {"chi2", g.chi2},
                        {"dof", g.dof},
                        {"chi2_per_dof", g.dof > 0 ? g.chi2 / g.dof : 0.0},
                        {"p", g.p}});
    j["gap"] = {{"summary", b.gap.summary},
                {"significant_cells", b.gap.significant},
                {"cells", cells},
                {"windows", windows},
                {"points", blocks}};
    json cands = json::array();
    for (const auto& c : b.candidates) cands.push_back(CandJson(c));
    j["candidates"] = cands;
  }
  json steps = json::array();
  for (size_t k = 0; k < d.steps.size(); ++k) {
    const DiagnosisStep& s = d.steps[k];
    json st = {{"step", s.step},
               {"chi2", s.chi2},
               {"dof", s.dof},
               {"holdout_chi2", s.holdout_chi2},
               {"converged", s.converged},
               {"gap_summary", s.gap.summary},
               {"significant_cells", s.gap.significant},
               {"winner", s.winner},
               {"stop_reason", s.stop_reason}};
    json cands = json::array();
    for (const auto& c : s.candidates)
      if (c.refitted || c.p_adjusted < spec.alpha) cands.push_back(CandJson(c));
    st["candidates"] = cands;
    json ind = json::array();
    for (const auto& i : s.indistinguishable)
      ind.push_back({{"a", i.a}, {"b", i.b}, {"cosine", i.cosine}, {"reason", i.reason}, {"proposal", i.proposal}});
    st["indistinguishable"] = ind;
    json cells = json::array();
    for (const auto& c : s.gap.orders) cells.push_back(CellJson(c));
    st["cells"] = cells;
    if (k + 1 < d.steps.size()) {
      const DiagnosisStep& n = d.steps[k + 1];
      st["effect"] = s.winner;
      for (const auto& c : s.candidates)
        if (c.name == s.winner) st["class"] = c.cls;
      st["chi2_before"] = s.chi2;
      st["chi2_after"] = n.chi2;
      st["ratio"] = s.chi2 > 0 ? n.chi2 / s.chi2 : 0.0;
      st["holdout_chi2_before"] = s.holdout_chi2;
      st["holdout_chi2_after"] = n.holdout_chi2;
      for (const auto& c : s.candidates)
        if (c.name == s.winner) st["parameters"] = CandJson(c)["refit"]["estimates"];
    }
    steps.push_back(st);
  }
  j["steps"] = steps;
  json sel = json::array();
  std::vector<std::string> classes;
  for (const auto& [n, c] : d.selected) {
    sel.push_back({{"name", n}, {"class", c}});
    classes.push_back(c);
  }
  j["selected"] = sel;
  j["verdict"] = {
      {"significant_gap", d.significant_gap}, {"classes", classes},       {"initial_chi2", d.initial_chi2},
      {"final_chi2", d.final_chi2},           {"final_dof", d.final_dof}, {"fraction_explained", d.fraction_explained}};
  j["timings"] = d.timings;
  j["timings"]["fit_wall_s"] = d.fit_wall_seconds;
  j["work"] = d.work;
  j["work"]["fit"] = d.fit_cycle_equivalents;
  j["work"]["note"] =
      "cycle equivalents integrated per stage (a cycle with N_s sensitivity directions counts 1 + N_s); "
      "fit: the baseline fit's own, as in fit.json's work; baseline, refit: the fitted blocks during the "
      "optimisations; score: the augmented evaluations and the structural grid, fitted and held-out blocks";
  return j;
}

std::string DiagnosisGapCsv(const Diagnosis& d) {
  std::ostringstream os;
  os.precision(9);
  os << "step,point,instrument,holdout,order,cos_rpm,sin_rpm,amplitude_rpm,floor_rpm,chi2,p,p_adjusted\n";
  for (const auto& s : d.steps)
    for (const auto& c : s.gap.orders)
      os << s.step << "," << c.point << "," << c.instrument << "," << (c.holdout ? 1 : 0) << "," << c.order << ","
         << c.cos_rpm << "," << c.sin_rpm << "," << c.amplitude_rpm << "," << c.floor_rpm << "," << c.chi2 << "," << c.p
         << "," << c.p_adjusted << "\n";
  return os.str();
}

std::string DiagnosisCandidatesCsv(const Diagnosis& d) {
  std::ostringstream os;
  os.precision(9);
  os << "step,name,class,dof,score,p,p_adjusted,refit_lr,lr_p_adjusted,delta_aic,delta_bic,holdout_change\n";
  for (const auto& s : d.steps)
    for (const auto& c : s.candidates) {
      os << s.step << "," << c.name << "," << c.cls << "," << c.dof << "," << c.score << "," << c.p << ","
         << c.p_adjusted << ",";
      if (c.refit_ok)
        os << c.lr << "," << c.lr_p_adjusted << "," << c.delta_aic << "," << c.delta_bic << ","
           << c.holdout_chi2_after - c.holdout_chi2_before;
      else
        os << ",,,,";
      os << "\n";
    }
  return os.str();
}

std::string DiagnosisStepsCsv(const Diagnosis& d) {
  std::ostringstream os;
  os.precision(9);
  os << "step,effect,class,chi2_before,chi2_after,ratio,holdout_chi2_before,holdout_chi2_after,significant_cells_"
        "before,"
        "significant_cells_after\n";
  for (size_t k = 0; k + 1 < d.steps.size(); ++k) {
    const auto& s = d.steps[k];
    const auto& n = d.steps[k + 1];
    std::string cls;
    for (const auto& c : s.candidates)
      if (c.name == s.winner) cls = c.cls;
    os << s.step << "," << s.winner << "," << cls << "," << s.chi2 << "," << n.chi2 << ","
       << (s.chi2 > 0 ? n.chi2 / s.chi2 : 0.0) << "," << s.holdout_chi2 << "," << n.holdout_chi2 << ","
       << s.gap.significant << "," << n.gap.significant << "\n";
  }
  return os.str();
}

std::string DiagnosisSummaryText(const DiagnoseSpec& spec, const Diagnosis& d) {
  std::ostringstream os;
  os << "diagnosis " << spec.name << "\n";
  if (!d.ok) {
    os << "  failed: " << d.message << "\n";
    return os.str();
  }
  for (const auto& w : d.warnings) os << "  warning: " << w << "\n";
  const DiagnosisStep& b = d.steps.front();
  os << "  baseline: chi2 " << Fmt("%.1f", b.chi2) << " / dof " << Fmt("%.0f", b.dof) << " = "
     << Fmt("%.3f", b.dof > 0 ? b.chi2 / b.dof : 0.0) << (b.converged ? "" : " (not converged)") << "\n";
  os << "  where the gap lies: " << b.gap.summary << "\n";
  os << "  top cells (order, point, instrument: amplitude / noise floor, chi2, p_adj):\n";
  std::vector<const GapCell*> cells;
  for (const auto& c : b.gap.orders) cells.push_back(&c);
  std::sort(cells.begin(), cells.end(), [](auto a, auto b) { return a->p < b->p; });
  for (size_t i = 0; i < std::min<size_t>(8, cells.size()); ++i) {
    const GapCell& c = *cells[i];
    os << "    " << OrderTag(c.order) << "  " << c.point << (c.holdout ? " (held out)" : "") << "  " << c.instrument
       << ": " << Fmt("%.3f", c.amplitude_rpm) << " / " << Fmt("%.3f", c.floor_rpm) << " rpm, chi2 "
       << Fmt("%.1f", c.chi2) << ", p_adj " << Fmt("%.2g", c.p_adjusted) << "\n";
  }
  for (const auto& s : d.steps) {
    os << "  step " << s.step << ": chi2 " << Fmt("%.1f", s.chi2);
    if (!s.candidates.empty()) {
      os << "; ranked by refit:";
      int k = 0;
      for (const auto& c : s.candidates)
        if (c.refitted && k++ < 4)
          os << " " << c.name << " (" << c.cls << ", LR " << Fmt("%.1f", c.lr) << ", p_adj "
             << Fmt("%.2g", c.lr_p_adjusted) << ")";
    }
    os << "\n";
    for (const auto& i : s.indistinguishable)
      os << "    cannot tell apart: " << i.a << " and " << i.b << " (cosine " << Fmt("%.3f", i.cosine) << "); "
         << i.proposal << "\n";
    if (!s.winner.empty()) os << "    added " << s.winner << "\n";
    if (!s.stop_reason.empty()) os << "    stop: " << s.stop_reason << "\n";
  }
  if (d.selected.empty()) {
    os << (d.significant_gap ? "  verdict: a significant gap, but no candidate explains it\n"
                             : "  verdict: no significant unmodelled effect\n");
  } else {
    os << "  verdict: ";
    for (size_t k = 0; k < d.selected.size(); ++k)
      os << (k ? ", then " : "") << d.selected[k].first << " (" << d.selected[k].second << ")";
    os << "; chi2 " << Fmt("%.1f", d.initial_chi2) << " -> " << Fmt("%.1f", d.final_chi2) << " (ratio "
       << Fmt("%.3f", d.initial_chi2 > 0 ? d.final_chi2 / d.initial_chi2 : 0.0) << "), "
       << Fmt("%.0f", 100 * d.fraction_explained) << " % of the significant cells' chi2 explained\n";
  }
  os << "  time: " << Fmt("%.1f", d.timings.at("total_s")) << " s (baseline fit " << Fmt("%.1f", d.fit_wall_seconds)
     << " s, refits " << Fmt("%.1f", d.timings.at("refit_s")) << " s)\n";
  return os.str();
}

}  // namespace flywheel
