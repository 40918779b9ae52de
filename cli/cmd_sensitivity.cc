// flywheel sensitivity: normalised sensitivities of the flywheel speed's orders to every
// registry parameter, what the speed signal can tell apart, and the thesis's
// perturbation study beside the Jacobian's linear prediction.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <set>
#include <sstream>
#include <thread>

#include "cli/common.h"
#include "estimator/sensitivity_report.h"
#include "io/dataset.h"
#include "io/json_reader.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {

constexpr double kRpm = 30.0 / M_PI;

const char* kHelp = R"(usage: flywheel sensitivity ENGINE.json [options]

Normalised sensitivities of the encoder body's (flywheel's) speed orders 0.5, 1, ...,
max-order to every registry parameter, at each operating point: exact derivatives of
the periodic steady state (friction re-balanced as the operating point says) by CVODES
forward sensitivities, one periodic solve and one cycle per point. A coordinate is
ln p for a log-parametrised parameter (a unit is an e-fold: the derivative is about
the change per 100 %) and p / scale for a linear one; derivatives are in rpm of the
orders' cosine and sine parts, ranked by their norm over all orders. Then, from the
stacked Jacobian of all points, the singular values, the parameter combinations the
speed signal cannot see and the nearly parallel pairs. With --perturbation-study: the
thesis's study (section 4.6) re-simulated and set beside the linear prediction.

