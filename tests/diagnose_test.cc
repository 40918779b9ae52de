// The gap diagnosis (estimator/diagnose.h): its statistics against known truth.
//   - χ² tail, Holm and KS building blocks against closed forms;
//   - the score statistic agrees with the refit's likelihood ratio for a small effect;
//   - under the null (the fitted model is the truth, AR(1) noise as stated) the score
//     p-values are uniform (KS) and 5 % ± 2.5 % of the gap map's cells are significant at 5 %;
//   - an effect synthesised alone is ranked first by its class; a wrong fixed stiffness is
//     classified as a parameter error;
//   - bad diagnosis configs are input errors (exit 2).
#include "estimator/diagnose.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "estimator/fit_config.h"
#include "estimator/stats.h"
#include "io/dataset.h"

namespace flywheel {
namespace {

const std::string kRoot = FLYWHEEL_SOURCE_DIR;
const std::string kCli = FLYWHEEL_CLI;

TEST(Stats, ChiSquareTailMatchesClosedForms) {
  // k = 2: e^{-x/2}; k = 1: erfc(√(x/2)); k = 4: e^{-x/2}(1 + x/2).
  for (double x : {0.01, 0.5, 2.0, 7.3, 30.0, 120.0}) {
    EXPECT_NEAR(ChiSquareSf(x, 2), std::exp(-x / 2), 1e-13 + 1e-10 * std::exp(-x / 2)) << x;
    EXPECT_NEAR(ChiSquareSf(x, 1), std::erfc(std::sqrt(x / 2)), 1e-13 + 1e-10 * std::erfc(std::sqrt(x / 2))) << x;
    const double q4 = std::exp(-x / 2) * (1 + x / 2);
    EXPECT_NEAR(ChiSquareSf(x, 4), q4, 1e-13 + 1e-10 * q4) << x;
  }
  // Published quantiles: χ²_{0.95}(1) = 3.841, χ²_{0.999}(10) = 29.588.
  EXPECT_NEAR(ChiSquareQuantile(0.95, 1), 3.8415, 1e-4);
  EXPECT_NEAR(ChiSquareQuantile(0.999, 10), 29.588, 1e-3);
}

// The log tail where the tail itself underflows: closed forms in log space, k = 2:
// −x/2; k = 4: −x/2 + ln(1 + x/2); and where it does not underflow, ln of ChiSquareSf.
TEST(Stats, ChiSquareLogTailMatchesClosedFormsBeyondUnderflow) {
  for (double x : {0.5, 7.3, 120.0, 1500.0, 2e6, 9.6e6}) {
    EXPECT_NEAR(ChiSquareLogSf(x, 2), -x / 2, 1e-12 * x) << x;
    EXPECT_NEAR(ChiSquareLogSf(x, 4), -x / 2 + std::log1p(x / 2), 1e-12 * x) << x;
    // k = 1: ln erfc(√(x/2)) ~ −x/2 − ln(√(πx/2)) + ln(1 − 1/x + ...)
    if (x > 1000) EXPECT_NEAR(ChiSquareLogSf(x, 1), -x / 2 - 0.5 * std::log(M_PI * x / 2) - 1.0 / x, 1e-9 * x) << x;
  }
  for (double x : {0.01, 3.0, 40.0, 300.0})
    for (double k : {1.0, 3.0, 6.0})
      EXPECT_NEAR(ChiSquareLogSf(x, k), std::log(ChiSquareSf(x, k)), 1e-9) << x << " " << k;
  // The ranking it serves: 5e6 on 6 dof is far more significant than 2e6 on 1 dof.
  EXPECT_EQ(ChiSquareSf(5e6, 6), 0.0);
  EXPECT_LT(ChiSquareLogSf(5e6, 6), ChiSquareLogSf(2e6, 1) - 1e6);
}

// The held-out rule's noise scale, by hand: one held-out block of four samples, lag-1
// correlation ρ = −0.4 in the spec; residuals before r = (1, −2, 0.5, 3) rpm and after
// r − d with d = (0.2, 0.2, −0.4, 0.1) rpm, σ = 0.5 rpm. Whitened δ: δ₀ = d₀/σ,
// δ_k = (d_k/σ − ρ d_{k−1}/σ)/√(1 − ρ²); sd = 2|δ|. Δχ² comes from the blocks' own χ².
TEST(Diagnose, HeldOutChangeIsJudgedAgainstItsNoise) {
  FitSpec spec;
  FitPoint fp;
  fp.name = "p";
  SpeedSamples sg;
  sg.instrument = "rotec";
  sg.lag1 = -0.4;
  fp.signals.push_back(sg);
  spec.points.push_back(fp);
  spec.whiten = true;
  auto block = [](const std::vector<double>& r, double chi2) {
    BlockReport b;
    b.point = "p";
    b.instrument = "rotec";
    b.holdout = true;
    b.residual_rpm = r;
    b.sigma_rpm.assign(r.size(), 0.5);
    b.chi2 = chi2;
    return b;
  };
  const std::vector<double> r = {1, -2, 0.5, 3}, d = {0.2, 0.2, -0.4, 0.1};
  std::vector<double> ra(4);
  for (int k = 0; k < 4; ++k) ra[k] = r[k] - d[k];
  FitResult before, after;
  before.blocks.push_back(block(r, 100.0));
  after.blocks.push_back(block(ra, 100.5));
  const double rho = -0.4, c = 1 / std::sqrt(1 - rho * rho);
  double n2 = std::pow(d[0] / 0.5, 2);
  for (int k = 1; k < 4; ++k) n2 += std::pow(c * (-d[k] / 0.5 + rho * d[k - 1] / 0.5), 2);
  const HoldoutChange h = CompareHoldout(spec, before, after, 0.01);
  EXPECT_NEAR(h.delta, 0.5, 1e-12);
  EXPECT_NEAR(h.sd, 2 * std::sqrt(n2), 1e-12);
  EXPECT_FALSE(h.worse);  // 0.5 against 2.33 × 2|δ| ≈ 5.3
  after.blocks[0].chi2 = 100.0 + 2.4 * h.sd;
  EXPECT_TRUE(CompareHoldout(spec, before, after, 0.01).worse);  // beyond z = 2.326
  after.blocks[0].chi2 = 100.0 + 2.2 * h.sd;
  EXPECT_FALSE(CompareHoldout(spec, before, after, 0.01).worse);
}

TEST(Stats, HolmAndKolmogorovSmirnov) {
  const std::vector<double> adj = HolmAdjust({0.01, 0.04, 0.03, 0.005});
  // Sorted 0.005, 0.01, 0.03, 0.04 → 0.02, 0.03, 0.06, max(0.06, 0.04) = 0.06.
  EXPECT_NEAR(adj[3], 0.02, 1e-15);
  EXPECT_NEAR(adj[0], 0.03, 1e-15);
  EXPECT_NEAR(adj[2], 0.06, 1e-15);
  EXPECT_NEAR(adj[1], 0.06, 1e-15);
  // A perfectly even sample: D = 1/(2n); a sample bunched low is rejected.
  std::vector<double> even, low;
  for (int i = 0; i < 100; ++i) {
    even.push_back((i + 0.5) / 100);
    low.push_back(0.5 * (i + 0.5) / 100);
  }
  EXPECT_NEAR(KsUniformStatistic(even), 0.005, 1e-12);
  EXPECT_GT(KsPValue(KsUniformStatistic(even), 100), 0.99);
  EXPECT_LT(KsPValue(KsUniformStatistic(low), 100), 1e-6);
  // Kolmogorov's distribution: P(√n D > 1.358) ≈ 0.05 for large n.
  EXPECT_NEAR(KsPValue(1.358 / std::sqrt(1e6), 1000000), 0.05, 2e-3);
}

TEST(Diagnose, ScoreStatisticIsTheProjectedLeastSquaresGain) {
  // r = Z b + e with U spanning other directions: the score equals |r|² − min |r − Z̃ c|².
  std::mt19937 g(7);
  std::normal_distribution<double> n;
  const int m = 200;
  Eigen::MatrixXd X(m, 3), Z(m, 2);
  Eigen::VectorXd r(m);
  for (int i = 0; i < m; ++i) {
    for (int j = 0; j < 3; ++j) X(i, j) = n(g);
    for (int j = 0; j < 2; ++j) Z(i, j) = n(g) + 0.5 * X(i, 0);
    r[i] = n(g);
  }
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(X, Eigen::ComputeThinU);
  const Eigen::MatrixXd U = svd.matrixU();
  r -= U * (U.transpose() * r);  // a fitted residual is orthogonal to the fitted span
  int rank = 0;
  const double s = ScoreStatistic(r, U, Z, &rank);
  const Eigen::MatrixXd Zt = Z - U * (U.transpose() * Z);
  const Eigen::VectorXd c = Zt.colPivHouseholderQr().solve(r);
  EXPECT_EQ(rank, 2);
  EXPECT_NEAR(s, r.squaredNorm() - (r - Zt * c).squaredNorm(), 1e-9 * r.squaredNorm());
  // A direction inside the fitted span has nothing left to test.
  int r2 = -1;
  EXPECT_NEAR(ScoreStatistic(r, U, X.col(1), &r2), 0.0, 1e-12);
  EXPECT_EQ(r2, 0);
  // Principal cosine of a subspace with itself plus noise, and of orthogonal ones.
  EXPECT_NEAR(LargestPrincipalCosine(Eigen::MatrixXd(m, 0), Z, Z), 1.0, 1e-12);
}

// d12_simple on the sample layout, σ and ρ of a bundled test-bed point (S6, and the Rotec
// on the flywheel), speeds from `truth_overlay` added to d12_simple, plus AR(1) noise at the
// σ scaled by `noise` (1: the bundled instrument's) and ρ as stated (seed); noise = 0 gives
// noise-free data (σ stays as bundled then).
struct Case {
  FitSpec spec;
};

FitSpec CaseSpec(const std::vector<std::string>& points, const nlohmann::json& truth_overlay,
                 const std::map<std::string, double>& truth_values, unsigned seed, double noise) {
  FitSpec S;
  S.name = "diagnose_case";
  const std::string engine = kRoot + "/configs/d12_simple.json";
  S.engine = LoadEngineConfig(engine);
  S.solver.pss_tol_speed = 1e-5;
  S.solver.pss_tol_angle = 1e-8;
  S.progress = false;
  S.threads = 2;
  S.max_iterations = 30;
  for (const auto& nm : points) {
    const std::string file = kRoot + "/datasets/d12_testbed/points/" + nm + ".json";
    const PointDataset d = ReadPoint(file);
    FitPoint fp;
    fp.name = d.name;
    fp.file = file;
    fp.op = OperatingPointFromDataset(d, 6);
    for (SpeedSamples x : SamplesFromPoint(d)) {
      if (x.instrument == "rotec") x.body = "flywheel";
      fp.signals.push_back(x);
    }
    S.points.push_back(fp);
  }
  const auto& reg = S.engine.model.registry;
  for (const std::string nm : {"mass.flywheel.inertia", "element.damper.stiffness", "pressure.shift"})
    S.params.push_back(FreeParameterFor(S.engine, reg.Index(nm)));
  // Truth.
  FitSpec T = S;
  T.engine = LoadEngineConfigWith(engine, truth_overlay);
  for (const auto& [n, v] : truth_values) T.engine.params[T.engine.model.registry.Index(n)] = v;
  T.params.clear();
  std::string err;
  EXPECT_TRUE(SimulateMeasurements(&T, T.engine.params, &err)) << err;
  std::mt19937 g(seed);
  std::normal_distribution<double> n01;
  for (size_t k = 0; k < S.points.size(); ++k)
    for (size_t s = 0; s < S.points[k].signals.size(); ++s) {
      auto& sig = S.points[k].signals[s];
      const auto& tru = T.points[k].signals[s];
      const double rho = sig.lag1, c = std::sqrt(1 - rho * rho);
      std::vector<double> sd = sig.sigma;
      std::nth_element(sd.begin(), sd.begin() + sd.size() / 2, sd.end());
      const double median = sd[sd.size() / 2];
      double z = 0;
      for (size_t j = 0; j < sig.speed.size(); ++j) {
        z = j == 0 ? n01(g) : rho * z + c * n01(g);
        // The S6's two bridged intervals at TDC (σ ≈ 50× the others) err in opposite
        // directions, their sum (and so the cycle time the block's mean speed comes from)
        // is exact; independent noise there would move every sample's model through the
        // mean speed, which is a property of this generator, not of the instrument. They
        // are left noise-free.
        if (sig.sigma[j] > 20 * median) {
          sig.speed[j] = tru.speed[j];
          continue;
        }
        if (noise > 0) sig.sigma[j] *= noise;  // a quieter (or noisier) instrument: σ as stated, noise as stated
        sig.speed[j] = tru.speed[j] + (noise > 0 ? sig.sigma[j] * z : 0.0);
      }
    }
  S.params[0].initial *= 1.03;
  S.params[1].initial *= 0.95;
  return S;
}

DiagnoseSpec Diag(FitSpec S, std::vector<std::string> candidates, int max_effects) {
  DiagnoseSpec D;
  D.name = "test";
  D.fit = std::move(S);
  D.candidates = std::move(candidates);
  D.max_effects = max_effects;
  D.progress = false;
  return D;
}

const CandidateResult* Find(const DiagnosisStep& s, const std::string& name) {
  for (const auto& c : s.candidates)
    if (c.name == name) return &c;
  return nullptr;
}

TEST(Diagnose, ScoreAgreesWithTheRefitsLikelihoodRatioForASmallEffect) {
  // A 13 N m accessory torque at order 1.5 on the damper ring (1 % of the mean torque),
  // noise-free: small enough to be linear, large enough to stand far above the fit's
  // convergence noise.
  const nlohmann::json ov = nlohmann::json::parse(R"({"extensions": [{"type": "aux_torque", "name": "t",
      "mass": "damper_ring", "order": 1.5, "cos_amplitude": 10.0, "sin_amplitude": -8.0}]})");
  DiagnoseSpec D = Diag(CaseSpec({"1500rpm_100pct"}, ov, {}, 1, 0.0), {"aux.damper_ring.1.5"}, 1);
  D.refit_classes = 1;
  const Diagnosis d = RunDiagnosis(D);
  ASSERT_TRUE(d.ok) << d.message;
  const CandidateResult* c = Find(d.steps[0], "aux.damper_ring.1.5");
  ASSERT_NE(c, nullptr);
  ASSERT_TRUE(c->refit_ok);
  std::printf("score %.3f  LR %.3f  dof %d\n", c->score, c->lr, c->dof);
  EXPECT_EQ(c->dof, 2);
  EXPECT_GT(c->score, 20.0);
  EXPECT_NEAR(c->score / c->lr, 1.0, 0.10);
  // The refit recovers the torque's parts.
  for (const auto& e : c->estimates) {
    if (e.name.find(".cos") != std::string::npos) EXPECT_NEAR(e.value, 10.0, 0.5);
    if (e.name.find(".sin") != std::string::npos) EXPECT_NEAR(e.value, -8.0, 0.5);
  }
}

