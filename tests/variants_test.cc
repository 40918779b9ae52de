// The additive extensions of the model family (model/engine.h): each one, at its null,
// is the simple model; away from the null it changes the flywheel speed measurably;
// and it is differentiable at its null (the right-hand side's derivative with respect
// to the null parameter, from RhsJacobians, is non-zero there and agrees with a
// central difference). With every extension on, the periodic solution's energy
// balance closes and the mean speed stays at the operating point's.
//
// Engine d12_simple at configs/operating_points/d12_1500rpm_1700Nm.json (1500 rpm,
// 1700 N m, friction from the energy balance). Variants are built by JSON: the simple
// config plus one "extensions" entry, or the damper element with a "law" preset.
#include <cmath>
#include <fstream>
#include <functional>
#include <iostream>
#include <limits>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "io/config.h"
#include "model/engine.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kRpm = 30.0 / M_PI;  // rad/s → rpm
constexpr double kDeg = M_PI / 180.0;
constexpr double kEps = std::numeric_limits<double>::epsilon();

std::string Src(const std::string& rel) { return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel; }

nlohmann::json ReadJson(const std::string& path) {
  std::ifstream f(path);
  EXPECT_TRUE(f.good()) << path;
  return nlohmann::json::parse(f);
}

const std::string& SimplePath() {
  static const std::string p = Src("configs/d12_simple.json");
  return p;
}

const OperatingPoint& Op() {
  static const OperatingPoint* op =
      new OperatingPoint(LoadOperatingPoint(Src("configs/operating_points/d12_1500rpm_1700Nm.json"), 6));
  return *op;
}

// Conrod split for d12 (rotating_mass 2.7 kg, conrod_length 0.255 m): the loader
// requires rotating_mass = (1 − a)·rod_mass, so a = 1/3 and rod_mass = 4.05 kg.
constexpr double kRodMass = 4.05, kCog = 1.0 / 3.0, kRodLen = 0.255;
// Two-point-mass value m a (1 − a) l²: the rod inertia at which ΔJ = 0.
const double kRodJ0 = kRodMass * kCog * (1.0 - kCog) * kRodLen * kRodLen;

// One variant: the JSON change at the null and away from it, and its null parameters.
struct VariantCase {
  std::string name;
  std::function<void(nlohmann::json&)> at_null, away;
  std::vector<std::string> null_params;
};

// gtest prints a parameter in test names and failures: the case's name, not its bytes.
void PrintTo(const VariantCase& c, std::ostream* os) { *os << c.name; }

void AddExtension(nlohmann::json& j, nlohmann::json ext) {
  if (!j.contains("extensions")) j["extensions"] = nlohmann::json::array();
  j["extensions"].push_back(std::move(ext));
}

void SetDamperLaw(nlohmann::json& j, const std::string& preset) {
  for (auto& e : j["elements"])
    if (e["name"] == "damper") e["law"] = preset;  // relative to configs/d12_simple.json
}

