// Google Benchmark: forward simulator cost on configs/d12_simple.json at 1500 rpm.
//   BM_Cycle             one cycle of the angle-domain ODE from the periodic state
//   BM_CycleTol/k        BM_Cycle at rtol 1e-k (atol scaled alike), with its speed error
//   BM_PeriodicSolve     the whole periodic-steady-state solve (cycle-equivalents as a counter)
//   BM_Rhs               one right-hand-side evaluation
//   BM_Jacobian          one exact ∂f/∂y (forward-mode, chunks of 8)
//   BM_JacobianParams    ∂f/∂y and ∂f/∂p for every registry parameter
#include <benchmark/benchmark.h>

#include <algorithm>
#include <cmath>

#include "io/config.h"
#include "model/simulator.h"

namespace {
using namespace flywheel;

struct Case {
  EngineConfig engine;
  OperatingPoint op;
  SolverOptions opt;
  PeriodicResult pss;
};

Case& D12() {
  static Case c = [] {
    Case k;
    k.engine = LoadEngineConfig(FLYWHEEL_SOURCE_DIR "/configs/d12_simple.json");
    k.op = LoadOperatingPoint(k.engine.default_operating_point, 6);
    k.pss = SolvePeriodic(k.engine.model, k.engine.params, k.op, k.opt);
    return k;
  }();
  return c;
}

void BM_Cycle(benchmark::State& state) {
  Case& c = D12();
  CycleIntegrator integ(c.engine.model, c.opt);
  OperatingInputs in{&c.op.pressure, c.pss.load_torque, c.pss.friction_scale};
  Eigen::VectorXd ye;
  long long rhs0 = RhsEvaluationCounter();
  for (auto _ : state) {
    SimStatus st = integ.Integrate(c.engine.params, in, c.pss.y0, 0.0, 4 * M_PI, nullptr, nullptr, &ye);
    if (!st.ok) state.SkipWithError(st.message.c_str());
    benchmark::DoNotOptimize(ye.data());
  }
  state.counters["rhs_per_cycle"] = double(RhsEvaluationCounter() - rhs0) / double(state.iterations());
  const double it = double(state.iterations());
  state.counters["steps_per_cycle"] = double(integ.stats().steps) / it;
  state.counters["jac_per_cycle"] = double(integ.stats().jac_evals) / it;
  state.counters["newton_iters_per_cycle"] = double(integ.stats().nonlin_iters) / it;
  state.counters["err_test_fails_per_cycle"] = double(integ.stats().error_test_fails) / it;
}
BENCHMARK(BM_Cycle)->Unit(benchmark::kMillisecond);

// One cycle with looser tolerances, rtol = 10^-arg and every atol scaled by the same
// factor (the default is arg 8), for the matched-accuracy comparison with the SciPy
// peer. Counter dspeed_rpm: max |encoder speed − the default-tolerance periodic
// trace| over its 1° output grid [rpm], from one extra run with that grid.
void BM_CycleTol(benchmark::State& state) {
  Case& c = D12();
  SolverOptions opt = c.opt;
  const double f = std::pow(10.0, 8 - double(state.range(0)));
  opt.rtol *= f;
  opt.atol_angle *= f;
  opt.atol_speed *= f;
  opt.atol_time *= f;
  CycleIntegrator integ(c.engine.model, opt);
  OperatingInputs in{&c.op.pressure, c.pss.load_torque, c.pss.friction_scale};
  Eigen::VectorXd ye;
  long long rhs0 = RhsEvaluationCounter();
  for (auto _ : state) {
    SimStatus st = integ.Integrate(c.engine.params, in, c.pss.y0, 0.0, 4 * M_PI, nullptr, nullptr, &ye);
    if (!st.ok) state.SkipWithError(st.message.c_str());
    benchmark::DoNotOptimize(ye.data());
  }
  const double it = double(state.iterations());
  state.counters["rhs_per_cycle"] = double(RhsEvaluationCounter() - rhs0) / it;
  state.counters["steps_per_cycle"] = double(integ.stats().steps) / it;
  state.counters["jac_per_cycle"] = double(integ.stats().jac_evals) / it;
  state.counters["rtol"] = opt.rtol;
  Eigen::MatrixXd out;
  const int iw = c.engine.model.omega_index(c.engine.model.encoder_mass);
  SimStatus st = integ.Integrate(c.engine.params, in, c.pss.y0, 0.0, 4 * M_PI, &c.pss.trace.theta, &out, &ye);
  double dmax = -1.0;
  if (st.ok)
    for (int k = 0; k < out.rows(); ++k)
      dmax = std::max(dmax, std::abs(out(k, iw) - c.pss.trace.y(k, iw)) * 30.0 / M_PI);
  state.counters["dspeed_rpm"] = dmax;
}
BENCHMARK(BM_CycleTol)->DenseRange(4, 8)->Unit(benchmark::kMillisecond);

void BM_PeriodicSolve(benchmark::State& state) {
  Case& c = D12();
  double ce = 0;
  for (auto _ : state) {
    PeriodicResult r = SolvePeriodic(c.engine.model, c.engine.params, c.op, c.opt);
    if (!r.status.ok) state.SkipWithError(r.status.message.c_str());
    ce = r.cycle_equivalents;
  }
  state.counters["cycle_equivalents"] = ce;
}
BENCHMARK(BM_PeriodicSolve)->Unit(benchmark::kMillisecond);

void BM_Rhs(benchmark::State& state) {
  Case& c = D12();
  const EngineModel& m = c.engine.model;
  OperatingInputs in{&c.op.pressure, c.pss.load_torque, c.pss.friction_scale};
  Resolved<double> P = Resolve(m, c.engine.params.data(), in);
  Eigen::VectorXd y = c.pss.y0, dy(y.size());
  double th = 0.1;
  for (auto _ : state) {
    AngleRhs(m, P, in, th, y.data(), dy.data());
    benchmark::DoNotOptimize(dy.data());
    th += 1e-3;
  }
}
BENCHMARK(BM_Rhs);

// Exact ∂f/∂y (2N × 2N) at the periodic state, as CVODES's Jacobian callback computes it.
void BM_Jacobian(benchmark::State& state) {
  Case& c = D12();
  const EngineModel& m = c.engine.model;
  OperatingInputs in{&c.op.pressure, c.pss.load_torque, c.pss.friction_scale};
  const int n = m.num_states();
  std::vector<double> dfdy(size_t(n) * n);
  Eigen::VectorXd y = c.pss.y0;
  double th = 0.1;
  for (auto _ : state) {
    if (!RhsJacobians(m, c.engine.params, in, th, y.data(), dfdy.data(), nullptr))
      state.SkipWithError("RhsJacobians failed");
    benchmark::DoNotOptimize(dfdy.data());
    th += 1e-3;
  }
  state.counters["states"] = n;
}
BENCHMARK(BM_Jacobian);

// ∂f/∂y and ∂f/∂p for every registry parameter (what sensitivities / estimation use).
void BM_JacobianParams(benchmark::State& state) {
  Case& c = D12();
  const EngineModel& m = c.engine.model;
  OperatingInputs in{&c.op.pressure, c.pss.load_torque, c.pss.friction_scale};
  const int n = m.num_states();
  const int np = static_cast<int>(c.engine.params.size());
  std::vector<double> dfdy(size_t(n) * n), dfdp(size_t(n) * np);
  Eigen::VectorXd y = c.pss.y0;
  double th = 0.1;
  for (auto _ : state) {
    if (!RhsJacobians(m, c.engine.params, in, th, y.data(), dfdy.data(), dfdp.data()))
      state.SkipWithError("RhsJacobians failed");
    benchmark::DoNotOptimize(dfdp.data());
    th += 1e-3;
  }
  state.counters["params"] = np;
}
BENCHMARK(BM_JacobianParams);

}  // namespace

BENCHMARK_MAIN();
