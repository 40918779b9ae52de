// flywheel sensitivity: normalised sensitivities of the flywheel speed's orders to every
// registry parameter, what the speed signal can tell apart, and the thesis's
// perturbation study beside the Jacobian's linear prediction.
#include <cstdio>
#include <iostream>
#include <sstream>

#include "cli/common.h"
#include "estimator/sensitivity_spec.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {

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

int NumericalFailure(const std::string& what, const SimStatus& s) {
  std::cerr << "flywheel sensitivity: numerical failure at " << what << ": " << s.message;
  if (s.cvode_flag) std::cerr << " (CVODES flag " << s.cvode_flag << ")";
  if (s.message.find("angle") == std::string::npos)
    std::cerr << " at encoder angle " << s.theta * 180.0 / M_PI << " deg";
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
  Args a = ParseArgs(
      static_cast<int>(rest.size()), rest.data(),
      {"campaign", "points", "params", "max-order", "top", "study-point", "solver", "out", "threads", "report"},
      {"json", "help", "perturbation-study", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected one engine config file");
  SensitivityRequest req;
  req.engine_file = a.positional[0];
  req.op_files = op_files;
  req.campaign_file = a.Get("campaign", "");
  if (a.Has("points")) {
    req.points = SplitList(a.Get("points"));
    if (req.points.empty()) throw UsageError("--points needs at least one point name");
  }
  if (a.Has("params")) {
    req.params = SplitList(a.Get("params"));
    if (req.params.empty()) throw UsageError("--params needs at least one parameter name");
  }
  req.max_order = a.GetDouble("max-order", 12.0);
  const double top_d = a.GetDouble("top", 15.0);
  if (!(top_d >= 1) || top_d != std::floor(top_d) || top_d > 1e6) throw UsageError("--top must be a positive integer");
  const int top = static_cast<int>(top_d);
  req.perturbation_study = a.Has("perturbation-study");
  req.study_point = a.Get("study-point", "");
  req.solver_file = a.Get("solver", "");
  const double threads_d = a.GetDouble("threads", 0.0);
  if (!(threads_d >= 0) || threads_d != std::floor(threads_d) || threads_d > 256)
    throw UsageError("--threads must be a non-negative integer (0: one per core)");
  req.threads = static_cast<int>(threads_d);
  SensitivitySpec spec;
  try {
    spec = LoadSensitivitySpec(req);
  } catch (const std::invalid_argument& e) {
    // The library names the request's field first ("points: ..."): the option here.
    const std::string w = e.what();
    for (const char* f : {"points", "params", "max-order", "study-point", "threads"})
      if (w.rfind(std::string(f) + ":", 0) == 0 || w.rfind(std::string(f) + " ", 0) == 0) throw UsageError("--" + w);
    throw UsageError(w);
  }

  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddDirectory("--out", a.Get("out"), "sensitivity");
  PlanReport(a, &plan);
  plan.Check();

  const SensitivityResult R = RunSensitivityAnalysis(spec);
  if (!R.ok) return NumericalFailure(R.failed_at, R.failure);

  nlohmann::json j =
      SensitivityJson(spec.engine, spec.coords, R.points, &R.identifiability, spec.study ? &R.study : nullptr);
  j["format"] = "flywheel-sensitivity/1";
  if (a.Has("campaign")) j["campaign"] = a.Get("campaign");
  auto write = [&]() {
    std::fflush(stdout);
    std::cout.flush();
    if (a.Has("out")) {
      WriteDirectoryAtomic(a.Get("out"), "sensitivity",
                           {{"sensitivity.json", j.dump(1) + "\n"},
                            {"sensitivity_orders.csv", SensitivityOrdersCsv(spec.coords, R.points)}});
      std::fprintf(stderr, "sensitivity: wrote %s (sensitivity.json, sensitivity_orders.csv)\n", a.Get("out").c_str());
    }
    WriteCommandReport(a, argc, argv, {j});
  };
  if (a.Has("json")) {
    std::cout << j.dump(1) << "\n";
    write();
    return kOk;
  }
  std::cout << SensitivitySummaryText(spec, R, top);
  write();
  return kOk;
}

}  // namespace flywheel::cli
