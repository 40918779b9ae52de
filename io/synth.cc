// flywheel synth: synthesis configs and campaign writing (io stage).
#include <cmath>
#include <filesystem>
#include <iostream>
#include <random>

#include "io/dataset.h"
#include "io/diadem.h"
#include "io/json_reader.h"
#include "io/output.h"

namespace flywheel {

namespace fs = std::filesystem;

namespace {
constexpr double kDeg = M_PI / 180.0;

// Spacing errors of a wheel, fixed in the body: N(0, rms) per mark, mean removed.
// Deterministic: Box–Muller on raw mt19937_64 output.
std::vector<double> DrawSpacing(int marks, double rms, std::uint64_t seed) {
  std::vector<double> e(marks, 0.0);
  if (rms <= 0) return e;
  std::mt19937_64 g(seed);
  auto u01 = [&] { return (static_cast<double>(g() >> 11) + 0.5) * (1.0 / 9007199254740992.0); };
  double mean = 0;
  for (int k = 0; k < marks; ++k) {
    e[k] = rms * std::sqrt(-2.0 * std::log(u01())) * std::cos(2.0 * M_PI * u01());
    mean += e[k];
  }
  for (double& x : e) x -= mean / marks;
  return e;
}

}  // namespace

SynthConfig LoadSynthConfig(const std::string& path) {
  const nlohmann::json j = ReadJsonFile(path);
  JsonNode r(j, path, "");
  r.ExpectObject({"name", "description", "note", "truth_engine", "seed", "cycles", "warmup_cycles", "motion_step_deg",
                  "variation", "instruments", "points", "raw_format", "write_raw", "reference_pressure_cylinder",
                  "spacing_model"});
  SynthConfig c;
  c.file = path;
  c.name = r.String("name");
  c.description = r.String("description", "");
  c.truth_engine = fs::absolute(ResolvePath(path, r.String("truth_engine"))).lexically_normal().string();
  const int seed = r.Integer("seed");
  if (seed < 0) r.Fail("seed", "a non-negative integer", std::to_string(seed));
  c.options.seed = static_cast<std::uint64_t>(seed);
  c.options.cycles = r.Integer("cycles", 8);
  if (c.options.cycles < 2) r.Fail("cycles", "at least 2 recorded cycles", std::to_string(c.options.cycles));
  c.options.warmup_cycles = r.Integer("warmup_cycles", 2);
  if (c.options.warmup_cycles < 0) r.Fail("warmup_cycles", "an integer >= 0", std::to_string(c.options.warmup_cycles));
  c.options.motion_step_deg = r.Number("motion_step_deg", 0.1);
  if (!(c.options.motion_step_deg > 0) ||
      std::abs(720.0 / c.options.motion_step_deg - std::round(720.0 / c.options.motion_step_deg)) > 1e-9)
    r.Fail("motion_step_deg", "a step dividing 720 deg", std::to_string(c.options.motion_step_deg));
  c.write_raw = r.Bool("write_raw", true);
  c.reference_pressure_cylinder = r.Integer("reference_pressure_cylinder", 0);
  if (r.Has("spacing_model"))
    c.spacing_model = fs::absolute(ResolvePath(path, r.String("spacing_model"))).lexically_normal().string();
  c.raw_format = r.String("raw_format", "dat");
  if (c.raw_format != "dat" && c.raw_format != "csv")
    r.Fail("raw_format", "\"dat\" or \"csv\"", "\"" + c.raw_format + "\"");
  if (r.Has("variation")) {
    JsonNode v = r.Child("variation");
    v.ExpectObject({"soc_rms_deg", "fuel_rms_relative", "note"});
    c.options.variation.soc_rms_deg = v.NonNegative("soc_rms_deg", 0.3);
    c.options.variation.fuel_rms_relative = v.NonNegative("fuel_rms_relative", 0.01);
  }
  JsonNode in = r.Child("instruments");
  in.ExpectObject({"s6", "rotec", "pressure", "note"});
  InstrumentSet& I = c.instruments;
  I.s6 = in.Has("s6");
  if (I.s6) {
    JsonNode s = in.Child("s6");
    s.ExpectObject({"clock_hz", "body", "spacing_error_rms_deg", "note"});
    I.s6_setup.clock = s.Has("clock_hz") ? s.Positive("clock_hz") : 5e6;
    I.s6_body = s.String("body", "flywheel");
    c.s6_spacing_rms = s.NonNegative("spacing_error_rms_deg", 0.0) * kDeg;
  }
  I.rotec = in.Has("rotec");
  if (I.rotec) {
    JsonNode s = in.Child("rotec");
    s.ExpectObject({"clock_hz", "body", "scaler", "pulses_per_rev", "teeth", "trigger_angle_deg",
                    "spacing_error_rms_deg", "note"});
    I.rotec_setup.clock = s.Has("clock_hz") ? s.Positive("clock_hz") : 1e9;
    if (I.rotec_setup.clock > 1e9)
      s.Fail("clock_hz", "a clock of at most 1 GHz (Rotec RAS 5.0)", std::to_string(I.rotec_setup.clock));
    I.rotec_body = s.String("body", "flywheel");
    const std::string sc = s.String("scaler", "extrapolate");
    if (sc == "extrapolate")
      I.rotec_setup.scaler = Scaler::kExtrapolate;
    else if (sc == "ideal")
      I.rotec_setup.scaler = Scaler::kIdeal;
    else if (sc == "teeth")
      I.rotec_setup.scaler = Scaler::kTeeth;
    else
      s.Fail("scaler", "\"extrapolate\", \"ideal\" or \"teeth\"", "\"" + sc + "\"");
    I.rotec_setup.pulses_per_rev = s.Integer("pulses_per_rev", 1800);
    I.rotec_setup.disc.teeth = s.Integer("teeth", 720);
    I.rotec_setup.trigger_angle = s.Number("trigger_angle_deg", 0.0) * kDeg;
    c.rotec_spacing_rms = s.NonNegative("spacing_error_rms_deg", 0.0) * kDeg;
  }
  I.pressure = in.Has("pressure");
  if (I.pressure) {
    JsonNode s = in.Child("pressure");
    s.ExpectObject({"cylinder", "gain_V_per_bar", "offset_V", "drift_V_per_s", "noise_V", "rate_hz", "bits", "note"});
    PressureChainSetup& P = I.pressure_setup;
    P.cylinder = s.Integer("cylinder", 5);
    P.gain = (s.Has("gain_V_per_bar") ? s.Positive("gain_V_per_bar") : 0.05) / 1e5;
    P.offset = s.Number("offset_V", 0.5);
    P.drift = s.Number("drift_V_per_s", 0.02);
    P.noise = s.NonNegative("noise_V", 0.002);
    P.rate = s.Has("rate_hz") ? s.Positive("rate_hz") : 50e3;
    P.bits = s.Integer("bits", 16);
  }
  JsonNode pts = r.Child("points");
  if (pts.ArraySize() == 0) pts.Fail("", "at least one operating point", "an empty array");
  for (size_t i = 0; i < pts.ArraySize(); ++i) {
    JsonNode p = pts.At(i);
    p.ExpectObject({"name", "speed_rpm", "load_fraction", "fuel_offset_mg", "motored", "note"});
    SynthPoint sp;
    sp.name = p.String("name");
    ValidateName(p, "name", sp.name);
    sp.speed_rpm = p.Positive("speed_rpm");
    sp.motored = p.Bool("motored", false);
    sp.load_fraction = sp.motored ? 0.0 : p.Number("load_fraction");
    if (!sp.motored && !(sp.load_fraction > 0 && sp.load_fraction <= 1))
      p.Fail("load_fraction", "a fraction in (0, 1] of full load", std::to_string(sp.load_fraction));
    if (p.Has("fuel_offset_mg")) {
      JsonNode fo = p.Child("fuel_offset_mg");
      if (!fo.json().is_object()) fo.Fail("", "an object {\"cylinder\": mg}", Describe(fo.json()));
      for (auto it = fo.json().begin(); it != fo.json().end(); ++it) {
        const int cyl = std::atoi(it.key().c_str());
        if (cyl < 1) fo.Fail(it.key(), "a cylinder number as key", "\"" + it.key() + "\"");
        sp.fuel_offset_mg[cyl] = fo.Number(it.key());
      }
    }
    for (const auto& q : c.points)
      if (q.name == sp.name) p.Fail("name", "a unique point name", "\"" + sp.name + "\" twice");
    c.points.push_back(sp);
  }
  return c;
}

int WriteCampaign(const SynthConfig& cfg, const std::string& out_dir, bool verbose) {
  const EngineConfig truth = LoadEngineConfig(cfg.truth_engine);
  const EngineModel& m = truth.model;
  if (m.cylinders.empty()) throw InputError(cfg.file, "truth_engine", "an engine with cylinders", "none");
  InstrumentSet inst = cfg.instruments;
  // Check bodies.
  auto has_mass = [&](const std::string& n) {
    for (const Mass& ms : m.masses)
      if (ms.name == n) return true;
    return false;
  };
  if (inst.s6 && !has_mass(inst.s6_body))
    throw InputError(cfg.file, "instruments.s6.body", "a mass of " + m.name, "\"" + inst.s6_body + "\"");
  if (inst.rotec && !has_mass(inst.rotec_body))
    throw InputError(cfg.file, "instruments.rotec.body", "a mass of " + m.name, "\"" + inst.rotec_body + "\"");
  if (inst.pressure && (inst.pressure_setup.cylinder < 1 || inst.pressure_setup.cylinder > (int)m.cylinders.size()))
    throw InputError(cfg.file, "instruments.pressure.cylinder", "a cylinder of " + m.name,
                     std::to_string(inst.pressure_setup.cylinder));
  inst.s6_setup.rim.spacing_error = DrawSpacing(inst.s6_setup.rim.teeth, cfg.s6_spacing_rms, cfg.options.seed * 7 + 1);
  inst.rotec_setup.disc.spacing_error =
      DrawSpacing(inst.rotec_setup.disc.teeth, cfg.rotec_spacing_rms, cfg.options.seed * 7 + 2);
  // Stage everything in a hidden sibling folder; one rename (an atomic exchange when the
  // folder exists) puts it in place. The caller checked the target (OutputPlan).
  StagedDirectory staged(out_dir, "synth");
  const fs::path stage(staged.path());
  fs::create_directories(stage / "points");
  fs::create_directories(stage / "truth");
  if (cfg.write_raw) fs::create_directories(stage / "raw");
  nlohmann::json campaign;
  campaign["format"] = "flywheel-campaign/1";
  campaign["name"] = cfg.name;
  campaign["description"] = cfg.description;
  campaign["truth_engine"] = fs::path(cfg.truth_engine).filename().string();
  campaign["generated_by"] = "flywheel synth " + fs::path(cfg.file).filename().string();
  campaign["seed"] = cfg.options.seed;
  campaign["points"] = nlohmann::json::array();
  std::vector<std::string> raw_paths;
  std::vector<PressureSet> nominal_pressure;
  {
    for (size_t i = 0; i < cfg.points.size(); ++i) {
      const SynthPoint& sp = cfg.points[i];
      SynthOptions so = cfg.options;
      so.seed = cfg.options.seed * 1000003ULL + i;
      if (verbose) std::cerr << "synth: " << sp.name << " (" << i + 1 << "/" << cfg.points.size() << ")\n";
      const SynthPointResult R = SynthesizePoint(m, truth.params, sp, inst, so);
      if (!R.status.ok) throw std::runtime_error("point " + sp.name + ": " + R.status.message);
      // Raw record.
      nlohmann::json meta;
      meta["format"] = "flywheel-raw/1";
      meta["name"] = sp.name;
      meta["engine"] = m.name;
      meta["mean_values"] = {{"speed_rpm", sp.speed_rpm},
                             {"load_torque", R.load_torque},
                             {"exhaust_pressure_bar", R.exhaust_pressure / 1e5},
                             {"boost_pressure_bar", R.boost_pressure / 1e5}};
      meta["fuel_mg"] = R.fuel_mg;
      if (!sp.motored) meta["load_fraction"] = sp.load_fraction;
      meta["provenance"] = {{"synthesised", true},
                            {"campaign", cfg.name},
                            {"truth_engine", m.name},
                            {"seed", so.seed},
                            {"motored", sp.motored},
                            {"brake_torque_Nm", R.brake_torque},
                            {"friction_torque_Nm", R.friction_torque},
                            {"peak_pressure_bar", R.peak_pressure / 1e5},
                            {"cycles", so.cycles}};
      const std::string base = sp.name;
      std::vector<DatChannel> ch;
      if (inst.s6) {
        DatChannel c;
        c.name = "s6_ticks";
        c.unit = "ticks";
        c.type = DatType::kInt32;
        c.file = base + "_s6.I32";
        c.comment = "S6 bore time differences, 5 MHz counter, first from TDC of cylinder 1";
        for (auto t : R.s6_ticks) c.values.push_back(static_cast<double>(t));
        c.count = static_cast<long long>(c.values.size());
        ch.push_back(c);
        meta["s6"] = {{"ticks", {{"dat", base + ".DAT"}, {"channel", "s6_ticks"}}},
                      {"clock_hz", inst.s6_setup.clock},
                      {"bores", inst.s6_setup.rim.teeth},
                      {"body", inst.s6_body}};
      }
      if (inst.rotec) {
        DatChannel c;
        c.name = "rotec_pulses";
        c.unit = "s";
        c.type = DatType::kReal32;
        c.file = base + "_pulses.R32";
        c.comment = "TTL pulse time stamps from the start of the record (frequency scaler output)";
        c.values = R.rotec.pulse_times;
        c.count = static_cast<long long>(c.values.size());
        ch.push_back(c);
        DatChannel t = c;
        t.name = "rotec_trigger";
        t.file = base + "_trigger.R32";
        t.comment = "trigger tooth time stamps";
        t.values = R.rotec.trigger_times;
        t.count = static_cast<long long>(t.values.size());
        ch.push_back(t);
        const char* sc = inst.rotec_setup.scaler == Scaler::kExtrapolate ? "extrapolate"
                         : inst.rotec_setup.scaler == Scaler::kIdeal     ? "ideal"
                                                                         : "teeth";
        const int ppr =
            inst.rotec_setup.scaler == Scaler::kTeeth ? inst.rotec_setup.disc.teeth : inst.rotec_setup.pulses_per_rev;
        meta["rotec"] = {{"pulses", {{"dat", base + ".DAT"}, {"channel", "rotec_pulses"}}},
                         {"trigger", {{"dat", base + ".DAT"}, {"channel", "rotec_trigger"}}},
                         {"clock_hz", inst.rotec_setup.clock},
                         {"pulses_per_rev", ppr},
                         {"trigger_angle_deg", inst.rotec_setup.trigger_angle / kDeg},
                         {"scaler", sc},
                         {"body", inst.rotec_body}};
      }
      if (inst.pressure) {
        DatChannel t;
        t.name = "pressure_time";
        t.unit = "s";
        t.implicit = true;
        t.type = DatType::kReal64;
        t.count = static_cast<long long>(R.pressure.time.size());
        t.start = 0.0;
        t.step = 1.0 / inst.pressure_setup.rate;
        t.comment = "analogue sample times";
        ch.push_back(t);
        DatChannel v;
        v.name = "pressure_voltage";
        v.unit = "V";
        v.type = DatType::kReal32;
        v.file = base + "_pressure.R32";
        v.comment = "charge-amplifier output of cylinder " + std::to_string(inst.pressure_setup.cylinder);
        v.values = R.pressure.voltage;
        v.count = static_cast<long long>(v.values.size());
        ch.push_back(v);
        meta["pressure"] = {{"time", {{"dat", base + ".DAT"}, {"channel", "pressure_time"}}},
                            {"voltage", {{"dat", base + ".DAT"}, {"channel", "pressure_voltage"}}},
                            {"gain_V_per_bar", inst.pressure_setup.gain * 1e5},
                            {"cylinder", inst.pressure_setup.cylinder},
                            {"timebase", "rotec"}};
      }
      const fs::path rawdir = stage / "raw";
      fs::create_directories(rawdir);
      // Alternate byte orders between points so both are exercised by import.
      WriteDat((rawdir / (base + ".DAT")).string(), ch, (i % 2) ? ByteOrder::kBig : ByteOrder::kLittle, "CHANNEL",
               {{101, "flywheel synthetic record " + sp.name},
                {103, "flywheel synth"},
                // A synthetic record has no recording time: a fixed one keeps reruns byte-identical.
                {104, "01-01-2004"},
                {105, "00:00:00"}});
      WriteFileAtomic((rawdir / (base + ".json")).string(), meta.dump(1) + "\n");
      // Truth.
      nlohmann::json tj;
      tj["format"] = "flywheel-truth/1";
      tj["name"] = sp.name;
      tj["note"] =
          "the truth behind the synthetic record: cycle means of the true interval-mean speeds (perfect wheel, perfect "
          "clock) and the true pressure of the measured cylinder";
      tj["friction_scale"] = R.friction_scale;
      tj["load_torque"] = R.load_torque;
      tj["brake_torque_Nm"] = R.brake_torque;
      tj["mean_speed_rpm"] = R.mean_speed * 30.0 / M_PI;
      tj["fuel_mg"] = R.fuel_mg;
      auto rpm = [](const std::vector<double>& v) {
        std::vector<double> o(v.size());
        for (size_t k = 0; k < v.size(); ++k) o[k] = v[k] * 30.0 / M_PI;
        return o;
      };
      if (inst.s6) tj["s6_speed_rpm"] = rpm(R.truth_s6_speed);
      if (inst.rotec) tj["rotec_speed_rpm"] = rpm(R.truth_rotec_speed);
      if (inst.pressure) {
        std::vector<double> pb(R.truth_pressure.size());
        for (size_t k = 0; k < pb.size(); ++k) pb[k] = R.truth_pressure[k] / 1e5;
        tj["pressure_bar"] = pb;
        tj["pressure_step_deg"] = 0.5;
        tj["pressure_cylinder"] = inst.pressure_setup.cylinder;
      }
      tj["rotec_spacing_error_rad"] = inst.rotec_setup.disc.spacing_error;
      tj["s6_spacing_error_rad"] = inst.s6_setup.rim.spacing_error;
      WriteFileAtomic((stage / "truth" / (base + ".json")).string(), tj.dump(1) + "\n");
      raw_paths.push_back((rawdir / (base + ".json")).string());
      nominal_pressure.push_back(R.mean_pressure);
    }
    // Spacing errors from the motored point, modelled with spacing_model.
    ImportOptions io;
    if (!cfg.spacing_model.empty()) {
      int mi = -1;
      for (size_t i = 0; i < cfg.points.size(); ++i)
        if (cfg.points[i].motored) mi = static_cast<int>(i);
      if (mi < 0)
        throw InputError(cfg.file, "spacing_model", "a motored point in \"points\" to estimate spacing from", "none");
      const EngineConfig sm = LoadEngineConfig(cfg.spacing_model);
      if (verbose)
        std::cerr << "synth: spacing errors from " << cfg.points[mi].name << " with " << sm.model.name << "\n";
      const SpacingEstimate est = EstimateSpacingFromMotored(ReadRawRecord(raw_paths[mi]), sm, cfg.options.solver);
      WriteSpacing((stage / "spacing.json").string(), est.correction,
                   "estimated by flywheel synth from the motored record " + cfg.points[mi].name + " modelled with " +
                       sm.model.name,
                   "raw/" + cfg.points[mi].name + ".json");
      io.spacing = est.correction;
      campaign["spacing"] = "spacing.json";
    }
    for (size_t i = 0; i < cfg.points.size(); ++i) {
      const SynthPoint& sp = cfg.points[i];
      const std::string base = sp.name;
      const SynthPointResult R{.mean_pressure = nominal_pressure[i]};
      // Angle domain, by the same import a user runs.
      const RawRecord raw = ReadRawRecord(raw_paths[i]);
      ImportOptions iop = io;
      if (sp.motored) iop.spacing.clear();
      PointDataset d = ImportRecord(raw, m, iop);
      if (!iop.spacing.empty()) d.provenance["spacing_compensation"] = "spacing.json";
      if (!inst.pressure) {
        const int rc = cfg.reference_pressure_cylinder;
        if (rc < 1 || rc > static_cast<int>(m.cylinders.size()))
          throw InputError(cfg.file, "reference_pressure_cylinder",
                           "a cylinder whose synthesised pressure the points carry (there is no pressure chain)",
                           std::to_string(rc));
        PressureSignal ps;
        ps.cylinder = rc;
        ps.step = 0.5 * kDeg;
        ps.cycles = 0;
        for (int g = 0; g < 1440; ++g) {
          ps.pressure.push_back(R.mean_pressure.traces[rc - 1](g * ps.step));
          ps.sigma.push_back(0.0);
        }
        d.pressure.push_back(ps);
        d.provenance["pressure_note"] = "not measured on this record: the synthesised nominal pressure of cylinder " +
                                        std::to_string(rc) +
                                        " at the same operating point (as the thesis used test-bed curves)";
      }
      WriteFileAtomic((stage / "points" / (base + ".json")).string(), PointToJson(d).dump(1) + "\n");
      campaign["points"].push_back({{"name", sp.name},
                                    {"file", "points/" + base + ".json"},
                                    {"raw", cfg.write_raw ? "raw/" + base + ".json" : ""},
                                    {"truth", "truth/" + base + ".json"},
                                    {"speed_rpm", sp.speed_rpm},
                                    {"load_fraction", sp.load_fraction},
                                    {"motored", sp.motored}});
    }
    if (!cfg.write_raw) fs::remove_all(stage / "raw");
    WriteFileAtomic((stage / "campaign.json").string(), campaign.dump(1) + "\n");
  }
  staged.Commit();
  return static_cast<int>(cfg.points.size());
}

}  // namespace flywheel