TEST(Diagnose, PValuesAreHonestUnderTheNull) {
  // The fitted model is the truth; AR(1) noise at the stated σ and ρ; ten seeds here, and
  // FLYWHEEL_NULL_SEEDS of them in `make bench-diagnosis-null` (40: the issue's full check).
  unsigned seeds = 10;
  if (const char* e = std::getenv("FLYWHEEL_NULL_SEEDS")) seeds = std::max(10, std::atoi(e));
  std::vector<double> score_p, cell_p;
  for (unsigned seed = 1; seed <= seeds; ++seed) {
    DiagnoseSpec D = Diag(CaseSpec({"1500rpm_100pct"}, nlohmann::json::object(), {}, 100 + seed, 1.0),
                          {"aux_torque", "sensor_offset", "damper_law", "conrod", "parameter_error"}, 0);
    const Diagnosis d = RunDiagnosis(D);
    ASSERT_TRUE(d.ok) << d.message;
    // One p-value per seed and candidate family member that is not a near-duplicate:
    // the order torques on the damper ring (independent orders).
    for (const auto& c : d.steps[0].candidates)
      if (c.name.rfind("aux.damper_ring.", 0) == 0 && c.dof > 0) score_p.push_back(c.p);
    for (const auto& c : d.steps[0].gap.orders) cell_p.push_back(c.p);
    EXPECT_TRUE(d.selected.empty());
  }
  {
    std::vector<double> q = score_p;
    std::sort(q.begin(), q.end());
    std::printf("sorted score p-values:");
    for (size_t i = 0; i < q.size(); i += 6) std::printf(" %.3f", q[i]);
    std::printf("\n");
  }
  const double D = KsUniformStatistic(score_p);
  const double p = KsPValue(D, static_cast<int>(score_p.size()));
  int sig = 0;
  for (double q : cell_p) sig += q < 0.05;
  const double frac = double(sig) / cell_p.size();
  std::printf("score p-values: n %zu, KS D %.3f, p %.3f; gap cells significant at 5 %%: %.3f of %zu\n", score_p.size(),
              D, p, frac, cell_p.size());
  EXPECT_GT(p, 0.01);
  EXPECT_NEAR(frac, 0.05, 0.025);
}

