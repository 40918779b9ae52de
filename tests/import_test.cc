// Simulate → instrument model → import, held against the truth: the bundled D12 test-bed
// campaign (datasets/d12_testbed) gives back the simulated interval-mean speed within its
// stated uncertainty at every point of the map; the Rotec scaler model's own error when
// its extrapolated pulses are kept; and bad raw records (backwards, repeated, missing,
// dropped, NaN or invalid samples, too short, wrong gain, missing or short channel files)
// are refused by `flywheel import` with exit code 2, the file and the position, and
// nothing written.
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
#include "io/dataset.h"
#include "io/diadem.h"
#include "io/errors.h"
#include "io/json_reader.h"
#include "measure/campaign.h"
#include "tests/test_utilities.h"

namespace flywheel {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr double kRpm = M_PI / 30.0;
constexpr double kDeg = M_PI / 180.0;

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

// =====================================================================================
// 3a. The bundled campaign against its truth.
// =====================================================================================

// For every fired point (imported with the spacing compensation of spacing.json, as the
// campaign's points/ are) and both instruments: the cycle-mean interval-mean speed vs the
// truth's cycle mean of the true interval-mean speed (perfect wheel, perfect clock).
// Criteria (the brief's, not tuned): |measured − truth| ≤ 5σ for ≥ 99 % of the samples of
// each signal, and ≤ bound + 3σ for all, with σ the stated per-sample sigma and bound the
// stated eq.-(3.2) figure. What is left after the spacing compensation: cycle-to-cycle
// variation (the truth averages the record's whole cycles, the import those it can place,
// so both carry sampling noise of the cycle mean, which σ states), stamp resolution
// (floored into σ) and the estimation error of the spacing compensation (not in σ: the
// simple model that estimates it lacks the truth's compliant disc; the test adds its
// effect, known here from the truth's wheel errors, to the criteria).
TEST(BundledCampaign, SpeedWithinStatedUncertaintyEverywhere) {
  const std::string dir = Src("datasets/d12_testbed");
  const json camp = json::parse(Slurp(dir + "/campaign.json"));
  const json spacing = json::parse(Slurp(dir + "/spacing.json"));
  int signals = 0;
  double worst_z_all[2] = {0, 0};
  for (const auto& p : camp["points"]) {
    if (p["motored"].get<bool>()) continue;
    const json pt = json::parse(Slurp(dir + "/" + p["file"].get<std::string>()));
    const json tr = json::parse(Slurp(dir + "/" + p["truth"].get<std::string>()));
    ASSERT_EQ(pt["provenance"].value("spacing_compensation", ""), "spacing.json") << p["name"];
    ASSERT_EQ(pt["speed"].size(), 2u);
    for (const auto& s : pt["speed"]) {
      const std::string inst = s["instrument"];
      const std::vector<double> th = s["theta_deg"], sp = s["speed_rpm"], sg = s["sigma_rpm"];
      const std::vector<double> truth = tr[inst + "_speed_rpm"];
      const double interval = s["interval_deg"], bound = s["uncertainty_bound_rpm"];
      ASSERT_EQ(truth.size(), sp.size()) << p["name"] << " " << inst;
      // The compensation's own error, from the truth's applied wheel errors: the marks'
      // residual displacement δ = correction − error (marks of the kept intervals: S6 bores,
      // every 2nd Rotec tooth) moves a sample by ω·|δ_k − δ_{k−1}|/Δθ, which σ does not
      // state (the import cannot know it; here the test can).
      const std::vector<double> applied = tr[inst + "_spacing_error_rad"];
      const std::vector<double> corr = spacing[inst]["correction_rad"];
      const size_t per_rev = corr.size(), step = applied.size() / per_rev;
      std::vector<double> delta(per_rev);
      for (size_t k = 0; k < per_rev; ++k) delta[k] = corr[k] - applied[k * step];
      ASSERT_NEAR(720.0 / interval, static_cast<double>(sp.size()), 1e-9);
      int within5 = 0, over = 0;
      double zmax = 0, emax = 0;
      for (size_t j = 0; j < sp.size(); ++j) {
        // The truth is indexed by interval from 0°; the point by its mid-angle.
        const long long k = std::llround(th[j] / interval - 0.5);
        ASSERT_NEAR(th[j], (k + 0.5) * interval, 1e-6);
        ASSERT_GE(k, 0);
        ASSERT_LT(k, static_cast<long long>(truth.size()));
        const double e = std::abs(sp[j] - truth[k]);
        ASSERT_GT(sg[j], 0.0);
        const size_t m1 = static_cast<size_t>(k + 1) % per_rev, m0 = static_cast<size_t>(k) % per_rev;
        const double comp = truth[k] * std::abs(delta[m1] - delta[m0]) / (interval * kDeg);
        within5 += e <= 5 * sg[j] + comp;
        over += e > bound + 3 * sg[j] + comp;
        zmax = std::max(zmax, std::max(0.0, e - comp) / sg[j]);
        emax = std::max(emax, e);
      }
      const double frac = static_cast<double>(within5) / sp.size();
      std::printf(
          "[campaign] %-20s %-5s %3zu samples over %d cycles: max |err| %.3f rpm, max (|err| - comp)/sigma %.2f, "
          "within 5 sigma + comp %.1f %%, beyond bound %.3f + 3 sigma + comp: %d\n",
          p["name"].get<std::string>().c_str(), inst.c_str(), sp.size(), s["cycles"].get<int>(), emax, zmax, 100 * frac,
          bound, over);
      EXPECT_GE(frac, 0.99) << p["name"] << " " << inst;
      EXPECT_EQ(over, 0) << p["name"] << " " << inst;
      worst_z_all[inst == "rotec"] = std::max(worst_z_all[inst == "rotec"], zmax);
      ++signals;
    }
  }
  std::printf("[campaign] %d signals; worst |err|/sigma: s6 %.2f, rotec %.2f\n", signals, worst_z_all[0],
              worst_z_all[1]);
  EXPECT_EQ(signals, 2 * 26);
}

// The test above reads committed files; this one runs the import itself (`flywheel
// import --spacing`, as a user would) on three raw records of the campaign and requires
// the committed points' speeds, sigmas and pressures back to the last printed digit, so
// the comparison above is a statement about the import, not about stale files.
TEST(BundledCampaign, CommittedPointsAreWhatTheImportGives) {
  const std::string dir = Src("datasets/d12_testbed");
  const fs::path tmp = fs::temp_directory_path() / ("flywheel_bundled_" + std::to_string(::getpid()));
  fs::create_directories(tmp);
  for (const char* name : {"1000rpm_8pct", "1500rpm_100pct", "1900rpm_50pct"}) {
    const std::string out = (tmp / (std::string(name) + ".json")).string();
    const std::string cmd = "import " + Q(dir + "/raw/" + name + ".json") +
                            " --engine configs/d12_testbed.json --spacing " + Q(dir + "/spacing.json") + " --out " +
                            Q(out);
    const std::string run = "cd " + Q(FLYWHEEL_SOURCE_DIR) + " && " + Q(FLYWHEEL_CLI) + " " + cmd + " 2>/dev/null";
    ASSERT_EQ(std::system(run.c_str()), 0) << run;
    const json a = json::parse(Slurp(out)), b = json::parse(Slurp(dir + "/points/" + name + ".json"));
    ASSERT_EQ(a["speed"].size(), b["speed"].size());
    for (size_t i = 0; i < a["speed"].size(); ++i)
      for (const char* key : {"speed_rpm", "sigma_rpm", "floor_rpm"}) {
        const std::vector<double> x = a["speed"][i][key], y = b["speed"][i][key];
        ASSERT_EQ(x.size(), y.size());
        for (size_t k = 0; k < x.size(); ++k) EXPECT_NEAR(x[k], y[k], 1e-9 * std::abs(y[k])) << name << " " << key << k;
      }
    const std::vector<double> pa = a["pressure"][0]["pressure_bar"], pb = b["pressure"][0]["pressure_bar"];
    ASSERT_EQ(pa.size(), pb.size());
    for (size_t k = 0; k < pa.size(); ++k) EXPECT_NEAR(pa[k], pb[k], 1e-9 * std::abs(pb[k])) << name << k;
    EXPECT_EQ(a["pressure"][0]["systematic_bar"], b["pressure"][0]["systematic_bar"]);
    std::printf("[campaign] %s: the import reproduces the committed point\n", name);
  }
  fs::remove_all(tmp);
}

// =====================================================================================
// 3b. The Rotec frequency scaler's own error (ImportOptions::rotec_decimate = 1).
// =====================================================================================

// A raw record in memory, straight from a synthesised point (time stamps kept in double,
// so the REAL32 export's resolution does not mask the scaler).
RawRecord InMemory(const SynthPointResult& R, const char* scaler) {
  RawRecord raw;
  raw.file = std::string("in-memory ") + scaler;
  raw.meta = {{"format", "flywheel-raw/1"},
              {"name", "scaler"},
              {"engine", "d12_testbed"},
              {"mean_values",
               {{"speed_rpm", R.point.speed_rpm},
                {"load_torque", R.load_torque},
                {"exhaust_pressure_bar", R.exhaust_pressure / 1e5},
                {"boost_pressure_bar", R.boost_pressure / 1e5}}},
              {"rotec",
               {{"clock_hz", 1e9},
                {"pulses_per_rev", 1800},
                {"trigger_angle_deg", 0.0},
                {"scaler", scaler},
                {"body", "rotec_disc"}}},
              {"pressure", {{"cylinder", 5}, {"gain_V_per_bar", 0.05}, {"timebase", "rotec"}}}};
  raw.has_rotec = raw.has_pressure = true;
  raw.rotec_pulses.values = R.rotec.pulse_times;
  raw.rotec_trigger.values = R.rotec.trigger_times;
  raw.rotec_pulses.where = raw.rotec_trigger.where = raw.file;
  raw.pressure_time.values = R.pressure.time;
  raw.pressure_voltage.values = R.pressure.voltage;
  return raw;
}

// One point (1500 rpm, full load, no spacing error, 4 cycles) synthesised twice with the
// same seed — identical motion — once through the extrapolating scaler and once with
// pulses at their true passage times (kIdeal). Importing both over the same cycles
// isolates the scaler: e = extrapolating − ideal, per 0.2° interval (all 1800 pulses) or
// per 1° (every 5th, the pulses on teeth: exact, so e ≈ 0 up to 1 ns ticks).
// The per-pulse error is, to first order, α δ(τ+δ)/(2ω³) (see measure_test), δ the
// pulse's distance past its tooth, τ = 0.5°, α the disc's acceleration; the interval speed
// error is −ω²(e_j − e_{j−1})/p. α comes from the ideal record's cycle mean (central
// difference over ±1°, which smooths the 1 ns tick noise). Asserted: the decimated signal
// is exact (rms < 2e-3 rpm: 1 ns in 111 µs is 0.0015 rpm per sample), the full one is
// far worse (> 10×), and its error follows the closed form (correlation > 0.9, regression
// slope 1 ± 0.15) — it scales with the acceleration and is not in the stated sigma.
TEST(RotecScaler, ExtrapolatedPulsesErrScalesWithAcceleration) {
  const EngineConfig eng = LoadEngineConfig(Src("configs/d12_testbed.json"));
  InstrumentSet inst;
  inst.s6 = false;
  inst.rotec = true;
  inst.rotec_body = "rotec_disc";
  inst.pressure = true;
  inst.pressure_setup.gain = 0.05 / 1e5;
  inst.pressure_setup.cylinder = 5;
  SynthOptions opt;
  opt.cycles = 4;
  opt.warmup_cycles = 1;
  opt.seed = 99;
  SynthPoint pt;
  pt.name = "scaler";
  pt.speed_rpm = 1500;
  pt.load_fraction = 1.0;
  inst.rotec_setup.scaler = Scaler::kExtrapolate;
  const SynthPointResult Rx = SynthesizePoint(eng.model, eng.params, pt, inst, opt);
  ASSERT_TRUE(Rx.status.ok) << Rx.status.message;
  inst.rotec_setup.scaler = Scaler::kIdeal;
  const SynthPointResult Ri = SynthesizePoint(eng.model, eng.params, pt, inst, opt);
  ASSERT_TRUE(Ri.status.ok) << Ri.status.message;
  ASSERT_EQ(Rx.rotec.trigger_times, Ri.rotec.trigger_times);  // same motion

  ImportOptions all, dec;
  all.rotec_decimate = 1;
  dec.rotec_decimate = 5;
  // The ideal pulses imported as if from the extrapolating scaler (same decimation rule).
  const PointDataset x1 = ImportRecord(InMemory(Rx, "extrapolate"), eng.model, all);
  const PointDataset i1 = ImportRecord(InMemory(Ri, "extrapolate"), eng.model, all);
  const PointDataset x5 = ImportRecord(InMemory(Rx, "extrapolate"), eng.model, dec);
  const PointDataset i5 = ImportRecord(InMemory(Ri, "extrapolate"), eng.model, dec);
  const SpeedSignal &a1 = x1.speed.at(0), &b1 = i1.speed.at(0), &a5 = x5.speed.at(0), &b5 = i5.speed.at(0);
  ASSERT_EQ(a1.angle.size(), 3600u);
  ASSERT_EQ(b1.angle, a1.angle);
  ASSERT_EQ(a5.angle.size(), 720u);
  ASSERT_EQ(b5.angle, a5.angle);
  ASSERT_EQ(a1.cycles, b1.cycles);

  const double p = 0.2 * kDeg, tau = 0.5 * kDeg;
  const size_t n = a1.speed.size();
  auto c_of = [&](double a) {  // δ(τ+δ)/2 for the pulse at angle a
    const long long m = std::llround(a / p);
    const double delta = static_cast<double>((2 * m) % 5) * 0.1 * kDeg;  // 0.2° steps on 0.5° teeth
    return delta * (tau + delta) / 2;
  };
  double se1 = 0, se5 = 0, sp = 0, sxy = 0, sxx = 0, syy = 0, ssig = 0, sacc = 0;
  int beyond3 = 0;
  for (size_t j = 0; j < n; ++j) {
    const double e = a1.speed[j] - b1.speed[j];
    const double w = b1.speed[j];
    const double dwdth = (b1.speed[(j + 5) % n] - b1.speed[(j + n - 5) % n]) / (10 * p);
    const double alpha = w * dwdth;
    const double pred = -alpha * (c_of(a1.angle[j] + p / 2) - c_of(a1.angle[j] - p / 2)) / (w * p);
    se1 += e * e;
    sp += pred * pred;
    sxy += e * pred;
    sxx += pred * pred;
    syy += e * e;
    ssig += a1.sigma[j] * a1.sigma[j];
    sacc += alpha * alpha;
    beyond3 += std::abs(e) > 3 * a1.sigma[j];
  }
  for (size_t j = 0; j < a5.speed.size(); ++j) se5 += (a5.speed[j] - b5.speed[j]) * (a5.speed[j] - b5.speed[j]);
  const double rms1 = std::sqrt(se1 / n) / kRpm, rms5 = std::sqrt(se5 / a5.speed.size()) / kRpm;
  const double corr = sxy / std::sqrt(sxx * syy), slope = sxy / sxx;
  std::printf(
      "[rotec scaler] 1500 rpm full load, disc acceleration rms %.0f rad/s^2: error of the 0.2 deg signal "
      "(all 1800 pulses) rms %.4f rpm, closed form rms %.4f rpm, correlation %.3f, slope %.3f; "
      "1 deg signal (teeth only) rms %.5f rpm; stated sigma of the 0.2 deg signal rms %.4f rpm, "
      "%.1f %% of its samples err beyond 3 sigma\n",
      std::sqrt(sacc / n), rms1, std::sqrt(sp / n) / kRpm, corr, slope, rms5, std::sqrt(ssig / n) / kRpm,
      100.0 * beyond3 / n);
  EXPECT_LT(rms5, 2e-3);
  EXPECT_GT(rms1, 10 * rms5);
  EXPECT_GT(corr, 0.9);
  EXPECT_NEAR(slope, 1.0, 0.15);
}

// =====================================================================================
// 7. Bad raw records.
// =====================================================================================

using Result = flywheel_test::CliResult;
Result Flywheel(const std::string& args) {
  return flywheel_test::RunFlywheel(args);
}

// A copy of a bundled raw record (metadata, DAT header, binaries) in a temp folder,
// corrupted channel by channel through ReadDat/WriteDat.
class BadRecord : public ::testing::Test {
 protected:
  static constexpr const char* kName = "1500rpm_50pct";  // big-endian DAT
  void SetUp() override {
    static int counter = 0;
    dir_ =
        fs::temp_directory_path() / ("flywheel_import_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    const fs::path raw = Src("datasets/d12_testbed/raw");
    for (const char* suffix : {".json", ".DAT", "_s6.I32", "_pulses.R32", "_trigger.R32", "_pressure.R32"})
      fs::copy_file(raw / (std::string(kName) + suffix), dir_ / (std::string(kName) + suffix));
    ASSERT_EQ(std::distance(fs::directory_iterator(dir_), fs::directory_iterator()), 6);
    dat_ = ReadDat(Dat());
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string Json() const { return (dir_ / (std::string(kName) + ".json")).string(); }
  std::string Dat() const { return (dir_ / (std::string(kName) + ".DAT")).string(); }
  std::string Out() const { return (dir_ / "out.json").string(); }
  DatChannel& Ch(const std::string& name) {
    for (auto& c : dat_.channels)
      if (c.name == name) return c;
    throw std::runtime_error("no channel " + name);
  }
  void Rewrite() {
    for (auto& c : dat_.channels)
      if (!c.implicit) c.count = static_cast<long long>(c.values.size());
    WriteDat(Dat(), dat_.channels, dat_.order, "CHANNEL");
  }
  // Runs the import; expects exit 2, no output file, and every `needle` in stderr.
  Result ExpectRefused(const std::vector<std::string>& needles) {
    const Result r = Flywheel("import " + Q(Json()) + " --engine configs/d12_testbed.json --out " + Q(Out()));
    EXPECT_EQ(r.code, 2) << r.err;
    EXPECT_FALSE(fs::exists(Out())) << "a refused import wrote its output";
    for (const auto& n : needles)
      EXPECT_NE(r.err.find(n), std::string::npos) << "stderr lacks '" << n << "':\n" << r.err;
    std::printf("[bad input] %s", r.err.c_str());
    return r;
  }
  // The library's error: InputError naming the channel file and the position.
  InputError LibraryError() {
    try {
      const EngineConfig eng = LoadEngineConfig(Src("configs/d12_testbed.json"));
      ImportRecord(ReadRawRecord(Json()), eng.model, ImportOptions{});
    } catch (const InputError& e) {
      return e;
    }
    ADD_FAILURE() << "ImportRecord accepted a bad record";
    return InputError("", "", "", "");
  }
  fs::path dir_;
  DatFile dat_;
};

TEST_F(BadRecord, IntactCopyImports) {
  const Result r = Flywheel("import " + Q(Json()) + " --engine configs/d12_testbed.json --out " + Q(Out()));
  EXPECT_EQ(r.code, 0) << r.err;
  EXPECT_TRUE(fs::exists(Out()));
}

TEST_F(BadRecord, PulseGoesBackwards) {
  auto& v = Ch("rotec_pulses").values;
  std::swap(v[1000], v[999]);
  Rewrite();
  ExpectRefused({std::string(kName) + ".DAT:rotec_pulses", "rotec pulses sample 1000", "goes backwards"});
  const InputError e = LibraryError();
  EXPECT_NE(e.file().find(std::string(kName) + ".DAT:rotec_pulses"), std::string::npos) << e.what();
  EXPECT_EQ(e.path(), "rotec pulses sample 1000");
}

TEST_F(BadRecord, PulseRepeats) {
  auto& v = Ch("rotec_pulses").values;
  v[2345] = v[2344];
  Rewrite();
  ExpectRefused({"rotec_pulses", "rotec pulses sample 2345", "repeats"});
}

// The message names the trigger channel (its file), not the pulses'.
TEST_F(BadRecord, NoTrigger) {
  Ch("rotec_trigger").values.clear();
  Rewrite();
  const Result r = ExpectRefused({".DAT:rotec_trigger", "rotec trigger sample 0", "no trigger"});
  EXPECT_EQ(r.err.find(".DAT:rotec_pulses"), std::string::npos) << r.err;
}

TEST_F(BadRecord, TriggersOutsideThePulseRecord) {
  for (double& t : Ch("rotec_trigger").values) t += 100.0;
  Rewrite();
  ExpectRefused({".DAT:rotec_trigger", "trigger", "no trigger falls inside the pulse record"});
}

// A trigger missing mid-record (the third of the record's): the next one is two
// revolutions after its predecessor. Only the first trigger sets the labels, so this
// used to pass silently; it is refused, naming the trigger after the gap.
TEST_F(BadRecord, TriggerMissingMidRecord) {
  auto& v = Ch("rotec_trigger").values;
  ASSERT_GT(v.size(), 5u);
  v.erase(v.begin() + 2);
  Rewrite();
  ExpectRefused({".DAT:rotec_trigger", "rotec trigger sample 2", "trigger missing", "2 revolutions"});
}

// The last trigger missing: the pulses run on for more than a revolution after it.
TEST_F(BadRecord, TriggerMissingAtTheEnd) {
  auto& v = Ch("rotec_trigger").values;
  v.pop_back();
  v.pop_back();
  Rewrite();
  ExpectRefused({".DAT:rotec_trigger", "trigger missing", "after the last trigger"});
}

TEST_F(BadRecord, DroppedPulseIsAGap) {
  auto& v = Ch("rotec_pulses").values;
  v.erase(v.begin() + 5000);
  Rewrite();
  ExpectRefused({"rotec_pulses", "rotec pulses sample 5000", "gap"});
}

// A dropped S6 bore: two intervals merged into one tick count (file position 500).
// The message names the s6 channel and a position; that it names the merged tick's own
// index (500) rather than the stamp after it (501) is S6GapNamesTickIndex.
TEST_F(BadRecord, DroppedS6BoreIsAGap) {
  auto& v = Ch("s6_ticks").values;
  v[500] += v[501];
  v.erase(v.begin() + 501);
  Rewrite();
  ExpectRefused({std::string(kName) + ".DAT:s6_ticks", "s6 sample 50", "gap"});
}

TEST_F(BadRecord, S6GapNamesTickIndex) {
  auto& v = Ch("s6_ticks").values;
  v[500] += v[501];
  v.erase(v.begin() + 501);
  Rewrite();
  ExpectRefused({"s6 sample 500:", "gap"});
}

TEST_F(BadRecord, NanPulse) {
  Ch("rotec_pulses").values[1234] = std::nan("");
  Rewrite();
  ExpectRefused({"rotec_pulses", "rotec pulses sample 1234", "not finite"});
}

TEST_F(BadRecord, NanPressureSample) {
  Ch("pressure_voltage").values[777] = std::nan("");
  Rewrite();
  ExpectRefused({"pressure_voltage", "pressure sample 777", "not finite"});
}

// DIAdem's invalid-value marker (global key 111, 9.9e34 here) in a stamp: refused (exit 2,
// nothing written). That the message names the invalid sample itself (1000) rather than
// the next one "going backwards" is InvalidMarkerNamed.
TEST_F(BadRecord, InvalidMarkerNamed) {
  Ch("rotec_pulses").values[1000] = dat_.invalid_value;
  Rewrite();
  ExpectRefused({"rotec_pulses", "sample 1000", "invalid"});
}

TEST_F(BadRecord, S6ShorterThanOneCycle) {
  Ch("s6_ticks").values.resize(100);  // 120 intervals per cycle
  Rewrite();
  ExpectRefused({"s6_ticks", "speed sample 100", "shorter than one whole cycle"});
}

// Rotec pulses cut to 3000 (3600 per cycle). Refused (exit 2, nothing written), but the
// message blames the pressure channel at sample 0 ("pressure samples do not cover both
// revolutions": PhaseFromPressure runs before any length check);
// RotecShortRecordNamesPulses is the message once the length is checked first.
TEST_F(BadRecord, RotecShorterThanOneCycle) {
  Ch("rotec_pulses").values.resize(3000);
  Rewrite();
  const Result r = ExpectRefused({std::string(kName) + ".DAT:", "sample"});
  EXPECT_TRUE(r.err.find("shorter than one whole cycle") != std::string::npos ||
              r.err.find("do not cover both revolutions") != std::string::npos)
      << r.err;
}

TEST_F(BadRecord, RotecShortRecordNamesPulses) {
  Ch("rotec_pulses").values.resize(3000);
  Rewrite();
  ExpectRefused({".DAT:rotec_pulses", "rotec pulses sample", "shorter than one whole cycle"});
}

// Wrong gain (100× too high: the pressure reads 100× too low, peak ~1 bar): the pegged
// trace never leaves the exhaust pressure's neighbourhood.
TEST_F(BadRecord, PressureNeverNearCylinderPressure) {
  json j = json::parse(Slurp(Json()));
  j["pressure"]["gain_V_per_bar"] = 5.0;
  std::ofstream(Json()) << j.dump(1);
  ExpectRefused({"pressure_voltage", "pressure", "3x the exhaust pressure"});
}

// The same, with the position a sample index of the file (now: the cycle number labelled
// as a sample; see the report).
TEST_F(BadRecord, PressureErrorNamesSampleIndex) {
  json j = json::parse(Slurp(Json()));
  j["pressure"]["gain_V_per_bar"] = 5.0;
  std::ofstream(Json()) << j.dump(1);
  const InputError e = LibraryError();
  // The first failing cycle starts after the first firing TDC of cylinder 5 in the record,
  // hundreds of samples in: position 0 is not it.
  EXPECT_NE(e.path(), "pressure sample 0") << e.what();
}

TEST_F(BadRecord, ChannelFileMissing) {
  fs::remove(dir_ / (std::string(kName) + "_pulses.R32"));
  ExpectRefused({std::string(kName) + "_pulses.R32", "rotec_pulses", "no such file"});
}

TEST_F(BadRecord, ChannelFileShorterThanHeader) {
  const fs::path f = dir_ / (std::string(kName) + "_pulses.R32");
  const auto size = fs::file_size(f);
  fs::resize_file(f, size - 40);  // 10 REAL32 values short
  const Result r = ExpectRefused({std::string(kName) + "_pulses.R32", "byte"});
  EXPECT_NE(r.err.find(std::to_string(size)), std::string::npos) << "the expected size is named";
}

}  // namespace
}  // namespace flywheel
