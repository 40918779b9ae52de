// Forward-cycle benchmark of issue 13 (benchmarks/run_cycle_benchmarks.sh runs it next
// to the SciPy peer on the same exported case):
//
//   flywheel_bench_cycle ENGINE.json [--op OP.json] [--reps R]
//
// For the engine at the operating point it solves a CVODES reference (BDF, rtol 1e-12,
// periodic tolerances 1e-7 rad/s) and then times, best of R (wall and CPU):
//   - one cycle from the reference's periodic state: RK4 at the step count the default
//     method certifies, and CVODES BDF at the default rtol 1e-8; each with RHS calls and
//     its max encoder-speed error against the reference trace (1° grid);
//   - the same cycle with ABM4 PECE at the step count its own certification gives
//     (`"method": "abm4"`);
//   - the whole periodic solve with the default method (auto), with RK4 and ABM4 named,
//     and with CVODES BDF (the previous default), with cycle-equivalents and the error
//     against the reference;
//   - the same RK4 steps through Boost odeint's runge_kutta4 on std::vector<double>
//     (the library the issue suggests), to compare its per-step overhead;
//   - the right-hand side alone, fast path (one sin/cos, carried interval) and the
//     reference path (sin/cos per throw, fmod + binary search);
//   - the transient from rigid rotation (the default's scheme and steps, at its own
//     balance) until the encoder speed trace is within 0.01 rpm of the periodic orbit
//     of the same scheme: the cycles a transient needs.
// Prints one JSON object.
#include <time.h>

#include <algorithm>
#include <boost/numeric/odeint/stepper/runge_kutta4.hpp>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/simulator.h"