std::vector<VariantCase> Cases() {
  using nlohmann::json;
  std::vector<VariantCase> v;
  v.push_back({"conrod_dynamic",
               [](json& j) {
                 AddExtension(j, {{"type", "conrod_dynamic"}, {"rod_mass", kRodMass},
                                  {"cog_fraction", kCog}, {"rod_inertia", kRodJ0}});
               },
               [](json& j) {
                 // ΔJ = −0.03 kg m²: a real rod's inertia about its CG is below the
                 // two-point value (0.0585 kg m² here).
                 AddExtension(j, {{"type", "conrod_dynamic"}, {"rod_mass", kRodMass},
                                  {"cog_fraction", kCog}, {"rod_inertia", kRodJ0 - 0.03}});
               },
               {"conrod.inertia_excess"}});
  v.push_back({"aux_torque",
               [](json& j) {
                 AddExtension(j, {{"type", "aux_torque"}, {"name", "cam"}, {"mass", "damper_hub"},
                                  {"order", 1.5}, {"cos_amplitude", 0.0}, {"sin_amplitude", 0.0}});
               },
               [](json& j) {
                 AddExtension(j, {{"type", "aux_torque"}, {"name", "cam"}, {"mass", "damper_hub"},
                                  {"order", 1.5}, {"cos_amplitude", 40.0}, {"sin_amplitude", -25.0}});
               },
               {"aux.cam.cos", "aux.cam.sin"}});
  v.push_back({"turbo_compound",
               [](json& j) { AddExtension(j, {{"type", "turbo_compound"}, {"mass", "flywheel"}, {"torque", 0.0}}); },
               [](json& j) { AddExtension(j, {{"type", "turbo_compound"}, {"mass", "flywheel"}, {"torque", 150.0}}); },
               {"turbo_compound.torque"}});
  v.push_back({"sensor_offset",
               [](json& j) { AddExtension(j, {{"type", "sensor_offset"}, {"offset_deg", 0.0}}); },
               [](json& j) { AddExtension(j, {{"type", "sensor_offset"}, {"offset_deg", 1.5}}); },
               {"sensor.angle_offset"}});
  v.push_back({"friction",
               [](json& j) {
                 AddExtension(j, {{"type", "friction"}, {"coulomb", 0.0}, {"quadratic", 0.0},
                                  {"piston_force", 0.0}, {"piston_pressure_coefficient", 0.0}});
               },
               [](json& j) {
                 AddExtension(j, {{"type", "friction"}, {"coulomb", 30.0}, {"quadratic", 1e-3},
                                  {"piston_force", 200.0}, {"piston_pressure_coefficient", 0.005}});
               },
               {"friction.coulomb", "friction.quadratic", "friction.piston_force", "friction.piston_pressure"}});
  v.push_back({"cylinder_deviation",
               [](json& j) {
                 AddExtension(j, {{"type", "cylinder_deviation"}, {"cylinder", 3}, {"gain", 0.0},
                                  {"offset_bar", 0.0}, {"shift_deg", 0.0}});
               },
               [](json& j) {
                 AddExtension(j, {{"type", "cylinder_deviation"}, {"cylinder", 3}, {"gain", 0.05},
                                  {"offset_bar", 0.5}, {"shift_deg", 1.0}});
               },
               {"cylinder.3.pressure_gain", "cylinder.3.pressure_offset", "cylinder.3.pressure_shift"}});
  v.push_back({"damper_law",
               [](json& j) { SetDamperLaw(j, "presets/damper_linear_null.json"); },
               [](json& j) { SetDamperLaw(j, "presets/damper_trial_fig4_13.json"); },
               {"element.damper.k2", "element.damper.c2"}});
  return v;
}

EngineConfig Build(const std::function<void(nlohmann::json&)>& change) {
  nlohmann::json j = ReadJson(SimplePath());
  if (change) change(j);
  return ParseEngineConfig(j, SimplePath());
}

std::vector<double> EncoderRpm(const EngineModel& m, const PeriodicResult& r) {
  const Eigen::VectorXd w = r.trace.y.col(m.omega_index(m.encoder_mass));
  return std::vector<double>(w.data(), w.data() + w.size());
}

double MaxAbsDiffRpm(const std::vector<double>& a, const std::vector<double>& b) {
  EXPECT_EQ(a.size(), b.size());
  double d = 0.0;
  for (size_t k = 0; k < std::min(a.size(), b.size()); ++k) d = std::max(d, std::abs(a[k] - b[k]));
  return d * kRpm;
}

// Solver settings for the null comparisons. The periodic solver's residual cannot go
// below the cycle map's integration noise (measured on d12_simple: ≈ 2e-5 rad/s at
// rtol 1e-8, 4e-7 at 1e-10, 5e-8 at 1e-11), so rtol is 1e-11 (absolute tolerances
// scaled alike) and the speed tolerance 1e-7 rad/s ≈ 1e-6 rpm, angle 1e-9 rad. Then two
// solves that take different chord paths to the same orbit (the damper law, see
// NullEqualsSimpleAndAwayDiffers) agree to ~1e-6 rpm, and bit-identical ones exactly.
SolverOptions TightOptions() {
  SolverOptions o;
  o.rtol = 1e-11;
  o.atol_angle = 1e-13;
  o.atol_speed = 1e-10;
  o.atol_time = 1e-14;
  o.pss_tol_speed = 1e-7;
  o.pss_tol_angle = 1e-9;
  return o;
}

