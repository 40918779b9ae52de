// The cheaper right-hand side (issue 13): one sin/cos for all throws plus rotations,
// and the pressure trace's interval carried from call to call, against the reference
// path (sin and cos per throw, fmod plus binary search) over a converged cycle of states.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "ceres/jet.h"
#include "io/config.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

std::string Src(const std::string& rel) {
  return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel;
}

// Hinted lookups give Eval's value and slope bit for bit, from any hint, at angles
// inside, below and beyond the period, in a random walk and in order.
TEST(FastRhs, HintedPressureLookupIsBitIdentical) {
  const EngineConfig cfg = LoadEngineConfig(Src("configs/d12_simple.json"));
  const OperatingPoint op = LoadOperatingPoint(cfg.default_operating_point, 6);
  const PeriodicHermite& tr = op.pressure.traces[0];
  const double T = tr.period();
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-2.5 * T, 2.5 * T);
  int hint = 0;
  long checked = 0;
  auto check = [&](double x) {
    double v0, d0, v1, d1;
    tr.Eval(x, &v0, &d0);
    tr.EvalHinted(x, &hint, &v1, &d1);
    ASSERT_EQ(v0, v1) << "x = " << x;
    ASSERT_EQ(d0, d1) << "x = " << x;
    ++checked;
  };
  for (int k = 0; k < 20000; ++k) check(u(rng));
  for (int k = -3000; k < 9000; ++k) check(k * T / 3000.0 + 1e-9);  // in order: the hint path
  for (double x : {0.0, -0.0, T, -T, 2 * T, -1e-300, T - 1e-16, tr.x()[5], tr.x().back()}) check(x);
  EXPECT_EQ(checked, 32009);
  hint = -5;  // a hint out of range is ignored
  check(1.0);
  hint = 1 << 30;
  check(2.0);
}

struct Solved {
  EngineConfig cfg;
  OperatingPoint op;
  PeriodicResult pss;
};

Solved Solve(const std::string& engine) {
  Solved s;
  s.cfg = LoadEngineConfig(Src(engine));
  s.op = LoadOperatingPoint(s.cfg.default_operating_point, static_cast<int>(s.cfg.model.cylinders.size()));
  s.pss = SolvePeriodic(s.cfg.model, s.cfg.params, s.op, SolverOptions{});
  return s;
}

// Over the 720 states of a converged cycle (1° apart, visited in order as an integrator
// does), the right-hand side of the fast path agrees with the reference path to 1e-12
// of each component's largest magnitude over the cycle; so do its Jets' derivative
// parts (the exact Jacobians the sensitivities use). A twist beyond 0.01 rad takes the
// direct path and agrees too.
TEST(FastRhs, AgreesWithReferencePathToRoundingOverACycle) {
  for (const std::string& engine : {std::string("configs/d12_simple.json"), std::string("configs/d12_testbed.json"),
                                    std::string("configs/d12_truck_moa.json")}) {
    SCOPED_TRACE(engine);
    const Solved s = Solve(engine);
    ASSERT_TRUE(s.pss.status.ok) << s.pss.status.message;
    const EngineModel& m = s.cfg.model;
    const int n = m.num_states();
    OperatingInputs in_ref;
    in_ref.pressure = &s.op.pressure;
    in_ref.friction_scale = s.pss.friction_scale;
    in_ref.load_torque = s.pss.load_torque;
    std::vector<int> hints(m.cylinders.size(), 0);
    OperatingInputs in_fast = in_ref;
    in_fast.pressure_hint = hints.data();
    Resolved<double> Pref = Resolve(m, s.cfg.params.data(), in_ref);
    Pref.shared_trig = false;
    const Resolved<double> Pfast = Resolve(m, s.cfg.params.data(), in_fast);
    using J8 = ceres::Jet<double, 8>;
    std::vector<J8> pj(s.cfg.params.begin(), s.cfg.params.end());
    Resolved<J8> PJref = Resolve(m, pj.data(), in_ref);
    PJref.shared_trig = false;
    const Resolved<J8> PJfast = Resolve(m, pj.data(), in_fast);
    const int rows = static_cast<int>(s.pss.trace.theta.size());
    Eigen::MatrixXd fref(rows, n), ffast(rows, n), dref(rows, n * 8), dfast(rows, n * 8);
    std::vector<double> y(n), f(n);
    std::vector<J8> yj(n), fj(n);
    for (int k = 0; k < rows; ++k) {
      const double th = s.pss.trace.theta[k];
      for (int i = 0; i < n; ++i) y[i] = s.pss.trace.y(k, i);
      ASSERT_TRUE(AngleRhs(m, Pref, in_ref, th, y.data(), f.data()));
      for (int i = 0; i < n; ++i) fref(k, i) = f[i];
      ASSERT_TRUE(AngleRhs(m, Pfast, in_fast, th, y.data(), f.data()));
      for (int i = 0; i < n; ++i) ffast(k, i) = f[i];
      for (int i = 0; i < n; ++i) {
        yj[i] = J8(y[i]);
        if (i < 8) yj[i].v[i] = 1.0;  // the first 8 state directions
      }
      ASSERT_TRUE(AngleRhs(m, PJref, in_ref, th, yj.data(), fj.data()));
      for (int i = 0; i < n; ++i)
        for (int d = 0; d < 8; ++d) dref(k, i * 8 + d) = fj[i].v[d];
      ASSERT_TRUE(AngleRhs(m, PJfast, in_fast, th, yj.data(), fj.data()));
      for (int i = 0; i < n; ++i)
        for (int d = 0; d < 8; ++d) dfast(k, i * 8 + d) = fj[i].v[d];
    }
    double worst = 0.0, worst_d = 0.0;
    for (int i = 0; i < n; ++i) {
      const double scale = fref.col(i).cwiseAbs().maxCoeff();
      if (scale > 0) worst = std::max(worst, (ffast.col(i) - fref.col(i)).cwiseAbs().maxCoeff() / scale);
    }
    for (int c = 0; c < dref.cols(); ++c) {
      const double scale = dref.col(c).cwiseAbs().maxCoeff();
      if (scale > 0) worst_d = std::max(worst_d, (dfast.col(c) - dref.col(c)).cwiseAbs().maxCoeff() / scale);
    }
    std::printf("%s: worst relative difference %.2e (values), %.2e (Jet derivatives)\n", engine.c_str(), worst,
                worst_d);
    EXPECT_LE(worst, 1e-12);
    EXPECT_LE(worst_d, 1e-12);
    // The two paths are different arithmetic (the fast one is not the reference in disguise).
    EXPECT_GT((ffast - fref).cwiseAbs().maxCoeff(), 0.0);
    // A large twist (0.05 rad between throws) falls back to sin/cos per throw: equal.
    std::vector<double> yt(n);
    for (int i = 0; i < n; ++i) yt[i] = s.pss.trace.y(0, i);
    for (const Cylinder& cy : m.cylinders)
      if (m.q_index(cy.mass) >= 0) yt[m.q_index(cy.mass)] += 0.05 * (&cy - m.cylinders.data());
    std::vector<double> f1(n), f2(n);
    ASSERT_TRUE(AngleRhs(m, Pref, in_ref, 0.0, yt.data(), f1.data()));
    ASSERT_TRUE(AngleRhs(m, Pfast, in_fast, 0.0, yt.data(), f2.data()));
    for (int i = 0; i < n; ++i) EXPECT_EQ(f1[i], f2[i]) << i;
  }
}

}  // namespace
}  // namespace flywheel
