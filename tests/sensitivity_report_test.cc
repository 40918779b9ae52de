// flywheel sensitivity (estimator/sensitivity_report.h, cli/cmd_sensitivity.cc): the
// order-coefficient derivatives against central differences of the periodic solve,
// the exact invariances and dependencies physics gives the simple model (friction
// balance absorbs a common scaling of the absolute dampings; the global pressure
// offset is the sum of the cylinders'; the bore only scales the gas torque; m_B r²
// only adds to the throws' inertias), the identifiability analysis on a known matrix,
// the perturbation study's linearisation, and the command line.
#include "estimator/sensitivity_report.h"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/orders.h"

namespace flywheel {
namespace {

namespace fs = std::filesystem;
constexpr double kRpm = 30.0 / M_PI;

const EngineConfig& Simple() {
  static const EngineConfig cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
  return cfg;
}
const OperatingPoint& DefaultOp() {
  static const OperatingPoint op =
      LoadOperatingPoint(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/operating_points/d12_1500rpm_1700Nm.json", 6);
  return op;
}

// As tests/sensitivity_test.cc: the periodic solve tight enough for central differences.
SolverOptions Tight() {
  SolverOptions o;
  o.rtol = 1e-10;
  o.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  o.atol_angle = 1e-12;
  o.atol_speed = 1e-10;
  o.atol_time = 1e-14;
  o.pss_tol_speed = 1e-6;
  o.pss_tol_angle = 1e-9;
  return o;
}

int Col(const std::vector<SensitivityCoordinate>& c, const std::string& name) {
  for (size_t j = 0; j < c.size(); ++j)
    if (c[j].name == name) return static_cast<int>(j);
  ADD_FAILURE() << "no coordinate " << name;
  return 0;
}

// The whole derivative of one coordinate: the encoder speed on the grid and the order parts.
Eigen::VectorXd Column(const PointSensitivity& p, int j) {
  Eigen::VectorXd v(p.d_speed_rpm.rows() + 2 * p.d_cos_rpm.rows());
  v << p.d_speed_rpm.col(j), p.d_cos_rpm.col(j), p.d_sin_rpm.col(j);
  return v;
}

TEST(SensitivityReport, OrderDerivativesMatchCentralDifferences) {
  const EngineConfig& cfg = Simple();
  const EngineModel& m = cfg.model;
  const OperatingPoint& op = DefaultOp();
  const SolverOptions opt = Tight();
  const auto coords = SensitivityCoordinates(
      cfg,
      MatchParameters(m.registry, {"element.shaft_5_6.stiffness", "pressure.shift", "mass.throw3.absolute_damping"}));
  ASSERT_EQ(coords.size(), 3u);
  EXPECT_TRUE(coords[0].log);
  EXPECT_DOUBLE_EQ(coords[0].step, cfg.params[coords[0].index]);
  EXPECT_FALSE(coords[1].log);
  EXPECT_DOUBLE_EQ(coords[1].step, m.registry.info(coords[1].index).scale);
  SensitivityOptions so;  // 1 deg grid, orders 0.5..12
  const PointSensitivity P = ComputePointSensitivity(cfg, op, opt, coords, so);
  ASSERT_TRUE(P.status.ok) << P.status.message;
  ASSERT_EQ(P.orders.size(), 24u);

  // The nominal coefficients are model/orders.h's: c_n = a_n − i b_n.
  const std::vector<double> w(P.speed_rpm.data(), P.speed_rpm.data() + P.speed_rpm.size());
  const OrderSpectrum spec = ComputeOrders(w, 1, so.max_order);
  ASSERT_EQ(spec.orders.size(), P.orders.size());
  for (size_t k = 0; k < P.orders.size(); ++k) {
    EXPECT_NEAR(P.cos_rpm[k], spec.orders[k].coefficient.real(), 1e-9);
    EXPECT_NEAR(P.sin_rpm[k], -spec.orders[k].coefficient.imag(), 1e-9);
  }

  const std::vector<double> grid = EncoderGrid(so.angle_step);
  const int iw = m.omega_index(m.encoder_mass);
  const double h = 1e-2;
  for (size_t j = 0; j < coords.size(); ++j) {
    auto solve = [&](double sgn, Eigen::MatrixXd* a, Eigen::MatrixXd* b, double* u) {
      std::vector<double> p = cfg.params;
      const int i = coords[j].index;
      p[i] = coords[j].log ? p[i] * std::exp(sgn * h) : p[i] + sgn * h * coords[j].step;
      const PeriodicResult r = SolvePeriodic(m, p, op, opt, nullptr, &grid);
      ASSERT_TRUE(r.status.ok) << r.status.message;
      OrderCoefficients(r.extra_states.col(iw) * kRpm, P.orders, a, b);
      *u = r.friction_scale;
    };
    Eigen::MatrixXd ap, bp, am, bm;
    double up = 0, um = 0;
    solve(+1, &ap, &bp, &up);
    solve(-1, &am, &bm, &um);
    const Eigen::VectorXd fa = (ap - am).col(0) / (2 * h), fb = (bp - bm).col(0) / (2 * h);
    const double scale = std::sqrt(fa.squaredNorm() + fb.squaredNorm());
    const double err = std::sqrt((fa - P.d_cos_rpm.col(j)).squaredNorm() + (fb - P.d_sin_rpm.col(j)).squaredNorm());
    std::printf("%-30s |d c_n/dx| fd %.4e rpm, error %.2e rpm; d friction fd %.4e, exact %.4e\n",
                coords[j].name.c_str(), scale, err, (up - um) / (2 * h), P.d_balance[j]);
    EXPECT_GT(scale, 1e-3) << coords[j].name;
    // O(h²) truncation, relative, plus the central differences' noise: the periodic
    // solve stops within 1e-6 rad/s (1e-5 rpm), which over 2h is up to ~5e-4 rpm; seen
    // 2e-5 rpm. The throw's absolute damping (a redistribution of the friction, 2e-3 rpm)
    // is held to 5 % by this, the others to 2e-3.
    EXPECT_LT(err, 2e-3 * scale + 1e-4) << coords[j].name;
    EXPECT_NEAR(P.d_balance[j], (up - um) / (2 * h), 2e-3 * std::abs(P.d_balance[j]) + 3e-6) << coords[j].name;
    EXPECT_NEAR(P.norm_rpm[j], std::sqrt(P.d_cos_rpm.col(j).squaredNorm() + P.d_sin_rpm.col(j).squaredNorm()), 1e-12);
    // Friction balance holds the time-mean speed.
    EXPECT_LT(std::abs(P.d_mean_rpm[j]), 1e-6) << coords[j].name;
  }
}

// Exact statements of the simple model under friction balance, on one sensitivity solve.
TEST(SensitivityReport, FrictionBalanceAndExactDependencies) {
  const EngineConfig& cfg = Simple();
  const EngineModel& m = cfg.model;
  const OperatingPoint& op = DefaultOp();
  const auto coords = SensitivityCoordinates(
      cfg, MatchParameters(m.registry,
                           {"mass.throw*.absolute_damping", "pressure.offset", "cylinder.*.pressure_offset",
                            "geometry.bore", "pressure.scale", "geometry.rotating_mass", "mass.throw*.inertia"}));
  ASSERT_EQ(coords.size(), 22u);
  const PointSensitivity P = ComputePointSensitivity(cfg, op, SolverOptions(), coords, SensitivityOptions());
  ASSERT_TRUE(P.status.ok) << P.status.message;
  for (size_t j = 0; j < coords.size(); ++j) EXPECT_GT(P.norm_rpm[j], 0.0) << coords[j].name;

  // 1. Scaling every absolute damping by 1 + ε is the friction scale's job: the orbit does
  //    not move and the friction scale falls by u·ε. The throws' coordinates are c/scale
  //    with scale = c = 0.3, so the common scaling is the plain sum of their columns.
  Eigen::VectorXd sum = Eigen::VectorXd::Zero(Column(P, 0).size());
  double dsum = 0.0, biggest = 0.0;
  for (int t = 1; t <= 6; ++t) {
    const int j = Col(coords, "mass.throw" + std::to_string(t) + ".absolute_damping");
    const double w = coords[j].value / coords[j].step;
    EXPECT_DOUBLE_EQ(w, 1.0);
    sum += w * Column(P, j);
    dsum += w * P.d_balance[j];
    biggest = std::max(biggest, Column(P, j).norm());
  }
  EXPECT_GT(biggest, 1e-4);
  EXPECT_LT(sum.norm(), 1e-8 * biggest) << "common absolute-damping scaling must be invisible";
  EXPECT_NEAR(dsum, -P.friction_scale, 1e-8 * P.friction_scale);

  // 2. p_g = s(1 + g_c)p_ref + o + o_c − p_cc: the global offset is the sum of the cylinders'
  //    (same scale, 1e5 Pa).
  const Eigen::VectorXd off = Column(P, Col(coords, "pressure.offset"));
  Eigen::VectorXd cyl = Eigen::VectorXd::Zero(off.size());
  for (int c = 1; c <= 6; ++c) cyl += Column(P, Col(coords, "cylinder." + std::to_string(c) + ".pressure_offset"));
  EXPECT_LT((off - cyl).norm(), 1e-8 * off.norm());

  // 3. The bore enters only through A_p = πB²/4 in A_p s'(φ) p_g, so per ln B it is twice
  //    per ln s plus twice (o − p_cc) in offset units.
  const int jo = Col(coords, "pressure.offset");
  const double o = cfg.params[coords[jo].index], pcc = op.pressure.crankcase_pressure;
  ASSERT_GT(pcc, 0.0);
  const Eigen::VectorXd bore = Column(P, Col(coords, "geometry.bore"));
  const Eigen::VectorXd pred = 2.0 * Column(P, Col(coords, "pressure.scale")) + 2.0 * (o - pcc) / coords[jo].step * off;
  EXPECT_LT((bore - pred).norm(), 1e-8 * bore.norm());

  // 4. The rotating mass m_B at crank-pin radius only adds m_B r² to each throw's inertia.
  const int jr = Col(coords, "geometry.rotating_mass");
  const double r = 0.5 * cfg.params[m.geometry.stroke];
  const Eigen::VectorXd rot = Column(P, jr);
  Eigen::VectorXd inert = Eigen::VectorXd::Zero(rot.size());
  for (int t = 1; t <= 6; ++t) {
    const int j = Col(coords, "mass.throw" + std::to_string(t) + ".inertia");
    inert += (coords[jr].step * r * r / coords[j].value) * Column(P, j);
  }
  EXPECT_LT((rot - inert).norm(), 1e-8 * rot.norm());

  // The identifiability analysis finds exactly these four and no other.
  const IdentifiabilitySummary I = AnalyseIdentifiability({P});
  EXPECT_EQ(I.rows, 48);
  EXPECT_EQ(I.columns, 22);
  EXPECT_TRUE(I.zero_columns.empty());
  EXPECT_EQ(I.structurally_null, 0);
  EXPECT_EQ(I.numerically_null, 4);
  ASSERT_GE(I.weakest.size(), 5u);
  EXPECT_LE(I.weakest[3].sigma, 1e-7 * I.singular_values[0]);
  EXPECT_GT(I.weakest[4].sigma, 1e-7 * I.singular_values[0]);
}

// The analysis on a matrix whose answers are known: a zero column, a parallel pair.
TEST(SensitivityReport, RankingAndIdentifiabilityOfAKnownMatrix) {
  PointSensitivity p;
  p.orders = {0.5, 1.0, 1.5};
  p.d_cos_rpm.resize(3, 4);
  p.d_sin_rpm.resize(3, 4);
  p.d_cos_rpm << 1.0, 2.0, 0.0, 0.0, 0.5, 1.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.1;
  p.d_sin_rpm << 0.2, 0.4, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 0.0;
  RankSensitivities(&p);
  EXPECT_EQ(p.ranking, (std::vector<int>{3, 1, 0, 2}));  // the zero column last
  EXPECT_EQ(p.norm_rpm[2], 0.0);
  EXPECT_EQ(p.dominant[2], -1);
  EXPECT_EQ(p.dominant[3], 1);  // order 1: 3² of 3² + 1 + 0.1²
  EXPECT_NEAR(p.dominant_share[3], 9.0 / 10.01, 1e-12);
  const IdentifiabilitySummary I = AnalyseIdentifiability({p});
  EXPECT_EQ(I.rows, 6);
  EXPECT_EQ(I.zero_columns, std::vector<int>{2});
  EXPECT_EQ(I.columns_used, (std::vector<int>{0, 1, 3}));
  EXPECT_EQ(I.numerically_null, 1);
  ASSERT_FALSE(I.weakest.empty());
  // Column 1 = 2 × column 0: the null vector ∝ (2, −1), largest weight +1.
  ASSERT_EQ(I.weakest[0].weights.size(), 2u);
  EXPECT_EQ(I.weakest[0].weights[0].first, 0);
  EXPECT_NEAR(I.weakest[0].weights[0].second, 1.0, 1e-12);
  EXPECT_EQ(I.weakest[0].weights[1].first, 1);
  EXPECT_NEAR(I.weakest[0].weights[1].second, -0.5, 1e-12);
  ASSERT_EQ(I.similar.size(), 1u);
  EXPECT_EQ(I.similar[0].a, 0);
  EXPECT_EQ(I.similar[0].b, 1);
  EXPECT_NEAR(I.similar[0].cosine, 1.0, 1e-12);
}

TEST(SensitivityReport, PerturbationStudyLinearisation) {
  const EngineConfig& cfg = Simple();
  const EngineModel& m = cfg.model;
  std::vector<PerturbationCase> cases = ThesisPerturbations(m);
  ASSERT_EQ(cases.size(), 7u);
  // A tenth of the shift as well: the linearisation error should shrink with the step.
  PerturbationCase small = cases[2];
  ASSERT_EQ(small.name, "pressure_shift_+1deg");
  small.name = "pressure_shift_+0.1deg";
  small.changes[0].amount *= 0.1;
  cases.push_back(small);
  const PerturbationStudy S = RunPerturbationStudy(cfg, DefaultOp(), SolverOptions(), cases, 6.0);
  ASSERT_TRUE(S.status.ok) << S.status.message;
  ASSERT_EQ(S.orders.size(), 12u);
  ASSERT_EQ(S.outcomes.size(), cases.size());
  std::printf("%-24s %10s %10s %10s\n", "case", "rel_err", "change_rms", "friction");
  for (const auto& O : S.outcomes) {
    ASSERT_TRUE(O.status.ok) << O.pert.name << ": " << O.status.message;
    std::printf("%-24s %10.4f %10.4f %10.5f\n", O.pert.name.c_str(), O.relative_error, O.change_rms_rpm,
                O.nonlinear.balance_value);
    EXPECT_GT(O.change_rms_rpm, 0.0) << O.pert.name;
  }
  auto find = [&](const std::string& n) -> const PerturbationOutcome& {
    for (const auto& O : S.outcomes)
      if (O.pert.name == n) return O;
    ADD_FAILURE() << n;
    return S.outcomes[0];
  };
  const auto& off = find("pressure_offset_-5bar");
  const auto& scl = find("pressure_scale_+10%");
  const auto& sh = find("pressure_shift_+1deg");
  const auto& sh01 = find("pressure_shift_+0.1deg");
  const auto& kp = find("stiffness_+20%");
  const auto& km = find("stiffness_-20%");
  // The coordinates' steps.
  ASSERT_EQ(off.dx.size(), 1u);
  EXPECT_NEAR(off.dx[0].second, -5.0, 1e-12);  // −5 bar over the 1e5 Pa scale
  EXPECT_NEAR(scl.dx[0].second, std::log(1.1), 1e-12);
  EXPECT_EQ(kp.dx.size(), m.elements.size());
  for (auto [i, dx] : kp.dx) EXPECT_NEAR(dx, std::log(1.2), 1e-12) << m.registry.info(i).name;
  for (auto [i, dx] : km.dx) EXPECT_NEAR(dx, std::log(0.8), 1e-12) << m.registry.info(i).name;
  // Small pressure perturbations are linear to within a few per cent.
  EXPECT_LT(sh.relative_error, 0.10);
  EXPECT_LT(off.relative_error, 0.10);
  EXPECT_LT(scl.relative_error, 0.10);
  // The linearisation error falls with the step (first order: about tenfold).
  EXPECT_LT(sh01.relative_error, 0.3 * sh.relative_error);
  // ±20 % on every stiffness moves the first crankshaft mode (order 7.5 here) a lot: the
  // linear prediction is much worse than for the 1° shift.
  EXPECT_GT(kp.relative_error, 3.0 * sh.relative_error);
  EXPECT_GT(km.relative_error, 3.0 * sh.relative_error);
  // More gas work at the same load: the energy balance needs more friction.
  EXPECT_GT(scl.nonlinear.balance_value, S.nominal.balance_value);
  EXPECT_GT(scl.linear.balance_value, S.nominal.balance_value);
}

// ---- the command line ------------------------------------------------------------------
std::string Q(const std::string& s) {
  return "'" + s + "'";
}
struct CliRun {
  int code = -1;
  std::string out, err;
};
CliRun Flywheel(const std::string& args) {
  static int counter = 0;
  const std::string errfile = (fs::temp_directory_path() /
                               ("flywheel_sens_stderr_" + std::to_string(::getpid()) + "_" + std::to_string(counter++)))
                                  .string();
  const std::string cmd = "cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + Q(FLYWHEEL_CLI) + " " + args + " 2>" + Q(errfile);
  CliRun r;
  FILE* p = popen(cmd.c_str(), "r");
  if (!p) return r;
  char buf[8192];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) r.out.append(buf, n);
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  std::ifstream e(errfile);
  std::stringstream ss;
  ss << e.rdbuf();
  r.err = ss.str();
  std::error_code ec;
  fs::remove(errfile, ec);
  return r;
}

fs::path TempDir(const std::string& tag) {
  const fs::path d = fs::temp_directory_path() / ("flywheel_sens_" + tag + "_" + std::to_string(::getpid()));
  fs::remove_all(d);
  return d;
}

TEST(SensitivityCli, DefaultPointJsonAndFiles) {
  const fs::path out = TempDir("out");
  const CliRun r = Flywheel("sensitivity configs/d12_simple.json --json --out " + Q(out.string()));
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["points"].size(), 1u);
  const auto& pt = j["points"][0];
  EXPECT_EQ(pt["point"], "d12_1500rpm_1700Nm");
  EXPECT_TRUE(pt["ok"].get<bool>());
  const size_t np = Simple().model.registry.size();
  ASSERT_EQ(pt["sensitivities"].size(), np);
  EXPECT_EQ(j["parameters"].size(), np);
  double prev = HUGE_VAL;
  for (const auto& s : pt["sensitivities"]) {
    const double v = s["norm_rpm"];
    EXPECT_LE(v, prev);
    prev = v;
    EXPECT_EQ(s["d_cos_rpm"].size(), 24u);
    EXPECT_LT(std::abs(s["d_mean_speed_rpm"].get<double>()), 1e-6);
  }
  // Every registry parameter of the simple model is seen by the speed at this point.
  EXPECT_TRUE(j["identifiability"]["no_effect"].empty());
  EXPECT_FALSE(j.contains("perturbation_study"));
  // The files, and the same JSON in them.
  std::ifstream fj(out / "sensitivity.json"), fc(out / "sensitivity_orders.csv");
  ASSERT_TRUE(fj.good() && fc.good());
  EXPECT_EQ(nlohmann::json::parse(fj), j);
  std::string line;
  std::getline(fc, line);
  EXPECT_EQ(line, "point,parameter,order,d_cos_rpm,d_sin_rpm");
  size_t rows = 0;
  while (std::getline(fc, line)) ++rows;
  EXPECT_EQ(rows, np * 24);
  fs::remove_all(out);
}

TEST(SensitivityCli, CampaignPointStudyAndBadInput) {
  // One campaign point, a wildcard subset, the study at the campaign's 1900 rpm point.
  const CliRun r = Flywheel(
      "sensitivity configs/d12_simple.json --campaign datasets/d12_testbed/campaign.json --points 1900rpm_100pct "
      "--params 'pressure.*,element.*.stiffness' --max-order 6 --perturbation-study --json");
  ASSERT_EQ(r.code, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["points"].size(), 1u);
  EXPECT_EQ(j["points"][0]["point"], "1900rpm_100pct");
  EXPECT_NEAR(j["points"][0]["mean_speed_rpm"].get<double>(), 1900.0, 1e-3);
  EXPECT_EQ(j["parameters"].size(), 3u + Simple().model.elements.size());
  EXPECT_EQ(j["points"][0]["orders"].size(), 12u);
  EXPECT_EQ(j["perturbation_study"]["point"], "1900rpm_100pct");
  EXPECT_EQ(j["perturbation_study"]["cases"].size(), 7u);

  // Bad input: exit 2 with the offending name, nothing written.
  const fs::path out = TempDir("bad");
  CliRun b = Flywheel("sensitivity configs/d12_simple.json --params mass.nosuch.inertia --out " + Q(out.string()));
  EXPECT_EQ(b.code, 2);
  EXPECT_NE(b.err.find("mass.nosuch.inertia"), std::string::npos) << b.err;
  EXPECT_FALSE(fs::exists(out));
  b = Flywheel("sensitivity configs/d12_simple.json --points 1900rpm_100pct");
  EXPECT_EQ(b.code, 2) << b.err;
  b = Flywheel("sensitivity configs/d12_simple.json --campaign datasets/d12_testbed/campaign.json --points 1901rpm");
  EXPECT_EQ(b.code, 2);
  EXPECT_NE(b.err.find("1901rpm"), std::string::npos) << b.err;
  b = Flywheel("sensitivity configs/d12_simple.json --max-order 0");
  EXPECT_EQ(b.code, 2) << b.err;
  b = Flywheel("sensitivity configs/d12_simple.json --op configs/nosuch_op.json");
  EXPECT_EQ(b.code, 2) << b.err;
  EXPECT_NE(b.err.find("nosuch_op.json"), std::string::npos) << b.err;

  // A numerical failure (a step budget CVODES cannot keep): exit 3 with its message, nothing written.
  fs::create_directories(out);
  const fs::path solver = out / "solver.json";
  std::ofstream(solver) << "{\"max_steps\": 10}\n";
  b = Flywheel("sensitivity configs/d12_simple.json --solver " + Q(solver.string()) + " --out " +
               Q((out / "o").string()));
  EXPECT_EQ(b.code, 3) << b.err;
  EXPECT_NE(b.err.find("CVODES"), std::string::npos) << b.err;
  EXPECT_FALSE(fs::exists(out / "o"));
  fs::remove_all(out);
}

}  // namespace
}  // namespace flywheel
