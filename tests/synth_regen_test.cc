// Regeneration: `flywheel synth` reproduces the bundled D12 test-bed campaign
// (datasets/d12_testbed, made by `flywheel synth configs/synth/d12_testbed_table32.json`).
// The whole campaign takes ~11 s, so a temp config keeps the first two points — at their
// original indices 0 and 1, which matter because each point's seed is seed·1000003 + index
// — with the config's instruments, seed, cycles, variation and spacing errors (drawn from
// the seed alone). Without the motored point it has no spacing_model, so its points/ are
// imported uncompensated; importing its raw records with the bundled spacing.json
// (`flywheel import --spacing`) must then give the bundled points/.
// Tolerance 1e-9 relative: the same code on the same random stream is deterministic; any
// change to synthesis, the instrument models or import that moves a number shows up here
// (and is the cue to regenerate the bundled data with `make datasets`).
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

#include "io/diadem.h"
#include "tests/test_utilities.h"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

using flywheel_test::Src;
std::string Q(const std::string& s) {
  return "'" + s + "'";
}
std::string Slurp(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

int RunCli(const std::string& args, std::string* err) {
  const std::string errfile =
      (fs::temp_directory_path() / ("flywheel_regen_err_" + std::to_string(::getpid()))).string();
  const std::string cmd =
      "cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + Q(FLYWHEEL_CLI) + " " + args + " >/dev/null 2>" + Q(errfile);
  const int st = std::system(cmd.c_str());
  *err = Slurp(errfile);
  fs::remove(errfile);
  return WIFEXITED(st) ? WEXITSTATUS(st) : -1;
}

// Compares two JSON documents: same structure, strings equal, numbers within
// rel·max(|a|,|b|) (+1e-300). Keys in `skip` are not compared. Records the worst
// relative difference and the count of numbers compared.
struct Compare {
  double rel = 1e-9;
  double worst = 0;
  long long numbers = 0;
  std::vector<std::string> skip;
  void operator()(const json& a, const json& b, const std::string& where) {
    if (a.is_number() && b.is_number()) {
      const double x = a.get<double>(), y = b.get<double>();
      const double scale = std::max(std::abs(x), std::abs(y));
      const double d = std::abs(x - y);
      ++numbers;
      if (scale > 0) worst = std::max(worst, d / scale);
      EXPECT_LE(d, rel * scale + 1e-300) << where << ": " << x << " vs " << y;
      return;
    }
    ASSERT_EQ(a.type(), b.type()) << where;
    if (a.is_object()) {
      for (auto it = a.begin(); it != a.end(); ++it) {
        if (std::find(skip.begin(), skip.end(), it.key()) != skip.end()) continue;
        ASSERT_TRUE(b.contains(it.key())) << where << "." << it.key();
        (*this)(it.value(), b[it.key()], where + "." + it.key());
      }
      for (auto it = b.begin(); it != b.end(); ++it)
        if (std::find(skip.begin(), skip.end(), it.key()) == skip.end()) {
          EXPECT_TRUE(a.contains(it.key())) << where << "." << it.key() << " only in the bundled file";
        }
    } else if (a.is_array()) {
      ASSERT_EQ(a.size(), b.size()) << where;
      for (size_t i = 0; i < a.size(); ++i) (*this)(a[i], b[i], where + "[" + std::to_string(i) + "]");
    } else {
      EXPECT_EQ(a, b) << where;
    }
  }
};

TEST(SynthRegeneration, ReproducesBundledPointsAndTruth) {
  const fs::path dir = fs::temp_directory_path() / ("flywheel_regen_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string bundled = Src("datasets/d12_testbed");
  json cfg = json::parse(Slurp(Src("configs/synth/d12_testbed_table32.json")));
  cfg["truth_engine"] = fs::weakly_canonical(Src("configs/d12_testbed.json")).string();
  json pts = json::array({cfg["points"][0], cfg["points"][1]});
  cfg["points"] = pts;
  cfg.erase("spacing_model");
  {
    std::ofstream f(dir / "cfg.json");
    f << cfg.dump(1);
  }
  std::string err;
  ASSERT_EQ(
      RunCli("synth " + Q((dir / "cfg.json").string()) + " --out " + Q((dir / "out").string()) + " --quiet", &err), 0)
      << err;
  Compare truth_cmp, raw_cmp, point_cmp;
  point_cmp.skip = {"imported_from"};
  for (const auto& p : pts) {
    const std::string name = p["name"];
    // Truth: every number (speeds, pressure, spacing errors, friction, load).
    truth_cmp(json::parse(Slurp((dir / "out/truth" / (name + ".json")).string())),
              json::parse(Slurp(bundled + "/truth/" + name + ".json")), "truth/" + name);
    // Raw metadata and every channel's values.
    raw_cmp(json::parse(Slurp((dir / "out/raw" / (name + ".json")).string())),
            json::parse(Slurp(bundled + "/raw/" + name + ".json")), "raw/" + name);
    const flywheel::DatFile a = flywheel::ReadDat((dir / "out/raw" / (name + ".DAT")).string());
    const flywheel::DatFile b = flywheel::ReadDat(bundled + "/raw/" + name + ".DAT");
    ASSERT_EQ(a.channels.size(), b.channels.size());
    for (size_t c = 0; c < a.channels.size(); ++c) {
      ASSERT_EQ(a.channels[c].name, b.channels[c].name);
      ASSERT_EQ(a.channels[c].values.size(), b.channels[c].values.size()) << a.channels[c].name;
      raw_cmp(json(a.channels[c].values), json(b.channels[c].values), name + ".DAT:" + a.channels[c].name);
    }
    // Points: the regenerated raw record imported with the bundled spacing compensation.
    const std::string out = (dir / (name + ".point.json")).string();
    ASSERT_EQ(
        RunCli("import " + Q((dir / "out/raw" / (name + ".json")).string()) +
                   " --engine configs/d12_testbed.json --spacing " + Q(bundled + "/spacing.json") + " --out " + Q(out),
               &err),
        0)
        << err;
    json mine = json::parse(Slurp(out)), theirs = json::parse(Slurp(bundled + "/points/" + name + ".json"));
    // The CLI import records the spacing file it was given; the campaign names its own.
    EXPECT_EQ(mine["provenance"]["spacing_compensation"], bundled + "/spacing.json");
    mine["provenance"].erase("spacing_compensation");
    theirs["provenance"].erase("spacing_compensation");
    point_cmp(mine, theirs, "points/" + name);
  }
  std::printf(
      "[regen] truth: %lld numbers, worst relative difference %.3g; raw: %lld numbers, worst %.3g; "
      "points: %lld numbers, worst %.3g\n",
      truth_cmp.numbers, truth_cmp.worst, raw_cmp.numbers, raw_cmp.worst, point_cmp.numbers, point_cmp.worst);
  EXPECT_GT(truth_cmp.numbers, 4000);
  EXPECT_GT(raw_cmp.numbers, 100000);
  EXPECT_GT(point_cmp.numbers, 4000);
  fs::remove_all(dir);
}

// The whole config (27 points, ~10 s) into a temp folder: every points/, truth/ and raw/
// JSON and spacing.json — the motored record's spacing estimate with d12_simple, and the
// fired points imported with it — as bundled, to 1e-9 relative.
TEST(SynthRegeneration, FullCampaignReproducesSpacingAndAllPoints) {
  const fs::path dir = fs::temp_directory_path() / ("flywheel_regen_full_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string bundled = Src("datasets/d12_testbed");
  std::string err;
  ASSERT_EQ(
      RunCli("synth configs/synth/d12_testbed_table32.json --out " + Q((dir / "out").string()) + " --quiet", &err), 0)
      << err;
  Compare cmp;
  cmp(json::parse(Slurp((dir / "out/spacing.json").string())), json::parse(Slurp(bundled + "/spacing.json")),
      "spacing.json");
  cmp(json::parse(Slurp((dir / "out/campaign.json").string())), json::parse(Slurp(bundled + "/campaign.json")),
      "campaign.json");
  const json camp = json::parse(Slurp(bundled + "/campaign.json"));
  ASSERT_EQ(camp["points"].size(), 27u);
  for (const auto& p : camp["points"])
    for (const char* key : {"file", "truth", "raw"}) {
      const std::string rel = p[key];
      cmp(json::parse(Slurp((dir / "out" / rel).string())), json::parse(Slurp(bundled + "/" + rel)), rel);
    }
  std::printf("[regen] full campaign: %lld numbers, worst relative difference %.3g\n", cmp.numbers, cmp.worst);
  EXPECT_GT(cmp.numbers, 200000);
  fs::remove_all(dir);
}

}  // namespace
