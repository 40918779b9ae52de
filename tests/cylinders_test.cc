// flywheel cylinders (issue 15): the bundled table 3.2 offset point p3m1 and its balanced
// neighbour, the fast linear path against the nonlinear solve, the split engine against
// the original model, and bad configs.
#include "estimator/cylinders.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "estimator/fit_config.h"
#include "estimator/fit_problem.h"
#include "io/dataset.h"
#include "test_utilities.h"

namespace {

namespace fs = std::filesystem;
using flywheel_test::Q;
using flywheel_test::ReadText;
using flywheel_test::RunFlywheel;
using flywheel_test::Src;
using nlohmann::json;

class CylindersTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("flywheel_cylinders_" + std::to_string(::getpid()) + "_" +
                                        ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  json Base(const std::vector<std::string>& points) const {
    return {{"format", "flywheel-cylinders/1"},
            {"name", "t"},
            {"engine", Src("configs/d12_testbed.json")},
            {"data", {{"campaign", Src("datasets/d12_testbed/campaign.json")}, {"points", points}}},
            {"instruments", {"s6"}},
            {"options", {{"threads", 2}, {"progress", false}}}};
  }
  std::string Write(const json& j, const std::string& name = "cyl.json") const {
    const std::string p = (dir_ / name).string();
    std::ofstream(p) << j.dump(1);
    return p;
  }
  fs::path dir_;
};

// The truth's fuel offsets [mg] of a campaign point (relative to its median cylinder).
std::vector<double> TruthOffsets(const std::string& point) {
  const json t = json::parse(ReadText(Src("datasets/d12_testbed/truth/" + point + ".json")));
  std::vector<double> f = t.at("fuel_mg").get<std::vector<double>>(), s = f;
  std::sort(s.begin(), s.end());
  const double med = 0.5 * (s[s.size() / 2 - 1] + s[s.size() / 2]);
  for (double& v : f) v -= med;
  return f;
}

const json& PointOf(const json& r, const std::string& name) {
  for (const json& p : r.at("points"))
    if (p.at("point") == name) return p;
  throw std::runtime_error("no point " + name);
}

// Cylinder k's indicated work relative to the mean of the cylinders `rest` (0-based), and its
// standard deviation from the point's gain covariance (share 1: shape fuel).
std::pair<double, double> WorkVs(const json& p, int k, const std::vector<int>& rest) {
  std::vector<double> g;
  for (const json& c : p.at("cylinders")) g.push_back(c.at("gain").get<double>());
  const auto C = p.at("gain_covariance").get<std::vector<std::vector<double>>>();
  double mo = 0.0;
  for (int r : rest) mo += (1.0 + g[r]) / rest.size();
  std::vector<double> a(g.size(), 0.0);
  a[k] = 1.0 / mo;
  for (int r : rest) a[r] -= (1.0 + g[k]) / (mo * mo * rest.size());
  double v = 0.0;
  for (size_t i = 0; i < a.size(); ++i)
    for (size_t j = 0; j < a.size(); ++j) v += a[i] * C[i][j] * a[j];
  return {(1.0 + g[k]) / mo - 1.0, std::sqrt(v)};
}

// Table 3.2's (+3 −1) point names cylinders 3 (+) and 1 (−), each within its 95 % interval of
// the truth's ±50 mg, and nothing else (the pair partner 4 of cylinder 3 was named at −10.6 mg
// while the gain also scaled the crankcase pressure: issue 15); the single offset p1 names
// cylinder 1 alone, +50 mg within its interval, and its 360° partner 6 stays within its
// interval of 0; the balanced half-load point raises no alarm; the fast path agrees with the
// nonlinear solve within the bound the README states (0.002 + 0.2 max_c |g_c| for every
// cylinder, for offsets up to ±50 mg where the reference cylinder is balanced).
TEST_F(CylindersTest, P3m1NamesCylinders3And1AndBalancedPointRaisesNoAlarm) {
  const std::string cfg = Write(Base({"1500rpm_50pct_p3m1", "1500rpm_50pct", "1500rpm_50pct_p1"}));
  const std::string out = (dir_ / "out").string();
  const auto r = RunFlywheel("cylinders " + Q(cfg) + " --json --quiet --out " + Q(out));
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  const std::vector<double> truth = TruthOffsets("1500rpm_50pct_p3m1");
  ASSERT_NEAR(truth[2], 50.0, 1e-9);
  ASSERT_NEAR(truth[0], -50.0, 1e-9);

  const json& p = PointOf(j, "1500rpm_50pct_p3m1");
  ASSERT_TRUE(p.at("ok").get<bool>());
  EXPECT_EQ(p.at("measured_cylinder").get<int>(), 5);
  EXPECT_LT(p.at("chi2").get<double>() / p.at("num_residuals").get<double>(), 2.0);
  const json& d = p.at("decision");
  ASSERT_TRUE(d.at("imbalanced").get<bool>());
  ASSERT_EQ(d.at("named").size(), 2u) << d.dump(1);
  // The two named first (largest share of the chi2) are cylinders 1 and 3, in any order.
  std::map<int, json> named;
  for (size_t k = 0; k < 2; ++k) named[d.at("named")[k].at("cylinder").get<int>()] = d.at("named")[k];
  ASSERT_EQ(named.count(1), 1u) << d.dump(1);
  ASSERT_EQ(named.count(3), 1u) << d.dump(1);
  EXPECT_LT(named[1].at("work_pct").get<double>(), 0.0);
  EXPECT_GT(named[3].at("work_pct").get<double>(), 0.0);
  EXPECT_FALSE(named[1].at("misfire").get<bool>());
  // Cylinder 1: −50 mg within its 95 % interval of the fuel equivalent.
  const auto f1 = named[1].at("fuel_mg_ci95").get<std::vector<double>>();
  EXPECT_LE(f1[0], truth[0]);
  EXPECT_GE(f1[1], truth[0]);
  // Cylinder 3: +50 mg within its 95 % interval (it was +39.9 [+36.8, +42.9]: the pair sum
  // 3 + 4 at the integer orders came out short).
  const auto f3 = named[3].at("fuel_mg_ci95").get<std::vector<double>>();
  EXPECT_LE(f3[0], truth[2]);
  EXPECT_GE(f3[1], truth[2]);
  // The balanced cylinders' fuel equivalent is the point's injected fuel (the combustion
  // model's fuel for the work the speed implies): 119.4 mg within 3 %.
  EXPECT_NEAR(d.at("balanced_fuel_mg").get<double>(), 119.42, 0.03 * 119.42);

  // The single offset p1: cylinder 1 alone, +50 mg within its interval (it was +45.2 [+42.3,
  // +48.1] with 6 named at −5.3 mg), and its 360° partner 6's work against cylinders 2–5
  // within its 95 % interval of the truth's 0.
  {
    const std::vector<double> t1 = TruthOffsets("1500rpm_50pct_p1");
    ASSERT_NEAR(t1[0], 50.0, 1e-9);
    const json& q = PointOf(j, "1500rpm_50pct_p1");
    ASSERT_TRUE(q.at("ok").get<bool>());
    const json& dq = q.at("decision");
    ASSERT_EQ(dq.at("named").size(), 1u) << dq.dump(1);
    EXPECT_EQ(dq.at("named")[0].at("cylinder").get<int>(), 1);
    const auto f = dq.at("named")[0].at("fuel_mg_ci95").get<std::vector<double>>();
    EXPECT_LE(f[0], t1[0]);
    EXPECT_GE(f[1], t1[0]);
    const auto [w6, sd6] = WorkVs(q, 5, {1, 2, 3, 4});
    EXPECT_LT(std::abs(w6), 1.959964 * sd6) << "cylinder 6: " << w6 << " sd " << sd6;
  }

  // The balanced neighbour: no alarm, every contrast within ±2 % of work.
  const json& b = PointOf(j, "1500rpm_50pct");
  ASSERT_TRUE(b.at("ok").get<bool>());
  EXPECT_FALSE(b.at("decision").at("imbalanced").get<bool>()) << b.at("decision").dump(1);
  EXPECT_TRUE(b.at("decision").at("named").empty());
  for (const json& c : b.at("cylinders")) EXPECT_LT(std::abs(c.at("contrast").get<double>()), 0.02);
  EXPECT_FALSE(b.at("fast_path").at("decision").at("imbalanced").get<bool>());

  // Fast path against the nonlinear solve, per cylinder, on both points.
  for (const json* q : {&p, &b}) {
    const json& fp = q->at("fast_path");
    double gmax = 0.0;
    for (int c = 0; c < 6; ++c) gmax = std::max(gmax, std::abs(q->at("cylinders")[c].at("gain").get<double>()));
    for (int c = 0; c < 6; ++c) {
      const double g = q->at("cylinders")[c].at("gain").get<double>();
      const double gf = fp.at("gains")[c].get<double>();
      EXPECT_LE(std::abs(gf - g), 0.002 + 0.2 * gmax) << q->at("point") << " cylinder " << c + 1;
    }
  }
  // The fast path names the same two cylinders first.
  const json& fd = p.at("fast_path").at("decision");
  ASSERT_GE(fd.at("named").size(), 2u);
  std::set<int> fn = {fd.at("named")[0].at("cylinder").get<int>(), fd.at("named")[1].at("cylinder").get<int>()};
  EXPECT_EQ(fn, (std::set<int>{1, 3}));

  // The files: all three, the JSON equal to stdout's.
  EXPECT_EQ(json::parse(ReadText(out + "/cylinders.json")), j);
  EXPECT_NE(ReadText(out + "/cylinders_decisions.csv").find("1500rpm_50pct_p3m1,nonlinear,1,"), std::string::npos);
  EXPECT_NE(ReadText(out + "/cylinders_estimates.csv").find("1500rpm_50pct,6,"), std::string::npos);
}

// The controlled experiment of issue 15: a campaign synthesised here with the truth exactly
// known (no cycle-to-cycle variation, perfect wheels, no pressure noise), cylinder 3 at +50 mg,
// analysed with the truth engine. The offset is recovered within its 95 % interval and its
// 360° partner 4 (same throw angle, differing only at the half orders) stays at the others'
// work. While the gain also scaled the crankcase pressure (a constant g p_cc over the whole
// cycle, whose torque is 360°-periodic: integer orders only) this gave +44.9 mg for cylinder
// 3 and named 4 at −4.9 mg (work −4.1 % against 1, 2, 5, 6), with chi2/n 1000.
TEST_F(CylindersTest, SynthesizedSingleOffsetIsRecoveredAndItsPartnerIsNotMoved) {
  const json synth = {
      {"name", "i15"},
      {"truth_engine", Src("configs/d12_testbed.json")},
      {"seed", 7},
      {"cycles", 8},
      {"warmup_cycles", 2},
      {"variation", {{"soc_rms_deg", 0.0}, {"fuel_rms_relative", 0.0}}},
      {"instruments",
       {{"s6", {{"clock_hz", 1e8}, {"body", "flywheel"}, {"spacing_error_rms_deg", 0.0}}},
        {"rotec",
         {{"clock_hz", 1e9},
          {"body", "rotec_disc"},
          {"scaler", "extrapolate"},
          {"pulses_per_rev", 1800},
          {"teeth", 720},
          {"spacing_error_rms_deg", 0.0}}},
        {"pressure", {{"cylinder", 5}, {"drift_V_per_s", 0.0}, {"noise_V", 0.0}, {"bits", 24}}}}},
      {"points",
       {{{"name", "b"}, {"speed_rpm", 1500}, {"load_fraction", 0.5}},
        {{"name", "p3"}, {"speed_rpm", 1500}, {"load_fraction", 0.5}, {"fuel_offset_mg", {{"3", 50}}}}}}};
  const std::string camp = (dir_ / "camp").string();
  const auto rs = RunFlywheel("synth " + Q(Write(synth, "synth.json")) + " --quiet --out " + Q(camp));
  ASSERT_EQ(rs.code, 0) << rs.err;
  const json truth = json::parse(ReadText(camp + "/truth/p3.json"));
  const auto fuel = truth.at("fuel_mg").get<std::vector<double>>();
  ASSERT_NEAR(fuel[2] - fuel[3], 50.0, 1e-9);
  json cfg = Base({"b", "p3"});
  cfg["data"]["campaign"] = camp + "/campaign.json";
  const auto r = RunFlywheel("cylinders " + Q(Write(cfg)) + " --json --quiet");
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  const json& b = PointOf(j, "b");
  ASSERT_TRUE(b.at("ok").get<bool>());
  EXPECT_FALSE(b.at("decision").at("imbalanced").get<bool>()) << b.at("decision").dump(1);
  const json& p = PointOf(j, "p3");
  ASSERT_TRUE(p.at("ok").get<bool>());
  const json& d = p.at("decision");
  ASSERT_EQ(d.at("named").size(), 1u) << d.dump(1);
  EXPECT_EQ(d.at("named")[0].at("cylinder").get<int>(), 3);
  const auto f = d.at("named")[0].at("fuel_mg_ci95").get<std::vector<double>>();
  EXPECT_LE(f[0], fuel[2] - fuel[3]);
  EXPECT_GE(f[1], fuel[2] - fuel[3]);
  // The partner's work against the four balanced cylinders: 0 in the truth; within the
  // balanced engine's own spread (spread_pct, 1 %) here, where nothing else scatters.
  const auto [w4, sd4] = WorkVs(p, 3, {0, 1, 4, 5});
  EXPECT_LT(std::abs(w4), 0.01) << "cylinder 4: " << w4 << " sd " << sd4;
  // So are the others against each other: cylinder 1 (the other pair) against 2, 5, 6.
  EXPECT_LT(std::abs(WorkVs(p, 0, {1, 4, 5}).first), 0.01);
}

// The split engine (each cylinder twice on its throw with half the crank-slider masses,
// the pressure split into two parts that sum to the trace) is the original model: at zero
// gains its simulated speeds equal the unsplit engine's to the periodic tolerance.
TEST_F(CylindersTest, SplitEngineAtNullIsTheOriginalModel) {
  const flywheel::CylindersSpec spec = flywheel::LoadCylindersSpec(Write(Base({"1500rpm_50pct"})));
  ASSERT_EQ(spec.cylinders, 6);
  ASSERT_EQ(spec.fit.engine.model.cylinders.size(), 12u);
  // The original: the same point through the plain fit machinery.
  json fj = {{"format", "flywheel-fit/1"},
             {"name", "o"},
             {"engine", Src("configs/d12_testbed.json")},
             {"data", {{"campaign", Src("datasets/d12_testbed/campaign.json")}, {"points", {"1500rpm_50pct"}}}},
             {"parameters", {{{"name", "pressure.scale"}}}},
             {"pressure_uncertainty", "off"}};
  const flywheel::FitSpec orig = flywheel::ParseFitSpec(fj, Write(fj, "fit.json"));
  flywheel::FitSpec split = spec.fit;
  const flywheel::PressureSet whole = split.points[0].op.pressure;
  flywheel::SplitPointPressure(&split, 6, whole, nullptr);
  {
    flywheel::FitProblem po(orig), ps(split);
    const auto eo = po.Evaluate(po.InitialX(), false), es = ps.Evaluate(ps.InitialX(), false);
    ASSERT_TRUE(eo.ok && es.ok) << eo.error << es.error;
    const Eigen::VectorXd so = eo.block[0]->simulated(), ss = es.block[0]->simulated();
    ASSERT_EQ(so.size(), ss.size());
    // 1e-4 rpm: the fit's periodic tolerance (pss_tol_rpm 1e-4).
    EXPECT_LT((so - ss).cwiseAbs().maxCoeff() * 30.0 / M_PI, 1e-3);
  }
  // At a gain: g = 0.3 on cylinder 3's deviation is the original engine with cylinder 3 on
  // the trace p_ref + 0.3 D (D = p_ref less the split's motored part), nothing else. (While the
  // combustion part carried the crankcase pressure, the gain added 0.3 bar to cylinder 3
  // over the whole cycle: 0.64 rpm here.)
  const double g = 0.3;
  const flywheel::PressureSet& sp = split.points[0].op.pressure;
  ASSERT_EQ(sp.traces.size(), 2u);
  const flywheel::PeriodicHermite &pr = whole.traces.at(0), &pm = sp.traces[0];
  std::vector<double> xs, ys;
  for (int i = 0; i < 1440; ++i) {
    xs.push_back(pr.period() * i / 1440);
    ys.push_back(pr(xs.back()) + g * (pr(xs.back()) - pm(xs.back())));
  }
  flywheel::FitSpec orig_g = orig;
  flywheel::PressureSet& og = orig_g.points[0].op.pressure;
  og.traces = {pr, flywheel::PeriodicHermite(xs, ys, pr.period())};
  og.trace_of_cylinder = {0, 0, 1, 0, 0, 0};
  og.previous_trace_of_cylinder.clear();
  ASSERT_EQ(split.params[2].index, split.engine.model.registry.Index("cylinder.9.pressure_gain"));
  split.params[2].initial = g;
  flywheel::FitProblem po(orig_g), ps(split);
  const auto eo = po.Evaluate(po.InitialX(), false), es = ps.Evaluate(ps.InitialX(), false);
  ASSERT_TRUE(eo.ok && es.ok) << eo.error << es.error;
  const Eigen::VectorXd so = eo.block[0]->simulated(), ss = es.block[0]->simulated();
  EXPECT_LT((so - ss).cwiseAbs().maxCoeff() * 30.0 / M_PI, 1e-3);
}

// A fit's fit.json as the calibrated engine: its shared estimates are applied to its config's
// engine (per-point values are not), the source says so, and the pressure is mapped to the
// throw's angle at the calibrated values, not the config's.
TEST_F(CylindersTest, AFitJsonIsTheCalibratedEngine) {
  const std::string out = (dir_ / "fit").string();
  const auto r = RunFlywheel("fit " + Q(Src("configs/fits/d12_testbed_simple.json")) + " --quiet --out " + Q(out));
  ASSERT_EQ(r.code, 0) << r.err;
  const json fj = json::parse(ReadText(out + "/fit.json"));
  json j = Base({"1500rpm_50pct", "1500rpm_50pct_p3m1"});
  j.erase("engine");
  j["fit"] = out + "/fit.json";
  const flywheel::CylindersSpec S = flywheel::LoadCylindersSpec(Write(j));
  EXPECT_NE(S.engine_source.find("fit.json"), std::string::npos) << S.engine_source;
  EXPECT_NE(S.engine_source.find("d12_simple.json"), std::string::npos) << S.engine_source;
  const flywheel::EngineConfig plain = flywheel::LoadEngineConfig(Src("configs/d12_simple.json"));
  int applied = 0;
  for (const json& e : fj.at("estimates")) {
    if (!e.value("point", std::string()).empty()) continue;
    const std::string name = e.at("name");
    const int idx = S.fit.engine.model.registry.Find(name);
    ASSERT_GE(idx, 0) << name;
    EXPECT_DOUBLE_EQ(S.fit.engine.params[idx], e.at("value").get<double>()) << name;
    if (name.rfind("pressure.", 0) != 0) {
      // A calibrated value, not the config's.
      EXPECT_NE(S.fit.engine.params[idx], plain.params[plain.model.registry.Find(name)]) << name;
      ++applied;
    }
  }
  EXPECT_GE(applied, 5);
  EXPECT_GE(S.calibrated.size(), static_cast<size_t>(applied));
  ASSERT_EQ(S.fit.pressure_mapping.size(), 2u);
  for (const auto& pm : S.fit.pressure_mapping) EXPECT_TRUE(pm.mapped) << pm.point << ": " << pm.note;
}

// Bad configs: exit 2, the message names the file and the key, nothing is written.
TEST_F(CylindersTest, BadConfigsExitTwoNamingFileAndKey) {
  struct Case {
    std::string what, key;
    std::function<void(json&)> edit;
  };
  const std::vector<Case> cases = {
      {"format", "format", [](json& j) { j["format"] = "flywheel-fit/1"; }},
      {"unknown key", "colour", [](json& j) { j["colour"] = 1; }},
      {"engine and fit", "engine", [](json& j) { j["fit"] = "x.json"; }},
      {"neither engine nor fit", "engine", [](json& j) { j.erase("engine"); }},
      {"alpha", "alpha", [](json& j) { j["alpha"] = 0.7; }},
      {"estimate", "estimate", [](json& j) { j["estimate"] = {"pressure_offset"}; }},
      {"gauge", "gauge", [](json& j) { j["gauge"] = "first"; }},
      {"shape", "shape", [](json& j) { j["shape"] = "square"; }},
      {"spread", "spread_pct", [](json& j) { j["spread_pct"] = -1; }},
      {"misfire fraction", "misfire_work_fraction", [](json& j) { j["misfire_work_fraction"] = 1.5; }},
      {"fast path order", "max_order",
       [](json& j) {
         j["fast_path"] = {{"max_order", 6.3}};
       }},
      {"holdout", "holdout", [](json& j) { j["data"]["holdout"] = {"1500rpm_50pct"}; }},
      {"unknown point", "points", [](json& j) { j["data"]["points"] = {"1500rpm_50pct_p7"}; }},
      {"reference file", "reference",
       [](json& j) {
         j["reference"] = {{"point", "/nonexistent/p.json"}};
       }},
      {"reference word", "reference", [](json& j) { j["reference"] = "balanced"; }},
      {"threads", "threads", [](json& j) { j["options"]["threads"] = 0; }},
  };
  for (const Case& c : cases) {
    json j = Base({"1500rpm_50pct"});
    c.edit(j);
    const std::string cfg = Write(j);
    const std::string out = (dir_ / "out").string();
    const auto r = RunFlywheel("cylinders " + Q(cfg) + " --quiet --out " + Q(out));
    EXPECT_EQ(r.code, 2) << c.what << ": " << r.err;
    EXPECT_NE(r.err.find(c.key), std::string::npos) << c.what << ": " << r.err;
    if (c.key != "reference") EXPECT_NE(r.err.find("cyl.json"), std::string::npos) << c.what << ": " << r.err;
    EXPECT_FALSE(fs::exists(out)) << c.what;
  }
  // A fit.json that is not one.
  json j = Base({"1500rpm_50pct"});
  j.erase("engine");
  j["fit"] = Write(json{{"format", "flywheel-check/1"}}, "fit.json");
  const auto r = RunFlywheel("cylinders " + Q(Write(j)) + " --quiet");
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_NE(r.err.find("fit.json"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("flywheel-fit-result/1"), std::string::npos) << r.err;
  // No configuration, two configurations.
  EXPECT_EQ(RunFlywheel("cylinders").code, 2);
  EXPECT_EQ(RunFlywheel("cylinders a.json b.json").code, 2);
}

}  // namespace
