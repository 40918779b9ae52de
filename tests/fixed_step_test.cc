// Fixed-step RK4 and ABM4 cycles (issue 13): the default method and ABM4 against a
// CVODES reference at rtol 1e-12, the step-doubling error estimate against the true
// error, and the automatic fallback to CVODES BDF on a stiff case.
//
// The reference solves with tight periodic tolerances (1e-7 rad/s, 1e-10 rad) so that
// its orbit is within ~1e-6 rpm of the exact one; what is left in the comparison is the
// method under test.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/errors.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kRpm = 30.0 / M_PI;

std::string Src(const std::string& rel) {
  return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel;
}

SolverOptions Reference() {
  SolverOptions o;
  o.method = SolverOptions::Method::kCvodes;
  o.rtol = 1e-12;
  o.atol_angle = 1e-14;
  o.atol_speed = 1e-11;
  o.atol_time = 1e-15;
  o.pss_tol_speed = 1e-7;
  o.pss_tol_angle = 1e-10;
  return o;
}

struct Case {
  std::string label;
  EngineConfig cfg;
  OperatingPoint op;
};

Case Load(const std::string& engine, double rpm = 0.0) {
  Case c;
  c.cfg = LoadEngineConfig(Src(engine));
  c.op = LoadOperatingPoint(c.cfg.default_operating_point, static_cast<int>(c.cfg.model.cylinders.size()));
  if (rpm > 0) c.op.mean_speed = rpm / kRpm;
  c.label = engine + " at " + std::to_string(c.op.mean_speed * kRpm) + " rpm";
  return c;
}

double MaxEncoderDiff(const EngineModel& m, const PeriodicResult& a, const PeriodicResult& b) {
  const int c = m.omega_index(m.encoder_mass);
  EXPECT_EQ(a.trace.y.rows(), b.trace.y.rows());
  return (a.trace.y.col(c) - b.trace.y.col(c)).cwiseAbs().maxCoeff();
}

std::vector<Case> Cases() {
  return {Load("configs/d12_simple.json", 1000), Load("configs/d12_simple.json", 1500),
          Load("configs/d12_simple.json", 1900), Load("configs/d12_testbed.json"), Load("configs/d12_truck_moa.json")};
}

// The default (SolverOptions{}: method auto) is ABM4 here (2 × its first-guess steps
// below 4 × RK4's), and RK4 named; each trace, mean speed included, is within
// trace_tol_rpm of the rtol 1e-12 reference.
TEST(FixedStep, DefaultMeetsTraceTolAgainstCvodesReference) {
  for (const Case& c : Cases()) {
    SCOPED_TRACE(c.label);
    const SolverOptions def;
    SolverOptions rk4;
    rk4.method = SolverOptions::Method::kRk4;
    const PeriodicResult ref = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, Reference());
    ASSERT_TRUE(ref.status.ok) << ref.status.message;
    const PeriodicResult a = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, def);
    ASSERT_TRUE(a.status.ok) << a.status.message;
    EXPECT_EQ(a.method, "abm4");
    EXPECT_LE(MaxEncoderDiff(c.cfg.model, a, ref), def.trace_tol_speed);
    const PeriodicResult r = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, rk4);
    ASSERT_TRUE(r.status.ok) << r.status.message;
    EXPECT_EQ(r.method, "rk4");
    const double d = MaxEncoderDiff(c.cfg.model, r, ref);
    std::printf(
        "%s: rk4 %d steps/cycle, |lambda|max %.1f /rad, estimate %.2e rpm, true %.2e rpm, mean speed %+.2e rpm, %.0f "
        "cycle-eq\n",
        c.label.c_str(), r.steps_per_cycle, r.lambda_max, r.error_estimate * kRpm, d * kRpm,
        (r.mean_speed - ref.mean_speed) * kRpm, r.cycle_equivalents);
    EXPECT_LE(d, def.trace_tol_speed);
    EXPECT_LE(std::abs(r.mean_speed - ref.mean_speed), def.trace_tol_speed);
    ASSERT_TRUE(std::isfinite(r.error_estimate));
    EXPECT_LE(r.error_estimate, def.trace_tol_speed);
  }
}

