// Determinism (issue 16): synth and fit rerun bit-identically, the fit also with 2 threads
// (its blocks evaluated side by side before Ceres, which sums them on one thread).
// synth: every file of the campaign folder, byte for byte. fit: the CSVs byte for byte
// and fit.json with its wall-clock time left out.
#include <gtest/gtest.h>

#include <filesystem>
#include <map>
#include <nlohmann/json.hpp>

#include "test_utilities.h"

namespace {

namespace fs = std::filesystem;
using flywheel_test::CliResult;
using flywheel_test::Q;
using flywheel_test::ReadText;
using flywheel_test::RunFlywheel;
using flywheel_test::Src;
using json = nlohmann::json;

std::map<std::string, std::string> Files(const fs::path& dir) {
  std::map<std::string, std::string> m;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (!e.is_directory()) m[fs::relative(e.path(), dir).string()] = ReadText(e.path().string());
  return m;
}

fs::path Temp(const std::string& tag) {
  const fs::path d = fs::temp_directory_path() / ("flywheel_det_" + std::to_string(::getpid()) + "_" + tag);
  fs::remove_all(d);
  fs::create_directories(d);
  return d;
}

TEST(Determinism, SynthRerunsByteForByte) {
  const fs::path d = Temp("synth");
  for (const char* run : {"a", "b"}) {
    const CliResult r = RunFlywheel("synth configs/synth/d12_simple_truth.json --quiet --out " + Q((d / run).string()));
    ASSERT_EQ(r.code, 0) << r.err;
  }
  const auto a = Files(d / "a"), b = Files(d / "b");
  EXPECT_GT(a.size(), 20u);
  ASSERT_EQ(a.size(), b.size());
  for (const auto& [name, bytes] : a) {
    ASSERT_TRUE(b.count(name)) << name;
    EXPECT_TRUE(bytes == b.at(name)) << name << " differs between two runs";
  }
  fs::remove_all(d);
}

TEST(Determinism, FitRerunsBitIdenticallyWithOneAndTwoThreads) {
  const fs::path d = Temp("fit");
  json cfg = json::parse(ReadText(Src("tests/data/fit_small_truth.json")));
  cfg["engine"] = Src("configs/d12_simple.json");
  cfg["data"] = {{"campaign", Src("datasets/d12_simple_truth/campaign.json")},
                 {"points", {"1500rpm_100pct", "1000rpm_100pct"}}};
  cfg["options"] = {{"max_iterations", 6}};
  {
    std::ofstream f(d / "fit.json");
    f << cfg.dump(1);
  }
  std::map<std::string, std::map<std::string, std::string>> runs;
  for (const char* run : {"t1", "t2a", "t2b"}) {
    const std::string threads = std::string(run) == "t1" ? "1" : "2";
    const CliResult r = RunFlywheel("fit " + Q((d / "fit.json").string()) + " --quiet --threads " + threads +
                                    " --out " + Q((d / run).string()));
    ASSERT_EQ(r.code, 0) << r.err;
    auto files = Files(d / run);
    json j = json::parse(files.at("fit.json"));
    ASSERT_GE(j["iterations"].get<int>(), 1);
    j.erase("wall_seconds");
    files["fit.json"] = j.dump(1);
    runs[run] = files;
  }
  for (const char* other : {"t2a", "t2b"})
    for (const auto& [name, bytes] : runs["t1"]) {
      ASSERT_TRUE(runs[other].count(name)) << name;
      EXPECT_TRUE(bytes == runs[other].at(name)) << name << ": 1 thread and 2 threads (" << other << ") differ";
    }
  fs::remove_all(d);
}

// The bundled test-bed fit (8 fitted points × S6 and Rotec: 16 blocks evaluated side by
// side, 15 coordinates), once with 1 thread and five times with 2. Its covariance came from
// ceres::Covariance, whose off-diagonal entries (the correlation matrix in fit.json)
// differed in the last bit in about one rerun in four with 2 threads (4 of 16 measured);
// it is now the pseudo-inverse from the fit's own SVD of the Jacobian.
TEST(Determinism, CampaignFitRerunsBitIdenticallyWithTwoThreads) {
  const fs::path d = Temp("campaign");
  std::map<std::string, std::map<std::string, std::string>> runs;
  for (const char* run : {"t1", "t2a", "t2b", "t2c", "t2d", "t2e"}) {
    const std::string threads = std::string(run) == "t1" ? "1" : "2";
    const CliResult r = RunFlywheel("fit configs/fits/d12_testbed_simple.json --quiet --threads " + threads +
                                    " --out " + Q((d / run).string()));
    ASSERT_EQ(r.code, 0) << r.err;
    auto files = Files(d / run);
    json j = json::parse(files.at("fit.json"));
    ASSERT_EQ(j["correlation"].size(), 15u);
    j.erase("wall_seconds");
    files["fit.json"] = j.dump(1);
    runs[run] = files;
  }
  for (const auto& [run, files] : runs)
    for (const auto& [name, bytes] : runs["t1"]) {
      ASSERT_TRUE(files.count(name)) << name;
      EXPECT_TRUE(bytes == files.at(name)) << name << ": 1 thread and " << run << " differ";
    }
  fs::remove_all(d);
}

}  // namespace
