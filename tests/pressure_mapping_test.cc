// The measured pressure mapped from the timebase body's angle (the Rotec disc on the
// flywheel) to the measured throw's own angle (estimator/pressure_mapping.h).
//
// The known truth is the instrument simulation's: measure/instruments.cc samples the
// pressure in time at the throw's angle, the import puts it on the Rotec's angle, and the
// dataset's truth/ keeps the cycle-mean pressure over the throw's own angle. What the
// mapping must undo is that twist (0.3-0.65 deg peak to peak on this shaft).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "estimator/fit.h"
#include "estimator/fit_config.h"
#include "io/config.h"
#include "io/errors.h"
#include "io/json_reader.h"
#include "test_utilities.h"

namespace flywheel {
namespace {

using flywheel_test::Src;

// rms [bar] of a − (c0 + c1·truth), the offset and scale a fit's nuisances absorb removed.
double RmsAfterOffsetScale(const std::vector<double>& a, const std::vector<double>& truth) {
  const double n = static_cast<double>(a.size());
  double st = 0, sa = 0, stt = 0, sta = 0;
  for (size_t k = 0; k < a.size(); ++k) {
    st += truth[k];
    sa += a[k];
    stt += truth[k] * truth[k];
    sta += truth[k] * a[k];
  }
  const double c1 = (n * sta - st * sa) / (n * stt - st * st), c0 = (sa - c1 * st) / n;
  double s2 = 0;
  for (size_t k = 0; k < a.size(); ++k) s2 += std::pow(a[k] - c0 - c1 * truth[k], 2);
  return std::sqrt(s2 / n);
}

std::vector<double> Bar(const std::vector<double>& pa) {
  std::vector<double> b;
  for (double v : pa) b.push_back(v / 1e5);
  return b;
}

TEST(PressureMapping, UndoesTheThrowsTwistAgainstTheInstrumentTruth) {
  const FitSpec S = LoadFitSpec(Src("configs/fits/d12_simple_truth.json"));
  ASSERT_EQ(S.pressure_angle, FitSpec::PressureAngle::kThrow);
  ASSERT_EQ(S.pressure_mapping.size(), S.points.size());
  for (size_t k = 0; k < S.points.size(); ++k) {
    const FitPoint& fp = S.points[k];
    const PressureMapping& pm = S.pressure_mapping[k];
    SCOPED_TRACE(fp.name);
    ASSERT_TRUE(pm.mapped) << pm.note;
    EXPECT_EQ(pm.timebase_mass, "flywheel");
    EXPECT_EQ(pm.cylinder, fp.pressure_cylinder);
    // The twist: the throw leads the flywheel under a driving torque (mean > 0), by a
    // fraction of a degree.
    EXPECT_GT(pm.twist_mean, 0.0);
    EXPECT_GT(pm.twist_max - pm.twist_min, 0.1 * M_PI / 180);
    EXPECT_LT(pm.twist_max - pm.twist_min, 1.5 * M_PI / 180);
    const nlohmann::json tr = ReadJsonFile(Src("datasets/d12_simple_truth/truth/" + fp.name + ".json"));
    const std::vector<double> truth = tr["pressure_bar"].get<std::vector<double>>();
    const std::vector<double> mapped = Bar(fp.op.pressure.traces[0].y());
    const std::vector<double> measured = Bar(fp.measured_pressure.traces[0].y());
    ASSERT_EQ(mapped.size(), truth.size());
    const double before = RmsAfterOffsetScale(measured, truth), after = RmsAfterOffsetScale(mapped, truth);
    // As measured: 0.12-0.18 bar rms at full load, 0.044 at half (up to 0.9 bar near TDC);
    // mapped at the start values (shaft stiffness 15 % off, so the twist is off too):
    // 0.014-0.039 bar. At the estimate the fit's remap brings it to the chain's own noise
    // (FitRemapsAtTheEstimateAndRecoversTheTruth).
    std::printf("%s: %.4f bar rms as measured, %.4f mapped at the start values\n", fp.name.c_str(), before, after);
    EXPECT_GT(before, 0.04);
    EXPECT_LT(after, 0.05);
    EXPECT_LT(after, 0.35 * before);
  }
}

TEST(PressureMapping, TimebaseKeepsThePressureAsMeasured) {
  nlohmann::json j = ReadJsonFile(Src("configs/fits/d12_simple_truth.json"));
  j["pressure_angle"] = "timebase";
  const FitSpec S = ParseFitSpec(j, Src("configs/fits/d12_simple_truth.json"));
  EXPECT_TRUE(S.pressure_mapping.empty());
  const FitSpec M = LoadFitSpec(Src("configs/fits/d12_simple_truth.json"));
  ASSERT_EQ(S.points.size(), M.points.size());
  for (size_t k = 0; k < S.points.size(); ++k)
    EXPECT_EQ(S.points[k].op.pressure.traces[0].y(), M.points[k].measured_pressure.traces[0].y());
}

TEST(PressureMapping, AnUnknownAngleNamesTheField) {
  nlohmann::json j = ReadJsonFile(Src("configs/fits/d12_simple_truth.json"));
  j["pressure_angle"] = "crank";
  try {
    ParseFitSpec(j, Src("configs/fits/d12_simple_truth.json"));
    FAIL() << "accepted pressure_angle \"crank\"";
  } catch (const InputError& e) {
    const std::string m = e.what();
    EXPECT_NE(m.find("d12_simple_truth.json"), std::string::npos) << m;
    EXPECT_NE(m.find("pressure_angle"), std::string::npos) << m;
    EXPECT_NE(m.find("\"throw\""), std::string::npos) << m;
  }
}

// The fit remaps at its estimate and fits again until the mapping stands still; the
// mechanical parameters then come back inside their intervals (with the pressure as
// measured they missed by 4-16 sd, issue 17).
TEST(PressureMapping, FitRemapsAtTheEstimateAndRecoversTheTruth) {
  FitSpec S = LoadFitSpec(Src("configs/fits/d12_simple_truth.json"));
  S.progress = false;
  const FitResult R = RunFit(S);
  ASSERT_TRUE(R.ran) << R.message;
  EXPECT_TRUE(R.converged) << R.termination;
  EXPECT_GE(R.pressure_remaps, 1);
  EXPECT_LT(R.pressure_mapping_change, S.pressure_mapping_tolerance);
  ASSERT_EQ(R.mapped_pressure.size(), S.points.size());
  const FitSpec W = WithFitPressure(S, R);
  EXPECT_NE(W.points[0].op.pressure.traces[0].y(), S.points[0].op.pressure.traces[0].y());
  // At the estimate the mapped pressure is within the chain's noise (0.012-0.014 bar per
  // sample) of the truth, offset and scale aside.
  for (const FitPoint& fp : W.points) {
    const nlohmann::json tr = ReadJsonFile(Src("datasets/d12_simple_truth/truth/" + fp.name + ".json"));
    const double after =
        RmsAfterOffsetScale(Bar(fp.op.pressure.traces[0].y()), tr["pressure_bar"].get<std::vector<double>>());
    std::printf("%s: %.4f bar rms mapped at the estimate\n", fp.name.c_str(), after);
    EXPECT_LT(after, 0.02) << fp.name;
  }
  const std::map<std::string, double> truth = {{"mass.flywheel.inertia", 2.8},
                                               {"element.shaft_6_fw.stiffness", 3498000.0},
                                               {"element.damper.stiffness", 13000.0},
                                               {"element.damper.damping", 50.0},
                                               {"mass.damper_ring.inertia", 0.2}};
  int found = 0;
  for (const EstimateRow& e : R.estimates) {
    const auto it = truth.find(e.name);
    if (it == truth.end()) continue;
    ++found;
    EXPECT_LT(std::abs(e.value - it->second), 2.64 * e.sd_value) << e.name << " " << e.value << " sd " << e.sd_value;
  }
  EXPECT_EQ(found, 5);
  for (const BlockReport& b : R.blocks)
    if (!b.holdout) EXPECT_LT(b.chi2 / b.samples, 1.3) << b.point << "/" << b.instrument;
}

// Against a noise-free pressure chain (no noise, no drift, 24 bits), the only errors left in
// the mapped pressure are the peg's offset (which the fit's offset nuisance takes) and the
// mapping's own. The twist is the shaft's response to the pressure over the throw's angle,
// so the mapping must be solved with the mapped pressure as its forcing: solved with the
// table as measured, w was off by 0.002-0.006 deg at 1900 rpm (an order-12 ripple), the
// mapped pressure by 0.0044 bar rms there (0.02 bar on the flanks near TDC) and the damper's
// damping came out 3 sd high in every seed (issue 17).
TEST(PressureMapping, IsSolvedWithItsOwnResultAsTheForcing) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("flywheel_map_clean_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  nlohmann::json syn = ReadJsonFile(Src("configs/synth/d12_simple_truth.json"));
  syn["truth_engine"] = Src("configs/d12_simple.json");
  syn["instruments"]["pressure"]["noise_V"] = 0.0;
  syn["instruments"]["pressure"]["drift_V_per_s"] = 0.0;
  syn["instruments"]["pressure"]["bits"] = 24;
  std::ofstream((dir / "synth.json").string()) << syn.dump(1);
  const flywheel_test::CliResult r =
      flywheel_test::RunFlywheel("synth " + flywheel_test::Q((dir / "synth.json").string()) + " --quiet --out " +
                                 flywheel_test::Q((dir / "c").string()));
  ASSERT_EQ(r.code, 0) << r.err;
  nlohmann::json fit = ReadJsonFile(Src("configs/fits/d12_simple_truth.json"));
  fit["data"]["campaign"] = (dir / "c" / "campaign.json").string();
  FitSpec S = ParseFitSpec(fit, Src("configs/fits/d12_simple_truth.json"));
  S.progress = false;
  for (const PressureMapping& pm : S.pressure_mapping) {
    ASSERT_TRUE(pm.mapped) << pm.note;
    // Converged as a fixed point (the second pass moves it by ~1 % of the first's change).
    EXPECT_GE(pm.passes, 2) << pm.point;
    EXPECT_LT(pm.last_pass_change, 1.0) << pm.point;
  }
  const FitResult R = RunFit(S);
  ASSERT_TRUE(R.ran) << R.message;
  const FitSpec W = WithFitPressure(S, R);
  for (const FitPoint& fp : W.points) {
    const nlohmann::json tr = ReadJsonFile((dir / "c" / "truth" / (fp.name + ".json")).string());
    const double after =
        RmsAfterOffsetScale(Bar(fp.op.pressure.traces[0].y()), tr["pressure_bar"].get<std::vector<double>>());
    std::printf("%s: %.5f bar rms mapped at the estimate (noise-free chain)\n", fp.name.c_str(), after);
    // Measured: 0.0009, 0.0013, 0.0008, 0.0019 bar (the combustion kink at 2-6 deg,
    // sampled at 0.5 deg, is most of it); with the measured table as forcing 0.0011,
    // 0.0016, 0.0008, 0.0044.
    EXPECT_LT(after, 0.0026) << fp.name;
  }
  // The damper's damping, the parameter the ripple biased, comes back within 1 sd (it was
  // +3.0 sd with the ripple, +0.31 with the truth's own pressure in the points).
  for (const EstimateRow& e : R.estimates)
    if (e.name == "element.damper.damping") EXPECT_LT(std::abs(e.value - 50.0), 1.0 * e.sd_value) << e.value;
  fs::remove_all(dir);
}

// The CI gate's campaign passes its gate: all five mechanical parameters inside 2.64 sd
// (familywise 95 %), every block's chi2 and rms, the held-out point, and the phase.
TEST(PressureMapping, TheCiGatePasses) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("flywheel_gate_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const flywheel_test::CliResult r = flywheel_test::RunFlywheel(
      "check configs/checks/d12_simple_truth.json --quiet --out " + flywheel_test::Q(dir.string()));
  EXPECT_EQ(r.code, 0) << r.out << r.err;
  const nlohmann::json c = ReadJsonFile((dir / "check.json").string());
  int within = 0;
  for (const auto& t : c["outcomes"])
    if (t["name"].get<std::string>().rfind("within_sigmas[", 0) == 0) {
      ++within;
      EXPECT_TRUE(t["passed"].get<bool>()) << t.dump();
    }
  EXPECT_EQ(within, 5);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace flywheel