// At step counts whose error is well above the periodic tolerances, the step-doubling
// estimate is within a factor of 3 of the true error (against the reference).
TEST(FixedStep, ErrorEstimateWithinFactorThreeOfTrueError) {
  const std::vector<Case> cases = {Load("configs/d12_simple.json", 1500), Load("configs/d12_simple.json", 1900),
                                   Load("configs/d12_testbed.json")};
  for (const Case& c : cases) {
    const PeriodicResult ref = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, Reference());
    ASSERT_TRUE(ref.status.ok) << ref.status.message;
    for (int steps : {400, 800}) {
      SCOPED_TRACE(c.label + ", " + std::to_string(steps) + " steps");
      SolverOptions o;
      o.method = SolverOptions::Method::kRk4;
      o.fixed_steps = steps;
      o.pss_tol_speed = 1e-7;
      o.pss_tol_angle = 1e-10;
      const PeriodicResult r = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, o);
      ASSERT_TRUE(r.status.ok) << r.status.message;
      EXPECT_EQ(r.steps_per_cycle, steps);
      const double truth = MaxEncoderDiff(c.cfg.model, r, ref);
      std::printf("%s, %d steps: estimate %.3e rpm, true %.3e rpm, ratio %.2f\n", c.label.c_str(), steps,
                  r.error_estimate * kRpm, truth * kRpm, r.error_estimate / truth);
      EXPECT_GT(truth, 1e-5 / kRpm);  // the error measured is the scheme's, not the reference's
      EXPECT_LE(r.error_estimate, 3.0 * truth);
      EXPECT_GE(r.error_estimate, truth / 3.0);
    }
  }
}

// A disc mount at 1e9 N m/rad: |λ|max asks for more explicit steps than max_fixed_steps,
// so the default falls back to CVODES BDF and says why; named "rk4" it fails with the
// reason instead of returning an unstable orbit.
TEST(FixedStep, StiffMountFallsBackToCvodes) {
  Case c = Load("configs/d12_testbed.json");
  c.cfg.params[c.cfg.model.registry.Index("element.disc_mount.stiffness")] = 1e9;
  const PeriodicResult r = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, SolverOptions{});
  ASSERT_TRUE(r.status.ok) << r.status.message;
  EXPECT_EQ(r.method, "cvodes_bdf");
  EXPECT_NE(r.method_note.find("fallback from rk4"), std::string::npos) << r.method_note;
  EXPECT_NE(r.method_note.find("stability"), std::string::npos) << r.method_note;
  // |λ|max of the disc on its mount: √(k (1/J_disc + 1/J_fw)) / ω̄, per rad.
  EXPECT_GT(r.lambda_max, 1000.0);
  SolverOptions rk4;
  rk4.method = SolverOptions::Method::kRk4;
  const PeriodicResult f = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, rk4);
  EXPECT_FALSE(f.status.ok);
  EXPECT_NE(f.status.message.find("bdf"), std::string::npos) << f.status.message;
  // Forcing RK4 at a step count beyond its stability limit is reported, not returned.
  rk4.fixed_steps = 2000;
  const PeriodicResult u = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, rk4);
  EXPECT_FALSE(u.status.ok);
}