struct Simple {
  EngineConfig cfg;
  PeriodicResult pss;
};
const Simple& SimpleModel() {
  static const Simple* s = [] {
    auto* x = new Simple;
    x->cfg = Build(nullptr);
    x->pss = SolvePeriodic(x->cfg.model, x->cfg.params, Op(), TightOptions());
    return x;
  }();
  return *s;
}

class Variant : public ::testing::TestWithParam<VariantCase> {};

// At the null every extension adds exact zeros to the torques and inertias (0·x), so
// the right-hand side is bit-identical to the simple model's and the deterministic
// integrator and chord iteration follow the same steps: the traces agree exactly. The
// exception is a nonlinear element law: the solver then rebuilds its chord matrix
// after each cycle from orbit-averaged tangents at the current friction scale, a
// different (equally valid) path to the same orbit, so the two converged traces agree
// to the solver's accuracy, which TightOptions makes ≈ 1e-7 rad/s ≈ 1e-6 rpm on the
// per-cycle residual; the d12 cycle map contracts strongly (the solve converges in
// 5 cycles), so the trace error is of the residual's size: bound 1e-6 rpm for all.
// Away from the null the change must exceed 0.01 rpm, ten times the default solver
// tolerance (1e-3 rpm) and 10⁴ times the null bound, so it cannot be solver noise.
TEST_P(Variant, NullEqualsSimpleAndAwayDiffers) {
  const VariantCase& c = GetParam();
  const Simple& S = SimpleModel();
  ASSERT_TRUE(S.pss.status.ok) << S.pss.status.message;
  const std::vector<double> ref = EncoderRpm(S.cfg.model, S.pss);

  const EngineConfig nul = Build(c.at_null);
  for (const std::string& name : c.null_params) {
    const int i = nul.model.registry.Find(name);
    ASSERT_GE(i, 0) << name;
    const ParameterInfo& info = nul.model.registry.info(i);
    // The conrod's ΔJ is computed by the loader as J_rod − m a(1−a) l²: rounding only.
    EXPECT_NEAR(nul.params[i], info.null_value, 1e-15) << name << " is not at its null";
  }
  const PeriodicResult rn = SolvePeriodic(nul.model, nul.params, Op(), TightOptions());
  ASSERT_TRUE(rn.status.ok) << rn.status.message;
  const double d_null = MaxAbsDiffRpm(EncoderRpm(nul.model, rn), ref);
  EXPECT_LE(d_null, 1e-6) << c.name << " at its null";
  // Friction scale from the energy balance, solved together with the orbit: a mean-speed
  // residual δω moves it by δω/ω̄ relative (friction torque ∝ s·ω̄ balances a fixed
  // excess), 1e-7/157 = 6e-10, and the section residuals enter the balance the same
  // way; 1e-8 relative covers both with a factor > 10 (identical paths give 0).
  EXPECT_NEAR(rn.friction_scale, S.pss.friction_scale, 1e-8 * S.pss.friction_scale) << c.name;

  const EngineConfig away = Build(c.away);
  const PeriodicResult ra = SolvePeriodic(away.model, away.params, Op(), TightOptions());
  ASSERT_TRUE(ra.status.ok) << ra.status.message;
  const double d_away = MaxAbsDiffRpm(EncoderRpm(away.model, ra), ref);
  EXPECT_GT(d_away, 1e-2) << c.name << " away from its null";
  std::cout << "[variant] " << c.name << ": null max|d speed| = " << d_null
            << " rpm, away = " << d_away << " rpm, friction scale " << S.pss.friction_scale << " -> "
            << ra.friction_scale << ", cycles " << rn.iterations << "/" << ra.iterations << " (simple "
            << S.pss.iterations << "), friction-scale diff " << rn.friction_scale - S.pss.friction_scale << "\n";
}