struct FamilyCase {
  std::string cls;
  nlohmann::json overlay;
  std::map<std::string, double> values;
};

// (The damper law is left to the blind suite: at the damper's deflections, a few ε, its k2
// term is mostly a stiffness change that the fitted damper stiffness absorbs, so whether it
// is detectable depends on the operating map; benchmarks/diagnosis has its cases.)
TEST(Diagnose, EachFamilyAloneIsRankedFirst) {
  using json = nlohmann::json;
  auto P = [](const char* t) { return json::parse(t); };
  const std::vector<FamilyCase> cases = {
      {"aux_torque",
       P(R"({"extensions": [{"type": "aux_torque", "name": "t", "mass": "damper_ring", "order": 1.0,
                           "cos_amplitude": 30.0}]})"),
       {}},
      {"sensor_offset", P(R"({"extensions": [{"type": "sensor_offset", "offset_deg": 1.5}]})"), {}},
      {"cylinder_deviation", P(R"({"extensions": [{"type": "cylinder_deviation", "cylinder": 3, "gain": 0.05}]})"), {}},
      {"parameter_error", json::object(), {{"element.shaft_3_4.stiffness", 1.3 * 2218000.0}}},
  };
  for (const auto& fc : cases) {
    // σ a tenth of the bundled test bed's (0.04 rpm: a 1 GHz disc over 10 cycles).
    DiagnoseSpec D = Diag(CaseSpec({"1500rpm_100pct", "1000rpm_50pct"}, fc.overlay, fc.values, 7, 0.1), {}, 0);
    const Diagnosis d = RunDiagnosis(D);
    ASSERT_TRUE(d.ok) << d.message;
    ASSERT_FALSE(d.steps[0].candidates.empty());
    const CandidateResult& top = d.steps[0].candidates[0];
    std::printf("%-20s top %-40s (%s) p_adj %.2g\n", fc.cls.c_str(), top.name.c_str(), top.cls.c_str(), top.p_adjusted);
    EXPECT_EQ(top.cls, fc.cls) << "truth " << fc.cls << ", ranked first " << top.name;
    EXPECT_LT(top.p_adjusted, 0.01);
  }
}

