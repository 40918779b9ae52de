// flywheel simulate: periodic steady state at an operating point.
#include <cstdio>
#include <iostream>

#include "cli/common.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel simulate ENGINE.json [options]

Finds the periodic steady state of the engine at the operating point and prints the
encoder body's (flywheel's) speed over crank angle.

options:
  --op FILE          operating point (default: the engine's default_operating_point)
  --solver FILE      solver settings (default: built-in, see print-config solver)
  --step-deg X       output grid step in crank degrees (default 1; must divide 720)
  --out PREFIX       write PREFIX.json (full result) and PREFIX.csv (trace), atomically
  --export-model F   write the resolved model for the SciPy peer (benchmarks/)
  --report FILE      write a self-contained HTML report (plots) of the result
  --json             print the full result as JSON on stdout instead of the table
  --force            replace existing output files (never an input)
  --help             this text

min, max and peak-to-peak speed are taken on the solution (a 0.05 deg grid), not on
the output grid.

exit codes: 0 success, 2 bad input, 3 numerical failure (nothing written)
)";
}  // namespace

int RunSimulate(int argc, char** argv) {
  Args a =
      ParseArgs(argc, argv, {"op", "solver", "step-deg", "out", "export-model", "report"}, {"json", "help", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  Loaded L = LoadCase(a, true);
  const EngineModel& m = L.engine.model;
  // Every output is checked before the work.
  std::string pj, pc;
  OutputPlan plan = Outputs(a);
  if (a.Has("out")) {
    pj = PrefixFile(a.Get("out"), ".json");
    pc = PrefixFile(a.Get("out"), ".csv");
    if (pj.empty())
      throw UsageError("--out expects a file prefix (PREFIX.json and PREFIX.csv), got '" + a.Get("out") + "'");
    plan.AddFile("--out", pj);
    plan.AddFile("--out", pc);
  }
  if (a.Has("export-model")) plan.AddFile("--export-model", a.Get("export-model"));
  PlanReport(a, &plan);
  plan.Check();
  // The speed's extremes on the solution: a fine grid of extra output angles from the
  // same converged cycle (dense output: the integration does not change).
  constexpr double kFineDeg = 0.05;
  std::vector<double> fine;
  for (int k = 0; k < static_cast<int>(std::lround(720.0 / kFineDeg)); ++k) fine.push_back(k * kFineDeg * M_PI / 180.0);
  const PeriodicResult r = SolvePeriodic(m, L.engine.params, L.op, L.solver, nullptr, &fine);
  if (!r.status.ok) {
    std::cerr << "flywheel simulate: numerical failure: " << r.status.message;
    if (r.status.cvode_flag) std::cerr << " (CVODES flag " << r.status.cvode_flag << ")";
    std::cerr << "\n";
    return kNumerical;
  }
  OperatingInputs in{&L.op.pressure, r.load_torque, r.friction_scale};
  const TraceSignals s = ComputeSignals(m, L.engine.params, in, r.trace);
  auto j = SimulationJson(L.engine, L.op, r, s);
  constexpr double kRpm = 30.0 / M_PI;
  const int e = m.encoder_mass;
  double mn = 1e300, mx = -1e300;
  {
    CycleTrace ft;
    ft.theta = fine;
    ft.y = r.extra_states;
    ft.y_end = r.trace.y_end;
    const TraceSignals fs = ComputeSignals(m, L.engine.params, in, ft);
    for (int k = 0; k < fs.omega.rows(); ++k) {
      mn = std::min(mn, fs.omega(k, e) * kRpm);
      mx = std::max(mx, fs.omega(k, e) * kRpm);
    }
  }
  j["speed_peak_to_peak_rpm"] = mx - mn;
  j["speed_min_rpm"] = mn;
  j["speed_max_rpm"] = mx;
  // Everything that can be refused is built before anything is written.
  const std::string exported =
      a.Has("export-model") ? ExportModel(L.engine, L.op, r, L.solver).dump() + "\n" : std::string();
  if (a.Has("out")) WriteFilesAtomic({{pj, j.dump(1) + "\n"}, {pc, SimulationCsv(L.engine, r, s)}});
  if (a.Has("export-model")) WriteFileAtomic(a.Get("export-model"), exported);
  WriteCommandReport(a, argc, argv, {j});
  if (a.Has("json")) {
    std::cout << j.dump(1) << "\n";
    return kOk;
  }
  std::printf("engine %s at %s: %.1f rpm, load %.1f N m (%s balance)\n", m.name.c_str(), L.op.name.c_str(),
              r.mean_speed * kRpm, r.load_torque, BalanceName(L.op.balance));
  std::printf("pressure: %s\n", L.op.pressure.source.c_str());
  std::printf("friction scale %.5g -> absolute damping per element:", r.friction_scale);
  for (const Mass& ms : m.masses)
    if (L.engine.params[ms.absolute_damping] > 0)
      std::printf(" %s %.4g", ms.name.c_str(), r.friction_scale * L.engine.params[ms.absolute_damping]);
  std::printf(" N m s/rad\n");
  std::printf(
      "energy per cycle: gas %.1f + extensions %.2f J = load %.1f + absolute %.2f + relative %.2f J (imbalance %.2e "
      "J)\n",
      r.gas_work, r.extension_work, r.load_work, r.dissipated_absolute, r.dissipated_relative,
      r.gas_work + r.extension_work - r.load_work - r.dissipated_absolute - r.dissipated_relative);
  std::printf("periodic steady state in %d cycles (residual", r.iterations);
  for (double v : r.residual_history) std::printf(" %.2e", v * kRpm);
  std::printf(" rpm); %ld steps, %ld rhs evals\n", r.stats.steps, r.stats.rhs_evals);
  if (r.method == "rk4" || r.method == "abm4")
    std::printf("cycle method %s, %d steps per cycle, error estimate %.2e rpm (step doubling)\n", r.method.c_str(),
                r.steps_per_cycle, r.error_estimate * kRpm);
  else
    std::printf("cycle method %s%s%s\n", r.method.c_str(), r.method_note.empty() ? "" : ": ", r.method_note.c_str());
  std::printf("%s speed: min %.3f, max %.3f, peak-to-peak %.3f rpm\n", m.masses[e].name.c_str(), mn, mx, mx - mn);
  std::printf("%10s %12s\n", "theta_deg", "speed_rpm");
  for (size_t k = 0; k < r.trace.theta.size(); ++k)
    std::printf("%10.2f %12.4f\n", r.trace.theta[k] * 180.0 / M_PI, s.omega(k, e) * kRpm);
  return kOk;
}

}  // namespace flywheel::cli
