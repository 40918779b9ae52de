// The bad-input regression suite (issue 16): one or more cases per class of bad input the
// hostile-input study found. Each case asserts the exit code, that the message names the
// file or key and what was expected, that nothing was written and that the inputs' bytes
// are unchanged. Inputs are copied into a temporary folder, so a regression cannot harm
// the bundled files.
#include <gtest/gtest.h>
#include <signal.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <thread>

#include "estimator/fit_config.h"
#include "estimator/report.h"
#include "io/json_reader.h"
#include "io/paths.h"
#include "test_utilities.h"

namespace {

namespace fs = std::filesystem;
using flywheel_test::CliResult;
using flywheel_test::Q;
using flywheel_test::ReadText;
using flywheel_test::RunFlywheel;
using flywheel_test::Src;
using json = nlohmann::json;

std::map<std::string, std::string> Snap(const fs::path& dir) {
  std::map<std::string, std::string> m;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    if (!e.is_directory()) m[fs::relative(e.path(), dir).string()] = ReadText(e.path().string());
  return m;
}

void WriteText(const fs::path& p, const std::string& s) {
  fs::create_directories(p.parent_path());
  std::ofstream f(p, std::ios::binary);
  f << s;
}

json ReadJson(const std::string& p) {
  return json::parse(ReadText(p));
}

class Hardening : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() / ("flywheel_hard_" + std::to_string(::getpid()) + "_" +
                                        ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string P(const std::string& rel) const { return (dir_ / rel).string(); }
  // A copy of the simple-truth campaign (points and raw records) under dir_/c.
  void CopyCampaign() { fs::copy(Src("datasets/d12_simple_truth"), dir_ / "c", fs::copy_options::recursive); }
  // Runs the command and checks: exit code, every needle in stderr, and that dir_
  // (inputs and would-be outputs) is byte for byte as it was.
  CliResult Refused(const std::string& args, int code, std::initializer_list<std::string> needles) {
    const auto before = Snap(dir_);
    const CliResult r = RunFlywheel(args);
    EXPECT_EQ(r.code, code) << args << "\n" << r.err << r.out;
    for (const auto& n : needles) EXPECT_NE(r.err.find(n), std::string::npos) << "'" << n << "' not in: " << r.err;
    EXPECT_EQ(r.err.find("json.exception"), std::string::npos) << r.err;
    EXPECT_EQ(r.err.find("filesystem error"), std::string::npos) << r.err;
    EXPECT_TRUE(Snap(dir_) == before) << "files changed by: " << args;
    return r;
  }
  fs::path dir_;
};

const std::string kOp = " --op " + Src("configs/operating_points/d12_1500rpm_1700Nm.json");

// ---- class 1: data loss -------------------------------------------------------------
TEST_F(Hardening, SynthNeverDeletesAFolderOfOtherFilesOrAPlainFile) {
  WriteText(dir_ / "D/notes.txt", "mine");
  WriteText(dir_ / "F", "a plain file");
  Refused("synth configs/synth/d12_simple_truth.json --out " + Q(P("D")), 2, {P("D"), "--out", "--force", "notes.txt"});
  Refused("synth configs/synth/d12_simple_truth.json --out " + Q(P("F")), 2, {P("F"), "a folder path"});
}

TEST_F(Hardening, SynthOutIsNotTheCurrentFolder) {
  const fs::path parent = fs::path(Src("")).parent_path().parent_path();
  Refused("synth configs/synth/d12_simple_truth.json --out .", 2, {"current folder"});
  for (const auto& e : fs::directory_iterator(parent))
    EXPECT_EQ(e.path().filename().string().find(".staging"), std::string::npos) << e.path();
}

TEST_F(Hardening, AnOutputThatIsAnInputIsRefusedBeforeAnyWork) {
  fs::copy(Src("configs/d12_simple.json"), dir_ / "E.json");
  CopyCampaign();
  const std::string raw = P("c/raw/1500rpm_100pct.json");
  Refused("simulate " + Q(P("E.json")) + kOp + " --out " + Q(P("E")), 2, {P("E.json"), "inputs"});
  Refused("simulate " + Q(P("E.json")) + kOp + " --out " + Q(P("E")) + " --force", 2, {"inputs"});
  Refused("modal " + Q(P("E.json")) + " --out " + Q(P("E.json")) + " --force", 2, {P("E.json"), "--out"});
  fs::create_hard_link(dir_ / "E.json", dir_ / "E_link.json");
  fs::create_symlink(dir_ / "E.json", dir_ / "E_sym.json");
  Refused("modal " + Q(P("E.json")) + " --out " + Q(P("E_link.json")) + " --force", 2, {"a link to one of them"});
  Refused("modal " + Q(P("E.json")) + " --out " + Q(P("E_sym.json")) + " --force", 2, {"inputs"});
  Refused("import " + Q(raw) + " --engine configs/d12_simple.json --out " + Q(raw) + " --force", 2, {raw, "inputs"});
  Refused("spacing " + Q(raw) + " --engine configs/d12_simple.json --out " + Q(raw), 2, {raw});
  // An input named inside a config: the fit's campaign lies inside the output folder.
  json fit = ReadJson(Src("tests/data/fit_small_truth.json"));
  fit["engine"] = Src("configs/d12_simple.json");
  fit["data"]["campaign"] = P("c/campaign.json");
  WriteText(dir_ / "fit.json", fit.dump());
  Refused("fit " + Q(P("fit.json")) + " --out " + Q(P("c")) + " --force", 2, {"holds none of the command's inputs"});
  json chk = ReadJson(Src("tests/data/check_small_truth.json"));
  chk["fit"] = P("fit.json");
  WriteText(dir_ / "C.json", chk.dump());
  Refused("check " + Q(P("C.json")) + " --junit " + Q(P("C.json")), 2, {P("C.json"), "--junit"});
  Refused("check " + Q(P("C.json")) + " --junit " + Q(P("c/points/1500rpm_100pct.json")) + " --force", 2, {"inputs"});
}

TEST_F(Hardening, NoClobberWithoutForce) {
  WriteText(dir_ / "modes.json", "keep me");
  Refused("modal configs/d12_simple.json --out " + Q(P("modes.json")), 2, {P("modes.json"), "--force"});
  WriteText(dir_ / "diag/notes.txt", "mine");
  Refused("diagnose configs/diagnose/d12_testbed.json --quiet --out " + Q(P("diag")), 2, {P("diag"), "notes.txt"});
  Refused("sensitivity configs/d12_simple.json --out " + Q(P("diag")), 2, {P("diag"), "notes.txt"});
  const CliResult r = RunFlywheel("modal configs/d12_simple.json --out " + Q(P("modes.json")) + " --force");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(ReadJson(P("modes.json")).contains("undamped_modes"));
}

TEST_F(Hardening, FitFolderIsReplacedWholeOnlyWhenItIsAFitFolder) {
  const std::string out = P("fit_out");
  const CliResult a = RunFlywheel("fit tests/data/fit_small_truth.json --quiet --out " + Q(out));
  ASSERT_EQ(a.code, 0) << a.err;
  for (const char* f : {"fit.json", "fit_parameters.csv", "fit_points.csv", "fit_traces.csv", ".flywheel-output.json"})
    EXPECT_TRUE(fs::exists(fs::path(out) / f)) << f;
  // A second run replaces its own folder; no staging folder is left beside it.
  const CliResult b = RunFlywheel("fit tests/data/fit_small_truth.json --quiet --out " + Q(out));
  ASSERT_EQ(b.code, 0) << b.err;
  for (const auto& e : fs::directory_iterator(dir_)) EXPECT_EQ(e.path().filename().string(), "fit_out");
  // A file the fit did not write makes the folder someone else's.
  WriteText(fs::path(out) / "mine.txt", "x");
  Refused("fit tests/data/fit_small_truth.json --quiet --out " + Q(out), 2, {"mine.txt", "--force"});
}

// ---- class 2: crashes --------------------------------------------------------------------
TEST_F(Hardening, DeepNestingIsRefusedWithoutACrash) {
  WriteText(dir_ / "deep.json", std::string(100000, '[') + std::string(100000, ']'));
  Refused("modal " + Q(P("deep.json")), 2, {P("deep.json"), "nested at most"});
  std::string obj;
  for (int i = 0; i < 100000; ++i) obj += "{\"a\":";
  obj += "1" + std::string(100000, '}');
  WriteText(dir_ / "deep2.json", obj);
  Refused("print-config " + Q(P("deep2.json")), 2, {P("deep2.json"), "nested at most"});
}

TEST_F(Hardening, ImportStepZeroAndEmptySpeedArrays) {
  CopyCampaign();
  Refused("import " + Q(P("c/raw/1500rpm_100pct.json")) + " --engine configs/d12_simple.json --step-deg 0 --out " +
              Q(P("x.json")),
          2, {"--step-deg"});
  json pt = ReadJson(P("c/points/1500rpm_100pct.json"));
  for (auto& s : pt["speed"]) s["theta_deg"] = s["speed_rpm"] = s["sigma_rpm"] = s["floor_rpm"] = json::array();
  WriteText(dir_ / "empty.json", pt.dump());
  json fit = ReadJson(Src("tests/data/fit_small_truth.json"));
  fit["engine"] = Src("configs/d12_simple.json");
  fit["data"] = {{"files", {P("empty.json")}}};
  WriteText(dir_ / "fit.json", fit.dump());
  Refused("fit " + Q(P("fit.json")), 2, {P("empty.json"), "theta_deg", "samples"});
  json chk = ReadJson(Src("tests/data/check_small_truth.json"));
  chk["fit"] = P("fit.json");
  chk["thresholds"].erase("max_holdout_rms_rpm");
  WriteText(dir_ / "C.json", chk.dump());
  Refused("check " + Q(P("C.json")), 2, {P("empty.json")});
}

// ---- class 3: silent wrong results ------------------------------------------------------------
TEST_F(Hardening, ImportCrossChecksTheMeanSpeed) {
  CopyCampaign();
  const std::string raw = P("c/raw/1500rpm_100pct.json");
  json r = ReadJson(raw);
  r["s6"]["bores"] = 7;
  WriteText(dir_ / "c/raw/bores7.json", r.dump());
  Refused("import " + Q(P("c/raw/bores7.json")) + " --engine configs/d12_simple.json --out " + Q(P("x.json")), 2,
          {P("c/raw/bores7.json"), "s6.bores", "mean_values.speed_rpm"});
}

TEST_F(Hardening, UnknownScalerAndTimebaseStrings) {
  CopyCampaign();
  json r = ReadJson(P("c/raw/1500rpm_100pct.json"));
  json a = r, b = r;
  a["rotec"]["scaler"] = "magic";
  b["pressure"]["timebase"] = "s6";
  WriteText(dir_ / "c/raw/a.json", a.dump());
  WriteText(dir_ / "c/raw/b.json", b.dump());
  Refused("import " + Q(P("c/raw/a.json")) + " --engine configs/d12_simple.json --out " + Q(P("x.json")), 2,
          {"rotec.scaler", "extrapolate"});
  Refused("import " + Q(P("c/raw/b.json")) + " --engine configs/d12_simple.json --out " + Q(P("x.json")), 2,
          {"pressure.timebase"});
}

TEST_F(Hardening, SpacingFilesAreCheckedAndRecorded) {
  CopyCampaign();
  const std::string raw = P("c/raw/1500rpm_100pct.json");
  const std::string args = "import " + Q(raw) + " --engine configs/d12_testbed.json --out " + Q(P("x.json"));
  Refused(args + " --spacing " + Q(P("c/campaign.json")), 2, {P("c/campaign.json")});
  json sp = ReadJson(Src("datasets/d12_testbed/spacing.json"));
  json bad = sp;
  bad["s6"]["correction_rad"] = json::array({0.0, 0.0});
  bad["s6"].erase("marks_per_rev");
  WriteText(dir_ / "bad_spacing.json", bad.dump());
  Refused(args + " --spacing " + Q(P("bad_spacing.json")), 2, {P("bad_spacing.json"), "s6.correction_rad"});
  // The reader's own checks: the format tag, a correction too large to be a spacing error,
  // a mark count that disagrees with the corrections.
  json wrong_format = sp;
  wrong_format["format"] = "flywheel-raw/1";
  WriteText(dir_ / "wrong_format.json", wrong_format.dump());
  Refused(args + " --spacing " + Q(P("wrong_format.json")), 2,
          {P("wrong_format.json"), "format", "flywheel-spacing/1"});
  json too_large = sp;
  too_large["s6"]["correction_rad"][3] = 0.5;
  WriteText(dir_ / "too_large.json", too_large.dump());
  Refused(args + " --spacing " + Q(P("too_large.json")), 2, {P("too_large.json"), "s6.correction_rad[3]", "0.1 rad"});
  json wrong_count = sp;
  wrong_count["s6"]["marks_per_rev"] = wrong_count["s6"]["correction_rad"].size() + 1;
  WriteText(dir_ / "wrong_count.json", wrong_count.dump());
  Refused(args + " --spacing " + Q(P("wrong_count.json")), 2, {P("wrong_count.json"), "s6.marks_per_rev"});
  // A good one leaves its trace in the provenance.
  WriteText(dir_ / "spacing.json", sp.dump());
  const CliResult ok = RunFlywheel(args + " --spacing " + Q(P("spacing.json")));
  ASSERT_EQ(ok.code, 0) << ok.err;
  EXPECT_EQ(ReadJson(P("x.json"))["provenance"]["spacing_compensation"], P("spacing.json"));
}

TEST_F(Hardening, SpacingRefusesAFiredRecord) {
  CopyCampaign();
  Refused("spacing " + Q(P("c/raw/1500rpm_100pct.json")) + " --engine configs/d12_simple.json --out " + Q(P("s.json")),
          2, {P("c/raw/1500rpm_100pct.json"), "motored"});
}

TEST_F(Hardening, PointDatasetAnglesAreValidated) {
  CopyCampaign();
  const json pt = ReadJson(P("c/points/1500rpm_100pct.json"));
  auto expect_refused = [&](const json& p, const std::string& needle) {
    WriteText(dir_ / "p.json", p.dump());
    const auto before = Snap(dir_);
    try {
      flywheel::ReadPoint(P("p.json"));
      ADD_FAILURE() << "accepted: " << needle;
    } catch (const flywheel::InputError& e) {
      EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
      EXPECT_EQ(e.file(), P("p.json"));
    }
    EXPECT_TRUE(Snap(dir_) == before);
  };
  json a = pt;
  a["speed"][0]["theta_deg"][3] = 725.0;
  expect_refused(a, "theta_deg[3]");
  json b = pt;
  std::swap(b["speed"][0]["theta_deg"][3], b["speed"][0]["theta_deg"][4]);
  expect_refused(b, "increasing angles");
  json c = pt;
  c["speed"][0]["interval_deg"] = 3.0;
  expect_refused(c, "interval_deg");
  json d = pt;
  d["pressure"][0]["pressure_bar"][10] = -2.0;
  expect_refused(d, "pressure_bar[10]");
}

TEST_F(Hardening, PressureDatasetWithoutTheNamedCylinder) {
  CopyCampaign();
  WriteText(dir_ / "op.json", json({{"speed_rpm", 1500},
                                    {"load_torque", 1000},
                                    {"pressure", {{"dataset", P("c/points/1500rpm_100pct.json")}, {"cylinder", 3}}}})
                                  .dump());
  Refused("simulate configs/d12_simple.json --op " + Q(P("op.json")), 2, {"cylinder 3"});
}

TEST_F(Hardening, DuplicateKeysNameBothPositions) {
  WriteText(dir_ / "dup.json", "{\n \"rtol\": 1e-8,\n \"rtol\": 1e-6\n}\n");
  Refused("simulate configs/d12_simple.json --solver " + Q(P("dup.json")), 2,
          {P("dup.json"), "\"rtol\" twice", "line 2", "line 3"});
}

TEST_F(Hardening, NamesThatWouldBreakCsvHeaders) {
  json e = ReadJson(Src("configs/d12_simple.json"));
  for (const std::string bad : {"fly,wheel", "fly\"wheel", "fly\nwheel", ""}) {
    json x = e;
    x["masses"][0]["name"] = bad;
    x.erase("default_operating_point");
    WriteText(dir_ / "E.json", x.dump());
    Refused("modal " + Q(P("E.json")), 2, {P("E.json"), "masses[0].name"});
  }
  json y = e;
  y["name"] = "";
  y.erase("default_operating_point");
  WriteText(dir_ / "E.json", y.dump());
  Refused("modal " + Q(P("E.json")), 2, {P("E.json"), ": name"});
}

TEST_F(Hardening, APointOfAnotherEngineIsAWarningInTheOutput) {
  const std::string out = P("f");
  const CliResult r =
      RunFlywheel("fit configs/fits/d12_testbed_simple.json --quiet --max-iterations 1 --out " + Q(out));
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = ReadJson(out + "/fit.json");
  bool found = false;
  for (const auto& w : j["warnings"])
    found |= w.get<std::string>().find("recorded on engine 'd12_testbed' are fitted with engine 'd12_simple'") !=
             std::string::npos;
  EXPECT_TRUE(found) << j["warnings"].dump();
}

// ---- class 4: the CI gate -------------------------------------------------------------------------
TEST_F(Hardening, GateThresholdsThatCannotBeTested) {
  json chk = ReadJson(Src("tests/data/check_small_truth.json"));
  chk["fit"] = Src("tests/data/fit_small_truth.json");
  json a = chk;
  json fit = ReadJson(Src("tests/data/fit_small_truth.json"));
  fit["engine"] = Src("configs/d12_simple.json");
  fit["data"]["campaign"] = Src("datasets/d12_simple_truth/campaign.json");
  fit["data"].erase("holdout");
  WriteText(dir_ / "fit.json", fit.dump());
  a["fit"] = P("fit.json");
  WriteText(dir_ / "a.json", a.dump());
  Refused("check " + Q(P("a.json")) + " --junit " + Q(P("j.xml")), 2, {P("a.json"), "max_holdout_rms_rpm"});
  json b = chk;
  b["thresholds"] = json::object();
  WriteText(dir_ / "b.json", b.dump());
  Refused("check " + Q(P("b.json")) + " --junit " + Q(P("j.xml")), 2,
          {P("b.json"), "thresholds", "at least one threshold"});
}

TEST(HardeningGate, AThresholdNoBlockTestedFails) {
  flywheel::CheckSpec c;
  c.require_convergence = false;
  c.max_holdout_rms_rpm = 1.0;
  c.max_rms_rpm = 1.0;
  flywheel::FitResult r;
  flywheel::BlockReport fitted;
  fitted.ok = true;
  fitted.holdout = false;
  fitted.rms_rpm = 0.1;
  fitted.samples = 10;
  r.blocks = {fitted};
  const auto o = flywheel::EvaluateChecks(c, r);
  bool holdout_failed = false;
  for (const auto& x : o)
    if (x.name == "holdout_rms") holdout_failed = !x.passed && x.detail.find("not evaluated") != std::string::npos;
  EXPECT_TRUE(holdout_failed);
}

// ---- class 5: self-contradictions ---------------------------------------------------------------
TEST_F(Hardening, ImportStepsThatDoNotDivideTheCycle) {
  CopyCampaign();
  for (const char* step : {"7", "720", "1e-4", "-1"})
    Refused("import " + Q(P("c/raw/1500rpm_100pct.json")) + " --engine configs/d12_simple.json --step-deg " + step +
                " --out " + Q(P("x.json")),
            2, {"--step-deg"});
}

TEST_F(Hardening, EmptyOutputPrefixWritesNothing) {
  const fs::path src(Src(""));
  const CliResult r = RunFlywheel("simulate configs/d12_simple.json --out ''");
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_FALSE(fs::exists(src / ".json"));
  EXPECT_FALSE(fs::exists(src / ".csv"));
  const CliResult r2 = RunFlywheel("simulate configs/d12_simple.json --out " + Q(P("")) + "/");
  EXPECT_EQ(r2.code, 2) << r2.err;
  EXPECT_TRUE(fs::is_empty(dir_));
}

// ---- class 6: outputs checked before the work ------------------------------------------------------
TEST_F(Hardening, UnwritableOutputsFailBeforeTheWork) {
  // No work ran: with progress on, a fit prints one "fit: iter" line per iteration and a
  // sensitivity study one "sensitivity: [k/n]" line per point before anything is written;
  // a refusal before the work prints neither. (Not a timing bound: under the sanitizers
  // on a loaded machine the four refusals alone took 11 s.)
  auto no_work = [](const CliResult& r) {
    EXPECT_EQ(r.err.find("fit: iter"), std::string::npos) << r.err;
    EXPECT_EQ(r.err.find("sensitivity: ["), std::string::npos) << r.err;
  };
  no_work(Refused("fit tests/data/fit_small_truth.json --out /proc/x", 2, {"/proc/x", "--out"}));
  no_work(Refused("check tests/data/check_small_truth.json --junit /proc/x/j.xml", 2, {"/proc/x/j.xml", "--junit"}));
  no_work(Refused("sensitivity configs/d12_simple.json --out /proc/x", 2, {"/proc/x", "--out"}));
  no_work(Refused("simulate configs/d12_simple.json --out /proc/x/y", 2, {"/proc/x/y.json"}));
}

// ---- class 7: unbounded resources --------------------------------------------------------------------
TEST_F(Hardening, LimitsAreCheckedUpFront) {
  Refused("simulate configs/d12_simple.json --step-deg 1e-4", 2, {"--step-deg"});
  json e = ReadJson(Src("configs/d12_simple.json"));
  e.erase("default_operating_point");
  e.erase("cylinders");
  e.erase("firing_order");
  e["masses"] = json::array();
  e["elements"] = json::array();
  for (int i = 0; i < 2009; ++i) {
    e["masses"].push_back({{"name", "m" + std::to_string(i)}, {"inertia", 0.1}});
    if (i)
      e["elements"].push_back(
          {{"from", "m" + std::to_string(i - 1)}, {"to", "m" + std::to_string(i)}, {"stiffness", 1e6}});
  }
  e["load_mass"] = e["encoder_mass"] = "m0";
  WriteText(dir_ / "chain.json", e.dump());
  Refused("modal " + Q(P("chain.json")), 2, {P("chain.json"), "masses", "at most"});
  WriteText(dir_ / "huge.json", "{\"rtol\": 1e400}");
  Refused("simulate configs/d12_simple.json --solver " + Q(P("huge.json")), 2, {P("huge.json"), "rtol", "1e400"});
}

// ---- class 8: exit classes --------------------------------------------------------------------------
TEST_F(Hardening, InputProblemsExitTwoNotThree) {
  json fit = ReadJson(Src("tests/data/fit_small_truth.json"));
  fit["engine"] = Src("configs/d12_simple.json");
  fit["data"]["campaign"] = Src("datasets/d12_simple_truth/campaign.json");
  json a = fit;
  a["options"] = {{"function_tolerance", -1}};
  WriteText(dir_ / "a.json", a.dump());
  Refused("fit " + Q(P("a.json")), 2, {P("a.json"), "options.function_tolerance"});
  json b = fit;
  b["data"] = {{"campaign", Src("datasets/d12_simple_truth/campaign.json")},
               {"points", json::array()},
               {"holdout", {"1500rpm_100pct", "1900rpm_100pct"}}};
  WriteText(dir_ / "b.json", b.dump());
  Refused("fit " + Q(P("b.json")), 2, {P("b.json"), "held out"});
  WriteText(dir_ / "plain", "x");
  Refused("synth configs/synth/d12_simple_truth.json --out " + Q(P("plain/sub")), 2, {"plain"});
}

// ---- class 9: summary figures on the solution ---------------------------------------------------------
TEST(HardeningSimulate, PeakToPeakDoesNotDependOnTheDisplayGrid) {
  std::vector<double> p2p;
  for (const char* step : {"1", "30", "720"}) {
    const CliResult r = RunFlywheel(std::string("simulate configs/d12_simple.json --json --step-deg ") + step);
    ASSERT_EQ(r.code, 0) << r.err;
    p2p.push_back(json::parse(r.out)["speed_peak_to_peak_rpm"].get<double>());
  }
  EXPECT_GT(p2p[0], 10.0);
  EXPECT_NEAR(p2p[1], p2p[0], 1e-6 * p2p[0]);
  EXPECT_NEAR(p2p[2], p2p[0], 1e-6 * p2p[0]);
}

// ---- class 10: kill -9 -------------------------------------------------------------------------------
TEST_F(Hardening, StaleTemporariesOfKilledRunsAreRemoved) {
  // A dead process id: fork a child that exits at once.
  const pid_t child = fork();
  if (child == 0) _exit(0);
  int st = 0;
  waitpid(child, &st, 0);
  const std::string dead = std::to_string(child);
  WriteText(dir_ / (".modes.json.tmp-" + dead + "-0"), "half");
  WriteText(dir_ / (".modes.json.tmp" + dead), "half, old style");
  WriteText(dir_ / ("keep.tmp-" + dead), "not ours");
  const CliResult r = RunFlywheel("modal configs/d12_simple.json --out " + Q(P("modes.json")));
  ASSERT_EQ(r.code, 0) << r.err;
  std::set<std::string> names;
  for (const auto& e : fs::directory_iterator(dir_)) names.insert(e.path().filename().string());
  EXPECT_EQ(names, (std::set<std::string>{"modes.json", "keep.tmp-" + dead}));
}

TEST_F(Hardening, SynthKilledMidWayLeavesTheOldFolderAndNoLitterAfterTheNextRun) {
  const std::string out = P("camp");
  const std::string cmd =
      std::string(FLYWHEEL_CLI) + " synth " + Src("configs/synth/d12_simple_truth.json") + " --quiet --out " + out;
  ASSERT_EQ(std::system((cmd + " > /dev/null 2>&1").c_str()), 0);
  const auto first = Snap(out);
  // Kill a second run part-way (it takes a few seconds).
  const pid_t pid = fork();
  if (pid == 0) {
    execl("/bin/sh", "sh", "-c", ("exec " + cmd + " > /dev/null 2>&1").c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  // Kill it once its staging folder exists (it is writing then).
  bool staging = false;
  for (int k = 0; k < 600 && !staging; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    for (const auto& e : fs::directory_iterator(dir_))
      staging |= e.path().filename().string().rfind(".camp.staging", 0) == 0;
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  kill(pid, SIGKILL);
  EXPECT_TRUE(staging) << "the second run never started writing";
  int st = 0;
  waitpid(pid, &st, 0);
  EXPECT_TRUE(Snap(out) == first);  // the folder is the complete old one
  // The next run cleans the killed run's staging folder.
  ASSERT_EQ(std::system((cmd + " > /dev/null 2>&1").c_str()), 0);
  std::set<std::string> names;
  for (const auto& e : fs::directory_iterator(dir_)) names.insert(e.path().filename().string());
  EXPECT_EQ(names, (std::set<std::string>{"camp"}));
  EXPECT_TRUE(Snap(out) == first);  // deterministic: the same bytes again
}

TEST(HardeningGitignore, TemporariesAreIgnored) {
  const std::string g = ReadText(Src(".gitignore"));
  EXPECT_NE(g.find(".*.tmp*"), std::string::npos);
  EXPECT_NE(g.find(".*.staging*"), std::string::npos);
}

// ---- class 12: minor silent acceptance -----------------------------------------------------------------
TEST_F(Hardening, MinorSilentAcceptances) {
  json op = ReadJson(Src("configs/operating_points/d12_1500rpm_1700Nm.json"));
  op["pressure"]["file"] = Src("datasets/mendes2008/pressure_data.csv");
  json a = op;
  a["friction_scale"] = 2.0;
  WriteText(dir_ / "a.json", a.dump());
  Refused("simulate configs/d12_simple.json --op " + Q(P("a.json")), 2, {P("a.json"), "friction_scale"});
  json b = op;
  b["pressure"]["firing_tdc_deg"] = 1e6;
  WriteText(dir_ / "b.json", b.dump());
  Refused("simulate configs/d12_simple.json --op " + Q(P("b.json")), 2, {P("b.json"), "pressure.firing_tdc_deg"});
  // A third CSV column.
  std::string csv = ReadText(Src("datasets/mendes2008/pressure_data.csv"));
  const auto nl = csv.find('\n', csv.find('\n') + 1);
  csv.insert(nl, ";7");
  WriteText(dir_ / "p.csv", csv);
  json c = op;
  c["pressure"]["file"] = P("p.csv");
  WriteText(dir_ / "c.json", c.dump());
  Refused("simulate configs/d12_simple.json --op " + Q(P("c.json")), 2,
          {P("p.csv"), "line 2", "exactly two fields separated by ';'"});
  for (const char* rtol : {"0.5", "1e-20"}) {
    WriteText(dir_ / "s.json", std::string("{\"rtol\": ") + rtol + "}");
    Refused("simulate configs/d12_simple.json --solver " + Q(P("s.json")), 2, {P("s.json"), "rtol"});
  }
  const std::string trace = P("t.csv");
  WriteText(trace, "theta_deg,speed_rpm\n");
  Refused("orders " + Q(trace) + " --max-order 0", 2, {"--max-order"});
  json sy = ReadJson(Src("configs/synth/d12_simple_truth.json"));
  sy["truth_engine"] = Src("configs/d12_simple.json");
  sy["points"] = json::array();
  WriteText(dir_ / "sy.json", sy.dump());
  Refused("synth " + Q(P("sy.json")) + " --out " + Q(P("o")), 2, {P("sy.json"), "points"});
  Refused("fit tests/data/fit_small_truth.json --max-iterations 2.5", 2, {"--max-iterations"});
  const CliResult h = RunFlywheel("simulate -h");
  EXPECT_EQ(h.code, 0);
  EXPECT_NE(h.out.find("usage: flywheel simulate"), std::string::npos);
}

// ---- crashes the fuzzers found, kept as regression cases ----------------------------------------------
TEST_F(Hardening, FuzzFoundPressureTraceOfFourSamplesClosingAt720) {
  // fuzz/pressure_csv: four samples, the last at 720 deg, left three after the closure
  // and an exception from the interpolation instead of an input error.
  WriteText(dir_ / "p.csv", "0; 0.26\n28.0; 0.85\n543.2; 0.70\n720; 0.25\n");
  flywheel::TraceOptions t;
  t.file = P("p.csv");
  t.delimiter = ';';
  t.closure = "mean";
  t.pressure_unit = "MPa";
  try {
    flywheel::LoadPressureTrace(t);
    ADD_FAILURE() << "accepted";
  } catch (const flywheel::InputError& e) {
    EXPECT_EQ(e.file(), P("p.csv"));
    EXPECT_NE(std::string(e.what()).find("at least 4"), std::string::npos) << e.what();
  }
}

// ---- the JSON reader itself ----------------------------------------------------------------------------
TEST(HardeningJson, ReaderMessagesNameThePlaceNeverTheLibrary) {
  auto msg = [](const std::string& text) {
    try {
      flywheel::ParseJsonText(text, "f.json");
    } catch (const flywheel::InputError& e) {
      return std::string(e.what());
    }
    return std::string("accepted");
  };
  EXPECT_NE(msg("{\"a\": [1, 2,, 3]}").find("f.json: expected valid JSON, found a syntax error at line 1, column 13"),
            std::string::npos)
      << msg("{\"a\": [1, 2,, 3]}");
  EXPECT_NE(msg("{\"a\": {\"b\": [0, 1e999]}}").find("a.b[1]"), std::string::npos);
  EXPECT_NE(msg("{\"a\": 1, \"b\": {\"c\": 1, \"c\": 2}}").find("b.c"), std::string::npos);
  EXPECT_NE(msg("{\"a\\u0062\": 1, \"ab\": 2}").find("twice"), std::string::npos);
  EXPECT_EQ(msg("{\"a\": \"{[\\\"\", \"b\": [{\"a\": 1}, {\"a\": 2}]}"), "accepted");
  EXPECT_EQ(msg(std::string(64, '[') + std::string(64, ']')), "accepted");
  EXPECT_NE(msg(std::string(65, '[') + std::string(65, ']')).find("nested at most 64"), std::string::npos);
}

}  // namespace
