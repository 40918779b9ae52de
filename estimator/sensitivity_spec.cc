#include "estimator/sensitivity_spec.h"

#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <set>
#include <stdexcept>
#include <thread>

#include "io/dataset.h"
#include "io/errors.h"

namespace flywheel {

namespace {

constexpr double kRpm = 30.0 / M_PI;

void Appendf(std::string* o, const char* fmt, ...) {
  char b[1024];
  va_list ap;
  va_start(ap, fmt);
  const int n = std::vsnprintf(b, sizeof b, fmt, ap);
  va_end(ap);
  if (n < 0) return;
  if (static_cast<size_t>(n) < sizeof b) {
    o->append(b, n);
    return;
  }
  std::string big(n + 1, '\0');
  va_start(ap, fmt);
  std::vsnprintf(big.data(), big.size(), fmt, ap);
  va_end(ap);
  o->append(big.data(), n);
}

std::string Printf(const char* fmt, double a, double b = 0.0) {
  char buf[256];
  std::snprintf(buf, sizeof buf, fmt, a, b);
  return buf;
}

OperatingPoint PointFromCampaign(const CampaignEntry& e, int num_cylinders) {
  const PointDataset d = ReadPoint(e.file);  // (its speed_rpm is checked positive there)
  OperatingPoint op = OperatingPointFromDataset(d, num_cylinders);
  op.name = e.name;
  return op;
}

std::string OrderLabel(double n) {
  char b[16];
  std::snprintf(b, sizeof b, "%g", n);
  return b;
}

std::string Coordinate(const SensitivityCoordinate& c, const ParameterInfo& info) {
  if (c.log) return "log";
  char b[48];
  std::snprintf(b, sizeof b, "/%.3g %s", info.scale, info.unit.c_str());
  return b;
}

void PrintPoint(std::string* o, const EngineConfig& eng, const std::vector<SensitivityCoordinate>& coords,
                const PointSensitivity& p, int top, double seconds) {
  const char* bal = p.balance == Balance::kLoad       ? "d_load_Nm"
                    : p.balance == Balance::kFriction ? "d_friction"
                                                      : "d_mean_rpm";
  Appendf(o,
          "\npoint %s: %.1f rpm, load %.1f N m, friction scale %.5g (%s balance); p2p %.3f rpm; %.1f cycles, %.2f s\n",
          p.point.c_str(), p.mean_speed_rpm, p.load_torque, p.friction_scale, BalanceName(p.balance),
          p.peak_to_peak_rpm, p.cycle_equivalents, seconds);
  Appendf(o, "%5s %-38s %-10s %-16s %11s %6s %6s %12s\n", "rank", "parameter", "unit", "coordinate", "norm_rpm",
          "order", "share", bal);
  const int n = static_cast<int>(p.ranking.size());
  int shown = 0;
  std::vector<int> zero;
  for (int r = 0; r < n; ++r) {
    const int j = p.ranking[r];
    if (p.norm_rpm[j] == 0.0) {
      zero.push_back(j);
      continue;
    }
    if (shown >= top) continue;
    ++shown;
    const ParameterInfo& info = eng.model.registry.info(coords[j].index);
    const double dbal = p.balance == Balance::kNone ? p.d_mean_rpm[j] : p.d_balance[j];
    Appendf(o, "%5d %-38s %-10s %-16s %11.4g %6s %6.2f %12.4g\n", r + 1, coords[j].name.c_str(), info.unit.c_str(),
            Coordinate(coords[j], info).c_str(), p.norm_rpm[j], OrderLabel(p.orders[p.dominant[j]]).c_str(),
            p.dominant_share[j], dbal);
  }
  const int rest = n - static_cast<int>(zero.size()) - shown;
  if (rest > 0) {
    double mn = HUGE_VAL;
    for (int j = 0; j < n; ++j)
      if (p.norm_rpm[j] > 0) mn = std::min(mn, p.norm_rpm[j]);
    Appendf(o, "      ... %d more with effect (norms down to %.3g rpm; --top, or --out for all)\n", rest, mn);
  }
  if (zero.empty()) {
    Appendf(o, "      no parameter with zero effect\n");
  } else {
    Appendf(o, "      no effect (norm exactly 0: the speed signal cannot see it):");
    for (int j : zero) Appendf(o, " %s", coords[j].name.c_str());
    Appendf(o, "\n");
  }
}

void PrintIdentifiability(std::string* o, const std::vector<SensitivityCoordinate>& coords,
                          const IdentifiabilitySummary& I, int points, int orders) {
  Appendf(o, "\nidentifiability: stacked Jacobian of %d point(s) x %d orders x (cos, sin) = %d rows, %d columns\n",
          points, orders, I.rows, I.columns);
  if (I.singular_values.size() == 0) {
    Appendf(o, "  no column with effect\n");
    return;
  }
  const double smax = I.singular_values[0];
  Appendf(o, "  singular values: max %.4g rpm, smallest computed %.3g rpm; %d numerically null (<= 1e-7 max)", smax,
          I.singular_values[I.singular_values.size() - 1], I.numerically_null);
  Appendf(o, ", %d weak (<= %.0e max)\n", I.weak, I.weak_fraction);
  if (I.structurally_null)
    Appendf(o,
            "  %d rows < %zu columns with effect: at least %d directions are invisible here (add points or orders)\n",
            I.rows, I.columns_used.size(), I.structurally_null);
  if (!I.zero_columns.empty()) Appendf(o, "  %zu column(s) with no effect left out\n", I.zero_columns.size());
  Appendf(o, "  weakest combinations (right singular vectors, largest weight +1, weights >= 0.005):\n");
  for (const auto& c : I.weakest) {
    Appendf(o, "    sigma %9.3g:", c.sigma);
    for (auto [k, v] : c.weights) Appendf(o, " %+.3g %s", v, coords[k].name.c_str());
    Appendf(o, "\n");
  }
  Appendf(o, "  nearly parallel columns (|cos| > %.2f): %d pair(s)%s\n", I.similarity_threshold, I.similar_total,
          I.similar_total > static_cast<int>(I.similar.size()) ? ", the closest:" : "");
  for (const auto& pr : I.similar)
    Appendf(o, "    %+.5f  %s ~ %s\n", pr.cosine, coords[pr.a].name.c_str(), coords[pr.b].name.c_str());
}

void PrintStudy(std::string* o, const PerturbationStudy& S) {
  const bool load = S.balance == Balance::kLoad;
  Appendf(o, "\nperturbation study at %s (%s balance re-solved; linear = nominal + Jacobian.dx)\n", S.point.c_str(),
          BalanceName(S.balance));
  Appendf(o, "%-26s %10s %8s", "case", load ? "load_Nm" : "friction", "p2p_rpm");
  for (double n : S.orders) Appendf(o, " %6s", ("A" + OrderLabel(n)).c_str());
  Appendf(o, " %8s\n", "lin_err");
  auto row = [&](const char* label, const SpeedSummary& s, double err) {
    Appendf(o, "%-26s %10.5g %8.3f", label, s.balance_value, s.peak_to_peak_rpm);
    for (size_t k = 0; k < S.orders.size(); ++k) Appendf(o, " %6.3f", k < s.c.size() ? std::abs(s.c[k]) : 0.0);
    if (err >= 0) Appendf(o, " %7.2f%%", 100.0 * err);
    Appendf(o, "\n");
  };
  row("nominal", S.nominal, -1);
  for (const auto& O : S.outcomes) {
    Appendf(o, "%s (%s)\n", O.pert.name.c_str(), O.pert.description.c_str());
    if (O.status.ok)
      row("  re-simulated", O.nonlinear, -1);
    else
      Appendf(o, "  re-simulated: failed: %s\n", O.status.message.c_str());
    row("  linear", O.linear, O.status.ok ? O.relative_error : -1);
  }
  Appendf(o,
          "amplitudes A_n [rpm] of the %s speed; lin_err = |dc_lin - dc_sim| / |dc_sim| over the complex\n"
          "coefficients c_n of orders %s..%s (phase included)\n",
          "encoder body's", OrderLabel(S.orders.front()).c_str(), OrderLabel(S.orders.back()).c_str());
}

}  // namespace

SensitivitySpec LoadSensitivitySpec(const SensitivityRequest& r) {
  SensitivitySpec S;
  S.engine = LoadEngineConfig(r.engine_file);
  const EngineConfig& eng = S.engine;
  const EngineModel& m = eng.model;
  const int nc = static_cast<int>(m.cylinders.size());
  if (!r.solver_file.empty()) S.solver = LoadSolverOptions(r.solver_file);
  S.options.max_order = r.max_order;
  if (!(S.options.max_order >= 0.5) || S.options.max_order >= 180.0)
    throw std::invalid_argument("max-order: must be in [0.5, 180) (the 1 deg grid's Nyquist order is 180)");
  std::vector<int> indices;
  if (!r.params.empty()) {
    try {
      indices = MatchParameters(m.registry, r.params);
    } catch (const std::invalid_argument& e) {
      throw std::invalid_argument(std::string("params: ") + e.what() + " in " + eng.file +
                                  " (flywheel print-config ENGINE.json lists the registry)");
    }
  }
  S.coords = SensitivityCoordinates(eng, indices);
  // Operating points.
  std::vector<OperatingPoint>& ops = S.points;
  for (const auto& f : r.op_files) ops.push_back(LoadOperatingPoint(f, nc));
  std::vector<CampaignEntry> campaign;
  if (!r.points.empty() && r.campaign_file.empty())
    throw std::invalid_argument("points selects campaign points: give a campaign");
  if (!r.campaign_file.empty()) {
    const std::string& cf = r.campaign_file;
    campaign = ReadCampaignIndex(cf);
    if (campaign.empty()) throw InputError(cf, "points", "at least one point", "an empty array");
    std::vector<const CampaignEntry*> sel;
    const bool all = r.points.size() == 1 && r.points[0] == "all";
    if (!r.points.empty() && !all) {
      for (const auto& n : r.points) {
        const CampaignEntry* hit = nullptr;
        for (const auto& e : campaign)
          if (e.name == n) hit = &e;
        if (!hit) {
          std::string names;
          for (const auto& e : campaign) names += (names.empty() ? "" : ", ") + e.name;
          throw std::invalid_argument("points: no point '" + n + "' in " + cf + " (it has: " + names + ")");
        }
        sel.push_back(hit);
      }
    } else if (all) {
      for (const auto& e : campaign) sel.push_back(&e);
    } else {
      // The full-load point of each speed (fired points with the campaign's highest load
      // fraction, the first listed per speed).
      double best = -HUGE_VAL;
      for (const auto& e : campaign)
        if (!e.motored) best = std::max(best, e.load_fraction);
      std::set<double> speeds;
      for (const auto& e : campaign)
        if (!e.motored && e.load_fraction == best && speeds.insert(e.speed_rpm).second) sel.push_back(&e);
      if (sel.empty()) throw InputError(cf, "points", "at least one fired point", "only motored points");
    }
    for (const CampaignEntry* e : sel) ops.push_back(PointFromCampaign(*e, nc));
  }
  if (ops.empty()) {
    if (eng.default_operating_point.empty())
      throw std::invalid_argument(
          "no operating point: give an operating point file or a campaign (the engine config "
          "names no default_operating_point)");
    ops.push_back(LoadOperatingPoint(eng.default_operating_point, nc));
  }
  // The perturbation study's point: the named one, else the thesis's 1900 rpm, failing
  // that the fastest fired campaign point (full load first), else the first point.
  S.study = r.perturbation_study || !r.study_point.empty();
  if (S.study) {
    std::string name;
    bool named = !r.study_point.empty();
    if (named) {
      name = r.study_point;
    } else if (!campaign.empty()) {
      const CampaignEntry* pick = nullptr;
      auto better = [](const CampaignEntry& e, const CampaignEntry* p) {
        if (!p) return true;
        const bool e19 = std::abs(e.speed_rpm - 1900.0) < 0.5, p19 = std::abs(p->speed_rpm - 1900.0) < 0.5;
        if (e19 != p19) return e19;
        if (e.speed_rpm != p->speed_rpm) return e.speed_rpm > p->speed_rpm;
        return e.load_fraction > p->load_fraction;
      };
      for (const auto& e : campaign)
        if (!e.motored && better(e, pick)) pick = &e;
      name = (pick ? *pick : campaign.front()).name;
      named = true;
    }
    if (named) {
      bool found = false;
      for (const auto& op : ops)
        if (op.name == name) S.study_point = op, found = true;
      if (!found)
        for (const auto& e : campaign)
          if (e.name == name) S.study_point = PointFromCampaign(e, nc), found = true;
      if (!found) throw std::invalid_argument("study-point: no operating point or campaign point named '" + name + "'");
    } else {
      S.study_point = ops.front();
    }
  }
  if (r.threads < 0 || r.threads > 256) throw std::invalid_argument("threads: must be in [0, 256] (0: one per core)");
  int threads = r.threads;
  if (threads == 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  S.threads = std::max(1, std::min<int>(threads, static_cast<int>(ops.size())));
  return S;
}

SensitivityResult RunSensitivityAnalysis(const SensitivitySpec& spec) {
  SensitivityResult R;
  const auto& ops = spec.points;
  auto say = [&](const std::string& s) { ReportProgress(spec.on_progress, spec.progress, "sensitivity", s); };
  say(std::to_string(ops.size()) + " point(s) x " + std::to_string(spec.coords.size()) + " parameter(s), orders 0.5.." +
      OrderLabel(OrderList(spec.options.max_order).back()) + ", on " + std::to_string(spec.threads) + " thread(s)");
  R.seconds.assign(ops.size(), 0.0);
  size_t done = 0;
  R.points = ComputePointSensitivities(
      spec.engine, ops, spec.solver, spec.coords, spec.options, spec.threads,
      [&](size_t k, const PointSensitivity& p, double dt) {
        R.seconds[k] = dt;
        char b[256];
        std::snprintf(b, sizeof b, "[%zu/%zu] %s (%.0f rpm, %.0f N m): %s, %.0f cycles, %.2f s", ++done, ops.size(),
                      ops[k].name.c_str(), ops[k].mean_speed * kRpm, ops[k].load_torque, p.status.ok ? "ok" : "FAILED",
                      p.cycle_equivalents, dt);
        say(b);
      });
  for (size_t k = 0; k < R.points.size(); ++k)
    if (!R.points[k].status.ok) {
      R.failed_at = "point " + ops[k].name;
      R.failure = R.points[k].status;
      return R;
    }
  R.identifiability = AnalyseIdentifiability(R.points);
  if (spec.study) {
    const auto cases = ThesisPerturbations(spec.engine.model);
    say("perturbation study at " + spec.study_point.name + ": " + std::to_string(cases.size()) + " cases");
    const auto t0 = std::chrono::steady_clock::now();
    R.study =
        RunPerturbationStudy(spec.engine, spec.study_point, spec.solver, cases, std::min(6.0, spec.options.max_order));
    say("perturbation study done, " +
        Printf("%.2f s", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count()));
    if (!R.study.status.ok) {
      R.failed_at = "the perturbation study's point " + spec.study_point.name;
      R.failure = R.study.status;
      return R;
    }
    for (const auto& O : R.study.outcomes)
      if (!O.status.ok) {
        R.failed_at = "perturbation " + O.pert.name;
        R.failure = O.status;
        return R;
      }
  }
  R.ok = true;
  return R;
}

std::string SensitivitySummaryText(const SensitivitySpec& spec, const SensitivityResult& R, int top) {
  std::string out;
  std::string* o = &out;
  const EngineModel& m = spec.engine.model;
  if (R.points.empty()) return out;
  Appendf(o, "sensitivity of the %s speed's orders 0.5..%s of %s to %zu parameter(s)\n",
          m.masses[m.encoder_mass].name.c_str(), OrderLabel(R.points[0].orders.back()).c_str(), m.name.c_str(),
          spec.coords.size());
  Appendf(o,
          "coordinates: log = per unit ln p (about per 100 %%), /scale = per registry scale; norm = "
          "sqrt(sum_n d_cos^2 + d_sin^2) [rpm]; order = the dominant one, share = its part of norm^2\n");
  for (size_t k = 0; k < R.points.size(); ++k) PrintPoint(o, spec.engine, spec.coords, R.points[k], top, R.seconds[k]);
  PrintIdentifiability(o, spec.coords, R.identifiability, static_cast<int>(R.points.size()),
                       static_cast<int>(R.points[0].orders.size()));
  if (spec.study) PrintStudy(o, R.study);
  return out;
}

}  // namespace flywheel
