// Honest uncertainty through the measurement chain (issue 17), each against a truth that
// does not come from the code path under test:
//   - spacing compensation closes each revolution: an error-free motored record gets
//     (almost) no correction, and the stated mean speed does not enter;
//   - the speed σ floor is the stamps' rounding std: on a record with no cycle-to-cycle
//     variation (only the stamps' rounding is left) z = (measured − truth)/σ has std 1,
//     the truth computed from the synthesised motion (MotionRecord::TimeAt at the marks);
//   - the pegged pressure is unbiased and drift-free on the same kind of record, and its
//     stated systematic bound covers what is left.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/dataset.h"
#include "io/errors.h"
#include "io/json_reader.h"
#include "measure/campaign.h"

namespace flywheel {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kRpm = M_PI / 30.0;

std::string Src(const std::string& rel) {
  return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel;
}

// A synthesised point as the raw record a DAT export would give: S6 ticks, Rotec pulses
// and trigger stored as REAL32 (rounded to float here, flagged real32), the pressure.
RawRecord AsRaw(const SynthPointResult& R, const std::string& engine, double stated_rpm, bool real32 = true) {
  RawRecord raw;
  raw.file = "in-memory " + R.point.name;
  raw.meta = {{"format", "flywheel-raw/1"},
              {"name", R.point.name},
              {"engine", engine},
              {"mean_values",
               {{"speed_rpm", stated_rpm},
                {"load_torque", R.load_torque},
                {"exhaust_pressure_bar", R.exhaust_pressure / 1e5},
                {"boost_pressure_bar", R.boost_pressure / 1e5}}},
              {"s6", {{"clock_hz", 5e6}, {"bores", 60}, {"body", "flywheel"}}},
              {"rotec",
               {{"clock_hz", 1e9},
                {"pulses_per_rev", 1800},
                {"trigger_angle_deg", 0.0},
                {"scaler", "extrapolate"},
                {"body", "flywheel"}}},
              {"pressure", {{"cylinder", 5}, {"gain_V_per_bar", 0.05}, {"timebase", "rotec"}}}};
  raw.has_s6 = raw.has_rotec = raw.has_pressure = true;
  for (auto t : R.s6_ticks) raw.s6_ticks.values.push_back(static_cast<double>(t));
  for (double t : R.rotec.pulse_times) raw.rotec_pulses.values.push_back(real32 ? static_cast<float>(t) : t);
  for (double t : R.rotec.trigger_times) raw.rotec_trigger.values.push_back(real32 ? static_cast<float>(t) : t);
  raw.rotec_pulses.real32 = raw.rotec_trigger.real32 = real32;
  raw.s6_ticks.where = raw.rotec_pulses.where = raw.rotec_trigger.where = raw.file;
  raw.pressure_time.values = R.pressure.time;
  raw.pressure_voltage.values = R.pressure.voltage;
  raw.pressure_time.where = raw.pressure_voltage.where = raw.file;
  return raw;
}

// The simple model as its own truth, perfect wheels, no cycle-to-cycle variation.
SynthPointResult Synth(const EngineConfig& eng, double rpm, double load, bool motored, std::uint64_t seed,
                       double fuel_rms_relative = 0.0, double drift_V_per_s = 0.02) {
  const double noise_V = 0.002;
  InstrumentSet inst;
  inst.s6 = true;
  inst.rotec = true;
  inst.pressure = true;
  inst.pressure_setup.gain = 0.05 / 1e5;
  inst.pressure_setup.cylinder = 5;
  inst.pressure_setup.noise = noise_V;
  inst.pressure_setup.drift = drift_V_per_s;
  SynthOptions opt;
  opt.cycles = 8;
  opt.warmup_cycles = 2;
  opt.seed = seed;
  opt.variation.soc_rms_deg = 0.0;
  opt.variation.fuel_rms_relative = fuel_rms_relative;
  SynthPoint pt;
  pt.name = motored ? "motored" : "fired";
  pt.speed_rpm = rpm;
  pt.load_fraction = load;
  pt.motored = motored;
  return SynthesizePoint(eng.model, eng.params, pt, inst, opt);
}

double Rms(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x * x;
  return std::sqrt(s / v.size());
}

// 1. An error-free motored record (1000 rpm, truth = model, perfect wheels) gets almost no
// correction. A synthetic motored record repeats exactly from cycle to cycle, so the
// stamps' rounding does not average out over its revolutions: what the estimate can still
// see is one stamp's rounding std ω·u/√12 per mark. With the Rotec stamps kept in double
// (u = 1 ns: 1.7e-6°) the rest of the chain — the closure, the model run on the record's
// own pegged pressure — must give at most 1e-4° rms; S6 (u = 0.2 µs: 3.5e-4°) and REAL32
// Rotec stamps (u = the float's ulp, 6e-8 s past 0.5 s: 1.0e-4°) at most their rounding
// std. The stated mean speed off by ±2 rpm (a dynamometer set-point error) changes
// nothing: the model runs at the measured speed and each revolution is closed.
TEST(SpacingClosure, ErrorFreeRecordGetsNoCorrectionWhateverTheStatedSpeed) {
  const EngineConfig eng = LoadEngineConfig(Src("configs/d12_simple.json"));
  const SynthPointResult R = Synth(eng, 1000, 0.0, true, 7);
  ASSERT_TRUE(R.status.ok) << R.status.message;
  const double w = 1000 * 6.0;  // deg/s
  const SpacingEstimate e0 = EstimateSpacingFromMotored(AsRaw(R, eng.model.name, 1000, false), eng, SolverOptions{});
  const SpacingEstimate e32 = EstimateSpacingFromMotored(AsRaw(R, eng.model.name, 1000, true), eng, SolverOptions{});
  const double s6_bound = w * 2e-7 / std::sqrt(12.0), r32_bound = w * std::ldexp(1.0, -24) / std::sqrt(12.0);
  std::printf(
      "[spacing closure] error-free record: rotec (double stamps) %.2e deg rms (limit 1e-4), rotec (REAL32) "
      "%.2e deg (limit %.2e), s6 %.2e deg (limit %.2e)\n",
      e0.rms.at("rotec") / kDeg, e32.rms.at("rotec") / kDeg, r32_bound, e0.rms.at("s6") / kDeg, s6_bound);
  EXPECT_LT(e0.rms.at("rotec"), 1e-4 * kDeg);
  EXPECT_LT(e32.rms.at("rotec"), r32_bound * kDeg);
  EXPECT_LT(e0.rms.at("s6"), s6_bound * kDeg);
  for (double off : {-2.0, 2.0}) {
    const SpacingEstimate e =
        EstimateSpacingFromMotored(AsRaw(R, eng.model.name, 1000 + off, false), eng, SolverOptions{});
    for (const char* inst : {"rotec", "s6"}) {
      const auto &a = e.correction.at(inst), &b = e0.correction.at(inst);
      ASSERT_EQ(a.size(), b.size());
      double d = 0;
      for (size_t k = 0; k < a.size(); ++k) d = std::max(d, std::abs(a[k] - b[k]));
      std::printf("[spacing closure] stated speed %+g rpm: %s estimate moves by at most %.1e deg\n", off, inst,
                  d / kDeg);
      EXPECT_LT(d, 1e-7 * kDeg) << inst << " " << off;
    }
  }
}

// The fired-record spike: the bundled test bed's motored record with its stated speed
// 1 rpm off (an ordinary set-point error; it used to tilt the estimate by 0.36° per
// revolution and put a jump at mark 0, i.e. +17 rpm at 0.5° and 360.5° of a fired record,
// and 521 rpm in one sample at 1 rpm off). Now the estimate is the same as at the right
// speed, and a fired record compensated with it has no outlier at the revolution's start:
// the two samples there err no more than the signal's 99th percentile elsewhere.
TEST(SpacingClosure, StatedSpeedOffLeavesNoSpikeInAFiredRecord) {
  const EngineConfig model = LoadEngineConfig(Src("configs/d12_simple.json"));
  const EngineConfig truth = LoadEngineConfig(Src("configs/d12_testbed.json"));
  RawRecord motored = ReadRawRecord(Src("datasets/d12_testbed/raw/1000rpm_motored.json"));
  const SpacingEstimate right = EstimateSpacingFromMotored(motored, model, SolverOptions{});
  motored.meta["mean_values"]["speed_rpm"] = motored.meta["mean_values"]["speed_rpm"].get<double>() + 1.0;
  const SpacingEstimate off = EstimateSpacingFromMotored(motored, model, SolverOptions{});
  for (const auto& [inst, c] : right.correction)
    for (size_t k = 0; k < c.size(); ++k) ASSERT_NEAR(off.correction.at(inst)[k], c[k], 1e-12) << inst << k;
  ImportOptions io;
  io.spacing = off.correction;
  const PointDataset d =
      ImportRecord(ReadRawRecord(Src("datasets/d12_testbed/raw/1500rpm_100pct.json")), truth.model, io);
  const nlohmann::json tr = ReadJsonFile(Src("datasets/d12_testbed/truth/1500rpm_100pct.json"));
  for (const SpeedSignal& sg : d.speed) {
    if (sg.instrument != "rotec") continue;
    const std::vector<double> t = tr["rotec_speed_rpm"];
    std::vector<double> others;
    double start = 0;
    for (size_t j = 0; j < sg.speed.size(); ++j) {
      const double e = std::abs(sg.speed[j] / kRpm - t[std::llround(sg.angle[j] / sg.interval - 0.5)]);
      const double a = sg.angle[j] / kDeg;
      if (std::abs(a - 0.5) < 1e-6 || std::abs(a - 360.5) < 1e-6)
        start = std::max(start, e);
      else
        others.push_back(e);
    }
    std::sort(others.begin(), others.end());
    const double p99 = others[others.size() * 99 / 100];
    std::printf(
        "[spacing closure] stated speed +1 rpm, fired 1500 rpm: |error| at 0.5/360.5 deg %.3f rpm; 99th "
        "percentile elsewhere %.3f rpm\n",
        start, p99);
    EXPECT_LE(start, p99);
  }
}

// 2. The σ floor on a record whose only error is the stamps' rounding (no cycle-to-cycle
// variation, perfect wheels): the cycle-mean speed minus the truth, over the stated σ,
// must have std 1 ± 0.1 (the floor is the rounding's std, u/√6 per interval of two
// stamps, plus the REAL32 ulp; 2√2 larger before). The truth: the cycle mean of the true
// interval-mean speeds from the synthesised motion (SynthesizePoint's truth_*_speed, from
// MotionRecord::TimeAt at the marks — not through the import). The four S6 intervals
// beside the virtual bore carry the bridging in σ and are left out. Pooled over two
// points (1000 and 1500 rpm, full load), S6 (5 MHz) and Rotec (1°, REAL32): ~1900 z's,
// the std's own sampling error ~1.6 %; max(sd, floor) with the sd from 8 cycles leans σ
// up by a few per cent, inside the tolerance.
TEST(SpeedFloor, ZHasUnitStdOnALowNoiseRecord) {
  const EngineConfig eng = LoadEngineConfig(Src("configs/d12_simple.json"));
  double szz[2] = {0, 0};
  int nz[2] = {0, 0};
  double floor_share[2] = {0, 0};
  for (double rpm : {1000.0, 1500.0}) {
    const SynthPointResult R = Synth(eng, rpm, 1.0, false, 11 + static_cast<int>(rpm), 1e-4);
    ASSERT_TRUE(R.status.ok) << R.status.message;
    const PointDataset d = ImportRecord(AsRaw(R, eng.model.name, rpm), eng.model, ImportOptions{});
    ASSERT_EQ(d.speed.size(), 2u);
    for (const SpeedSignal& s : d.speed) {
      const int r = s.instrument == "rotec";
      const std::vector<double>& truth = r ? R.truth_rotec_speed : R.truth_s6_speed;
      ASSERT_EQ(truth.size(), s.speed.size());
      double zz = 0;
      int n = 0, on_floor = 0;
      for (size_t j = 0; j < s.speed.size(); ++j) {
        const long long k = std::llround(s.angle[j] / s.interval - 0.5);
        ASSERT_GE(k, 0);
        ASSERT_LT(k, static_cast<long long>(truth.size()));
        if (!r) {
          const double a = std::fmod(s.angle[j], 2 * M_PI);
          if (std::abs(a - 0.5 * s.interval) < 1e-6 || std::abs(a - (2 * M_PI - 0.5 * s.interval)) < 1e-6) continue;
        }
        const double z = (s.speed[j] - truth[k]) / s.sigma[j];
        zz += z * z;
        ++n;
        on_floor += s.sigma[j] == s.floor[j];
      }
      std::printf("[speed floor] %4.0f rpm %-5s: z rms %.3f over %d samples, %d on the floor (floor median %.4f rpm)\n",
                  rpm, s.instrument.c_str(), std::sqrt(zz / n), n, on_floor, s.floor[s.floor.size() / 3] / kRpm);
      szz[r] += zz;
      nz[r] += n;
      floor_share[r] += on_floor;
    }
  }
  const double z_all = std::sqrt((szz[0] + szz[1]) / (nz[0] + nz[1]));
  std::printf("[speed floor] pooled z std %.3f (s6 %.3f, rotec %.3f)\n", z_all, std::sqrt(szz[0] / nz[0]),
              std::sqrt(szz[1] / nz[1]));
  EXPECT_NEAR(z_all, 1.0, 0.1);
  // Each instrument on its own too (fewer samples: S6 ~230, the std's error ~5 %).
  EXPECT_NEAR(std::sqrt(szz[0] / nz[0]), 1.0, 0.15);
  EXPECT_NEAR(std::sqrt(szz[1] / nz[1]), 1.0, 0.1);
  EXPECT_GT(floor_share[1], 0.2 * nz[1]);  // the floor is what sets σ here
}

// 3. Pegging on the same kind of record (2 mV noise, 8 cycles): the pegged cycle-mean
// pressure against the truth's. What the import cannot know is the pegging assumption
// itself — the truth's lowest pressure is not exactly the exhaust pressure — so the test
// measures that from the truth (min of the truth − p_exh) and takes it out: what is
// asserted is the method. Its offset (the median error over the low-pressure part, below
// 5 bar, where neither a phase nor a gain error moves the curve much) is within 3 × its
// stated standard error peg_sigma + 0.01 bar (the quadratic's shape error at the minimum:
// its curvature over ±15°, ≈ 0.1 bar across the window, is fitted, not averaged); the
// stated systematic_bar covers the whole offset error, assumption included. Drift: the
// same record with the chain's 20 mV/s drift and without it (same noise) must peg to the
// same curve — the drift, 0.05 bar per cycle at 1000 rpm, leaves less than the ADC's
// rounding (1 lsb = 0.006 bar per sample, averaged over the 8 cycles: 0.002 bar rms).
TEST(Pegging, UnbiasedAndDriftFreeOnASynthesisedRecord) {
  const EngineConfig eng = LoadEngineConfig(Src("configs/d12_simple.json"));
  for (double rpm : {1000.0, 1900.0}) {
    const SynthPointResult R = Synth(eng, rpm, 1.0, false, 5 + static_cast<int>(rpm));
    const SynthPointResult R0 = Synth(eng, rpm, 1.0, false, 5 + static_cast<int>(rpm), 0.0, 0.0);
    ASSERT_TRUE(R.status.ok) << R.status.message;
    ASSERT_TRUE(R0.status.ok) << R0.status.message;
    const PointDataset d = ImportRecord(AsRaw(R, eng.model.name, rpm), eng.model, ImportOptions{});
    const PointDataset d0 = ImportRecord(AsRaw(R0, eng.model.name, rpm), eng.model, ImportOptions{});
    ASSERT_EQ(d.pressure.size(), 1u);
    const PressureSignal &p = d.pressure[0], &p0 = d0.pressure[0];
    ASSERT_EQ(p.pressure.size(), R.truth_pressure.size());
    ASSERT_EQ(p0.pressure.size(), p.pressure.size());
    const double assumption = *std::min_element(R.truth_pressure.begin(), R.truth_pressure.end()) - R.exhaust_pressure;
    std::vector<double> e_low;
    double dd = 0;
    for (size_t g = 0; g < p.pressure.size(); ++g) {
      dd += (p.pressure[g] - p0.pressure[g]) * (p.pressure[g] - p0.pressure[g]);
      if (R.truth_pressure[g] <= 5e5) e_low.push_back(p.pressure[g] - R.truth_pressure[g]);
    }
    const double drift_rms = std::sqrt(dd / p.pressure.size());
    std::nth_element(e_low.begin(), e_low.begin() + e_low.size() / 2, e_low.end());
    const double offset = e_low[e_low.size() / 2];
    const double method = offset + assumption;  // the method's own error
    const double peg_sigma =
        std::sqrt(std::max(0.0, p.systematic * p.systematic - std::pow(kDefaultPegUncertaintyBar * 1e5, 2)));
    std::printf(
        "[pegging] %4.0f rpm: offset error %+.4f bar (assumption: truth min - p_exh %+.4f bar, method %+.4f "
        "bar, peg_sigma %.4f bar); with vs without drift %.4f bar rms; systematic_bar %.3f, sigma_bar median "
        "%.4f\n",
        rpm, offset / 1e5, assumption / 1e5, method / 1e5, peg_sigma / 1e5, drift_rms / 1e5, p.systematic / 1e5,
        p.sigma[p.sigma.size() / 2] / 1e5);
    EXPECT_LT(std::abs(method), 3 * peg_sigma + 0.01e5);
    EXPECT_LT(drift_rms, 0.003e5);
    EXPECT_LT(std::abs(offset), 2 * p.systematic);
    EXPECT_GT(p.systematic_phase, 0.0);
    EXPECT_GT(p.systematic_scale_rel, 0.0);
  }
}

// 4. A CSV channel source declares how its stamps were stored: the bundled record's
// REAL32 Rotec stamps written as CSV text (9 significant digits: a float round-trips)
// with "stamp_type": "real32" import exactly as from the DAT (same values, same floor);
// without it the float ulp is left out and the floor is smaller (the clock's alone).
TEST(CsvSource, StampTypeReal32CarriesTheFloatResolution) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("flywheel_honest_csv_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string name = "1500rpm_50pct";
  const fs::path raw = Src("datasets/d12_testbed/raw");
  for (const char* suffix : {".json", ".DAT", "_s6.I32", "_pulses.R32", "_trigger.R32", "_pressure.R32"})
    fs::copy_file(raw / (name + suffix), dir / (name + suffix));
  const EngineConfig eng = LoadEngineConfig(Src("configs/d12_testbed.json"));
  const std::string json_path = (dir / (name + ".json")).string();
  const RawRecord dat = ReadRawRecord(json_path);
  ASSERT_TRUE(dat.rotec_pulses.real32);
  for (const auto& [file, ch] :
       {std::pair{"pulses.csv", &dat.rotec_pulses}, std::pair{"trigger.csv", &dat.rotec_trigger}}) {
    std::ofstream f(dir / file);
    f << "t\n";
    char b[40];
    for (double v : ch->values) {
      std::snprintf(b, sizeof b, "%.9g\n", v);
      f << b;
    }
  }
  nlohmann::json meta = dat.meta;
  meta["rotec"]["pulses"] = {{"csv", "pulses.csv"}, {"column", "t"}, {"stamp_type", "real32"}};
  meta["rotec"]["trigger"] = {{"csv", "trigger.csv"}, {"column", "t"}, {"stamp_type", "real32"}};
  const std::string csv32 = (dir / "csv32.json").string(), csv64 = (dir / "csv64.json").string();
  std::ofstream(csv32) << meta.dump(1);
  meta["rotec"]["pulses"].erase("stamp_type");
  meta["rotec"]["trigger"].erase("stamp_type");
  std::ofstream(csv64) << meta.dump(1);
  const RawRecord r32 = ReadRawRecord(csv32), r64 = ReadRawRecord(csv64);
  EXPECT_TRUE(r32.rotec_pulses.real32);
  EXPECT_FALSE(r64.rotec_pulses.real32);
  ASSERT_EQ(r32.rotec_pulses.values, dat.rotec_pulses.values);
  auto rotec = [&](const RawRecord& r) {
    const PointDataset d = ImportRecord(r, eng.model, ImportOptions{});
    for (const auto& s : d.speed)
      if (s.instrument == "rotec") return s;
    ADD_FAILURE() << "no rotec signal";
    return SpeedSignal{};
  };
  const SpeedSignal a = rotec(dat), b = rotec(r32), c = rotec(r64);
  ASSERT_EQ(a.floor.size(), b.floor.size());
  double fa = 0, fc = 0;
  for (size_t j = 0; j < a.floor.size(); ++j) {
    EXPECT_EQ(a.floor[j], b.floor[j]);
    EXPECT_EQ(a.speed[j], b.speed[j]);
    fa += a.floor[j] / a.floor.size();
    fc += c.floor[j] / c.floor.size();
  }
  std::printf("[csv stamp_type] mean Rotec floor: DAT REAL32 %.5f rpm, CSV real32 same, CSV undeclared %.5f rpm\n",
              fa / kRpm, fc / kRpm);
  EXPECT_LT(fc, 0.2 * fa);
  // A wrong stamp_type is refused, naming the key.
  meta["rotec"]["pulses"]["stamp_type"] = "float";
  const std::string bad = (dir / "bad.json").string();
  std::ofstream(bad) << meta.dump(1);
  try {
    ReadRawRecord(bad);
    ADD_FAILURE() << "stamp_type \"float\" accepted";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("stamp_type"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

}  // namespace
}  // namespace flywheel
