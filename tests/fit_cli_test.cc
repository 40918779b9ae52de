// flywheel fit and flywheel check from the command line: outputs, progress, the CI
// gate's exit codes (0 pass, 1 a threshold failed, 2 bad input, 3 the fit could not
// run) and its JUnit XML, on small configs in tests/data.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "tests/test_utilities.h"

namespace {

using namespace flywheel_test;
namespace fs = std::filesystem;

fs::path TempDir(const std::string& name) {
  const fs::path d = fs::temp_directory_path() / ("flywheel_fit_cli_" + std::to_string(::getpid()) + "_" + name);
  fs::remove_all(d);
  return d;
}

TEST(FitCli, WritesEstimatesQualityAndTracesWithProgress) {
  const fs::path out = TempDir("fit");
  const CliResult r = RunFlywheel("fit tests/data/fit_small_truth.json --out " + Q(out.string()));
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_NE(r.err.find("fit: iter   1"), std::string::npos) << "one progress line per iteration on stderr";
  EXPECT_NE(r.out.find("mass.flywheel.inertia"), std::string::npos);
  for (const char* f : {"fit.json", "fit_parameters.csv", "fit_points.csv", "fit_traces.csv"})
    EXPECT_TRUE(fs::exists(out / f)) << f;
  const auto j = nlohmann::json::parse(ReadText((out / "fit.json").string()));
  ASSERT_EQ(j["estimates"].size(), 3u);
  EXPECT_EQ(j["pressure_uncertainty"]["mode"], "off");
  EXPECT_EQ(j["sigma_scaling"]["mode"], "stated");
  EXPECT_GE(j["sigma_scaling"]["covariance_scale"].get<double>(), 1.0);
  EXPECT_TRUE(j["converged"].get<bool>());
  // The truth is d12_simple's nominal flywheel inertia; the pressure chain's errors keep
  // the estimate within about 1 %.
  EXPECT_NEAR(j["estimates"][0]["value"].get<double>(), 2.8, 0.03);
  ASSERT_EQ(j["blocks"].size(), 2u);
  EXPECT_FALSE(j["blocks"][0]["holdout"].get<bool>());
  EXPECT_TRUE(j["blocks"][1]["holdout"].get<bool>());
  EXPECT_EQ(j["blocks"][0]["residual_orders"].size(), 24u);
  const std::string traces = ReadText((out / "fit_traces.csv").string());
  EXPECT_EQ(std::count(traces.begin(), traces.end(), '\n'), 1 + 120 + 120);
  fs::remove_all(out);
}

TEST(CheckCli, PassesAGoodFitAndFailsAWrongModel) {
  const fs::path d = TempDir("check");
  fs::create_directories(d);
  const CliResult good =
      RunFlywheel("check tests/data/check_small_truth.json --quiet --junit " + Q((d / "good.xml").string()));
  EXPECT_EQ(good.code, 0) << good.out << good.err;
  const std::string gx = ReadText((d / "good.xml").string());
  EXPECT_NE(gx.find("failures=\"0\""), std::string::npos) << gx;
  const CliResult bad =
      RunFlywheel("check tests/data/check_small_wrong.json --quiet --junit " + Q((d / "bad.xml").string()));
  EXPECT_EQ(bad.code, 1) << bad.out << bad.err;
  const std::string bx = ReadText((d / "bad.xml").string());
  EXPECT_NE(bx.find("<failure message=\"chi2/n"), std::string::npos) << bx;
  EXPECT_NE(bad.out.find("FAIL chi2_per_sample[1500rpm_100pct/s6]"), std::string::npos) << bad.out;
  // The fit cannot start (half the pressure cannot carry the load): exit 3, and the
  // JUnit file says so.
  const CliResult imp =
      RunFlywheel("check tests/data/check_small_impossible.json --quiet --junit " + Q((d / "imp.xml").string()));
  EXPECT_EQ(imp.code, 3) << imp.out << imp.err;
  EXPECT_NE(imp.err.find("energy balance"), std::string::npos) << imp.err;
  EXPECT_NE(ReadText((d / "imp.xml").string()).find("fit_ran"), std::string::npos);
  fs::remove_all(d);
}

// `fit --campaign FILE --points A` fits another campaign's point with the same config
// (the config's holdout is dropped); a point the campaign lacks is bad input naming it;
// "pressure_uncertainty": "off" is reported as off.
TEST(FitCli, CampaignAndPointsOverrideTheConfigsData) {
  const CliResult r = RunFlywheel(
      "fit tests/data/fit_small_truth.json --quiet --json --campaign datasets/d12_simple_truth/campaign.json "
      "--points 1900rpm_100pct");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  ASSERT_EQ(j["blocks"].size(), 1u);
  EXPECT_EQ(j["blocks"][0]["point"], "1900rpm_100pct");
  EXPECT_FALSE(j["blocks"][0]["holdout"].get<bool>());
  const CliResult bad = RunFlywheel("fit tests/data/fit_small_truth.json --quiet --points nosuch");
  EXPECT_EQ(bad.code, 2) << bad.err;
  EXPECT_NE(bad.err.find("nosuch"), std::string::npos) << bad.err;
  const CliResult missing = RunFlywheel("fit tests/data/fit_small_truth.json --quiet --campaign no/such/campaign.json");
  EXPECT_EQ(missing.code, 2) << missing.err;
  EXPECT_NE(missing.err.find("--campaign"), std::string::npos) << missing.err;
  // The config switches the pressure's uncertainty off, and the summary says so.
  const CliResult off = RunFlywheel("fit tests/data/fit_small_truth.json --quiet");
  ASSERT_EQ(off.code, 0) << off.err;
  EXPECT_NE(off.out.find("pressure uncertainty OFF"), std::string::npos) << off.out;
  EXPECT_EQ(off.out.find("pressure.offset@"), std::string::npos) << off.out;
  // By default (the key left out) the three listed parameters come with the pressure
  // nuisances the config does not list (pressure.shift it lists): pressure.scale (shared),
  // then pressure.offset of the one fitted point (per-point coordinates come last), with
  // the datasets' stated systematics as priors.
  const fs::path d = TempDir("fit_nuisance");
  fs::create_directories(d);
  const std::string root = FLYWHEEL_SOURCE_DIR;
  auto cfg = nlohmann::json::parse(ReadText(root + "/tests/data/fit_small_truth.json"));
  cfg.erase("pressure_uncertainty");
  cfg["engine"] = root + "/configs/d12_simple.json";
  cfg["data"]["campaign"] = root + "/datasets/d12_simple_truth/campaign.json";
  const std::string f = (d / "nuisance.json").string();
  std::ofstream(f) << cfg.dump();
  const CliResult on = RunFlywheel("fit " + Q(f) + " --quiet --json");
  ASSERT_EQ(on.code, 0) << on.err;
  const auto k = nlohmann::json::parse(on.out);
  ASSERT_EQ(k["estimates"].size(), 5u);
  EXPECT_EQ(k["estimates"][3]["name"], "pressure.scale");
  EXPECT_TRUE(k["estimates"][3]["prior"].get<bool>());
  EXPECT_EQ(k["estimates"][4]["name"], "pressure.offset");
  EXPECT_EQ(k["estimates"][4]["point"], "1500rpm_100pct");
  EXPECT_TRUE(k["estimates"][4]["prior"].get<bool>());
  EXPECT_EQ(k["pressure_uncertainty"]["mode"], "nuisance");
  // The offset's interval is about its prior's (0.2 bar): the data add little to it.
  EXPECT_NEAR(k["estimates"][4]["sd_value"].get<double>(), 0.2e5, 0.05e5);
  fs::remove_all(d);
}

TEST(FitCli, BadInputNamesFileAndFieldAndWritesNothing) {
  const fs::path d = TempDir("bad");
  fs::create_directories(d);
  auto write = [&](const std::string& name, const std::string& text) {
    std::ofstream f(d / name);
    f << text;
    return (d / name).string();
  };
  const std::string root = FLYWHEEL_SOURCE_DIR;
  const std::string head = "{\"format\": \"flywheel-fit/1\", \"name\": \"x\", \"engine\": \"" + root +
                           "/configs/d12_simple.json\", \"data\": {\"campaign\": \"" + root +
                           "/datasets/d12_testbed/campaign.json\", \"points\": [\"1500rpm_100pct\"]}, ";
  struct Case {
    std::string body, expect;
  } cases[] = {
      {"\"parameters\": [{\"name\": \"mass.flywheel.inertia_typo\"}]}", "parameters[0].name"},
      {"\"parameters\": [{\"name\": \"mass.flywheel.inertia\", \"initial\": -1}]}", "parameters[0].initial"},
      {"\"parameters\": [{\"name\": \"mass.throw1.absolute_damping\"}]}", "energy_balance"},
      {"\"instruments\": [\"rotec\"], \"parameters\": [{\"name\": \"mass.flywheel.inertia\"}]}", "rotec_disc"},
      {"\"parameters\": [{\"name\": \"mass.flywheel.inertia\"}], \"optionz\": {}}", "optionz"},
  };
  int k = 0;
  for (const auto& c : cases) {
    const std::string f = write("case" + std::to_string(k++) + ".json", head + c.body);
    const fs::path out = d / ("out" + std::to_string(k));
    const CliResult r = RunFlywheel("fit " + Q(f) + " --quiet --out " + Q(out.string()));
    EXPECT_EQ(r.code, 2) << c.body << "\n" << r.err;
    EXPECT_NE(r.err.find(c.expect), std::string::npos) << c.body << "\n" << r.err;
    EXPECT_FALSE(fs::exists(out)) << "nothing written on bad input";
  }
  fs::remove_all(d);
}

}  // namespace