int RunCli(const std::string& args) {
  const std::string cmd = kCli + " " + args + " > /dev/null 2> /tmp/flywheel_diag_err.txt";
  const int rc = std::system(cmd.c_str());
  return WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
}

std::string Slurp(const std::string& path) {
  std::ifstream f(path);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

TEST(DiagnoseCli, BadConfigsAreInputErrors) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / "flywheel_diag_cfg";
  fs::create_directories(dir);
  const std::string fit = kRoot + "/configs/fits/d12_simple_truth.json";
  struct Bad {
    std::string body, key;
  };
  const std::vector<Bad> bad = {
      {R"({"format": "flywheel-diagnose/1", "fit": ")" + fit + R"(", "colour": 1})", "colour"},
      {R"({"format": "flywheel-diagnose/1", "fit": ")" + fit + R"(", "candidates": ["warp_drive"]})", "candidates[0]"},
      {R"({"format": "flywheel-diagnose/1", "fit": ")" + fit + R"(", "candidates": ["encoder_mount.s6"]})",
       "candidates[0]"},
      {R"({"format": "flywheel-diagnose/1", "fit": ")" + fit + R"(", "alpha": 2})", "alpha"},
      {R"({"format": "flywheel-diagnose/1", "fit": ")" + fit + R"(", "holdout": ["nowhere"]})", "holdout[0]"},
      {R"({"format": "flywheel-diagnose/2", "fit": ")" + fit + R"("})", "format"},
      {R"({"format": "flywheel-diagnose/1", "fit": ")" + fit + R"(", "refit_max_iterations": 0})",
       "refit_max_iterations"},
  };
  for (size_t i = 0; i < bad.size(); ++i) {
    const fs::path cfg = dir / ("bad" + std::to_string(i) + ".json");
    std::ofstream(cfg) << bad[i].body;
    const fs::path out = dir / ("out" + std::to_string(i));
    fs::remove_all(out);
    EXPECT_EQ(RunCli("diagnose " + cfg.string() + " --out " + out.string()), 2) << bad[i].body;
    const std::string err = Slurp("/tmp/flywheel_diag_err.txt");
    EXPECT_NE(err.find(cfg.string()), std::string::npos) << err;
    EXPECT_NE(err.find(bad[i].key), std::string::npos) << err;
    EXPECT_FALSE(fs::exists(out)) << "nothing is written on bad input";
  }
}

}  // namespace
}  // namespace flywheel