// ABM4 PECE (issue 13), named: the same certification as RK4's, its step count from the
// eigenvalues' stability limits; its trace is within trace_tol_rpm of the reference in
// every case, and its certified estimate is within the tolerance.
TEST(FixedStep, Abm4MeetsTraceTolAgainstCvodesReference) {
  for (const Case& c : Cases()) {
    SCOPED_TRACE(c.label);
    SolverOptions o;
    o.method = SolverOptions::Method::kAbm4;
    const PeriodicResult r = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, o);
    const PeriodicResult ref = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, Reference());
    ASSERT_TRUE(r.status.ok) << r.status.message;
    ASSERT_TRUE(ref.status.ok) << ref.status.message;
    EXPECT_EQ(r.method, "abm4");
    EXPECT_TRUE(r.method_note.empty()) << r.method_note;
    const double d = MaxEncoderDiff(c.cfg.model, r, ref);
    std::printf(
        "%s: abm4 %d steps/cycle, |lambda|max %.1f /rad, estimate %.2e rpm, true %.2e rpm, mean speed %+.2e rpm, %.1f "
        "cycle-eq, %ld RHS\n",
        c.label.c_str(), r.steps_per_cycle, r.lambda_max, r.error_estimate * kRpm, d * kRpm,
        (r.mean_speed - ref.mean_speed) * kRpm, r.cycle_equivalents, r.stats.rhs_evals);
    EXPECT_LE(d, o.trace_tol_speed);
    EXPECT_LE(std::abs(r.mean_speed - ref.mean_speed), o.trace_tol_speed);
    ASSERT_TRUE(std::isfinite(r.error_estimate));
    EXPECT_LE(r.error_estimate, o.trace_tol_speed);
    // The estimate is within a factor 3 of the true error where that is the scheme's
    // (above the periodic tolerance's share).
    if (d > 1e-4 / kRpm) {
      EXPECT_LE(r.error_estimate, 3.0 * d);
      EXPECT_GE(r.error_estimate, d / 3.0);
    }
  }
}

// ABM4's step-doubling estimate against the true error at step counts whose error is
// well above the periodic tolerances: the stable count and 1.5× it (the error ∝ n⁻⁴).
TEST(FixedStep, Abm4ErrorEstimateWithinFactorThreeOfTrueError) {
  const std::vector<Case> cases = {Load("configs/d12_simple.json", 1000), Load("configs/d12_simple.json", 1900),
                                   Load("configs/d12_testbed.json"), Load("configs/d12_truck_moa.json")};
  for (const Case& c : cases) {
    const PeriodicResult ref = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, Reference());
    ASSERT_TRUE(ref.status.ok) << ref.status.message;
    const StepChoice ch =
        ChooseFixedSteps(c.cfg.model, c.cfg.params, ref.friction_scale, c.op.mean_speed, FixedScheme::kAbm4);
    for (double f : {1.0, 1.5}) {
      const int steps = static_cast<int>(std::ceil(f * ch.stable_steps / 8.0)) * 8;
      SCOPED_TRACE(c.label + ", " + std::to_string(steps) + " steps");
      SolverOptions o;
      o.method = SolverOptions::Method::kAbm4;
      o.fixed_steps = steps;
      o.pss_tol_speed = 1e-7;
      o.pss_tol_angle = 1e-10;
      const PeriodicResult r = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, o);
      ASSERT_TRUE(r.status.ok) << r.status.message;
      EXPECT_EQ(r.method, "abm4");
      EXPECT_EQ(r.steps_per_cycle, steps);
      const double truth = MaxEncoderDiff(c.cfg.model, r, ref);
      std::printf("%s, abm4 %d steps: estimate %.3e rpm, true %.3e rpm, ratio %.2f\n", c.label.c_str(), steps,
                  r.error_estimate * kRpm, truth * kRpm, r.error_estimate / truth);
      EXPECT_GT(truth, 1e-5 / kRpm);  // the error measured is the scheme's, not the reference's
      EXPECT_LE(r.error_estimate, 3.0 * truth);
      EXPECT_GE(r.error_estimate, truth / 3.0);
    }
  }
}

