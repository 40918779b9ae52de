// Google Benchmark: forward simulator cost on configs/d12_simple.json at 1500 rpm.
//   BM_Cycle             one cycle of the angle-domain ODE from the periodic state
//   BM_PeriodicSolve     the whole periodic-steady-state solve (cycle-equivalents as a counter)
//   BM_Rhs               one right-hand-side evaluation
//   BM_Jacobian          one exact ∂f/∂y (forward-mode, chunks of 8)
#include <benchmark/benchmark.h>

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
  state.counters["rhs_per_cycle"] =
      double(RhsEvaluationCounter() - rhs0) / double(state.iterations());
  state.counters["steps_per_cycle"] = double(integ.stats().steps) / double(state.iterations());
}
BENCHMARK(BM_Cycle)->Unit(benchmark::kMillisecond);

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

}  // namespace

BENCHMARK_MAIN();