namespace flywheel {
namespace {

TEST(Diagnose, CandidatesStandOnTheCurrentFitsPressureMapping) {
  // The bundled campaign's pressure is measured on the Rotec's timebase and mapped to the
  // throw's angle along the periodic solution, at the start values and again at the
  // estimate. A candidate at its null is the current model: its refit must start at the
  // current fit's own χ², which holds only when the candidates are evaluated with the
  // mapping the current fit ended on (they once used the start values' mapping, 62 χ²
  // units away on the bundled diagnosis).
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / "flywheel_diag_mapping";
  fs::remove_all(dir);
  fs::create_directories(dir);
  std::ofstream(dir / "diag.json") << R"({"format": "flywheel-diagnose/1", "name": "mapping",
    "fit": {"format": "flywheel-fit/1", "name": "mapping", "engine": ")"
                                   << kRoot << R"(/configs/d12_simple.json",
      "data": {"campaign": ")" << kRoot
                                   << R"(/datasets/d12_testbed/campaign.json",
               "points": ["1000rpm_100pct", "1500rpm_50pct"]},
      "instruments": ["s6", "rotec"], "unmodelled_bodies": "rigid", "friction": "energy_balance",
      "parameters": [{"name": "mass.flywheel.inertia"}, {"name": "element.damper.stiffness"},
                     {"name": "pressure.shift"}],
      "options": {"threads": 2, "max_iterations": 30}, "pressure_uncertainty": "off"},
    "candidates": ["aux_torque"], "refit_classes": 1, "max_effects": 1})";
  const DiagnoseSpec D = LoadDiagnoseSpec((dir / "diag.json").string());
  bool mapped = false;
  for (const auto& m : D.fit.pressure_mapping) mapped = mapped || m.mapped;
  ASSERT_TRUE(mapped) << "the case must exercise the pressure mapping";
  ASSERT_GT(D.fit.pressure_remaps, 0);
  const Diagnosis d = RunDiagnosis(D);
  ASSERT_TRUE(d.ok) << d.message;
  int refits = 0;
  for (const auto& c : d.steps[0].candidates) {
    if (!c.refit_ok) continue;
    ++refits;
    EXPECT_NEAR(c.refit_initial_chi2 / d.steps[0].chi2, 1.0, 1e-9) << c.name;
    EXPECT_LT(c.refit_chi2, d.steps[0].chi2) << c.name;
  }
  EXPECT_EQ(refits, 1);
}