// The stiff mount (as above) with ABM4: auto with ABM4 as its scheme falls back to CVODES
// BDF naming abm4 and the stability bound; named "abm4" it fails with the reason; forced
// to a step count beyond its stability limit it is reported, not returned.
TEST(FixedStep, Abm4StiffMountFallsBackToCvodes) {
  Case c = Load("configs/d12_testbed.json");
  c.cfg.params[c.cfg.model.registry.Index("element.disc_mount.stiffness")] = 1e9;
  SolverOptions au;
  au.auto_scheme = FixedScheme::kAbm4;
  const PeriodicResult r = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, au);
  ASSERT_TRUE(r.status.ok) << r.status.message;
  EXPECT_EQ(r.method, "cvodes_bdf");
  EXPECT_NE(r.method_note.find("fallback from abm4"), std::string::npos) << r.method_note;
  EXPECT_NE(r.method_note.find("stability"), std::string::npos) << r.method_note;
  EXPECT_GT(r.lambda_max, 1000.0);
  SolverOptions ab;
  ab.method = SolverOptions::Method::kAbm4;
  const PeriodicResult f = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, ab);
  EXPECT_FALSE(f.status.ok);
  EXPECT_EQ(f.method, "abm4");
  EXPECT_NE(f.status.message.find("abm4"), std::string::npos) << f.status.message;
  EXPECT_NE(f.status.message.find("bdf"), std::string::npos) << f.status.message;
  ab.fixed_steps = 4000;
  const PeriodicResult u = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, ab);
  EXPECT_FALSE(u.status.ok);
  EXPECT_NE(u.status.message.find("abm4"), std::string::npos) << u.status.message;
}

// Named CVODES stays CVODES and says so.
TEST(FixedStep, CvodesByName) {
  Case c = Load("configs/d12_simple.json");
  SolverOptions o;
  o.method = SolverOptions::Method::kCvodes;
  const PeriodicResult r = SolvePeriodic(c.cfg.model, c.cfg.params, c.op, o);
  ASSERT_TRUE(r.status.ok);
  EXPECT_EQ(r.method, "cvodes_bdf");
  EXPECT_TRUE(r.method_note.empty());
  EXPECT_FALSE(std::isfinite(r.error_estimate));
}

// The solver keys of issue 13: parsed, defaults equal to the template's, bad values
// rejected naming the key and what was expected.
TEST(FixedStep, SolverKeys) {
  const SolverOptions d;
  const SolverOptions t = ParseSolverOptions(SolverTemplate(), "template");
  EXPECT_EQ(t.method, d.method);
  EXPECT_EQ(d.method, SolverOptions::Method::kAuto);
  EXPECT_DOUBLE_EQ(t.trace_tol_speed, d.trace_tol_speed);
  EXPECT_EQ(t.fixed_steps, d.fixed_steps);
  EXPECT_EQ(t.max_fixed_steps, d.max_fixed_steps);
  EXPECT_EQ(t.certify, d.certify);
  const SolverOptions o = ParseSolverOptions(nlohmann::json{{"method", "rk4"},
                                                            {"trace_tol_rpm", 0.002},
                                                            {"fixed_steps", 960},
                                                            {"max_fixed_steps", 3000},
                                                            {"certify", false}},
                                             "s.json");
  EXPECT_EQ(o.method, SolverOptions::Method::kRk4);
  EXPECT_NEAR(o.trace_tol_speed, 0.002 / kRpm, 1e-15);
  EXPECT_EQ(o.fixed_steps, 960);
  EXPECT_EQ(o.max_fixed_steps, 3000);
  EXPECT_FALSE(o.certify);
  EXPECT_EQ(ParseSolverOptions(nlohmann::json{{"method", "bdf"}}, "s.json").method, SolverOptions::Method::kCvodes);
  EXPECT_EQ(ParseSolverOptions(nlohmann::json{{"method", "abm4"}}, "s.json").method, SolverOptions::Method::kAbm4);
  auto message = [](const nlohmann::json& j) {
    try {
      ParseSolverOptions(j, "s.json");
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  const std::string m1 = message({{"method", "rk5"}});
  EXPECT_NE(m1.find("s.json"), std::string::npos) << m1;
  EXPECT_NE(m1.find("method"), std::string::npos) << m1;
  EXPECT_NE(m1.find("rk4"), std::string::npos) << m1;
  EXPECT_NE(m1.find("abm4"), std::string::npos) << m1;
  EXPECT_NE(message({{"fixed_steps", -3}}).find("fixed_steps"), std::string::npos);
  EXPECT_NE(message({{"max_fixed_steps", 0}}).find("max_fixed_steps"), std::string::npos);
  EXPECT_NE(message({{"trace_tol_rpm", -1}}).find("trace_tol_rpm"), std::string::npos);
}

}  // namespace
}  // namespace flywheel