namespace {
using namespace flywheel;
constexpr double kRpm = 30.0 / M_PI;
constexpr double kCycle = 4.0 * M_PI;

double Cpu() {
  timespec t;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return t.tv_sec + 1e-9 * t.tv_nsec;
}
double Wall() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

struct Timing {
  double wall = 1e300, cpu = 1e300;  // best [s] per call
};
// Best of reps, each the mean of enough calls to last ≥ 0.05 s.
template <typename F>
Timing Time(int reps, F f) {
  Timing t;
  int calls = 1;
  {
    const double w0 = Wall();
    f();
    const double dt = Wall() - w0;
    calls = std::max(1, static_cast<int>(0.05 / std::max(dt, 1e-9)));
  }
  for (int r = 0; r < reps; ++r) {
    const double w0 = Wall(), c0 = Cpu();
    for (int k = 0; k < calls; ++k) f();
    t.wall = std::min(t.wall, (Wall() - w0) / calls);
    t.cpu = std::min(t.cpu, (Cpu() - c0) / calls);
  }
  return t;
}

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "flywheel_bench_cycle: %s\n", what.c_str());
  std::exit(3);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::fprintf(stderr, "usage: flywheel_bench_cycle ENGINE.json [--op OP.json] [--reps R]\n");
    return 2;
  }
  std::string engine = argv[1], op_path;
  int reps = 5;
  for (int i = 2; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    if (k == "--op")
      op_path = argv[i + 1];
    else if (k == "--reps")
      reps = std::max(1, std::atoi(argv[i + 1]));
    else {
      std::fprintf(stderr, "flywheel_bench_cycle: unknown option %s\n", k.c_str());
      return 2;
    }
  }
  const EngineConfig cfg = LoadEngineConfig(engine);
  const EngineModel& m = cfg.model;
  const OperatingPoint op =
      LoadOperatingPoint(op_path.empty() ? cfg.default_operating_point : op_path, static_cast<int>(m.cylinders.size()));
  const int ie = m.omega_index(m.encoder_mass);

  SolverOptions ref_opt;
  ref_opt.method = SolverOptions::Method::kCvodes;
  ref_opt.rtol = 1e-12;
  ref_opt.atol_angle = 1e-14;
  ref_opt.atol_speed = 1e-11;
  ref_opt.atol_time = 1e-15;
  ref_opt.pss_tol_speed = 1e-7;
  ref_opt.pss_tol_angle = 1e-10;
  const PeriodicResult ref = SolvePeriodic(m, cfg.params, op, ref_opt);
  if (!ref.status.ok) Die("reference: " + ref.status.message);
  const std::vector<double>& grid = ref.trace.theta;
  auto trace_error = [&](const Eigen::MatrixXd& y) {
    return (y.col(ie) - ref.trace.y.col(ie)).cwiseAbs().maxCoeff() * kRpm;
  };
  OperatingInputs in{&op.pressure, ref.load_torque, ref.friction_scale};

  nlohmann::json j;
  j["engine"] = engine;
  j["speed_rpm"] = op.mean_speed * kRpm;

  // Periodic solves: default (auto) and CVODES BDF at its defaults.
  const SolverOptions def;
  PeriodicResult rd;
  const Timing td = Time(reps, [&] { rd = SolvePeriodic(m, cfg.params, op, def); });
  if (!rd.status.ok) Die("default: " + rd.status.message);
  SolverOptions bdf;
  bdf.method = SolverOptions::Method::kCvodes;
  PeriodicResult rb;
  const Timing tb = Time(reps, [&] { rb = SolvePeriodic(m, cfg.params, op, bdf); });
  if (!rb.status.ok) Die("bdf: " + rb.status.message);
  j["pss_default"] = {{"method", rd.method},
                      {"steps_per_cycle", rd.steps_per_cycle},
                      {"lambda_max_per_rad", rd.lambda_max},
                      {"error_estimate_rpm", rd.error_estimate * kRpm},
                      {"true_error_rpm", trace_error(rd.trace.y)},
                      {"mean_speed_error_rpm", (rd.mean_speed - ref.mean_speed) * kRpm},
                      {"cycle_equivalents", rd.cycle_equivalents},
                      {"wall_ms", td.wall * 1e3},
                      {"cpu_ms", td.cpu * 1e3}};
  // The fixed-step schemes by name (the default is one of them).
  auto named = [&](SolverOptions::Method meth, const char* what) {
    SolverOptions o;
    o.method = meth;
    PeriodicResult r;
    const Timing t = Time(reps, [&] { r = SolvePeriodic(m, cfg.params, op, o); });
    if (!r.status.ok) Die(std::string(what) + ": " + r.status.message);
    return std::make_pair(r, nlohmann::json{{"method", r.method},
                                            {"steps_per_cycle", r.steps_per_cycle},
                                            {"error_estimate_rpm", r.error_estimate * kRpm},
                                            {"true_error_rpm", trace_error(r.trace.y)},
                                            {"mean_speed_error_rpm", (r.mean_speed - ref.mean_speed) * kRpm},
                                            {"cycle_equivalents", r.cycle_equivalents},
                                            {"rhs_evals", r.stats.rhs_evals},
                                            {"wall_ms", t.wall * 1e3},
                                            {"cpu_ms", t.cpu * 1e3}});
  };
  const auto [rr, jr] = named(SolverOptions::Method::kRk4, "rk4");
  const auto [ra, ja] = named(SolverOptions::Method::kAbm4, "abm4");
  j["pss_rk4"] = jr;
  j["pss_abm4"] = ja;
  j["pss_cvodes_bdf"] = {{"true_error_rpm", trace_error(rb.trace.y)},
                         {"mean_speed_error_rpm", (rb.mean_speed - ref.mean_speed) * kRpm},
                         {"cycle_equivalents", rb.cycle_equivalents},
                         {"wall_ms", tb.wall * 1e3},
                         {"cpu_ms", tb.cpu * 1e3}};

  // One cycle from the reference's periodic state.
  auto cycle = [&](const SolverOptions& o, int steps, const char* name, FixedScheme scheme = FixedScheme::kRk4) {
    CycleIntegrator ci(m, o);
    ci.SetFixedSteps(steps, scheme);
    Eigen::VectorXd ye;
    Eigen::MatrixXd out;
    SimStatus st = ci.Integrate(cfg.params, in, ref.y0, 0.0, kCycle, &grid, &out, &ye);
    if (!st.ok) Die(std::string(name) + ": " + st.message);
    const double err = trace_error(out);
    ci.ResetStats();
    long long r0 = RhsEvaluationCounter();
    long calls = 0;
    const Timing t = Time(reps, [&] {
      ci.Integrate(cfg.params, in, ref.y0, 0.0, kCycle, nullptr, nullptr, &ye);
      ++calls;
    });
    return nlohmann::json{{"steps_per_cycle", double(ci.stats().steps) / calls},
                          {"rhs_per_cycle", double(RhsEvaluationCounter() - r0) / calls},
                          {"error_rpm", err},
                          {"wall_ms", t.wall * 1e3},
                          {"cpu_ms", t.cpu * 1e3}};
  };
  // RK4 at the step count its certification gives (the default's where that is RK4).
  j["cycle_rk4"] = cycle(def, rr.steps_per_cycle, "rk4 cycle");
  j["cycle_abm4"] = cycle(def, ra.steps_per_cycle, "abm4 cycle", FixedScheme::kAbm4);
  j["cycle_cvodes_bdf_1e-8"] = cycle(bdf, 0, "bdf cycle");
  {
    SolverOptions loose = bdf;
    loose.rtol = 1e-5;
    loose.atol_angle *= 1e3;
    loose.atol_speed *= 1e3;
    loose.atol_time *= 1e3;
    j["cycle_cvodes_bdf_1e-5"] = cycle(loose, 0, "bdf 1e-5 cycle");
  }

  // The same steps through Boost odeint (no output grid: odeint's runge_kutta4 has no
  // dense output), with the fast right-hand side and carried intervals, as RK4 above.
  {
    namespace ode = boost::numeric::odeint;
    using State = std::vector<double>;
    const int n = m.num_states();
    ode::runge_kutta4<State> stepper;
    std::vector<int> hints(m.cylinders.size(), 0);
    OperatingInputs fast = in;
    fast.pressure_hint = hints.empty() ? nullptr : hints.data();
    const Resolved<double> P = Resolve(m, cfg.params.data(), fast);
    auto sys = [&](const State& x, State& dx, double t) { AngleRhs(m, P, fast, t, x.data(), dx.data()); };
    const int N = rr.steps_per_cycle;
    const double h = kCycle / N;
    State x;
    const Timing t = Time(reps, [&] {
      x.assign(ref.y0.data(), ref.y0.data() + n);
      for (int k = 0; k < N; ++k) stepper.do_step(sys, x, k * h, h);
    });
    CycleIntegrator ci(m, def);
    ci.SetFixedSteps(N);
    Eigen::VectorXd ye;
    ci.Integrate(cfg.params, in, ref.y0, 0.0, kCycle, nullptr, nullptr, &ye);
    double d = 0.0;
    for (int i = 0; i < n; ++i) d = std::max(d, std::abs(x[i] - ye[i]) / std::max(1.0, std::abs(ye[i])));
    j["cycle_odeint_rk4"] = {{"steps_per_cycle", N},
                             {"wall_ms", t.wall * 1e3},
                             {"cpu_ms", t.cpu * 1e3},
                             {"end_state_max_rel_diff_vs_fixed_step_h", d}};
  }

  // The right-hand side alone, on the reference cycle's states in order.
  {
    std::vector<int> hints(m.cylinders.size(), 0);
    OperatingInputs fast = in;
    fast.pressure_hint = hints.empty() ? nullptr : hints.data();
    Resolved<double> Pf = Resolve(m, cfg.params.data(), fast);
    Resolved<double> Pr = Resolve(m, cfg.params.data(), in);
    Pr.shared_trig = false;
    const int n = m.num_states();
    std::vector<double> f(n);
    const int rows = static_cast<int>(grid.size());
    Eigen::MatrixXd Y = ref.trace.y;  // row-major access below
    auto run = [&](const Resolved<double>& P, const OperatingInputs& inn) {
      for (int k = 0; k < rows; ++k) {
        Eigen::VectorXd y = Y.row(k).transpose();
        AngleRhs(m, P, inn, grid[k], y.data(), f.data());
      }
    };
    const Timing a = Time(reps, [&] { run(Pf, fast); });
    const Timing b = Time(reps, [&] { run(Pr, in); });
    j["rhs_us_fast"] = a.cpu * 1e6 / rows;
    j["rhs_us_reference"] = b.cpu * 1e6 / rows;
  }

  // Transient from rigid rotation at the reference's friction and load.
  if (rd.method == "rk4" || rd.method == "abm4") {
    CycleIntegrator ci(m, def);
    ci.SetFixedSteps(rd.steps_per_cycle, rd.method == "abm4" ? FixedScheme::kAbm4 : FixedScheme::kRk4);
    Eigen::VectorXd y = RigidState(m, ref.mean_speed), ye;
    Eigen::MatrixXd out;
    // At the scheme's own balance (friction scale, load): at the reference's, the orbit
    // it tends to is offset by the balance's difference (up to 0.3 rpm at 1900 rpm with
    // ABM4), and the count measured only when that offset dips below 0.01 rpm.
    const OperatingInputs tin{&op.pressure, rd.load_torque, rd.friction_scale};
    int cycles = 0;
    const int kMax = 5000;
    for (; cycles < kMax; ++cycles) {
      y[m.time_index()] = 0.0;
      SimStatus st = ci.Integrate(cfg.params, tin, y, 0.0, kCycle, &grid, &out, &ye);
      if (!st.ok) Die("transient: " + st.message);
      // Against the periodic orbit of the same scheme (its own error is certified apart).
      if ((out.col(ie) - rd.trace.y.col(ie)).cwiseAbs().maxCoeff() * kRpm <= 0.01) break;
      y = ye;
    }
    j["transient_cycles_to_0.01rpm"] = cycles + 1;
  }
  std::printf("%s\n", j.dump().c_str());
  return 0;
}
