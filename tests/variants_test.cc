// The effect families of model/extensions/, iterated from Catalogue(): each one, added
// by code at its null (FamilyInfo::add_at_null on d12_simple), is the simple model; one
// registry scale away from the null it changes the flywheel speed measurably; and the
// right-hand side's derivative with respect to each of its parameters (RhsJacobians,
// forward-mode Jets) agrees with a central difference at the null and is non-zero there.
// A family whose null is a limit (the structural coupling, k → ∞) approaches the simple
// model as 1/k instead. With each family away from its null, and all of them at once,
// the periodic solution's energy balance closes with each family's power as it reports
// it, and the mean speed stays at the operating point's. The README's model-family table
// lists exactly the catalogue's families, with the catalogue's "applies to" and
// differentiability.
//
// Engine d12_simple at configs/operating_points/d12_1500rpm_1700Nm.json (1500 rpm,
// 1700 N m, friction from the energy balance).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <functional>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/engine.h"
#include "model/extensions/catalogue.h"
#include "model/simulator.h"
#include "tests/test_utilities.h"

namespace flywheel {
namespace {

using flywheel_test::Src;
using flywheel_test::TightOptions;

constexpr double kRpm = 30.0 / M_PI;  // rad/s → rpm
constexpr double kEps = std::numeric_limits<double>::epsilon();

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

// d12_simple with one family added at its null: the model, its values and the
// family's parameters.
struct Variant {
  EngineConfig cfg;
  std::vector<int> params;
};
Variant AtNull(const FamilyInfo& f) {
  Variant v;
  v.cfg = LoadEngineConfig(SimplePath());
  v.params = f.add_at_null(&v.cfg.model, "");
  v.cfg.params = v.cfg.model.registry.Defaults();
  return v;
}
// One registry scale away from the null in every parameter of the family (the scale
// is the parameter's typical magnitude); a limit family four times nearer its limit.
std::vector<double> Away(const FamilyInfo& f, const Variant& v) {
  std::vector<double> p = v.cfg.params;
  for (int i : v.params) {
    const ParameterInfo& info = v.cfg.model.registry.info(i);
    p[i] = f.differentiable_at_null ? info.null_value + info.scale : 4.0 * p[i];
  }
  return p;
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

struct Simple {
  EngineConfig cfg;
  PeriodicResult pss;
};
const Simple& SimpleModel() {
  static const Simple* s = [] {
    auto* x = new Simple;
    x->cfg = LoadEngineConfig(SimplePath());
    x->pss = SolvePeriodic(x->cfg.model, x->cfg.params, Op(), TightOptions());
    return x;
  }();
  return *s;
}

std::vector<std::string> FamilyNames() {
  std::vector<std::string> v;
  for (const FamilyInfo& f : Catalogue()) v.push_back(f.name);
  return v;
}

class Family : public ::testing::TestWithParam<std::string> {
 protected:
  const FamilyInfo& info() const { return *FindFamily(GetParam()); }
};

// At a value null every family adds exact zeros to the torques and inertias (0·x), so
// the right-hand side is bit-identical to the simple model's and the deterministic
// integrator and chord iteration follow the same steps: the traces agree exactly. The
// exception is a nonlinear element law (and the staged law's straight curve, which
// carries the element's stiffness): the solver then rebuilds its chord matrix after
// each cycle from orbit-averaged tangents, a different (equally valid) path to the same
// orbit, so the two converged traces agree to the solver's accuracy, which TightOptions
// makes ≈ 1e-7 rad/s ≈ 1e-6 rpm on the per-cycle residual; the d12 cycle map contracts
// strongly (the solve converges in 5 cycles), so the trace error is of the residual's
// size: bound 1e-6 rpm for all. Away from the null (one registry scale) the change must
// exceed 0.01 rpm, ten times the default solver tolerance (1e-3 rpm) and 10⁴ times the
// null bound, so it cannot be solver noise.
//
// A limit null (structural coupling: 1 % of the flywheel's inertia moved onto a disc on a mount
// of 1e7 N m/rad, its mode near 3 kHz): the difference from the simple model falls as
// 1/k, so a mount four times stiffer moves the speed about 4 times less; within [3, 6]:
// the softer mount's mode is nearer the engine's orders, which raises its response by
// the dynamic amplification 1/(1 − (ω/ω_n)²) beyond 1/k (a mount four times softer
// gives 6.6, ten times softer 16; four times stiffer: 3.99).
TEST_P(Family, NullEqualsSimpleAndAwayDiffers) {
  const FamilyInfo& f = info();
  const Simple& S = SimpleModel();
  ASSERT_TRUE(S.pss.status.ok) << S.pss.status.message;
  const std::vector<double> ref = EncoderRpm(S.cfg.model, S.pss);
  const Variant nul = AtNull(f);
  ASSERT_FALSE(nul.params.empty()) << f.name;
  for (int i : nul.params) {
    const ParameterInfo& info = nul.cfg.model.registry.info(i);
    if (f.differentiable_at_null) EXPECT_EQ(nul.cfg.params[i], info.null_value) << info.name << " is not at its null";
  }
  const PeriodicResult rn = SolvePeriodic(nul.cfg.model, nul.cfg.params, Op(), TightOptions());
  ASSERT_TRUE(rn.status.ok) << rn.status.message;
  const double d_null = MaxAbsDiffRpm(EncoderRpm(nul.cfg.model, rn), ref);
  const std::vector<double> pa = Away(f, nul);
  const PeriodicResult ra = SolvePeriodic(nul.cfg.model, pa, Op(), TightOptions());
  ASSERT_TRUE(ra.status.ok) << ra.status.message;
  const double d_away = MaxAbsDiffRpm(EncoderRpm(nul.cfg.model, ra), ref);
  if (f.differentiable_at_null) {
    EXPECT_LE(d_null, 1e-6) << f.name << " at its null";
    // Friction scale from the energy balance, solved together with the orbit: a mean-speed
    // residual δω moves it by δω/ω̄ relative, 1e-7/157 = 6e-10, and the section residuals
    // enter the balance the same way; 1e-8 relative covers both with a factor > 10.
    EXPECT_NEAR(rn.friction_scale, S.pss.friction_scale, 1e-8 * S.pss.friction_scale) << f.name;
    EXPECT_GT(d_away, 1e-2) << f.name << " away from its null";
  } else {
    EXPECT_LT(d_null, 1e-2) << f.name << " near its limit";
    EXPECT_GT(d_null / d_away, 3.0) << f.name << ": not a 1/k approach";
    EXPECT_LT(d_null / d_away, 6.0) << f.name << ": not a 1/k approach";
  }
  std::cout << "[variant] " << f.name << ": null max|d speed| = " << d_null << " rpm, away = " << d_away
            << " rpm, friction scale " << S.pss.friction_scale << " -> " << ra.friction_scale << ", cycles "
            << rn.iterations << "/" << ra.iterations << " (simple " << S.pss.iterations << ")\n";
}

// Differentiable at the null: at three encoder angles of the null variant's periodic
// orbit, each parameter's column of dfdp (forward-mode Jets) equals the central
// difference (f(p + h) − f(p − h))/2h, h = 1e-6·scale, to 1e-6 of the column's size
// (truncation h²·f''' ~ 1e-12 relative; the pressure spline is C¹, so a knot crossing
// costs at most O(h·Δp'') ~ 1e-6 of the p' term), and the column is non-zero: moving
// the parameter by one registry scale changes some speed derivative by more than
// 1e-3 of the largest speed derivative |dω_i/dθ_e| on the orbit, i.e. far above
// rounding (ε ≈ 2e-16). For a limit family the same holds at its finite stiffness.
TEST_P(Family, JacobianMatchesFiniteDifferencesAtNull) {
  const FamilyInfo& f = info();
  const Variant nul = AtNull(f);
  const EngineModel& m = nul.cfg.model;
  const PeriodicResult pss = SolvePeriodic(m, nul.cfg.params, Op(), SolverOptions());
  ASSERT_TRUE(pss.status.ok) << pss.status.message;
  const int ns = m.num_states(), np = static_cast<int>(nul.cfg.params.size());
  OperatingInputs in;
  in.pressure = &Op().pressure;
  in.load_torque = pss.load_torque;
  in.friction_scale = pss.friction_scale;
  std::vector<double> col_max(nul.params.size(), 0.0);  // over the test angles
  double fw = 0.0;                                      // largest speed derivative
  for (int deg : {37, 211, 433}) {
    const double th = pss.trace.theta[deg];
    const Eigen::VectorXd y = pss.trace.y.row(deg).transpose();
    std::vector<double> dfdp(ns * np);
    ASSERT_TRUE(RhsJacobians(m, nul.cfg.params, in, th, y.data(), nullptr, dfdp.data()));
    auto rhs = [&](const std::vector<double>& p) {
      const Resolved<double> P = Resolve(m, p.data(), in);
      Eigen::VectorXd dy(ns);
      EXPECT_TRUE(AngleRhs(m, P, in, th, y.data(), dy.data()));
      return dy;
    };
    const Eigen::VectorXd f0 = rhs(nul.cfg.params);
    for (int i = 0; i < m.num_masses(); ++i) fw = std::max(fw, std::abs(f0[m.omega_index(i)]));
    for (size_t q = 0; q < nul.params.size(); ++q) {
      const int j = nul.params[q];
      const double scale = m.registry.info(j).scale;
      const double h = 1e-6 * scale;
      std::vector<double> pp = nul.cfg.params, pm = nul.cfg.params;
      pp[j] += h;
      pm[j] -= h;
      const Eigen::VectorXd fd = (rhs(pp) - rhs(pm)) / (2.0 * h);
      double col = 0.0, err = 0.0;
      for (int i = 0; i < ns; ++i) {
        col = std::max(col, std::abs(dfdp[i * np + j]));
        err = std::max(err, std::abs(dfdp[i * np + j] - fd[i]));
      }
      EXPECT_LE(err, 1e-6 * col + 64.0 * kEps * f0.cwiseAbs().maxCoeff() / h)
          << m.registry.info(j).name << " at " << deg << " deg: Jet column differs from FD";
      col_max[q] = std::max(col_max[q], col * scale);
      std::cout << "[variant] d f/d " << m.registry.info(j).name << " at null, " << deg
                << " deg: max|col|*scale = " << col * scale << "\n";
    }
  }
  // Non-zero at the null (at one angle at least: a cylinder's shift has no effect
  // where its pressure is flat, e.g. in its exhaust stroke).
  for (size_t q = 0; q < nul.params.size(); ++q)
    EXPECT_GT(col_max[q], 1e-3 * fw) << m.registry.info(nul.params[q]).name
                                     << ": derivative at the null is ~0 at every test angle (largest speed derivative "
                                     << fw << ")";
}

// Registry: a family with a value null adds linear parameters with a null inside their
// bounds (differentiable where the effect vanishes); a limit family states its limit.
TEST_P(Family, RegistryEntriesStateTheNull) {
  const FamilyInfo& f = info();
  const Variant v = AtNull(f);
  EXPECT_FALSE(f.applies_to.empty());
  EXPECT_FALSE(f.null.empty());
  EXPECT_FALSE(f.doc.empty());
  for (int i : v.params) {
    const ParameterInfo& info = v.cfg.model.registry.info(i);
    EXPECT_FALSE(info.doc.empty()) << info.name;
    EXPECT_GT(info.scale, 0.0) << info.name;
    if (f.differentiable_at_null) {
      EXPECT_EQ(info.param, Parametrisation::kLinear) << info.name;
      EXPECT_TRUE(info.has_null) << info.name;
      EXPECT_LE(info.lower, info.null_value) << info.name << ": null outside the bounds";
      EXPECT_GE(info.upper, info.null_value) << info.name << ": null outside the bounds";
    } else {
      EXPECT_FALSE(info.null_limit.empty()) << info.name;
    }
  }
  if (f.name != "cylinder_deviation" && f.name != "structural_coupling") {
    EXPECT_FALSE(f.present(LoadEngineConfig(SimplePath()).model)) << f.name;
    EXPECT_TRUE(f.present(v.cfg.model)) << f.name;
  }
}

INSTANTIATE_TEST_SUITE_P(Catalogue, Family, ::testing::ValuesIn(FamilyNames()),
                         [](const ::testing::TestParamInfo<std::string>& i) { return i.param; });

// Control: positive structural quantities are log, without a null; the trial preset
// sets k1 = 0, so the damper's linear stiffness then has a null at 0 and must become
// linear (a log parameter cannot reach 0).
TEST(VariantRegistry, LogQuantitiesAndTrialPreset) {
  const EngineConfig cfg = LoadEngineConfig(SimplePath());
  const ParameterRegistry& reg = cfg.model.registry;
  for (const char* n : {"mass.flywheel.inertia", "element.damper.stiffness", "geometry.bore"}) {
    const ParameterInfo& info = reg.info(reg.Index(n));
    EXPECT_EQ(info.param, Parametrisation::kLog) << n;
    EXPECT_FALSE(info.has_null) << n;
  }
  const EngineConfig trial = LoadEngineConfig(Src("configs/d12_damper_trial.json"));
  const ParameterInfo& k1 = trial.model.registry.info(trial.model.registry.Index("element.damper.stiffness"));
  EXPECT_EQ(k1.param, Parametrisation::kLinear);
  EXPECT_TRUE(k1.has_null);
  EXPECT_EQ(k1.default_value, 0.0);
  EXPECT_EQ(trial.params[trial.model.registry.Index("element.damper.k2")], 5000.0);
  EXPECT_EQ(trial.params[trial.model.registry.Index("element.damper.c2")], 100.0);
}

void SetDamperLaw(nlohmann::json& j, const std::string& preset) {
  for (auto& e : j["elements"])
    if (e["name"] == "damper") e["law"] = preset;  // relative to configs/d12_simple.json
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

// Energy balance with each family one scale away from its null, and all of them at
// once: gas_work + extension_work = load_work + dissipated_absolute +
// dissipated_relative per cycle, extension_work the sum of each family's power as it
// reports it. Over an exactly periodic orbit the kinetic and potential energies return
// to their values, so the balance is exact up to (a) the periodicity residual,
// ≤ J ω δω ≈ 2.8·157·1e-4 ≈ 0.05 J against ~2.4e4 J of gas work (2e-6), and (b) the
// trapezoidal rule in time on the 0.25° bookkeeping grid, second order, ~1e-7 here.
// 1e-5 of the gas work covers both with margin. The mean speed is the periodic
// solver's unknown: |ω̄ − 1500 rpm| ≤ pss_tol_speed (1e-4 rad/s).
// Extension work: the turbo-compound's T·4π exactly (a constant torque on a periodic
// angle); friction and the nonlinear damper's c2 term dissipate (< 0); every other
// family is conservative or does no net work over a periodic orbit (an order torque is
// a function of its mass's angle alone: ∮ T dθ = 0), so ≈ 0 (1e-6 of the gas work).
std::vector<std::string> EnergyCases() {
  std::vector<std::string> v = {"simple"};
  for (const FamilyInfo& f : Catalogue()) v.push_back(f.name);
  v.push_back("all");
  return v;
}

class FamilyEnergy : public ::testing::TestWithParam<std::string> {};

TEST_P(FamilyEnergy, BalanceClosesAtOperatingSpeed) {
  const std::string& name = GetParam();
  EngineConfig cfg = LoadEngineConfig(SimplePath());
  double turbo = 0.0;
  std::vector<std::pair<int, double>> set;
  for (const FamilyInfo& f : Catalogue()) {
    if (name != "all" && name != f.name) continue;
    if (name == "all" && !f.differentiable_at_null) continue;  // the stiff disc: its own case
    const std::vector<int> idx = f.add_at_null(&cfg.model, "");
    cfg.params = cfg.model.registry.Defaults();
    const Variant v{cfg, idx};
    const std::vector<double> away = Away(f, v);
    for (int i : idx) set.push_back({i, away[i]});
    if (f.name == "turbo_compound") turbo = away[idx[0]];
  }
  cfg.params = cfg.model.registry.Defaults();
  for (auto [i, x] : set) cfg.params[i] = x;
  const SolverOptions opt;
  const PeriodicResult r = SolvePeriodic(cfg.model, cfg.params, Op(), opt);
  ASSERT_TRUE(r.status.ok) << r.status.message;
  const double in = r.gas_work + r.extension_work;
  const double out = r.load_work + r.dissipated_absolute + r.dissipated_relative;
  EXPECT_NEAR(in, out, 1e-5 * r.gas_work) << name;
  EXPECT_NEAR(r.mean_speed, Op().mean_speed, opt.pss_tol_speed) << name;
  // Load work is T_L·4π exactly in rigid rotation; with fluctuations ∮T_L dθ is still
  // T_L·4π (constant torque on a periodic angle): checks the bookkeeping's load term.
  EXPECT_NEAR(r.load_work, 1700.0 * 4.0 * M_PI, 1e-6 * r.load_work) << name;
  if (name == "friction" || name == "nonlinear_damper") {
    EXPECT_LT(r.extension_work, -1e-3) << name;
  } else if (name != "all") {
    EXPECT_NEAR(r.extension_work, turbo * 4.0 * M_PI, 1e-6 * r.gas_work) << name;
  }
  std::cout << "[energy] " << name << ": gas " << r.gas_work << " + ext " << r.extension_work << " = load "
            << r.load_work << " + abs " << r.dissipated_absolute << " + rel " << r.dissipated_relative << "; residual "
            << (in - out) / r.gas_work << " rel; mean " << r.mean_speed * kRpm << " rpm; friction scale "
            << r.friction_scale << "\n";
}

INSTANTIATE_TEST_SUITE_P(Catalogue, FamilyEnergy, ::testing::ValuesIn(EnergyCases()),
                         [](const ::testing::TestParamInfo<std::string>& i) { return i.param; });

// The README's model-family table (section "Model family") lists exactly the
// catalogue's families, in its order, with the catalogue's "applies to" (column 3) and
// "differentiable at null" (the last column).
TEST(VariantCatalogue, ReadmeTableMatchesCatalogue) {
  std::ifstream f(Src("README.md"));
  ASSERT_TRUE(f.good());
  std::string line;
  bool in_section = false;
  std::vector<std::vector<std::string>> rows;
  while (std::getline(f, line)) {
    if (line.rfind("## ", 0) == 0) in_section = line.rfind("## Model family", 0) == 0;
    if (!in_section || line.rfind("| `", 0) != 0) continue;
    std::vector<std::string> cells;
    std::string cell;
    for (size_t i = 1; i < line.size(); ++i) {
      if (line[i] == '|' && line[i - 1] != '\\') {
        const size_t b = cell.find_first_not_of(' '), e = cell.find_last_not_of(' ');
        cells.push_back(b == std::string::npos ? "" : cell.substr(b, e - b + 1));
        cell.clear();
      } else {
        cell += line[i];
      }
    }
    rows.push_back(cells);
  }
  const auto& cat = Catalogue();
  ASSERT_EQ(rows.size(), cat.size()) << "README model-family rows against catalogue entries";
  for (size_t i = 0; i < cat.size(); ++i) {
    ASSERT_GE(rows[i].size(), 4u);
    EXPECT_EQ(rows[i][0], "`" + cat[i].name + "`");
    EXPECT_EQ(rows[i][2], cat[i].applies_to) << cat[i].name;
    EXPECT_EQ(rows[i].back(), cat[i].differentiable_at_null ? "yes" : "no") << cat[i].name;
  }
}

}  // namespace
}  // namespace flywheel