options:
  --op FILE             an operating point (repeatable); default: the engine's
  --campaign FILE       a campaign (datasets/*/campaign.json): its points' mean speed,
                        load and measured pressure (replicated to all cylinders,
                        crankcase 1 bar), friction balance
  --points A,B,...      campaign points by name, or "all" (default: the full-load
                        point of each speed)
  --params N1,N2,...    registry parameters ('*' wildcards, e.g. element.*.stiffness);
                        default: every registry parameter
  --max-order X         highest order (default 12)
  --top N               rows of each point's ranked table (default 15); parameters
                        with no effect are always listed
  --perturbation-study  run the perturbation study: pressure offset -5 bar, pressure
                        scale +10 %, pressure shift +1 deg, every stiffness +-20 %,
                        every inertia +-20 %, orders 0.5..6
  --study-point NAME    its point (implies --perturbation-study); default: the
                        campaign's 1900 rpm full-load point, else the first point
  --threads N           points computed in parallel (default 0: one per core)
  --solver FILE         solver settings (default: built-in, see print-config solver)
  --out DIR             write DIR/sensitivity.json (everything) and
                        DIR/sensitivity_orders.csv (point, parameter, order,
                        d_cos_rpm, d_sin_rpm), atomically
  --report FILE         write a self-contained HTML report (plots) of the result
  --json                print the JSON on stdout instead of the tables
  --force               replace an existing DIR that flywheel sensitivity did not write
  --help                this text

exit codes: 0 success, 2 bad input, 3 numerical failure (nothing written)
)";

std::vector<std::string> SplitList(const std::string& s) {
  std::vector<std::string> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

OperatingPoint PointFromCampaign(const CampaignEntry& e, int num_cylinders) {
  const PointDataset d = ReadPoint(e.file);   // (its speed_rpm is checked positive there)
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

void PrintPoint(const EngineConfig& eng, const std::vector<SensitivityCoordinate>& coords,
                const PointSensitivity& p, int top, double seconds) {
  const char* bal = p.balance == Balance::kLoad ? "d_load_Nm" : p.balance == Balance::kFriction ? "d_friction" : "d_mean_rpm";
  std::printf("\npoint %s: %.1f rpm, load %.1f N m, friction scale %.5g (%s balance); p2p %.3f rpm; %.1f cycles, %.2f s\n",
              p.point.c_str(), p.mean_speed_rpm, p.load_torque, p.friction_scale, BalanceName(p.balance),
              p.peak_to_peak_rpm, p.cycle_equivalents, seconds);
  std::printf("%5s %-38s %-10s %-16s %11s %6s %6s %12s\n", "rank", "parameter", "unit", "coordinate", "norm_rpm",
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
    std::printf("%5d %-38s %-10s %-16s %11.4g %6s %6.2f %12.4g\n", r + 1, coords[j].name.c_str(),
                info.unit.c_str(), Coordinate(coords[j], info).c_str(), p.norm_rpm[j],
                OrderLabel(p.orders[p.dominant[j]]).c_str(), p.dominant_share[j], dbal);
  }
  const int rest = n - static_cast<int>(zero.size()) - shown;
  if (rest > 0) {
    double mn = HUGE_VAL;
    for (int j = 0; j < n; ++j)
      if (p.norm_rpm[j] > 0) mn = std::min(mn, p.norm_rpm[j]);
    std::printf("      ... %d more with effect (norms down to %.3g rpm; --top, or --out for all)\n", rest, mn);
  }
  if (zero.empty()) {
    std::printf("      no parameter with zero effect\n");
  } else {
    std::printf("      no effect (norm exactly 0: the speed signal cannot see it):");
    for (int j : zero) std::printf(" %s", coords[j].name.c_str());
    std::printf("\n");
  }
}

void PrintIdentifiability(const std::vector<SensitivityCoordinate>& coords, const IdentifiabilitySummary& I,
                          int points, int orders) {
  std::printf("\nidentifiability: stacked Jacobian of %d point(s) x %d orders x (cos, sin) = %d rows, %d columns\n",
              points, orders, I.rows, I.columns);
  if (I.singular_values.size() == 0) {
    std::printf("  no column with effect\n");
    return;
  }
  const double smax = I.singular_values[0];
  std::printf("  singular values: max %.4g rpm, smallest computed %.3g rpm; %d numerically null (<= 1e-7 max)",
              smax, I.singular_values[I.singular_values.size() - 1], I.numerically_null);
  std::printf(", %d weak (<= %.0e max)\n", I.weak, I.weak_fraction);
  if (I.structurally_null)
    std::printf("  %d rows < %zu columns with effect: at least %d directions are invisible here (add points or orders)\n",
                I.rows, I.columns_used.size(), I.structurally_null);
  if (!I.zero_columns.empty()) std::printf("  %zu column(s) with no effect left out\n", I.zero_columns.size());
  std::printf("  weakest combinations (right singular vectors, largest weight +1, weights >= 0.005):\n");
  for (const auto& c : I.weakest) {
    std::printf("    sigma %9.3g:", c.sigma);
    for (auto [k, v] : c.weights) std::printf(" %+.3g %s", v, coords[k].name.c_str());
    std::printf("\n");
  }
  std::printf("  nearly parallel columns (|cos| > %.2f): %d pair(s)%s\n", I.similarity_threshold, I.similar_total,
              I.similar_total > static_cast<int>(I.similar.size()) ? ", the closest:" : "");
  for (const auto& pr : I.similar)
    std::printf("    %+.5f  %s ~ %s\n", pr.cosine, coords[pr.a].name.c_str(), coords[pr.b].name.c_str());
}

void PrintStudy(const PerturbationStudy& S) {
  const bool load = S.balance == Balance::kLoad;
  std::printf("\nperturbation study at %s (%s balance re-solved; linear = nominal + Jacobian.dx)\n", S.point.c_str(),
              BalanceName(S.balance));
  std::printf("%-26s %10s %8s", "case", load ? "load_Nm" : "friction", "p2p_rpm");
  for (double n : S.orders) std::printf(" %6s", ("A" + OrderLabel(n)).c_str());
  std::printf(" %8s\n", "lin_err");
  auto row = [&](const char* label, const SpeedSummary& s, double err) {
    std::printf("%-26s %10.5g %8.3f", label, s.balance_value, s.peak_to_peak_rpm);
    for (size_t k = 0; k < S.orders.size(); ++k) std::printf(" %6.3f", k < s.c.size() ? std::abs(s.c[k]) : 0.0);
    if (err >= 0) std::printf(" %7.2f%%", 100.0 * err);
    std::printf("\n");
  };
  row("nominal", S.nominal, -1);
  for (const auto& O : S.outcomes) {
    std::printf("%s (%s)\n", O.pert.name.c_str(), O.pert.description.c_str());
    if (O.status.ok) row("  re-simulated", O.nonlinear, -1);
    else std::printf("  re-simulated: failed: %s\n", O.status.message.c_str());
    row("  linear", O.linear, O.status.ok ? O.relative_error : -1);
  }
  std::printf("amplitudes A_n [rpm] of the %s speed; lin_err = |dc_lin - dc_sim| / |dc_sim| over the complex\n"
              "coefficients c_n of orders %s..%s (phase included)\n",
              "encoder body's", OrderLabel(S.orders.front()).c_str(), OrderLabel(S.orders.back()).c_str());
}

int NumericalFailure(const std::string& what, const SimStatus& s) {
  std::cerr << "flywheel sensitivity: numerical failure at " << what << ": " << s.message;
  if (s.cvode_flag) std::cerr << " (CVODES flag " << s.cvode_flag << ")";
  if (s.message.find("angle") == std::string::npos) std::cerr << " at encoder angle " << s.theta * 180.0 / M_PI << " deg";
  std::cerr << "; nothing written\n";
  return kNumerical;
}

}  // namespace

int RunSensitivity(int argc, char** argv) {
  // --op may repeat: collect it before the common parser (which keeps one value per key).
  std::vector<std::string> op_files;
  std::vector<char*> rest{argv[0]};
  for (int i = 1; i < argc; ++i) {
    const std::string s = argv[i];
    if (s == "--op") {
      if (i + 1 >= argc) throw UsageError("--op needs a value");
      op_files.push_back(argv[++i]);
    } else if (s.rfind("--op=", 0) == 0) {
      op_files.push_back(s.substr(5));
    } else {
      rest.push_back(argv[i]);
    }
  }
  Args a = ParseArgs(static_cast<int>(rest.size()), rest.data(),
                     {"campaign", "points", "params", "max-order", "top", "study-point", "solver", "out", "threads", "report"},
                     {"json", "help", "perturbation-study", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected one engine config file");
  const EngineConfig eng = LoadEngineConfig(a.positional[0]);
  const EngineModel& m = eng.model;
  const int nc = static_cast<int>(m.cylinders.size());
  SolverOptions solver;
  if (a.Has("solver")) solver = LoadSolverOptions(a.Get("solver"));

  SensitivityOptions so;
  so.max_order = a.GetDouble("max-order", 12.0);
  if (!(so.max_order >= 0.5) || so.max_order >= 180.0)
    throw UsageError("--max-order must be in [0.5, 180) (the 1 deg grid's Nyquist order is 180)");
  const double top_d = a.GetDouble("top", 15.0);
  if (!(top_d >= 1) || top_d != std::floor(top_d) || top_d > 1e6) throw UsageError("--top must be a positive integer");
  const int top = static_cast<int>(top_d);

  std::vector<int> indices;
  if (a.Has("params")) {
    const auto names = SplitList(a.Get("params"));
    if (names.empty()) throw UsageError("--params needs at least one parameter name");
    try {
      indices = MatchParameters(m.registry, names);
    } catch (const std::invalid_argument& e) {
      throw UsageError(std::string("--params: ") + e.what() + " in " + eng.file +
                       " (flywheel print-config ENGINE.json lists the registry)");
    }
  }
  const std::vector<SensitivityCoordinate> coords = SensitivityCoordinates(eng, indices);

  // Operating points.
  std::vector<OperatingPoint> ops;
  for (const auto& f : op_files) ops.push_back(LoadOperatingPoint(f, nc));
  std::vector<CampaignEntry> campaign;
  if (a.Has("points") && !a.Has("campaign")) throw UsageError("--points selects campaign points: give --campaign");
  if (a.Has("campaign")) {
    const std::string cf = a.Get("campaign");
    campaign = ReadCampaignIndex(cf);
    if (campaign.empty()) throw InputError(cf, "points", "at least one point", "an empty array");
    std::vector<const CampaignEntry*> sel;
    if (a.Has("points") && a.Get("points") != "all") {
      for (const auto& n : SplitList(a.Get("points"))) {
        const CampaignEntry* hit = nullptr;
        for (const auto& e : campaign)
          if (e.name == n) hit = &e;
        if (!hit) {
          std::string names;
          for (const auto& e : campaign) names += (names.empty() ? "" : ", ") + e.name;
          throw UsageError("--points: no point '" + n + "' in " + cf + " (it has: " + names + ")");
        }
        sel.push_back(hit);
      }
      if (sel.empty()) throw UsageError("--points needs at least one point name");
    } else if (a.Has("points")) {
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
      throw UsageError("no operating point: give --op FILE or --campaign FILE (the engine config names no "
                       "default_operating_point)");
    ops.push_back(LoadOperatingPoint(eng.default_operating_point, nc));
  }

  // The perturbation study's point.
  const bool study = a.Has("perturbation-study") || a.Has("study-point");
  OperatingPoint study_op;
  if (study) {
    // The named point, else the thesis's 1900 rpm, failing that the fastest fired
    // campaign point (full load first), else the first operating point.
    std::string name;
    bool named = a.Has("study-point");
    if (named) {
      name = a.Get("study-point");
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
      // Already loaded, or read from the campaign.
      bool found = false;
      for (const auto& op : ops)
        if (op.name == name) study_op = op, found = true;
      if (!found)
        for (const auto& e : campaign)
          if (e.name == name) study_op = PointFromCampaign(e, nc), found = true;
      if (!found) throw UsageError("--study-point: no operating point or campaign point named '" + name + "'");
    } else {
      study_op = ops.front();
    }
  }

  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddDirectory("--out", a.Get("out"), "sensitivity");
  PlanReport(a, &plan);
  plan.Check();

  // Sensitivities per point, the points spread over the threads.
  const double threads_d = a.GetDouble("threads", 0.0);
  if (!(threads_d >= 0) || threads_d != std::floor(threads_d) || threads_d > 256)
    throw UsageError("--threads must be a non-negative integer (0: one per core)");
  int threads = static_cast<int>(threads_d);
  if (threads == 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  threads = std::min<int>(threads, static_cast<int>(ops.size()));
  std::fprintf(stderr, "sensitivity: %zu point(s) x %zu parameter(s), orders 0.5..%s, on %d thread(s)\n", ops.size(),
               coords.size(), OrderLabel(OrderList(so.max_order).back()).c_str(), threads);
  std::vector<double> seconds(ops.size(), 0.0);
  size_t done = 0;
  const std::vector<PointSensitivity> points = ComputePointSensitivities(
      eng, ops, solver, coords, so, threads, [&](size_t k, const PointSensitivity& p, double dt) {
        seconds[k] = dt;
        std::fprintf(stderr, "sensitivity: [%zu/%zu] %s (%.0f rpm, %.0f N m): %s, %.0f cycles, %.2f s\n", ++done,
                     ops.size(), ops[k].name.c_str(), ops[k].mean_speed * kRpm, ops[k].load_torque,
                     p.status.ok ? "ok" : "FAILED", p.cycle_equivalents, dt);
      });
  for (size_t k = 0; k < points.size(); ++k)
    if (!points[k].status.ok) return NumericalFailure("point " + ops[k].name, points[k].status);
  const IdentifiabilitySummary ident = AnalyseIdentifiability(points);

  PerturbationStudy st;
  if (study) {
    const auto cases = ThesisPerturbations(m);
    std::fprintf(stderr, "sensitivity: perturbation study at %s: %zu cases ...", study_op.name.c_str(), cases.size());
    std::fflush(stderr);
    const auto t0 = std::chrono::steady_clock::now();
    st = RunPerturbationStudy(eng, study_op, solver, cases, std::min(6.0, so.max_order));
    std::fprintf(stderr, " %.2f s\n", std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    if (!st.status.ok) return NumericalFailure("the perturbation study's point " + study_op.name, st.status);
    for (const auto& O : st.outcomes)
      if (!O.status.ok) return NumericalFailure("perturbation " + O.pert.name, O.status);
  }

  nlohmann::json j = SensitivityJson(eng, coords, points, &ident, study ? &st : nullptr);
  j["format"] = "flywheel-sensitivity/1";
  if (a.Has("campaign")) j["campaign"] = a.Get("campaign");
  auto write = [&]() {
    std::fflush(stdout);
    std::cout.flush();
    if (a.Has("out")) {
      WriteDirectoryAtomic(a.Get("out"), "sensitivity",
                           {{"sensitivity.json", j.dump(1) + "\n"},
                            {"sensitivity_orders.csv", SensitivityOrdersCsv(coords, points)}});
      std::fprintf(stderr, "sensitivity: wrote %s (sensitivity.json, sensitivity_orders.csv)\n", a.Get("out").c_str());
    }
    WriteCommandReport(a, argc, argv, {j});
  };
  if (a.Has("json")) {
    std::cout << j.dump(1) << "\n";
    write();
    return kOk;
  }
  std::printf("sensitivity of the %s speed's orders 0.5..%s of %s to %zu parameter(s)\n",
              m.masses[m.encoder_mass].name.c_str(), OrderLabel(points[0].orders.back()).c_str(), m.name.c_str(),
              coords.size());
  std::printf("coordinates: log = per unit ln p (about per 100 %%), /scale = per registry scale; norm = "
              "sqrt(sum_n d_cos^2 + d_sin^2) [rpm]; order = the dominant one, share = its part of norm^2\n");
  for (size_t k = 0; k < points.size(); ++k) PrintPoint(eng, coords, points[k], top, seconds[k]);
  PrintIdentifiability(coords, ident, static_cast<int>(points.size()), static_cast<int>(points[0].orders.size()));
  if (study) PrintStudy(st);
  write();
  return kOk;
}

}  // namespace flywheel::cli
