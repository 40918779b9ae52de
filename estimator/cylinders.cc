#include "estimator/cylinders.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <limits>
#include <mutex>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "estimator/fit_config.h"
#include "estimator/fit_problem.h"
#include "estimator/stats.h"
#include "io/config.h"
#include "io/dataset.h"
#include "io/json_reader.h"
#include "model/combustion.h"

namespace flywheel {

namespace {

using json = nlohmann::json;
constexpr double kRpm = 30.0 / M_PI;
constexpr double kDeg = M_PI / 180.0;
constexpr double kZ95 = 1.959963984540054;

std::string Fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

// Orthonormal basis of the sum-zero subspace of R^n (n × (n − 1)).
Eigen::MatrixXd SumZeroBasis(int n) {
  Eigen::MatrixXd C = Eigen::MatrixXd::Identity(n, n) - Eigen::MatrixXd::Constant(n, n, 1.0 / n);
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(C, Eigen::ComputeFullU);
  return svd.matrixU().leftCols(n - 1);
}

// Pseudo-inverse of a symmetric positive semi-definite matrix, and its rank.
Eigen::MatrixXd PinvSym(const Eigen::MatrixXd& A, int* rank) {
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(A);
  const Eigen::VectorXd& ev = es.eigenvalues();
  const double tol = std::max(1e-300, ev.cwiseAbs().maxCoeff() * 1e-12 * A.rows());
  Eigen::VectorXd inv = Eigen::VectorXd::Zero(ev.size());
  int r = 0;
  for (int i = 0; i < ev.size(); ++i)
    if (ev[i] > tol) {
      inv[i] = 1.0 / ev[i];
      ++r;
    }
  if (rank) *rank = r;
  return es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
}

// The split engine: every cylinder twice on its throw, each with half the crank-slider
// masses (J, the m_A s' s'' term and the mass torques are linear in them, so the sum is
// the original cylinder exactly); the first of the pair carries the motored part of the
// pressure, the second the combustion part, whose gain is the estimated one. Returns
// the registry index of each combustion cylinder's gain and shift.
void SplitEngine(EngineConfig* e, std::vector<int>* gain, std::vector<int>* shift) {
  EngineModel& m = e->model;
  const int nc = static_cast<int>(m.cylinders.size());
  for (int c = 0; c < nc; ++c) {
    Cylinder cy = m.cylinders[c];
    cy.name = m.cylinders[c].name + "_combustion";
    m.cylinders.push_back(cy);
    AddCylinderDeviationEntries(&m, nc + c);
  }
  const std::vector<double> def = m.registry.Defaults();
  for (size_t i = e->params.size(); i < def.size(); ++i) e->params.push_back(def[i]);
  for (int c = nc; c < 2 * nc; ++c) {
    m.cylinders[c].pressure_gain = m.registry.Index("cylinder." + std::to_string(c + 1) + ".pressure_gain");
    m.cylinders[c].pressure_offset = m.registry.Index("cylinder." + std::to_string(c + 1) + ".pressure_offset");
    m.cylinders[c].pressure_shift = m.registry.Index("cylinder." + std::to_string(c + 1) + ".pressure_shift");
    // The common offset o is added to each of the pair: the second one takes it back (and
    // the point's crankcase pressure, SplitPointPressure), so that it carries s (1 + g) D.
    e->params[m.cylinders[c].pressure_offset] = -e->params[m.pressure.offset];
    gain->push_back(m.cylinders[c].pressure_gain);
    shift->push_back(m.cylinders[c].pressure_shift);
  }
  e->params[m.geometry.reciprocating_mass] *= 0.5;
  e->params[m.geometry.rotating_mass] *= 0.5;
  m.Finalize();
}

}  // namespace

// The measured trace split into its motored part (the compression mirrored about firing
// TDC over the expansion stroke, blended back to the trace over 150°..180°; the trace
// itself elsewhere) and its combustion part D (the rest). D carries no crankcase pressure:
// the gain must scale D alone. (It once carried p_cc so that the pair's p − p_cc summed to
// the original; the gain then also scaled p_cc, a constant g·p_cc over the whole cycle,
// whose torque p A ds/dθ is 360°-periodic: the pair sums at the integer orders came out
// short, issue 15.) The combustion cylinder's offset takes p_cc instead (SplitPointPressure).
PressureSet SplitPressure(const PressureSet& in, int num_cylinders, const PeriodicHermite* increment) {
  const PeriodicHermite& p = in.traces.at(0);
  const double period = p.period();
  const int n = 1440;
  std::vector<double> x(n), mot(n), comb(n);
  for (int k = 0; k < n; ++k) {
    x[k] = period * k / n;
    const double phi = x[k];
    double w = 0.0;
    if (phi > 0.0 && phi < M_PI) {
      const double a = phi / kDeg;
      w = a <= 150.0 ? 1.0 : 0.5 * (1.0 + std::cos(M_PI * (a - 150.0) / 30.0));
    }
    const double pm = increment ? p(phi) - (*increment)(phi) : w * p(period - phi) + (1.0 - w) * p(phi);
    mot[k] = pm;
    comb[k] = p(phi) - pm;
  }
  PressureSet out;
  out.traces = {PeriodicHermite(x, mot, period), PeriodicHermite(x, comb, period)};
  out.trace_of_cylinder.assign(num_cylinders, 0);
  out.trace_of_cylinder.resize(2 * num_cylinders, 1);
  out.crankcase_pressure = in.crankcase_pressure;
  out.source =
      in.source + (increment ? " (split: trace - fuel increment | fuel increment)" : " (split: motored | combustion)");
  return out;
}

void SplitPointPressure(FitSpec* fs, int num_cylinders, const PressureSet& whole, const PeriodicHermite* increment) {
  if (fs->points.size() != 1) throw std::invalid_argument("SplitPointPressure: a fit spec of one point");
  PressureSet& ps = fs->points[0].op.pressure;
  ps = SplitPressure(whole, num_cylinders, increment);
  // Cylinder n + N: s (1 + g) D + o + o_c − p_cc with o_c = p_cc − o is s (1 + g) D; its
  // partner n: s (p_ref − D) + o − p_cc. At g = 0 the pair is the original cylinder.
  EngineConfig& e = fs->engine;
  const EngineModel& m = e.model;
  if (static_cast<int>(m.cylinders.size()) != 2 * num_cylinders)
    throw std::invalid_argument("SplitPointPressure: not a split engine");
  for (int c = num_cylinders; c < 2 * num_cylinders; ++c)
    e.params[m.cylinders[c].pressure_offset] = ps.crankcase_pressure - e.params[m.pressure.offset];
}

// ---- config ---------------------------------------------------------------------------

CylindersSpec LoadCylindersSpec(const std::string& path) {
  const json j = ReadJsonFile(path);
  JsonNode root(j, path, "");
  root.ExpectObject({"format", "name", "description", "note", "engine", "fit", "data", "instruments",
                     "unmodelled_bodies", "solver", "reference", "gauge", "estimate", "alpha", "misfire_work_fraction",
                     "fast_path", "options", "shape", "spread_pct"});
  if (root.String("format") != "flywheel-cylinders/1")
    root.Fail("format", "\"flywheel-cylinders/1\"", "\"" + root.String("format") + "\"");
  CylindersSpec S;
  S.file = path;
  S.name = root.String("name");
  ValidateName(root, "name", S.name);
  S.description = root.String("description", "");
  // The calibrated engine: an engine config, or a fit's fit.json (its config's engine with
  // the fit's shared estimates applied).
  if (root.Has("engine") == root.Has("fit"))
    root.Fail("engine", "exactly one of engine (an engine config) or fit (a flywheel fit's fit.json)",
              root.Has("engine") ? "both" : "neither");
  std::string engine_file;
  std::vector<std::pair<std::string, double>> apply;
  std::string fit_json_file;
  if (root.Has("engine")) {
    engine_file = ResolvePath(path, root.String("engine"));
    S.engine_source = engine_file;
  } else {
    fit_json_file = ResolvePath(path, root.String("fit"));
    const json fj = ReadJsonFile(fit_json_file);
    JsonNode fr(fj, fit_json_file, "");
    if (!fj.is_object() || !fj.contains("format") || !fj["format"].is_string() ||
        fj["format"].get<std::string>() != "flywheel-fit-result/1")
      fr.Fail("format", "\"flywheel-fit-result/1\" (the fit.json that flywheel fit --out writes)",
              fj.is_object() && fj.contains("format") ? Describe(fj["format"]) : "missing");
    std::string cfg = fr.String("config");
    // The fit config as the fit recorded it: relative to where the fit ran, or to fit.json.
    std::string cfg_path = ResolvePath(fit_json_file, cfg);
    if (!std::filesystem::exists(cfg_path)) cfg_path = cfg;
    if (!std::filesystem::exists(cfg_path))
      fr.Fail("config", "the fit config the fit ran (found as given, or beside fit.json)", "\"" + cfg + "\"");
    const json cj = ReadJsonFile(cfg_path);
    JsonNode cr(cj, cfg_path, "");
    engine_file = ResolvePath(cfg_path, cr.String("engine"));
    if (fr.Has("converged") && !fj["converged"].is_boolean())
      fr.Fail("converged", "true or false", Describe(fj["converged"]));
    if (!fj.value("converged", false))
      S.calibrated.push_back("warning: the fit in " + fit_json_file + " did not converge");
    JsonNode est = fr.Child("estimates");
    for (size_t i = 0; i < est.ArraySize(); ++i) {
      JsonNode e = est.At(i);
      const std::string pt = e.String("point", "");
      if (!pt.empty()) continue;  // per-point values belong to the fit's own points
      apply.push_back({e.String("name"), e.Number("value")});
    }
    S.engine_source = fit_json_file + " (engine " + engine_file + ")";
  }
  // The fit machinery's spec: the same data, instruments and solver; the per-cylinder
  // gains (and shifts), the pressure scale (and shift) as coordinates.
  const EngineConfig probe = LoadEngineConfig(engine_file);
  const EngineModel& m = probe.model;
  const int nc = static_cast<int>(m.cylinders.size());
  if (nc < 2)
    root.Fail(root.Has("engine") ? "engine" : "fit", "an engine with at least two cylinders",
              std::to_string(nc) + " cylinder(s)");
  S.estimate_shift = false;
  if (root.Has("estimate")) {
    JsonNode es = root.Child("estimate");
    bool gain = false;
    for (size_t i = 0; i < es.ArraySize(); ++i) {
      const json& v = es.At(i).json();
      const std::string s = v.is_string() ? v.get<std::string>() : "";
      if (s == "pressure_gain")
        gain = true;
      else if (s == "pressure_shift")
        S.estimate_shift = true;
      else
        es.Fail("[" + std::to_string(i) + "]", "\"pressure_gain\" or \"pressure_shift\"", Describe(v));
    }
    if (!gain) es.Fail("", "a list holding \"pressure_gain\" (the shifts are optional)", "no pressure_gain");
  }
  json fj = json::object();
  fj["format"] = "flywheel-fit/1";
  fj["name"] = S.name;
  fj["engine"] = std::filesystem::absolute(engine_file).lexically_normal().string();
  if (!root.Has("data")) root.Fail("data", "the points to analyse (campaign + points, or files)", "missing");
  fj["data"] = j.at("data");
  if (fj["data"].is_object() && fj["data"].contains("holdout"))
    root.Child("data").Fail("holdout", "no holdout (every point is analysed on its own)", "a holdout list");
  for (const char* k : {"instruments", "unmodelled_bodies"})
    if (j.contains(k)) fj[k] = j.at(k);
  if (j.contains("solver")) {
    if (j.at("solver").is_string())
      fj["solver"] = ResolvePath(path, j.at("solver").get<std::string>());
    else
      fj["solver"] = j.at("solver");
  }
  json params = json::array();
  for (int c = 0; c < nc; ++c)
    params.push_back(
        {{"name", "cylinder." + std::to_string(c + 1) + ".pressure_gain"}, {"lower", -2.0}, {"upper", 2.0}});
  params.push_back({{"name", "pressure.scale"}});
  if (S.estimate_shift) {
    for (int c = 0; c < nc; ++c) params.push_back({{"name", "cylinder." + std::to_string(c + 1) + ".pressure_shift"}});
    params.push_back({{"name", "pressure.shift"}});
  }
  fj["parameters"] = params;
  fj["pressure_uncertainty"] = "off";
  fj["options"] = {{"progress", false}};
  // Paths inside resolve against this config (data, solver); the engine is absolute. With
  // a fit's estimates to apply, the pressure is mapped to the throw's angle once they are in
  // (not first at the engine config's values as well).
  if (!apply.empty()) fj["pressure_angle"] = "timebase";
  S.fit = ParseFitSpec(fj, path);
  for (const auto& [name, value] : apply) {
    const int idx = S.fit.engine.model.registry.Find(name);
    if (idx < 0)
      throw InputError(fit_json_file, "estimates (" + name + ")",
                       "a parameter of engine '" + S.fit.engine.model.name + "'", "\"" + name + "\"");
    if (name.rfind("cylinder.", 0) == 0) {
      S.calibrated.push_back("not applied: " + name + " (estimated per point here)");
      continue;
    }
    // pressure.scale (and pressure.shift) are fitted per point too: the fit's value is
    // their start and the centre of their prior.
    S.fit.engine.params[idx] = value;
    char b[200];
    std::snprintf(b, sizeof b, "%s = %.6g", name.c_str(), value);
    S.calibrated.push_back(b);
  }
  // The pressure's mapping to the throw's angle at the calibrated values.
  if (!apply.empty()) {
    S.fit.pressure_angle = FitSpec::PressureAngle::kThrow;
    MapFitPressures(&S.fit);
  }
  // The split engine: the estimated gains and shifts act on the combustion part only.
  S.cylinders = nc;
  {
    std::vector<int> gi, si;
    SplitEngine(&S.fit.engine, &gi, &si);
    for (int c = 0; c < nc; ++c) {
      S.fit.params[c] = FreeParameterFor(S.fit.engine, gi[c]);
      S.fit.params[c].lower = -3.0;
      S.fit.params[c].upper = 3.0;
      if (S.estimate_shift) S.fit.params[nc + 1 + c] = FreeParameterFor(S.fit.engine, si[c]);
    }
  }
  for (FreeParameter& f : S.fit.params) f.initial = S.fit.engine.params[f.index];
  // Reference pressure.
  if (root.Has("reference")) {
    const json& rv = j.at("reference");
    if (rv.is_string()) {
      if (rv.get<std::string>() != "own")
        root.Fail("reference", "\"own\" or {\"point\": a balanced point dataset}", Describe(rv));
    } else {
      JsonNode rn = root.Child("reference");
      rn.ExpectObject({"point", "note"});
      S.reference = "point";
      S.reference_file = ResolvePath(path, rn.String("point"));
      if (!std::filesystem::is_regular_file(S.reference_file))
        rn.Fail("point", "an existing point dataset (flywheel-point/1) of a balanced point",
                "\"" + S.reference_file + "\"");
      const PointDataset d = ReadPoint(S.reference_file);
      if (d.pressure.empty())
        throw InputError(S.reference_file, "pressure", "a measured pressure trace (the reference)", "none");
    }
  }
  S.gauge = S.reference == "own" ? "measured_cylinder" : "mean";
  if (root.Has("gauge")) {
    S.gauge = root.String("gauge");
    if (S.gauge != "measured_cylinder" && S.gauge != "mean")
      root.Fail("gauge", "\"measured_cylinder\" or \"mean\"", "\"" + S.gauge + "\"");
  }
  S.shape = root.String("shape", "fuel");
  if (S.shape != "fuel" && S.shape != "mirror") root.Fail("shape", "\"fuel\" or \"mirror\"", "\"" + S.shape + "\"");
  if (root.Has("alpha")) {
    S.alpha = root.Number("alpha");
    if (!(S.alpha > 0.0 && S.alpha < 0.5))
      root.Fail("alpha", "a false-alarm probability in (0, 0.5)", Fmt("%g", S.alpha));
  }
  if (root.Has("spread_pct")) {
    S.spread_pct = root.Number("spread_pct");
    if (!(S.spread_pct >= 0.0 && S.spread_pct <= 50.0))
      root.Fail("spread_pct", "a spread in [0, 50] % of indicated work", Fmt("%g", S.spread_pct));
  }
  if (root.Has("misfire_work_fraction")) {
    S.misfire_work_fraction = root.Number("misfire_work_fraction");
    if (!(S.misfire_work_fraction > 0.0 && S.misfire_work_fraction < 1.0))
      root.Fail("misfire_work_fraction", "a fraction in (0, 1)", Fmt("%g", S.misfire_work_fraction));
  }
  if (root.Has("fast_path")) {
    JsonNode fp = root.Child("fast_path");
    fp.ExpectObject({"enabled", "max_order", "note"});
    S.fast_path = fp.Bool("enabled", true);
    S.max_order = fp.Number("max_order", 6.0);
    if (!(S.max_order >= 0.5 && S.max_order <= 24.0) || std::abs(2 * S.max_order - std::round(2 * S.max_order)) > 1e-12)
      fp.Fail("max_order", "a half-integer order in [0.5, 24]", Fmt("%g", S.max_order));
  }
  if (root.Has("options")) {
    JsonNode op = root.Child("options");
    op.ExpectObject({"threads", "max_iterations", "progress", "note"});
    S.threads = op.Integer("threads", 2);
    if (S.threads < 1 || S.threads > 256) op.Fail("threads", "1 to 256", std::to_string(S.threads));
    S.max_iterations = op.Integer("max_iterations", 20);
    if (S.max_iterations < 1 || S.max_iterations > 1000)
      op.Fail("max_iterations", "1 to 1000", std::to_string(S.max_iterations));
    S.progress = op.Bool("progress", true);
  }
  return S;
}

// ---- fuel ↔ work ------------------------------------------------------------------------

double FuelMap::FuelMg(double work) const {
  EngineGeometryForCombustion g;
  g.bore = bore;
  g.stroke = stroke;
  g.conrod = conrod;
  const CombustionParams p = CombustionParamsForLoadPoint({speed_rpm, load_fraction});
  try {
    return 1e6 * FuelForIndicatedWork(g, p, work, 0.5);
  } catch (const std::invalid_argument&) {
    return 0.0;  // at or below the motored work: no fuel
  }
}

// ---- the decision -------------------------------------------------------------------------

Decision Decide(const Eigen::VectorXd& g, const Eigen::MatrixXd& cov, double alpha, double misfire_fraction,
                double trace_work, double share, double spread, const FuelMap* fuel) {
  Decision D;
  const int n = static_cast<int>(g.size());
  const Eigen::MatrixXd U = SumZeroBasis(n);
  const Eigen::VectorXd y = U.transpose() * g;
  int rank = 0;
  // The balanced engine's own cylinder-to-cylinder spread (relative work, 1 sigma) as
  // independent scatter of every cylinder's gain.
  const double tg = spread / std::max(share, 1e-6);
  const Eigen::MatrixXd cov_t = cov + tg * tg * Eigen::MatrixXd::Identity(n, n);
  const Eigen::MatrixXd W = PinvSym(U.transpose() * cov_t * U, &rank);
  D.dof = rank;
  D.statistic = y.dot(W * y);
  D.threshold = ChiSquareQuantile(1.0 - alpha, rank);
  D.p = ChiSquareSf(D.statistic, rank);
  D.imbalanced = D.statistic > D.threshold;
  std::vector<int> S;
  Eigen::VectorXd delta;
  Eigen::MatrixXd dcov;
  auto fit_set = [&](const std::vector<int>& set, Eigen::VectorXd* d, Eigen::MatrixXd* c) {
    Eigen::MatrixXd A(n - 1, set.size());
    for (size_t k = 0; k < set.size(); ++k) A.col(k) = U.row(set[k]).transpose();
    const Eigen::MatrixXd M = A.transpose() * W * A;
    const Eigen::MatrixXd Mi = PinvSym(M, nullptr);
    *d = Mi * A.transpose() * W * y;
    *c = Mi;
    const Eigen::VectorXd e = y - A * *d;
    return e.dot(W * e);
  };
  if (D.imbalanced) {
    double left = D.statistic;
    while (static_cast<int>(S.size()) < rank) {
      int best = -1;
      double best_t = std::numeric_limits<double>::infinity();
      for (int k = 0; k < n; ++k) {
        if (std::find(S.begin(), S.end(), k) != S.end()) continue;
        std::vector<int> T = S;
        T.push_back(k);
        Eigen::VectorXd d;
        Eigen::MatrixXd c;
        const double t = fit_set(T, &d, &c);
        if (t < best_t) best_t = t, best = k;
      }
      S.push_back(best);
      left = std::max(0.0, best_t);
      D.remaining.push_back(left);
      const int dof_left = rank - static_cast<int>(S.size());
      if (dof_left <= 0 || left <= ChiSquareQuantile(1.0 - alpha, dof_left)) break;
    }
    fit_set(S, &delta, &dcov);
  }
  // The unnamed cylinders' mean gain (in the estimate's gauge) and work.
  double gb = 0.0;
  int nb = 0;
  for (int c = 0; c < n; ++c)
    if (std::find(S.begin(), S.end(), c) == S.end()) gb += g[c], ++nb;
  D.balanced_gain = nb > 0 ? gb / nb : 0.0;
  const double lb = 1.0 + share * D.balanced_gain;  // the unnamed cylinders' work / the reference's
  D.balanced_work_J = trace_work > 0 ? trace_work * lb : 0.0;
  D.fuel_ok = fuel && fuel->ok() && trace_work > 0;
  if (D.fuel_ok) D.balanced_fuel_mg = fuel->FuelMg(D.balanced_work_J);
  for (size_t k = 0; k < S.size(); ++k) {
    NamedCylinder nc;
    nc.cylinder = S[k] + 1;
    nc.delta = delta[k];
    nc.delta_sd = std::sqrt(std::max(0.0, dcov(k, k)));
    const double lo = nc.delta - kZ95 * nc.delta_sd, hi = nc.delta + kZ95 * nc.delta_sd;
    nc.work_pct = 100.0 * share * nc.delta / lb;
    nc.work_pct_low = 100.0 * share * lo / lb;
    nc.work_pct_high = 100.0 * share * hi / lb;
    nc.misfire = 1.0 + share * nc.delta / lb < misfire_fraction;
    if (D.fuel_ok) {
      nc.fuel_ok = true;
      auto f = [&](double dl) {
        return fuel->FuelMg(D.balanced_work_J * (1.0 + share * dl / lb)) - D.balanced_fuel_mg;
      };
      nc.fuel_mg = f(nc.delta);
      nc.fuel_mg_low = f(lo);
      nc.fuel_mg_high = f(hi);
    }
    D.named.push_back(nc);
  }
  std::ostringstream os;
  if (!D.imbalanced) {
    os << "balanced (chi2 " << Fmt("%.1f", D.statistic) << " <= " << Fmt("%.1f", D.threshold) << " at alpha "
       << Fmt("%g", alpha) << ", spread " << Fmt("%g", 100 * spread) << " %)";
  } else {
    os << "imbalanced (chi2 " << Fmt("%.1f", D.statistic) << " > " << Fmt("%.1f", D.threshold) << "):";
    for (const NamedCylinder& c : D.named) {
      os << " cylinder " << c.cylinder << " " << Fmt("%+.1f", c.work_pct) << " % work [" << Fmt("%+.1f", c.work_pct_low)
         << ", " << Fmt("%+.1f", c.work_pct_high) << "]";
      if (c.fuel_ok) os << " = " << Fmt("%+.1f", c.fuel_mg) << " mg fuel";
      if (c.misfire) os << " MISFIRE";
      os << ";";
    }
  }
  D.summary = os.str();
  return D;
}

Eigen::VectorXd FastEstimate(const FastPath& f, const Eigen::VectorXd& speed) {
  return f.K * (speed - f.speed0);
}

// ---- per point -------------------------------------------------------------------------------

namespace {

// Unwhitens a whitened Jacobian column block back to ∂sim/∂x [rad/s per unit x].
Eigen::MatrixXd SimJacobian(const SpeedBlock& b, const Eigen::MatrixXd& Jw, bool whiten) {
  const SpeedSamples& s = b.samples();
  const double rho = whiten ? s.lag1 : 0.0;
  const double c = std::sqrt(1.0 - rho * rho);
  const int n = static_cast<int>(Jw.rows());
  Eigen::MatrixXd u(n, Jw.cols());
  u.row(0) = Jw.row(0);
  for (int k = 1; k < n; ++k) u.row(k) = c * Jw.row(k) + rho * u.row(k - 1);
  for (int k = 0; k < n; ++k) u.row(k) *= -s.sigma[k];  // r = (meas − sim)/σ
  return u;
}

// Least-squares projection of samples at angles (rad) onto the orders' cos and sin
// parts (with a mean column that is dropped).
Eigen::MatrixXd OrderProjection(const std::vector<double>& angle, double max_order) {
  const int no = static_cast<int>(std::lround(2 * max_order));
  const int n = static_cast<int>(angle.size());
  Eigen::MatrixXd X(n, 1 + 2 * no);
  for (int i = 0; i < n; ++i) {
    X(i, 0) = 1.0;
    for (int k = 0; k < no; ++k) {
      const double ord = 0.5 * (k + 1);
      X(i, 1 + 2 * k) = std::cos(ord * angle[i]);
      X(i, 2 + 2 * k) = std::sin(ord * angle[i]);
    }
  }
  const Eigen::MatrixXd P = (X.transpose() * X).ldlt().solve(X.transpose());
  return P.bottomRows(2 * no);
}

struct PointWork {
  const CylindersSpec* spec = nullptr;
  FitSpec fs;
  int measured = 0;  // 0-based
  PointDataset data;
  FuelMap fuel;
  double trace_work = 0.0;  // ∮ p dV of the reference trace [J]
  double share = 1.0;       // the combustion part's share of it
};

void AnalysePoint(PointWork& w, PointCylinders* out, std::mutex* log_mu) {
  const CylindersSpec& S = *w.spec;
  const auto t0 = std::chrono::steady_clock::now();
  PointCylinders& R = *out;
  const FitSpec& fs = w.fs;
  const int nc = S.cylinders;
  const int nx = static_cast<int>(fs.params.size());
  FitProblem problem(fs);
  const std::vector<double> x0 = problem.InitialX();
  // Gauge basis B (nx × nθ): x = x0 + B θ.
  const bool mean_gauge = S.gauge == "mean";
  const int ng = S.estimate_shift ? 2 : 1;  // blocks of cylinder parameters
  std::vector<Eigen::VectorXd> cols;
  const Eigen::MatrixXd U = SumZeroBasis(nc);
  for (int blk = 0; blk < ng; ++blk) {
    const int off = blk * (nc + 1);
    if (mean_gauge) {
      for (int k = 0; k < nc - 1; ++k) {
        Eigen::VectorXd v = Eigen::VectorXd::Zero(nx);
        v.segment(off, nc) = U.col(k);
        cols.push_back(v);
      }
    } else {
      for (int c = 0; c < nc; ++c) {
        if (c == w.measured) continue;
        Eigen::VectorXd v = Eigen::VectorXd::Zero(nx);
        v[off + c] = 1.0;
        cols.push_back(v);
      }
    }
    Eigen::VectorXd v = Eigen::VectorXd::Zero(nx);
    v[off + nc] = 1.0;  // pressure.scale (blk 0) or pressure.shift (blk 1)
    cols.push_back(v);
  }
  const int nt = static_cast<int>(cols.size());
  Eigen::MatrixXd B(nx, nt);
  for (int k = 0; k < nt; ++k) B.col(k) = cols[k];
  // Priors (measured-cylinder gauge only): the sensor's scale and phase systematics.
  struct Prior {
    int col;
    double sigma;
  };
  std::vector<Prior> priors;
  if (!mean_gauge && !w.data.pressure.empty()) {
    const PressureSignal& ps = w.data.pressure[0];
    if (ps.systematic_scale_rel > 0) priors.push_back({nc, ps.systematic_scale_rel});
    if (S.estimate_shift && ps.systematic_phase > 0)
      priors.push_back({2 * nc + 1, ps.systematic_phase / fs.params[2 * nc + 1].scale});
  }
  auto xof = [&](const Eigen::VectorXd& th) {
    std::vector<double> x = x0;
    const Eigen::VectorXd d = B * th;
    for (int i = 0; i < nx; ++i) x[i] += d[i];
    return x;
  };
  auto stack = [&](const FitProblem::Evaluation& E, const std::vector<double>& x, Eigen::VectorXd* r,
                   Eigen::MatrixXd* J) {
    const int m = static_cast<int>(E.residual.size()), np = static_cast<int>(priors.size());
    r->resize(m + np);
    r->head(m) = E.residual;
    for (int k = 0; k < np; ++k) (*r)[m + k] = (x[priors[k].col] - x0[priors[k].col]) / priors[k].sigma;
    if (J) {
      J->resize(m + np, nt);
      J->topRows(m) = E.jacobian * B;
      for (int k = 0; k < np; ++k) J->row(m + k) = B.row(priors[k].col) / priors[k].sigma;
    }
  };
  Eigen::VectorXd th = Eigen::VectorXd::Zero(nt), r;
  Eigen::MatrixXd J;
  {
    // A start the energy balance can take: where the reference's indicated torque does not
    // exceed the load (the reference is a weak cylinder's own trace), the pressure scale
    // starts where it does by 12 %.
    const FitPoint& fp = fs.points[0];
    const OperatingInputs in{&fp.op.pressure, fp.op.load_torque, 1.0};
    const std::vector<double> tg = MeanRigidTorque(fs.engine.model, problem.Values(x0, 0), in, fp.op.mean_speed);
    double gas = 0.0;
    for (int i = 0; i < fs.engine.model.num_masses(); ++i) gas += fs.engine.model.rho(i) * tg[i];
    const double load = fs.engine.model.rho(fs.engine.model.load_mass) * fp.op.load_torque;
    if (fs.balance == Balance::kFriction && load > 0 && gas < 1.05 * load && gas > 0) {
      for (int k = 0; k < nt; ++k)
        if (B(nc, k) == 1.0) th[k] = std::log(1.12 * load / gas);
      R.warnings.push_back("start: the reference's indicated torque " + Fmt("%.0f", gas) +
                           " N m does not exceed the load " + Fmt("%.0f", load) +
                           " N m by 5 %; the pressure scale starts at " + Fmt("%.3f", 1.12 * load / gas));
    }
  }
  FitProblem::Evaluation E = problem.Evaluate(xof(th), true);
  ++R.evaluations;
  if (!E.ok) {
    R.error = "the balanced model could not be evaluated: " + E.error;
    return;
  }
  stack(E, xof(th), &r, &J);
  R.num_residuals = static_cast<int>(E.residual.size());
  R.chi2_start = r.squaredNorm();
  // The fast path from this first evaluation (the balanced model).
  if (S.fast_path) {
    FastPath& F = R.fast;
    std::vector<Eigen::MatrixXd> Jc, C, Fp;
    std::vector<Eigen::VectorXd> sim;
    int rows = 0, samples = 0;
    for (size_t b = 0; b < E.block.size(); ++b) {
      const SpeedBlock& blk = *E.block[b];
      const int nb = blk.num_residuals();
      const Eigen::MatrixXd Js = SimJacobian(blk, E.jacobian.middleRows(E.block_offset[b], nb), fs.whiten) * B;
      const Eigen::MatrixXd P = OrderProjection(blk.samples().angle, S.max_order);
      const double rho = fs.whiten ? blk.samples().lag1 : 0.0;
      Eigen::MatrixXd Rn(nb, nb);
      for (int i = 0; i < nb; ++i)
        for (int k = 0; k < nb; ++k)
          Rn(i, k) = blk.samples().sigma[i] * blk.samples().sigma[k] * std::pow(rho, std::abs(i - k));
      Jc.push_back(P * Js);
      C.push_back(P * Rn * P.transpose());
      Fp.push_back(P);
      sim.push_back(blk.simulated());
      rows += static_cast<int>(P.rows());
      samples += nb;
    }
    Eigen::MatrixXd Jall(rows, nt), Cinv = Eigen::MatrixXd::Zero(rows, rows),
                                    Pall = Eigen::MatrixXd::Zero(rows, samples);
    F.speed0.resize(samples);
    for (size_t b = 0, ro = 0, so = 0; b < Jc.size(); ++b) {
      const int nr = static_cast<int>(Jc[b].rows()), ns = static_cast<int>(Fp[b].cols());
      Jall.middleRows(ro, nr) = Jc[b];
      Cinv.block(ro, ro, nr, nr) = C[b].ldlt().solve(Eigen::MatrixXd::Identity(nr, nr));
      Pall.block(ro, so, nr, ns) = Fp[b];
      F.speed0.segment(so, ns) = sim[b];
      ro += nr;
      so += ns;
    }
    Eigen::MatrixXd M = Jall.transpose() * Cinv * Jall;
    for (const Prior& p : priors) M += B.row(p.col).transpose() * B.row(p.col) / (p.sigma * p.sigma);
    int rank = 0;
    const Eigen::MatrixXd Mi = PinvSym(M, &rank);
    if (rank < nt) {
      F.error = "the orders 0.5.." + Fmt("%g", S.max_order) + " do not determine every coordinate (rank " +
                std::to_string(rank) + " of " + std::to_string(nt) + ")";
    } else {
      const Eigen::MatrixXd Kt = Mi * Jall.transpose() * Cinv * Pall;  // θ per sample
      Eigen::MatrixXd G = Eigen::MatrixXd::Zero(nc, nt);               // g per θ
      for (int c = 0; c < nc; ++c) G.row(c) = fs.params[c].scale * B.row(c);
      F.K = G * Kt;
      F.cov_gain = G * Mi * G.transpose();
      F.orders = static_cast<int>(std::lround(2 * S.max_order));
      F.samples = samples;
      F.ok = true;
    }
  }
  // Gauss–Newton with Levenberg damping.
  double cost = 0.5 * r.squaredNorm(), lambda = 1e-4;
  bool converged = false;
  int it = 0;
  for (; it < S.max_iterations && !converged; ++it) {
    const Eigen::MatrixXd H = J.transpose() * J;
    const Eigen::VectorXd gr = J.transpose() * r;
    bool accepted = false;
    for (int tries = 0; tries < 12 && !accepted; ++tries) {
      Eigen::MatrixXd A = H;
      for (int i = 0; i < nt; ++i) A(i, i) += lambda * std::max(H(i, i), 1e-12);
      const Eigen::VectorXd step = -A.ldlt().solve(gr);
      if (!step.allFinite()) {
        lambda *= 10;
        continue;
      }
      const Eigen::VectorXd tt = th + step;
      FitProblem::Evaluation Et = problem.Evaluate(xof(tt), true);
      ++R.evaluations;
      if (!Et.ok) {
        lambda *= 10;
        R.warnings.push_back("a trial step failed and was rejected: " + Et.error);
        continue;
      }
      Eigen::VectorXd rt;
      Eigen::MatrixXd Jt;
      stack(Et, xof(tt), &rt, &Jt);
      const double ct = 0.5 * rt.squaredNorm();
      if (ct <= cost) {
        const double rel = (cost - ct) / std::max(cost, 1e-300);
        th = tt;
        r = rt;
        J = Jt;
        cost = ct;
        accepted = true;
        lambda = std::max(1e-8, lambda / 5);
        if (rel < 1e-9 || step.cwiseAbs().maxCoeff() < 1e-5) converged = true;
      } else {
        lambda *= 8;
      }
    }
    if (!accepted) {
      converged = true;  // no step lowers the cost: at the minimum within the cost's roughness
      R.warnings.push_back("stopped: no step lowered the cost (at the minimum within the integrator's noise)");
    }
  }
  R.iterations = it;
  R.converged = converged;
  if (!converged) R.warnings.push_back("not converged in " + std::to_string(S.max_iterations) + " iterations");
  R.chi2 = r.squaredNorm();
  R.dof = static_cast<int>(r.size()) - nt;
  R.sigma2_hat = R.dof > 0 ? R.chi2 / R.dof : 0.0;
  R.covariance_scale = std::max(1.0, R.sigma2_hat);
  R.misfit = R.dof > 0 && R.chi2 > ChiSquareQuantile(0.999, R.dof);
  if (R.misfit)
    R.warnings.push_back("misfit: chi2 " + Fmt("%.1f", R.chi2) + " beyond its 99.9 % quantile (" +
                         std::to_string(R.dof) + " dof); the intervals are scaled by sigma2_hat " +
                         Fmt("%.2f", R.sigma2_hat) + " (the deviation shape, or the model, does not match the data)");
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(J);
  R.singular_values = svd.singularValues();
  int rank = 0;
  const Eigen::MatrixXd Ct = PinvSym(J.transpose() * J, &rank) * R.covariance_scale;
  if (rank < nt)
    R.warnings.push_back("the whitened Jacobian has rank " + std::to_string(rank) + " of " + std::to_string(nt));
  const Eigen::MatrixXd Cx = B * Ct * B.transpose();
  const std::vector<double> x = xof(th);
  R.cylinders.resize(nc);
  Eigen::VectorXd g(nc);
  R.cov_gain.resize(nc, nc);
  for (int c = 0; c < nc; ++c) {
    g[c] = fs.params[c].FromX(x[c]);
    for (int k = 0; k < nc; ++k) R.cov_gain(c, k) = fs.params[c].scale * fs.params[k].scale * Cx(c, k);
  }
  R.pressure_scale = std::exp(x[nc]);
  R.pressure_scale_sd = R.pressure_scale * std::sqrt(std::max(0.0, Cx(nc, nc)));
  for (int k = 0; k < nc; ++k) {
    CylinderEstimate& e = R.cylinders[k];
    e.cylinder = k + 1;
    e.gain = g[k];
    e.gain_sd = std::sqrt(std::max(0.0, R.cov_gain(k, k)));
    const double a = w.share;  // a cylinder's work relative to the reference: 1 + a g
    double mo = 0.0;
    for (int j = 0; j < nc; ++j)
      if (j != k) mo += 1.0 + a * g[j];
    mo /= nc - 1;
    e.contrast = (1.0 + a * g[k]) / mo - 1.0;
    Eigen::VectorXd grad(nc);
    for (int j = 0; j < nc; ++j) grad[j] = j == k ? a / mo : -a * (1.0 + a * g[k]) / (mo * mo * (nc - 1));
    e.contrast_sd = std::sqrt(std::max(0.0, grad.dot(R.cov_gain * grad)));
    if (S.estimate_shift) {
      const int o = nc + 1;
      e.shift = fs.params[o + k].FromX(x[o + k]);
      e.shift_sd = fs.params[o + k].scale * std::sqrt(std::max(0.0, Cx(o + k, o + k)));
      Eigen::VectorXd a = Eigen::VectorXd::Constant(nc, -1.0 / (nc - 1));
      a[k] = 1.0;
      double sc = 0.0, vs = 0.0;
      for (int j = 0; j < nc; ++j) {
        sc += a[j] * fs.params[o + j].FromX(x[o + j]);
        for (int i = 0; i < nc; ++i)
          vs += a[j] * a[i] * fs.params[o + j].scale * fs.params[o + i].scale * Cx(o + j, o + i);
      }
      e.shift_contrast = sc;
      e.shift_contrast_sd = std::sqrt(std::max(0.0, vs));
    }
  }
  if (S.estimate_shift) {
    const int o = 2 * nc + 1;
    R.pressure_shift = fs.params[o].FromX(x[o]);
    R.pressure_shift_sd = fs.params[o].scale * std::sqrt(std::max(0.0, Cx(o, o)));
  }
  const double tw = w.trace_work * R.pressure_scale;
  R.decision = Decide(g, R.cov_gain, S.alpha, S.misfire_work_fraction, tw, w.share, S.spread_pct / 100.0, &w.fuel);
  if (R.fast.ok) {
    // The fast path at this point's measured samples.
    Eigen::VectorXd meas(R.fast.samples);
    int so = 0;
    for (const SpeedSamples& s : fs.points[0].signals)
      for (double v : s.speed) meas[so++] = v;
    const Eigen::VectorXd gf = FastEstimate(R.fast, meas);
    R.fast.gains.assign(gf.data(), gf.data() + gf.size());
    R.fast.gain_sd.resize(nc);
    for (int c = 0; c < nc; ++c) {
      R.fast.gain_sd[c] = std::sqrt(std::max(0.0, R.fast.cov_gain(c, c)));
      // Gauge-free comparison: both in the same gauge already (same B).
      const double d = std::abs(gf[c] - g[c]);
      R.fast.max_abs_diff = std::max(R.fast.max_abs_diff, d);
      if (R.cylinders[c].gain_sd > 0)
        R.fast.max_diff_sigmas = std::max(R.fast.max_diff_sigmas, d / R.cylinders[c].gain_sd);
    }
    R.fast.decision = Decide(gf, R.fast.cov_gain, S.alpha, S.misfire_work_fraction, w.trace_work, w.share,
                             S.spread_pct / 100.0, &w.fuel);
  }
  R.ok = true;
  R.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (S.progress) {
    std::lock_guard<std::mutex> lk(*log_mu);
    std::cerr << "cylinders: " << R.point << ": " << R.iterations << " iteration(s), chi2/n "
              << Fmt("%.2f", R.chi2 / std::max(1, R.num_residuals)) << ", " << R.decision.summary << " ("
              << Fmt("%.1f", R.seconds) << " s)\n";
  }
}

}  // namespace

CylindersResult RunCylinders(const CylindersSpec& spec) {
  CylindersResult out;
  const FitSpec& base = spec.fit;
  const EngineModel& m = base.engine.model;
  const int nc = spec.cylinders;
  out.constraints.push_back("fixed at the calibrated engine's values (" + spec.engine_source +
                            "): every parameter but the cylinder gains" +
                            std::string(spec.estimate_shift ? " and shifts" : "") + " and the pressure scale" +
                            (spec.estimate_shift ? " and shift" : ""));
  out.constraints.push_back(
      "each cylinder's pressure = p_ref - D + (1 + g_c) D, D " +
      std::string(
          spec.shape == "fuel"
              ? "the combustion model's pressure increment of a fuel change at the point's speed and load, "
                "scaled to the reference's work (the trace's own combustion part where no load fraction is stated)"
              : "the trace's combustion part (the trace minus its compression mirrored over the expansion stroke)") +
      ": g_c scales what a fuel offset moves, not the compression (registry: the split engine's cylinder.<n+" +
      std::to_string(nc) + ">.pressure_gain)");
  out.constraints.push_back(
      "a common gain of all cylinders is nearly the pressure scale (exactly so for a gain on the whole trace, s(1 + "
      "g_c) p_ref)" +
      std::string(spec.estimate_shift ? "; a common shift is the pressure shift" : "") + ": the scale" +
      (spec.estimate_shift ? " and shift are" : " is") + " fitted with the gains");
  if (spec.gauge == "measured_cylinder")
    out.constraints.push_back("gauge: the measured cylinder's gain" +
                              std::string(spec.estimate_shift ? " and shift" : "") +
                              " = 0 (the reference trace is its own pressure); the pressure scale has the point's "
                              "systematic_scale_rel as prior" +
                              (spec.estimate_shift ? ", the shift its systematic_deg" : ""));
  else
    out.constraints.push_back("gauge: the gains sum to 0" +
                              std::string(spec.estimate_shift ? " (the shifts too)" : "") +
                              "; the pressure scale takes the point's mean level relative to the reference, no prior");
  out.constraints.push_back(
      "a balanced engine's cylinders scatter by spread_pct = " + Fmt("%g", spec.spread_pct) +
      " % of indicated work (1 sigma, independent): added to each gain's variance in the test, the "
      "selection and the named offsets' intervals");
  out.constraints.push_back("decided on gauge-free quantities only: the chi2 of 'all gains equal' (" +
                            std::to_string(nc - 1) + " dof) and each cylinder's work relative to the others");
  std::optional<PressureSet> ref;  // the reference point's trace, replicated
  double ref_work = 0.0;
  if (spec.reference == "point") {
    const PointDataset d = ReadPoint(spec.reference_file);
    ref = PressureFromPoint(d, nc);
  }
  std::vector<PointWork> work(base.points.size());
  out.points.resize(base.points.size());
  for (size_t k = 0; k < base.points.size(); ++k) {
    PointWork& w = work[k];
    w.spec = &spec;
    w.fs = base;
    w.fs.points = {base.points[k]};
    w.fs.progress = false;
    w.fs.threads = 1;
    w.data = ReadPoint(base.points[k].file);
    w.measured = w.data.pressure.empty() ? 0 : std::clamp(w.data.pressure[0].cylinder - 1, 0, nc - 1);
    const PressureSet whole = ref ? *ref : w.fs.points[0].op.pressure;
    SplitPointPressure(&w.fs, nc, whole, nullptr);
    EngineGeometryForCombustion geo;
    geo.bore = base.engine.params[m.geometry.bore];  // (the split engine's masses are halved; not used here)
    geo.stroke = base.engine.params[m.geometry.stroke];
    geo.conrod = base.engine.params[m.geometry.conrod_length];
    {
      const PressureSet& ps = w.fs.points[0].op.pressure;
      const double wm = IndicatedWork(geo, ps.traces[0]), wc = IndicatedWork(geo, ps.traces[1]);
      w.trace_work = wm + wc;
      w.share = w.trace_work > 0 ? wc / w.trace_work : 1.0;
    }
    if (spec.shape == "fuel") {
      PointCylinders& R0 = out.points[k];
      if (w.data.load_fraction < 0) {
        R0.warnings.push_back(
            "no load_fraction: the deviation shape is the mirrored combustion part, not the fuel increment");
      } else {
        // The combustion model's pressure increment of a fuel change at this point's speed
        // and load, about the fuel whose work is the reference's: d p / d ln m_f, scaled
        // so that a gain g adds g times the reference's work.
        try {
          const CombustionParams cp = CombustionParamsForLoadPoint({w.data.speed_rpm, w.data.load_fraction});
          const double m0 = FuelForIndicatedWork(geo, cp, w.trace_work, 0.5);
          const PeriodicHermite pp = SynthesizePressure(geo, cp, 1.05 * m0, 0.5);
          const PeriodicHermite pm = SynthesizePressure(geo, cp, 0.95 * m0, 0.5);
          const double dw = IndicatedWork(geo, pp) - IndicatedWork(geo, pm);
          std::vector<double> xs, ys;
          const double per = pp.period();
          for (int i = 0; i < 1440; ++i) {
            xs.push_back(per * i / 1440);
            ys.push_back((pp(xs.back()) - pm(xs.back())) * w.trace_work / dw);
          }
          const PeriodicHermite inc(xs, ys, per);
          SplitPointPressure(&w.fs, nc, whole, &inc);
          w.share = 1.0;
        } catch (const std::invalid_argument& e) {
          R0.warnings.push_back(std::string("the fuel increment could not be made (") + e.what() +
                                "): the deviation shape is the mirrored combustion part");
        }
      }
    }
    (void)ref_work;
    w.fuel.speed_rpm = w.data.speed_rpm;
    w.fuel.load_fraction = w.data.load_fraction;
    w.fuel.bore = geo.bore;
    w.fuel.stroke = geo.stroke;
    w.fuel.conrod = geo.conrod;
    PointCylinders& R = out.points[k];
    R.point = base.points[k].name;
    R.file = base.points[k].file;
    R.measured_cylinder = w.measured + 1;
    R.speed_rpm = base.points[k].op.mean_speed * kRpm;
    R.load_fraction = w.data.load_fraction;
    for (const SpeedSignal& sg : w.data.speed)
      if (!w.fs.points[0].signals.empty() && sg.instrument == w.fs.points[0].signals[0].instrument)
        R.cycles_averaged = std::max(1, sg.cycles);
    if (!w.fuel.ok()) R.warnings.push_back("no load_fraction stated: the offsets are not converted to fuel");
  }
  std::mutex mu;
  std::atomic<int> next{0};
  auto run = [&]() {
    for (int k; (k = next++) < static_cast<int>(work.size());) {
      try {
        AnalysePoint(work[k], &out.points[k], &mu);
      } catch (const std::exception& e) {
        out.points[k].ok = false;
        out.points[k].error = e.what();
      }
    }
  };
  const int nt = std::max(1, std::min<int>(spec.threads, static_cast<int>(work.size())));
  std::vector<std::thread> pool;
  for (int i = 1; i < nt; ++i) pool.emplace_back(run);
  run();
  for (auto& t : pool) t.join();
  for (const PointCylinders& p : out.points) out.all_ok &= p.ok;
  return out;
}

// ---- outputs -----------------------------------------------------------------------------------

namespace {

json DecisionJson(const Decision& d) {
  json named = json::array();
  for (const NamedCylinder& c : d.named) {
    json n = {{"cylinder", c.cylinder},
              {"gain_offset", c.delta},
              {"gain_offset_sd", c.delta_sd},
              {"work_pct", c.work_pct},
              {"work_pct_ci95", {c.work_pct_low, c.work_pct_high}},
              {"misfire", c.misfire}};
    if (c.fuel_ok) {
      n["fuel_mg"] = c.fuel_mg;
      n["fuel_mg_ci95"] = {c.fuel_mg_low, c.fuel_mg_high};
    } else {
      n["fuel_mg"] = nullptr;
    }
    named.push_back(n);
  }
  json j = {{"imbalanced", d.imbalanced},
            {"chi2", d.statistic},
            {"dof", d.dof},
            {"threshold", d.threshold},
            {"p", d.p},
            {"named", named},
            {"chi2_remaining", d.remaining},
            {"balanced_gain", d.balanced_gain},
            {"balanced_work_J", d.balanced_work_J},
            {"summary", d.summary}};
  j["balanced_fuel_mg"] = d.fuel_ok ? json(d.balanced_fuel_mg) : json(nullptr);
  return j;
}

}  // namespace

json CylindersJson(const CylindersSpec& spec, const CylindersResult& r) {
  json j;
  j["format"] = "flywheel-cylinders-result/1";
  j["name"] = spec.name;
  j["config"] = spec.file;
  j["engine"] = spec.engine_source;
  j["calibrated"] = spec.calibrated;
  j["reference"] = spec.reference == "own" ? json("own") : json({{"point", spec.reference_file}});
  j["gauge"] = spec.gauge;
  j["estimate"] = spec.estimate_shift ? json({"pressure_gain", "pressure_shift"}) : json({"pressure_gain"});
  j["alpha"] = spec.alpha;
  j["spread_pct"] = spec.spread_pct;
  j["shape"] = spec.shape;
  j["misfire_work_fraction"] = spec.misfire_work_fraction;
  j["constraints"] = r.constraints;
  j["note"] =
      "gain g_c: p_c = s (1 + g_c) p_ref(phi - delta - delta_c) + ...; contrast: (1 + g_k) / mean_{j != k}(1 + g_j) - "
      "1 "
      "(work relative to the other cylinders, gauge-free); intervals 95 %, covariance scaled by max(1, sigma2_hat); "
      "work_pct relative to the unnamed cylinders; fuel through the combustion model (model/combustion.h) at the "
      "point's speed and load fraction";
  json pts = json::array();
  for (const PointCylinders& p : r.points) {
    json q = {{"point", p.point}, {"file", p.file}, {"ok", p.ok}};
    if (!p.ok) {
      q["error"] = p.error;
      pts.push_back(q);
      continue;
    }
    q["measured_cylinder"] = p.measured_cylinder;
    q["speed_rpm"] = p.speed_rpm;
    q["load_fraction"] = p.load_fraction;
    q["cycles_averaged"] = p.cycles_averaged;
    q["converged"] = p.converged;
    q["iterations"] = p.iterations;
    q["evaluations"] = p.evaluations;
    q["chi2"] = p.chi2;
    q["chi2_start"] = p.chi2_start;
    q["num_residuals"] = p.num_residuals;
    q["dof"] = p.dof;
    q["sigma2_hat"] = p.sigma2_hat;
    q["covariance_scale"] = p.covariance_scale;
    q["misfit"] = p.misfit;
    q["pressure_scale"] = {{"value", p.pressure_scale}, {"sd", p.pressure_scale_sd}};
    if (spec.estimate_shift)
      q["pressure_shift_deg"] = {{"value", p.pressure_shift / kDeg}, {"sd", p.pressure_shift_sd / kDeg}};
    json cyl = json::array();
    for (const CylinderEstimate& e : p.cylinders) {
      json c = {{"cylinder", e.cylinder},
                {"name", "cylinder." + std::to_string(e.cylinder) + ".pressure_gain"},
                {"split_registry",
                 "cylinder." + std::to_string(e.cylinder + static_cast<int>(p.cylinders.size())) + ".pressure_gain"},
                {"gain", e.gain},
                {"gain_sd", e.gain_sd},
                {"gain_ci95", {e.gain - kZ95 * e.gain_sd, e.gain + kZ95 * e.gain_sd}},
                {"contrast", e.contrast},
                {"contrast_sd", e.contrast_sd},
                {"contrast_ci95", {e.contrast - kZ95 * e.contrast_sd, e.contrast + kZ95 * e.contrast_sd}}};
      if (spec.estimate_shift) {
        c["shift_deg"] = e.shift / kDeg;
        c["shift_sd_deg"] = e.shift_sd / kDeg;
        c["shift_contrast_deg"] = e.shift_contrast / kDeg;
        c["shift_contrast_sd_deg"] = e.shift_contrast_sd / kDeg;
      }
      cyl.push_back(c);
    }
    q["cylinders"] = cyl;
    json cov = json::array();
    for (int i = 0; i < p.cov_gain.rows(); ++i) {
      json row = json::array();
      for (int k = 0; k < p.cov_gain.cols(); ++k) row.push_back(p.cov_gain(i, k));
      cov.push_back(row);
    }
    q["gain_covariance"] = cov;
    q["singular_values"] =
        std::vector<double>(p.singular_values.data(), p.singular_values.data() + p.singular_values.size());
    q["decision"] = DecisionJson(p.decision);
    if (p.fast.ok) {
      q["fast_path"] = {{"orders", p.fast.orders},
                        {"samples", p.fast.samples},
                        {"gains", p.fast.gains},
                        {"gain_sd", p.fast.gain_sd},
                        {"max_abs_diff", p.fast.max_abs_diff},
                        {"max_diff_sigmas", p.fast.max_diff_sigmas},
                        {"decision", DecisionJson(p.fast.decision)}};
    } else if (spec.fast_path) {
      q["fast_path"] = {{"error", p.fast.error}};
    }
    q["seconds"] = p.seconds;
    q["warnings"] = p.warnings;
    pts.push_back(q);
  }
  j["points"] = pts;
  return j;
}

std::string CylindersSummaryText(const CylindersSpec& spec, const CylindersResult& r) {
  std::ostringstream os;
  os << "cylinders " << spec.name << ": engine " << spec.engine_source << "\n";
  os << "reference pressure: " << (spec.reference == "own" ? "each point's own measured cylinder" : spec.reference_file)
     << "; gauge " << spec.gauge << "; false-alarm level " << Fmt("%g", spec.alpha) << "\n";
  for (const std::string& c : r.constraints) os << "  constraint: " << c << "\n";
  for (const std::string& c : spec.calibrated) os << "  calibrated: " << c << "\n";
  for (const PointCylinders& p : r.points) {
    os << "\npoint " << p.point;
    if (!p.ok) {
      os << ": FAILED: " << p.error << "\n";
      continue;
    }
    os << " (" << Fmt("%.0f", p.speed_rpm) << " rpm, measured cylinder " << p.measured_cylinder << "): chi2/n "
       << Fmt("%.2f", p.chi2 / std::max(1, p.num_residuals)) << ", " << p.iterations << " iteration(s)"
       << (p.converged ? "" : ", NOT converged") << ", pressure scale " << Fmt("%.4f", p.pressure_scale) << "\n";
    os << "  cyl      gain        sd   work vs others [%]   95 % interval";
    if (spec.estimate_shift) os << "   shift vs others [deg]";
    if (p.fast.ok) os << "   fast gain";
    os << "\n";
    for (size_t c = 0; c < p.cylinders.size(); ++c) {
      const CylinderEstimate& e = p.cylinders[c];
      char b[256];
      std::snprintf(b, sizeof b, "  %3d  %+8.4f  %8.4f   %+8.2f             [%+7.2f, %+7.2f]", e.cylinder, e.gain,
                    e.gain_sd, 100 * e.contrast, 100 * (e.contrast - kZ95 * e.contrast_sd),
                    100 * (e.contrast + kZ95 * e.contrast_sd));
      os << b;
      if (spec.estimate_shift)
        os << Fmt("   %+8.3f", e.shift_contrast / kDeg) << Fmt(" +- %.3f", kZ95 * e.shift_contrast_sd / kDeg);
      if (p.fast.ok) os << Fmt("   %+8.4f", p.fast.gains[c]);
      os << "\n";
    }
    os << "  decision: " << p.decision.summary << "\n";
    if (p.decision.fuel_ok)
      os << "  balanced cylinders: " << Fmt("%.0f", p.decision.balanced_work_J) << " J, "
         << Fmt("%.1f", p.decision.balanced_fuel_mg) << " mg fuel equivalent\n";
    if (p.fast.ok)
      os << "  fast path (orders 0.5.." << Fmt("%g", spec.max_order) << "): " << p.fast.decision.summary
         << "; max |g_fast - g| " << Fmt("%.4f", p.fast.max_abs_diff) << " (" << Fmt("%.2f", p.fast.max_diff_sigmas)
         << " sd)\n";
    for (const std::string& w : p.warnings) os << "  warning: " << w << "\n";
  }
  return os.str();
}

std::string CylindersEstimatesCsv(const CylindersResult& r) {
  std::ostringstream os;
  os << "point,cylinder,gain,gain_sd,contrast,contrast_sd,shift_deg,shift_sd_deg,fast_gain\n";
  for (const PointCylinders& p : r.points) {
    if (!p.ok) continue;
    for (size_t c = 0; c < p.cylinders.size(); ++c) {
      const CylinderEstimate& e = p.cylinders[c];
      char b[400];
      std::snprintf(b, sizeof b, "%s,%d,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,", p.point.c_str(), e.cylinder, e.gain, e.gain_sd,
                    e.contrast, e.contrast_sd, e.shift / kDeg, e.shift_sd / kDeg);
      os << b;
      if (p.fast.ok) os << Fmt("%.9g", p.fast.gains[c]);
      os << "\n";
    }
  }
  return os.str();
}

std::string CylindersDecisionsCsv(const CylindersResult& r) {
  std::ostringstream os;
  os << "point,path,imbalanced,chi2,dof,threshold,p,cylinder,work_pct,work_pct_low,work_pct_high,fuel_mg,fuel_mg_low,"
        "fuel_mg_high,misfire\n";
  for (const PointCylinders& p : r.points) {
    if (!p.ok) continue;
    for (int path = 0; path < 2; ++path) {
      if (path == 1 && !p.fast.ok) continue;
      const Decision& d = path == 0 ? p.decision : p.fast.decision;
      auto head = [&]() {
        char b[300];
        std::snprintf(b, sizeof b, "%s,%s,%d,%.6g,%d,%.6g,%.6g,", p.point.c_str(), path == 0 ? "nonlinear" : "fast",
                      d.imbalanced ? 1 : 0, d.statistic, d.dof, d.threshold, d.p);
        return std::string(b);
      };
      if (d.named.empty()) os << head() << ",,,,,,,\n";
      for (const NamedCylinder& c : d.named) {
        char b[300];
        if (c.fuel_ok)
          std::snprintf(b, sizeof b, "%d,%.6g,%.6g,%.6g,%.6g,%.6g,%.6g,%d", c.cylinder, c.work_pct, c.work_pct_low,
                        c.work_pct_high, c.fuel_mg, c.fuel_mg_low, c.fuel_mg_high, c.misfire ? 1 : 0);
        else
          std::snprintf(b, sizeof b, "%d,%.6g,%.6g,%.6g,,,,%d", c.cylinder, c.work_pct, c.work_pct_low, c.work_pct_high,
                        c.misfire ? 1 : 0);
        os << head() << b << "\n";
      }
    }
  }
  return os.str();
}

}  // namespace flywheel