// Differentiable at the null: at three encoder angles of the simple model's periodic
// orbit, each null parameter's column of dfdp (forward-mode Jets) equals the central
// difference (f(p + h) − f(p − h))/2h, h = 1e-6·scale, to 1e-6 of the column's size
// (truncation h²·f''' ~ 1e-12 relative; the pressure spline is C¹, so a knot crossing
// costs at most O(h·Δp'') ~ 1e-6 of the p' term), and the column is non-zero: moving
// the parameter by one registry scale changes some speed derivative by more than
// 1e-3 of the largest speed derivative |dω_i/dθ_e| on the orbit, i.e. far above
// rounding (ε ≈ 2e-16). These are physical sizes, see the printed values.
TEST_P(Variant, DifferentiableAtNull) {
  const VariantCase& c = GetParam();
  const Simple& S = SimpleModel();
  ASSERT_TRUE(S.pss.status.ok);
  const EngineConfig nul = Build(c.at_null);
  const EngineModel& m = nul.model;
  const int ns = m.num_states(), np = static_cast<int>(nul.params.size());
  OperatingInputs in;
  in.pressure = &Op().pressure;
  in.load_torque = S.pss.load_torque;
  in.friction_scale = S.pss.friction_scale;
  ASSERT_EQ(m.num_states(), S.cfg.model.num_states());
  std::vector<double> col_max(c.null_params.size(), 0.0);  // over the test angles
  double fw = 0.0;                                         // largest speed derivative
  for (int deg : {37, 211, 433}) {
    const double th = S.pss.trace.theta[deg];
    const Eigen::VectorXd y = S.pss.trace.y.row(deg).transpose();
    std::vector<double> dfdp(ns * np);
    ASSERT_TRUE(RhsJacobians(m, nul.params, in, th, y.data(), nullptr, dfdp.data()));
    auto rhs = [&](const std::vector<double>& p) {
      const Resolved<double> P = Resolve(m, p.data(), in);
      Eigen::VectorXd dy(ns);
      EXPECT_TRUE(AngleRhs(m, P, in, th, y.data(), dy.data()));
      return dy;
    };
    const Eigen::VectorXd f0 = rhs(nul.params);
    for (int i = 0; i < m.num_masses(); ++i) fw = std::max(fw, std::abs(f0[m.omega_index(i)]));
    for (size_t q = 0; q < c.null_params.size(); ++q) {
      const int j = m.registry.Index(c.null_params[q]);
      const double scale = m.registry.info(j).scale;
      const double h = 1e-6 * scale;
      std::vector<double> pp = nul.params, pm = nul.params;
      pp[j] += h;
      pm[j] -= h;
      const Eigen::VectorXd fd = (rhs(pp) - rhs(pm)) / (2.0 * h);
      double col = 0.0, err = 0.0;
      for (int i = 0; i < ns; ++i) {
        col = std::max(col, std::abs(dfdp[i * np + j]));
        err = std::max(err, std::abs(dfdp[i * np + j] - fd[i]));
      }
      EXPECT_LE(err, 1e-6 * col + 64.0 * kEps * f0.cwiseAbs().maxCoeff() / h)
          << c.null_params[q] << " at " << deg << " deg: Jet column differs from FD";
      col_max[q] = std::max(col_max[q], col * scale);
      std::cout << "[variant] d f/d " << c.null_params[q] << " at null, " << deg
                << " deg: max|col|*scale = " << col * scale << "\n";
    }
  }
  // Non-zero at the null (at one angle at least: a cylinder's shift has no effect
  // where its pressure is flat, e.g. cylinder 3 in its exhaust stroke at 37 deg).
  for (size_t q = 0; q < c.null_params.size(); ++q)
    EXPECT_GT(col_max[q], 1e-3 * fw) << c.null_params[q] << ": derivative at the null is ~0 at every test angle"
                                     << " (largest speed derivative " << fw << ")";
}

INSTANTIATE_TEST_SUITE_P(Extensions, Variant, ::testing::ValuesIn(Cases()),
                         [](const ::testing::TestParamInfo<VariantCase>& i) { return i.param.name; });