TEST(Diagnose, BundledConfigsLoad) {
  // configs/diagnose/: the test-bed config (make demo) and the truck config, whose diagnosed
  // model is a truck model carried over from another vehicle (the load acts through the final
  // drive, which the simple model cannot carry).
  const DiagnoseSpec tb = LoadDiagnoseSpec(kRoot + "/configs/diagnose/d12_testbed.json");
  EXPECT_EQ(tb.max_effects, 3);
  EXPECT_EQ(tb.fit.points.size(), 10u);
  const DiagnoseSpec tr = LoadDiagnoseSpec(kRoot + "/configs/diagnose/d12_truck_moa.json");
  EXPECT_EQ(tr.fit.points.size(), 8u);
  int held = 0;
  for (const auto& p : tr.fit.points) {
    held += p.holdout;
    for (const auto& s : p.signals) EXPECT_EQ(s.instrument, "s6");
  }
  EXPECT_EQ(held, 2);
  const auto& reg = tr.fit.engine.model.registry;
  EXPECT_GE(reg.Find("element.drive_shafts.damping"), 0);
  EXPECT_GE(reg.Find("mass.rollers.inertia"), 0);
}

TEST(DiagnoseCli, CheckGatesOnADiagnosis) {
  // The CI gate on a diagnosis: on the simple model's own campaign, a turbo-compound torque
  // (a constant torque, which the energy balance absorbs) is not found: the "no significant
  // effect" threshold passes and an expectation that it is found fails (exit 1), both in the
  // JUnit file.
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / "flywheel_diag_check";
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string fit = kRoot + "/configs/fits/d12_simple_truth.json";
  std::ofstream(dir / "diag.json") << R"({"format": "flywheel-diagnose/1", "fit": ")" << fit
                                   << R"(", "candidates": ["turbo_compound"], "max_effects": 1})";
  std::ofstream(dir / "check.json") << R"({"format": "flywheel-check/1", "name": "no_gap", "diagnose": "diag.json",
      "thresholds": {"max_significant_effects": 0, "expect_classes": ["turbo_compound"]}})";
  const std::string junit = (dir / "junit.xml").string();
  EXPECT_EQ(RunCli("check " + (dir / "check.json").string() + " --quiet --junit " + junit), 1);
  const std::string x = Slurp(junit);
  EXPECT_NE(x.find("tests=\"2\" failures=\"1\""), std::string::npos) << x;
  EXPECT_NE(x.find("name=\"max_significant_effects\"><system-out>0 significant"), std::string::npos) << x;
  // A gate with no threshold is an input error.
  std::ofstream(dir / "empty.json") << R"({"format": "flywheel-check/1", "name": "x", "diagnose": "diag.json",
      "thresholds": {}})";
  EXPECT_EQ(RunCli("check " + (dir / "empty.json").string()), 2);
}

}  // namespace
}  // namespace flywheel