// Registry: every extension parameter is linear with a null at 0 (so it can be
// differentiated where its effect vanishes), and the ordinary positive quantities
// are log-parametrised without a null (so the test can tell the two apart).
TEST(VariantRegistry, ExtensionParametersAreLinearWithNull) {
  nlohmann::json j = ReadJson(SimplePath());
  for (const VariantCase& c : Cases()) {
    if (c.name == "damper_law") continue;  // the element's law, added below
    c.at_null(j);
  }
  SetDamperLaw(j, "presets/damper_linear_null.json");
  const EngineConfig cfg = ParseEngineConfig(j, SimplePath());
  const ParameterRegistry& reg = cfg.model.registry;
  int count = 0;
  for (const VariantCase& c : Cases())
    for (const std::string& name : c.null_params) {
      const int i = reg.Find(name);
      ASSERT_GE(i, 0) << name;
      const ParameterInfo& info = reg.info(i);
      EXPECT_EQ(info.param, Parametrisation::kLinear) << name;
      EXPECT_TRUE(info.has_null) << name;
      EXPECT_EQ(info.null_value, 0.0) << name;
      EXPECT_GT(info.scale, 0.0) << name;
      EXPECT_LE(info.lower, info.null_value) << name << ": null outside the bounds";
      EXPECT_GE(info.upper, info.null_value) << name << ": null outside the bounds";
      ++count;
    }
  EXPECT_EQ(count, 14);
  // Every registry entry whose name marks an extension is among them.
  for (const ParameterInfo& info : reg.entries()) {
    const std::string& n = info.name;
    const bool ext = n.rfind("conrod.", 0) == 0 || n.rfind("aux.", 0) == 0 || n.rfind("turbo_compound.", 0) == 0 ||
                     n.rfind("sensor.", 0) == 0 || n.rfind("friction.", 0) == 0 || n.rfind("cylinder.", 0) == 0 ||
                     n.rfind("pressure.offset", 0) == 0 || n.rfind("pressure.shift", 0) == 0 ||
                     (n.size() > 3 && (n.substr(n.size() - 3) == ".k2" || n.substr(n.size() - 3) == ".c2"));
    if (ext) {
      EXPECT_EQ(info.param, Parametrisation::kLinear) << n;
      EXPECT_TRUE(info.has_null) << n;
      EXPECT_EQ(info.null_value, 0.0) << n;
    }
  }
  // Control: positive structural quantities are log, without a null.
  for (const char* n : {"mass.flywheel.inertia", "element.damper.stiffness", "geometry.bore"}) {
    const ParameterInfo& info = reg.info(reg.Index(n));
    EXPECT_EQ(info.param, Parametrisation::kLog) << n;
    EXPECT_FALSE(info.has_null) << n;
  }
  // The trial preset sets k1 = 0: the damper's linear stiffness then has a null at 0
  // and must become linear (a log parameter cannot reach 0).
  nlohmann::json t = ReadJson(SimplePath());
  SetDamperLaw(t, "presets/damper_trial_fig4_13.json");
  const EngineConfig trial = ParseEngineConfig(t, SimplePath());
  const ParameterInfo& k1 = trial.model.registry.info(trial.model.registry.Index("element.damper.stiffness"));
  EXPECT_EQ(k1.param, Parametrisation::kLinear);
  EXPECT_TRUE(k1.has_null);
  EXPECT_EQ(k1.default_value, 0.0);
  EXPECT_EQ(trial.params[trial.model.registry.Index("element.damper.k2")], 5000.0);
  EXPECT_EQ(trial.params[trial.model.registry.Index("element.damper.c2")], 100.0);
}

// The shipped config d12_damper_trial.json ("base": d12_simple.json, its damper entry
// updated by name with the trial law) is the variant built here by JSON: same registry,
// same values (exactly: the same numbers parsed from the same files).
TEST(VariantRegistry, DamperTrialConfigIsTheTrialVariant) {
  const EngineConfig shipped = LoadEngineConfig(Src("configs/d12_damper_trial.json"));
  nlohmann::json t = ReadJson(SimplePath());
  SetDamperLaw(t, "presets/damper_trial_fig4_13.json");
  const EngineConfig built = ParseEngineConfig(t, SimplePath());
  ASSERT_EQ(shipped.model.registry.size(), built.model.registry.size());
  for (int i = 0; i < built.model.registry.size(); ++i) {
    EXPECT_EQ(shipped.model.registry.info(i).name, built.model.registry.info(i).name);
    EXPECT_EQ(shipped.params[i], built.params[i]) << built.model.registry.info(i).name;
  }
  EXPECT_EQ(shipped.model.elements[0].law, ElementLaw::kNonlinearDamper);
  EXPECT_EQ(shipped.model.elements.size(), built.model.elements.size());  // updated, not appended
}

// Energy balance with each extension on (away from its null), and all of them at
// once: gas_work + extension_work = load_work + dissipated_absolute +
// dissipated_relative per cycle. Over an exactly periodic orbit the kinetic and
// potential energies return to their values, so the balance is exact up to (a) the
// periodicity residual, ≤ J ω δω ≈ 2.8·157·1e-4 ≈ 0.05 J against ~2.4e4 J of gas work
// (2e-6), and (b) the trapezoidal rule in time on the 0.25° bookkeeping grid, second
// order, ~1e-7 here. 1e-5 of the gas work covers both with margin. The mean speed is
// the periodic solver's unknown: |ω̄ − 1500 rpm| ≤ pss_tol_speed (1e-4 rad/s).
struct EnergyCase {
  std::string name;
  std::function<void(nlohmann::json&)> change;
  double extension_work_min, extension_work_max;  // expected sign/size of extension work [J]
};

void PrintTo(const EnergyCase& c, std::ostream* os) { *os << c.name; }

std::vector<EnergyCase> EnergyCases() {
  std::vector<EnergyCase> v;
  v.push_back({"simple", nullptr, 0.0, 0.0});
  for (const VariantCase& c : Cases()) {
    double lo = 0.0, hi = 0.0;
    // Aux torque at order 1.5: ∮ T dθ_hub = 0 exactly over a periodic orbit (T is a
    // function of θ_hub alone). Turbo-compound: 150 N m · 4π = 1885 J in.
    // Friction and the c2 damper term dissipate: negative.
    if (c.name == "turbo_compound") lo = hi = 150.0 * 4.0 * M_PI;
    if (c.name == "friction") { lo = -1e5; hi = -1.0; }
    if (c.name == "damper_law") { lo = -1e5; hi = -1e-3; }
    v.push_back({c.name, c.away, lo, hi});
  }
  v.push_back({"all", [](nlohmann::json& j) {
                 for (const VariantCase& c : Cases()) c.away(j);
               }, -1e5, 1e5});
  return v;
}

class VariantEnergy : public ::testing::TestWithParam<EnergyCase> {};

TEST_P(VariantEnergy, BalanceClosesAtOperatingSpeed) {
  const EnergyCase& c = GetParam();
  const EngineConfig cfg = Build(c.change);
  const SolverOptions opt;
  const PeriodicResult r = SolvePeriodic(cfg.model, cfg.params, Op(), opt);
  ASSERT_TRUE(r.status.ok) << r.status.message;
  const double in = r.gas_work + r.extension_work;
  const double out = r.load_work + r.dissipated_absolute + r.dissipated_relative;
  EXPECT_NEAR(in, out, 1e-5 * r.gas_work) << c.name;
  EXPECT_NEAR(r.mean_speed, Op().mean_speed, opt.pss_tol_speed) << c.name;
  // Load work is T_L·4π exactly in rigid rotation; with fluctuations ∮T_L dθ is still
  // T_L·4π (constant torque on a periodic angle): checks the bookkeeping's load term.
  EXPECT_NEAR(r.load_work, 1700.0 * 4.0 * M_PI, 1e-6 * r.load_work) << c.name;
  // Extension work: sign and size as expected (tolerance for the turbo-compound's
  // exact value and the aux torque's zero: 1e-6 of the gas work, the quadrature).
  if (c.extension_work_min == c.extension_work_max)
    EXPECT_NEAR(r.extension_work, c.extension_work_min, 1e-6 * r.gas_work) << c.name;
  else {
    EXPECT_GE(r.extension_work, c.extension_work_min) << c.name;
    EXPECT_LE(r.extension_work, c.extension_work_max) << c.name;
  }
  std::cout << "[energy] " << c.name << ": gas " << r.gas_work << " + ext " << r.extension_work
            << " = load " << r.load_work << " + abs " << r.dissipated_absolute << " + rel "
            << r.dissipated_relative << "; residual " << (in - out) / r.gas_work << " rel; mean "
            << r.mean_speed * kRpm << " rpm; friction scale " << r.friction_scale << "\n";
}

INSTANTIATE_TEST_SUITE_P(Extensions, VariantEnergy, ::testing::ValuesIn(EnergyCases()),
                         [](const ::testing::TestParamInfo<EnergyCase>& i) { return i.param.name; });

}  // namespace
}  // namespace flywheel
