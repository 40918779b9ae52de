#include "io/dataset.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <random>
#include <sstream>

#include "io/diadem.h"
#include "io/json_reader.h"
#include "io/limits.h"
#include "io/output.h"
#include "io/paths.h"

namespace flywheel {

namespace fs = std::filesystem;

namespace {
constexpr double kDeg = M_PI / 180.0;
constexpr double kRpm = 30.0 / M_PI;

std::vector<double> Scaled(const std::vector<double>& v, double f) {
  std::vector<double> o(v.size());
  for (size_t i = 0; i < v.size(); ++i) o[i] = v[i] * f;
  return o;
}

std::vector<double> NumberArray(const JsonNode& n, const std::string& key, double scale) {
  JsonNode a = n.Child(key);
  const size_t m = a.ArraySize();
  if (m > static_cast<size_t>(kMaxSamplesPerSignal))
    a.Fail("", "at most " + std::to_string(kMaxSamplesPerSignal) + " values", std::to_string(m));
  std::vector<double> v(m);
  for (size_t i = 0; i < m; ++i) {
    const auto& x = a.json()[i];
    if (!x.is_number()) a.Fail("[" + std::to_string(i) + "]", "a number", Describe(x));
    v[i] = x.get<double>() * scale;
  }
  return v;
}
}  // namespace

// ---- angle-domain points ---------------------------------------------------------------
nlohmann::json PointToJson(const PointDataset& d) {
  nlohmann::json j;
  j["format"] = "flywheel-point/1";
  j["name"] = d.name;
  j["engine"] = d.engine;
  j["speed_rpm"] = d.speed_rpm;
  j["load_torque"] = d.load_torque;
  if (d.load_fraction >= 0) j["load_fraction"] = d.load_fraction;
  j["exhaust_pressure_bar"] = d.exhaust_pressure / 1e5;
  j["boost_pressure_bar"] = d.boost_pressure / 1e5;
  j["fuel_mg"] = d.fuel_mg;
  j["provenance"] = d.provenance;
  nlohmann::json pa = nlohmann::json::array();
  for (const auto& p : d.pressure)
    pa.push_back(
        {{"cylinder", p.cylinder},
         {"step_deg", p.step / kDeg},
         {"cycles", p.cycles},
         {"peg_offset_mean_bar", p.peg_offset_mean / 1e5},
         {"systematic_bar", p.systematic / 1e5},
         {"systematic_scale_rel", p.systematic_scale_rel},
         {"systematic_deg", p.systematic_phase / kDeg},
         {"note", "cycle mean over the cylinder's own angle (0 = its firing TDC), pegged to the exhaust pressure"},
         {"pressure_bar", Scaled(p.pressure, 1e-5)},
         {"sigma_bar", Scaled(p.sigma, 1e-5)}});
  j["pressure"] = pa;
  nlohmann::json sa = nlohmann::json::array();
  for (const auto& s : d.speed)
    sa.push_back({{"instrument", s.instrument},
                  {"body", s.body},
                  {"kind", s.kind},
                  {"interval_deg", s.interval / kDeg},
                  {"cycles", s.cycles},
                  {"lag1_correlation", s.lag1_correlation},
                  {"low_resolution_samples", s.low_resolution_samples},
                  {"uncertainty_bound_rpm", s.bound * kRpm},
                  {"note", s.note},
                  {"theta_deg", Scaled(s.angle, 1.0 / kDeg)},
                  {"speed_rpm", Scaled(s.speed, kRpm)},
                  {"sigma_rpm", Scaled(s.sigma, kRpm)},
                  {"floor_rpm", Scaled(s.floor, kRpm)}});
  j["speed"] = sa;
  return j;
}

// A step that divides 720 deg into whole samples, within [lo, hi] deg.
bool DividesCycle(double step_deg, double lo, double hi) {
  if (!(step_deg >= lo && step_deg <= hi)) return false;
  const double n = 720.0 / step_deg;
  return std::abs(n - std::round(n)) <= 1e-6 * n;
}

PointDataset PointFromJson(const nlohmann::json& j, const std::string& file) {
  JsonNode r(j, file, "");
  r.ExpectObject({"format", "name", "engine", "speed_rpm", "load_torque", "load_fraction", "exhaust_pressure_bar",
                  "boost_pressure_bar", "fuel_mg", "provenance", "pressure", "speed"});
  if (r.String("format") != "flywheel-point/1") r.Fail("format", "\"flywheel-point/1\"", Describe(j["format"]));
  PointDataset d;
  d.file = file;
  d.name = r.String("name");
  ValidateName(r, "name", d.name);
  d.engine = r.String("engine", "");
  d.speed_rpm = r.Positive("speed_rpm");
  d.load_torque = r.Number("load_torque");
  d.load_fraction = r.Number("load_fraction", -1.0);
  d.exhaust_pressure = r.Number("exhaust_pressure_bar", 0.0) * 1e5;
  d.boost_pressure = r.Number("boost_pressure_bar", 0.0) * 1e5;
  if (r.Has("fuel_mg")) d.fuel_mg = NumberArray(r, "fuel_mg", 1.0);
  if (r.Has("provenance")) d.provenance = j["provenance"];
  if (r.Has("pressure")) {
    JsonNode pa = r.Child("pressure");
    for (size_t i = 0; i < pa.ArraySize(); ++i) {
      JsonNode p = pa.At(i);
      p.ExpectObject({"cylinder", "step_deg", "cycles", "peg_offset_mean_bar", "note", "pressure_bar", "sigma_bar",
                      "systematic_bar", "systematic_scale_rel", "systematic_deg"});
      PressureSignal s;
      s.cylinder = p.Integer("cylinder");
      if (s.cylinder < 1 || s.cylinder > kMaxCylinders)
        p.Fail("cylinder", "a cylinder number 1.." + std::to_string(kMaxCylinders), std::to_string(s.cylinder));
      for (const PressureSignal& q : d.pressure)
        if (q.cylinder == s.cylinder)
          p.Fail("cylinder", "one pressure signal per cylinder", std::to_string(s.cylinder) + " again");
      const double step_deg = p.Positive("step_deg");
      if (!DividesCycle(step_deg, kMinStepDeg, kMaxPressureStepDeg))
        p.Fail("step_deg",
               "a step in [" + std::to_string(kMinStepDeg) + ", " + std::to_string(kMaxPressureStepDeg) +
                   "] deg dividing 720 deg into whole samples",
               Describe(p.json()["step_deg"]));
      s.step = step_deg * kDeg;
      s.cycles = p.Integer("cycles", 0);
      if (s.cycles < 0) p.Fail("cycles", "a count >= 0", std::to_string(s.cycles));
      s.peg_offset_mean = p.Number("peg_offset_mean_bar", 0.0) * 1e5;
      s.systematic = p.NonNegative("systematic_bar", 0.0) * 1e5;
      s.systematic_scale_rel = p.NonNegative("systematic_scale_rel", 0.0);
      s.systematic_phase = p.NonNegative("systematic_deg", 0.0) * kDeg;
      s.pressure = NumberArray(p, "pressure_bar", 1e5);
      for (size_t k = 0; k < s.pressure.size(); ++k)
        if (!(s.pressure[k] >= 0.0))
          p.Fail("pressure_bar[" + std::to_string(k) + "]", "an absolute pressure >= 0 bar",
                 Describe(p.json()["pressure_bar"][k]));
      if (p.Has("sigma_bar")) {
        s.sigma = NumberArray(p, "sigma_bar", 1e5);
        if (s.sigma.size() != s.pressure.size())
          p.Fail("sigma_bar", "as many values as pressure_bar (" + std::to_string(s.pressure.size()) + ")",
                 std::to_string(s.sigma.size()));
        for (size_t k = 0; k < s.sigma.size(); ++k)
          if (!(s.sigma[k] >= 0.0))
            p.Fail("sigma_bar[" + std::to_string(k) + "]", "a value >= 0", Describe(p.json()["sigma_bar"][k]));
      }
      const double n = 4.0 * M_PI / s.step;
      if (std::abs(n - std::round(n)) > 1e-6 || static_cast<size_t>(std::llround(n)) != s.pressure.size())
        p.Fail("pressure_bar", std::to_string(std::llround(n)) + " samples (720 deg / step_deg)",
               std::to_string(s.pressure.size()));
      d.pressure.push_back(s);
    }
  }
  if (r.Has("speed")) {
    JsonNode sa = r.Child("speed");
    for (size_t i = 0; i < sa.ArraySize(); ++i) {
      JsonNode p = sa.At(i);
      p.ExpectObject({"instrument", "body", "kind", "interval_deg", "cycles", "lag1_correlation",
                      "low_resolution_samples", "uncertainty_bound_rpm", "note", "theta_deg", "speed_rpm", "sigma_rpm",
                      "floor_rpm"});
      SpeedSignal s;
      s.instrument = p.String("instrument");
      s.body = p.String("body");
      s.kind = p.String("kind", "interval_mean");
      if (s.kind != "interval_mean") p.Fail("kind", "\"interval_mean\"", "\"" + s.kind + "\"");
      const double interval_deg = p.Positive("interval_deg");
      if (!DividesCycle(interval_deg, kMinStepDeg, 360.0))
        p.Fail("interval_deg",
               "a mark interval in [" + std::to_string(kMinStepDeg) + ", 360] deg dividing 720 deg into whole samples",
               Describe(p.json()["interval_deg"]));
      s.interval = interval_deg * kDeg;
      for (const SpeedSignal& q : d.speed)
        if (q.instrument == s.instrument)
          p.Fail("instrument", "one speed signal per instrument", "\"" + s.instrument + "\" again");
      s.cycles = p.Integer("cycles", 0);
      if (s.cycles < 0) p.Fail("cycles", "a count >= 0", std::to_string(s.cycles));
      s.lag1_correlation = p.Number("lag1_correlation", 0.0);
      if (!(std::abs(s.lag1_correlation) < 1.0))
        p.Fail("lag1_correlation", "a correlation in (-1, 1)", Describe(p.json()["lag1_correlation"]));
      s.bound = p.Number("uncertainty_bound_rpm", 0.0) / kRpm;
      s.note = p.String("note", "");
      s.angle = NumberArray(p, "theta_deg", kDeg);
      s.speed = NumberArray(p, "speed_rpm", 1.0 / kRpm);
      s.sigma = NumberArray(p, "sigma_rpm", 1.0 / kRpm);
      if (p.Has("floor_rpm")) s.floor = NumberArray(p, "floor_rpm", 1.0 / kRpm);
      if (s.speed.size() != s.angle.size() || s.sigma.size() != s.angle.size())
        p.Fail("speed_rpm", "theta_deg, speed_rpm and sigma_rpm of equal length", "different lengths");
      if (!s.floor.empty() && s.floor.size() != s.angle.size())
        p.Fail("floor_rpm", "as many values as theta_deg (" + std::to_string(s.angle.size()) + ")",
               std::to_string(s.floor.size()));
      // One whole cycle of interval means at mid-angle: 720 / interval_deg samples on a
      // uniform grid of that step, increasing, within [0, 720) deg.
      const size_t want = static_cast<size_t>(std::llround(720.0 / interval_deg));
      if (s.angle.size() != want)
        p.Fail("theta_deg",
               std::to_string(want) + " samples (720 deg / interval_deg " + Describe(p.json()["interval_deg"]) + ")",
               std::to_string(s.angle.size()));
      const double tol = 1e-6 * s.interval + 1e-9;
      for (size_t k = 0; k < s.angle.size(); ++k) {
        const std::string at = "theta_deg[" + std::to_string(k) + "]";
        if (!(s.angle[k] >= 0.0 && s.angle[k] < 4 * M_PI))
          p.Fail(at, "an angle in [0, 720) deg", Describe(p.json()["theta_deg"][k]));
        if (k > 0 && std::abs(s.angle[k] - s.angle[k - 1] - s.interval) > tol)
          p.Fail(at, "increasing angles one interval_deg (" + std::to_string(interval_deg) + " deg) apart",
                 Describe(p.json()["theta_deg"][k]) + " after " + Describe(p.json()["theta_deg"][k - 1]));
        if (!(s.speed[k] > 0.0))
          p.Fail("speed_rpm[" + std::to_string(k) + "]", "a positive speed", Describe(p.json()["speed_rpm"][k]));
        if (!s.floor.empty() && !(s.floor[k] >= 0.0))
          p.Fail("floor_rpm[" + std::to_string(k) + "]", "a value >= 0", Describe(p.json()["floor_rpm"][k]));
      }
      for (size_t k = 0; k < s.sigma.size(); ++k)
        if (!(s.sigma[k] > 0))
          p.Fail("sigma_rpm[" + std::to_string(k) + "]", "a positive uncertainty", std::to_string(s.sigma[k] * kRpm));
      d.speed.push_back(s);
    }
  }
  return d;
}

PointDataset ReadPoint(const std::string& path) {
  return PointFromJson(ReadJsonFile(path), path);
}

PressureSet PressureFromPoint(const PointDataset& d, int nc, int cylinder) {
  const std::string where = d.file.empty() ? d.name : d.file;
  if (d.pressure.empty()) throw InputError(where, "pressure", "a measured cylinder pressure", "none");
  const PressureSignal* s = &d.pressure[0];
  if (cylinder > 0) {
    s = nullptr;
    std::string have;
    for (const auto& p : d.pressure) {
      if (p.cylinder == cylinder) s = &p;
      have += (have.empty() ? "" : ", ") + std::to_string(p.cylinder);
    }
    if (!s)
      throw InputError(where, "pressure", "a pressure signal of cylinder " + std::to_string(cylinder),
                       "only cylinder(s) " + have);
  }
  if (s->pressure.size() < 4)
    throw InputError(where, "pressure", "at least 4 pressure samples", std::to_string(s->pressure.size()));
  std::vector<double> x(s->pressure.size());
  for (size_t k = 0; k < x.size(); ++k) x[k] = s->step * k;
  PressureSet ps;
  ps.traces.push_back(PeriodicHermite(x, s->pressure, 4.0 * M_PI));
  ps.trace_of_cylinder.assign(nc, 0);
  ps.source = d.name + " (cylinder " + std::to_string(s->cylinder) + ", replicated to all with their phase)";
  return ps;
}

OperatingPoint OperatingPointFromDataset(const PointDataset& d, int nc) {
  OperatingPoint op;
  op.name = d.name;
  op.mean_speed = d.speed_rpm * M_PI / 30.0;
  op.load_torque = d.load_torque;
  op.balance = Balance::kFriction;
  if (nc > 0) op.pressure = PressureFromPoint(d, nc);
  return op;
}

std::vector<CampaignEntry> ReadCampaignIndex(const std::string& path) {
  const nlohmann::json j = ReadJsonFile(path);
  const JsonNode root(j, path, "");
  const JsonNode pts = root.Child("points");
  std::vector<CampaignEntry> out;
  for (size_t i = 0; i < pts.ArraySize(); ++i) {
    const JsonNode p = pts.At(i);
    CampaignEntry e;
    e.name = p.String("name");
    ValidateName(p, "name", e.name);
    e.file = ResolvePath(path, p.String("file"));
    e.speed_rpm = p.Number("speed_rpm", 0.0);
    e.load_fraction = p.Number("load_fraction", -1.0);
    e.motored = p.Bool("motored", false);
    out.push_back(e);
  }
  return out;
}

// ---- raw records -------------------------------------------------------------------------
namespace {
// Keeps every d-th mark counted from the reference angle (the Rotec pulses that
// coincide with teeth).
AngleMap DecimateMap(const AngleMap& map, int d, double pitch, double ref) {
  AngleMap dm;
  for (size_t i = 0; i < map.t.size(); ++i) {
    const long long k = std::llround((map.angle[i] - ref) / pitch);
    if (((k % d) + d) % d != 0) continue;
    dm.t.push_back(map.t[i]);
    dm.angle.push_back(map.angle[i]);
    dm.resolution.push_back(map.resolution[i]);
    if (!map.variance.empty()) dm.variance.push_back(map.variance[i]);
  }
  return dm;
}
InputError WrapRaw(const RawDataError& e, const std::string& where) {
  return InputError(where, e.channel + " sample " + std::to_string(e.index), "valid raw data", e.detail);
}

// S6 tick counts, which must be integers.
std::vector<long long> S6Ticks(const RawRecord& raw) {
  std::vector<long long> ticks;
  for (size_t i = 0; i < raw.s6_ticks.values.size(); ++i) {
    const double v = raw.s6_ticks.values[i];
    if (!std::isfinite(v) || v != std::round(v))
      throw InputError(raw.s6_ticks.where, "sample " + std::to_string(i), "an integer tick count", std::to_string(v));
    ticks.push_back(static_cast<long long>(v));
  }
  return ticks;
}

// The Rotec angle map of a raw record: pulses placed from the trigger, checked to cover a
// cycle, phased by the synchronised pressure when there is one, and reduced to the pulses
// that coincide with teeth when the scaler extrapolates (every `decimate`-th: 1800/720 =
// 5/2, every 5th pulse is every 2nd tooth, 1°). `phased` says whether pressure set the phase.
struct RotecMap {
  AngleMap map;
  double pitch = 0.0;  // of the kept marks [rad]
  int per_rev = 0;     // kept marks per revolution
  int decimate = 1;
  bool phased = false;
};
RotecMap RotecMapOf(const RawRecord& raw, const EngineModel& engine, int decimate) {
  JsonNode r(raw.meta, raw.file, "");
  JsonNode s = r.Child("rotec");
  const double clock = s.Positive("clock_hz");
  const int ppr = s.Integer("pulses_per_rev", 1800);
  if (ppr < 8 || ppr > 100000)
    s.Fail("pulses_per_rev", "a pulse count in [8, 100000] per revolution", std::to_string(ppr));
  const std::string scaler = s.String("scaler", "extrapolate");
  if (scaler != "extrapolate" && scaler != "ideal" && scaler != "teeth")
    s.Fail("scaler", "\"extrapolate\", \"ideal\" or \"teeth\"", "\"" + scaler + "\"");
  if (scaler == "extrapolate" && decimate > 1 && ppr % decimate != 0)
    s.Fail("pulses_per_rev", "a multiple of " + std::to_string(decimate) + " for the extrapolating scaler",
           std::to_string(ppr));
  const double trig = s.Number("trigger_angle_deg", 0.0) * kDeg;
  const double pitch = 2 * M_PI / ppr;
  RotecMap R;
  try {
    R.map = MapFromTrigger(raw.rotec_pulses.values, raw.rotec_trigger.values, pitch, trig, clock,
                           raw.rotec_pulses.real32, "rotec pulses", "rotec trigger");
  } catch (const RawDataError& e) {
    throw WrapRaw(e, e.channel == "rotec trigger" ? raw.rotec_trigger.where : raw.rotec_pulses.where);
  }
  if (R.map.angle.empty() || R.map.angle.back() - R.map.angle.front() < 4 * M_PI)
    throw WrapRaw(RawDataError("rotec pulses", static_cast<long long>(raw.rotec_pulses.values.size()),
                               "record shorter than one whole cycle"),
                  raw.rotec_pulses.where);
  if (raw.has_pressure) {
    const int cyl = r.Child("pressure").Integer("cylinder");
    if (cyl < 1 || cyl > static_cast<int>(engine.cylinders.size()))
      r.Child("pressure").Fail("cylinder", "a cylinder of engine " + engine.name, std::to_string(cyl));
    try {
      PhaseFromPressure(&R.map, raw.pressure_time.values, raw.pressure_voltage.values, engine.cylinders[cyl - 1].phase);
    } catch (const RawDataError& e) {
      throw WrapRaw(e, raw.pressure_voltage.where);
    }
    R.phased = true;
  }
  R.decimate = scaler == "extrapolate" ? decimate : 1;
  if (R.decimate > 1) R.map = DecimateMap(R.map, R.decimate, pitch, trig);
  R.pitch = pitch * R.decimate;
  R.per_rev = ppr / R.decimate;
  return R;
}

RawChannel ReadChannel(const JsonNode& src, const std::string& file, std::map<std::string, DatFile>* dat_cache) {
  src.ExpectObject({"dat", "channel", "csv", "column", "stamp_type"});
  RawChannel c;
  if (src.Has("dat")) {
    const std::string dpath = ResolvePath(file, src.String("dat"));
    auto it = dat_cache->find(dpath);
    if (it == dat_cache->end()) it = dat_cache->emplace(dpath, ReadDat(dpath)).first;
    const DatChannel& ch = it->second.Channel(src.String("channel"));
    c.values = ch.values;
    c.real32 = ch.type == DatType::kReal32;
    c.where = dpath + ":" + ch.name;
    if (ch.has_invalid && std::isfinite(it->second.invalid_value)) {
      // The invalid-value marker (key 111) as stored in the channel's type.
      const double marker =
          c.real32 ? static_cast<double>(static_cast<float>(it->second.invalid_value)) : it->second.invalid_value;
      for (size_t i = 0; i < c.values.size(); ++i)
        if (c.values[i] == marker)
          throw InputError(c.where, "sample " + std::to_string(i), "a valid sample",
                           "the invalid-value marker (key 111)");
    }
  } else if (src.Has("csv")) {
    const std::string cpath = ResolvePath(file, src.String("csv"));
    const std::string col = src.String("column");
    std::istringstream f(ReadInputFile(cpath, "a readable CSV file", kMaxTextFileBytes));
    std::string line;
    std::getline(f, line);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::vector<std::string> hdr;
    {
      std::stringstream ss(line);
      std::string h;
      while (std::getline(ss, h, ',')) hdr.push_back(h);
    }
    int ic = -1;
    for (size_t i = 0; i < hdr.size(); ++i)
      if (hdr[i] == col) ic = static_cast<int>(i);
    if (ic < 0) throw InputError(cpath, "line 1", "a column \"" + col + "\"", "columns " + line);
    int ln = 1;
    while (std::getline(f, line)) {
      ++ln;
      if (line.empty()) continue;
      std::stringstream ss(line);
      std::string v;
      for (int i = 0; i <= ic; ++i) std::getline(ss, v, ',');
      char* end = nullptr;
      const double x = std::strtod(v.c_str(), &end);
      if (end == v.c_str() || !std::isfinite(x))
        throw InputError(cpath, "line " + std::to_string(ln), "a finite number in column " + col, "\"" + v + "\"");
      c.values.push_back(x);
    }
    c.where = cpath + ":" + col;
    // A CSV holds decimal text: how the numbers were stored before (e.g. REAL32 time
    // stamps exported as text) sets their resolution, and only the source can say.
    const std::string st = src.String("stamp_type", "real64");
    if (st == "real32") {
      // The text is the float's decimal rendering: back to the float it was.
      c.real32 = true;
      for (double& v : c.values) v = static_cast<double>(static_cast<float>(v));
    } else if (st != "real64")
      src.Fail("stamp_type", "\"real32\" or \"real64\" (how the values were stored)", "\"" + st + "\"");
  } else {
    src.Fail("", "a source: {\"dat\", \"channel\"} or {\"csv\", \"column\"}", "neither");
  }
  return c;
}
}  // namespace

RawRecord ReadRawRecord(const std::string& path) {
  RawRecord R;
  R.file = path;
  R.meta = ReadJsonFile(path);
  JsonNode r(R.meta, path, "");
  r.ExpectObject(
      {"format", "name", "engine", "mean_values", "fuel_mg", "load_fraction", "provenance", "s6", "rotec", "pressure"});
  if (r.String("format") != "flywheel-raw/1") r.Fail("format", "\"flywheel-raw/1\"", Describe(R.meta["format"]));
  JsonNode mv = r.Child("mean_values");
  mv.ExpectObject({"speed_rpm", "load_torque", "exhaust_pressure_bar", "boost_pressure_bar"});
  mv.Positive("speed_rpm");
  mv.Number("load_torque");
  std::map<std::string, DatFile> cache;
  if (r.Has("s6")) {
    JsonNode s = r.Child("s6");
    s.ExpectObject({"ticks", "clock_hz", "bores", "body"});
    R.s6_ticks = ReadChannel(s.Child("ticks"), path, &cache);
    R.has_s6 = true;
  }
  if (r.Has("rotec")) {
    JsonNode s = r.Child("rotec");
    s.ExpectObject({"pulses", "trigger", "clock_hz", "pulses_per_rev", "trigger_angle_deg", "scaler", "body"});
    R.rotec_pulses = ReadChannel(s.Child("pulses"), path, &cache);
    R.rotec_trigger = ReadChannel(s.Child("trigger"), path, &cache);
    R.has_rotec = true;
  }
  if (r.Has("pressure")) {
    JsonNode s = r.Child("pressure");
    s.ExpectObject({"time", "voltage", "gain_V_per_bar", "cylinder", "timebase", "peg_uncertainty_bar",
                    "gain_uncertainty_rel", "phase_uncertainty_deg"});
    const std::string tb = s.String("timebase", "rotec");
    if (tb != "rotec")
      s.Fail("timebase", "\"rotec\" (the pressure is mapped to angle by the Rotec tooth times)", "\"" + tb + "\"");
    s.NonNegative("peg_uncertainty_bar", kDefaultPegUncertaintyBar);
    s.NonNegative("gain_uncertainty_rel", kDefaultGainUncertaintyRel);
    s.NonNegative("phase_uncertainty_deg", kDefaultPhaseUncertaintyDeg);
    R.pressure_time = ReadChannel(s.Child("time"), path, &cache);
    R.pressure_voltage = ReadChannel(s.Child("voltage"), path, &cache);
    if (R.pressure_time.values.size() != R.pressure_voltage.values.size())
      s.Fail("voltage", "as many samples as the time channel (" + std::to_string(R.pressure_time.values.size()) + ")",
             std::to_string(R.pressure_voltage.values.size()));
    R.has_pressure = true;
  }
  return R;
}

PointDataset ImportRecord(const RawRecord& raw, const EngineModel& engine, const ImportOptions& opt) {
  JsonNode r(raw.meta, raw.file, "");
  JsonNode mv = r.Child("mean_values");
  PointDataset d;
  d.name = r.String("name");
  d.engine = r.String("engine", engine.name);
  d.speed_rpm = mv.Positive("speed_rpm");
  d.load_torque = mv.Number("load_torque");
  d.exhaust_pressure = mv.Number("exhaust_pressure_bar", 1.0) * 1e5;
  d.boost_pressure = mv.Number("boost_pressure_bar", 0.0) * 1e5;
  d.load_fraction = r.Number("load_fraction", -1.0);
  if (r.Has("fuel_mg")) d.fuel_mg = NumberArray(r, "fuel_mg", 1.0);
  if (r.Has("provenance")) d.provenance = raw.meta["provenance"];
  d.provenance["imported_from"] = fs::path(raw.file).filename().string();
  const double w = d.speed_rpm / kRpm;
  // S6.
  if (raw.has_s6) {
    JsonNode s = r.Child("s6");
    const double clock = s.Positive("clock_hz");
    const int bores = s.Integer("bores", 60);
    if (bores < 4 || bores > 10000) s.Fail("bores", "a bore count in [4, 10000] per revolution", std::to_string(bores));
    const std::vector<long long> ticks = S6Ticks(raw);
    if (opt.spacing.count("s6") && opt.spacing.at("s6").size() != static_cast<size_t>(bores))
      throw InputError(opt.spacing_file, "s6.correction_rad",
                       "one correction per bore (" + std::to_string(bores) + ", s6.bores of " + raw.file + ")",
                       std::to_string(opt.spacing.at("s6").size()));
    try {
      AngleMap map = MapFromS6(ticks, bores, clock);
      if (opt.spacing.count("s6")) ApplySpacingCorrection(&map, opt.spacing.at("s6"), 2 * M_PI / bores);
      const IntervalSpeed is = SpeedFromMap(map);
      const CycleAverage ca = AverageCycles(is, 2 * bores);
      // The virtual bore (TDC, bore 0 of each revolution) is not a mark: the hardware
      // bridges it, so its two neighbouring intervals are not measured separately. Their
      // uncertainty covers the bridging: at least the difference of the samples just outside.
      CycleAverage cav = ca;
      const int per = 2 * bores;
      for (int j = 0; j < per; ++j) {
        const double a = std::fmod(cav.angle[j], 2 * M_PI);
        const double pitch_b = 2 * M_PI / bores;
        const bool before = std::abs(a - (2 * M_PI - 0.5 * pitch_b)) < 1e-6;
        const bool after = std::abs(a - 0.5 * pitch_b) < 1e-6;
        if (!before && !after) continue;
        const int jo1 = before ? (j - 1 + per) % per : (j - 2 + per) % per;
        const int jo2 = before ? (j + 2) % per : (j + 1) % per;
        cav.sigma[j] = std::max(cav.sigma[j], std::abs(ca.mean[jo1] - ca.mean[jo2]));
      }
      SpeedSignal sg;
      sg.instrument = "s6";
      sg.body = s.String("body", "flywheel");
      sg.interval = 2 * M_PI / bores;
      sg.angle = cav.angle;
      sg.speed = cav.mean;
      sg.sigma = cav.sigma;
      sg.floor = cav.floor;
      sg.cycles = ca.cycles;
      sg.lag1_correlation = ca.lag1_correlation;
      sg.low_resolution_samples = ca.low_resolution_samples;
      sg.bound = SpeedUncertaintyBound(sg.interval, 1.0 / clock, w);
      sg.note =
          "mean speed over each bore interval, placed at mid-angle (eqs. 3.8-3.10); sigma: std of the cycle mean, "
          "floored at the clock resolution; the two intervals beside the virtual bore (TDC) carry the bridging error "
          "in their sigma";
      d.speed.push_back(sg);
    } catch (const RawDataError& e) {
      throw WrapRaw(e, raw.s6_ticks.where);
    }
  }
  // Rotec (and the pressure on its time base).
  if (raw.has_rotec) {
    JsonNode s = r.Child("rotec");
    RotecMap rm = RotecMapOf(raw, engine, opt.rotec_decimate);
    AngleMap& map = rm.map;
    if (!rm.phased)
      d.provenance["phase_note"] =
          "no synchronised pressure: the cycle phase assumes the trigger's revolution fires cylinder 1";
    const int cyl = raw.has_pressure ? r.Child("pressure").Integer("cylinder") : 0;
    const int decim = rm.decimate;
    const double spitch = rm.pitch;
    const int sppr = rm.per_rev;
    if (opt.spacing.count("rotec") && opt.spacing.at("rotec").size() != static_cast<size_t>(sppr))
      throw InputError(
          opt.spacing_file, "rotec.correction_rad",
          "one correction per kept Rotec mark (" + std::to_string(sppr) + " per revolution for " + raw.file + ")",
          std::to_string(opt.spacing.at("rotec").size()));
    if (opt.spacing.count("rotec")) ApplySpacingCorrection(&map, opt.spacing.at("rotec"), spitch);
    try {
      const IntervalSpeed is = SpeedFromMap(map);
      const CycleAverage ca = AverageCycles(is, 2 * sppr);
      SpeedSignal sg;
      sg.instrument = "rotec";
      sg.body = s.String("body", "flywheel");
      sg.interval = spitch;
      sg.angle = ca.angle;
      sg.speed = ca.mean;
      sg.sigma = ca.sigma;
      sg.floor = ca.floor;
      sg.cycles = ca.cycles;
      sg.lag1_correlation = ca.lag1_correlation;
      sg.low_resolution_samples = ca.low_resolution_samples;
      double res_max = 0;
      for (double x : map.resolution) res_max = std::max(res_max, x);
      sg.bound = SpeedUncertaintyBound(spitch, res_max, w);
      sg.note =
          std::string("mean speed over each interval of ") + std::to_string(decim) + " pulse(s), placed at mid-angle" +
          (decim > 1 ? " (only the pulses that coincide with teeth: the scaler's extrapolated ones are dropped)" : "") +
          "; time stamps " +
          (raw.rotec_pulses.real32 ? "stored as REAL32: their resolution (float ulp, up to " +
                                         std::to_string(res_max * 1e9) + " ns here) is in the floor and the bound"
                                   : "at the clock resolution") +
          "";
      d.speed.push_back(sg);
    } catch (const RawDataError& e) {
      throw WrapRaw(e, raw.rotec_pulses.where);
    }
    if (raw.has_pressure) {
      JsonNode ps = r.Child("pressure");
      const double gain = ps.Positive("gain_V_per_bar") / 1e5;
      try {
        const AnglePressure ap =
            PressureToAngle(map, raw.pressure_time.values, raw.pressure_voltage.values, gain,
                            engine.cylinders[cyl - 1].phase, d.exhaust_pressure, opt.pressure_step_deg * kDeg);
        PressureSignal sg;
        sg.cylinder = cyl;
        sg.step = opt.pressure_step_deg * kDeg;
        sg.pressure = ap.pressure;
        sg.sigma = ap.sigma;
        sg.cycles = ap.cycles;
        double s = 0;
        for (double o : ap.peg_offset) s += o;
        sg.peg_offset_mean = ap.peg_offset.empty() ? 0.0 : s / ap.peg_offset.size();
        // Systematics: the pegging assumption's allowance and the pegs' own standard error
        // (independent); the gain's calibration; the stated phase allowance and the angle
        // map's interpolation bound (taken as a further standard uncertainty).
        const double peg_ref = ps.NonNegative("peg_uncertainty_bar", kDefaultPegUncertaintyBar) * 1e5;
        sg.systematic = std::sqrt(peg_ref * peg_ref + ap.peg_sigma * ap.peg_sigma);
        sg.systematic_scale_rel = ps.NonNegative("gain_uncertainty_rel", kDefaultGainUncertaintyRel);
        const double ph = ps.NonNegative("phase_uncertainty_deg", kDefaultPhaseUncertaintyDeg) * kDeg;
        sg.systematic_phase = std::sqrt(ph * ph + ap.map_phase_error * ap.map_phase_error);
        d.pressure.push_back(sg);
      } catch (const RawDataError& e) {
        throw WrapRaw(e, raw.pressure_voltage.where);
      }
    }
  } else if (raw.has_pressure) {
    r.Fail("pressure", "a tooth time base (rotec) to map the pressure samples to crank angle", "none");
  }
  // Each instrument's time-mean speed against the record's own mean speed and against
  // the other instrument: a wrong bore or pulse count, or a wrong clock, shows here.
  std::vector<std::pair<std::string, double>> means;
  for (const SpeedSignal& sg : d.speed) {
    double inv = 0.0;
    for (double w : sg.speed) inv += 1.0 / w;
    const double mean_rpm = sg.speed.empty() ? 0.0 : sg.speed.size() / inv * kRpm;
    const std::string key = sg.instrument == "s6" ? "s6.bores" : "rotec.pulses_per_rev";
    char b[200];
    std::snprintf(b, sizeof b, "a mean speed within %.0f %% of mean_values.speed_rpm (%.6g rpm)",
                  100 * kMeanSpeedTolerance, d.speed_rpm);
    if (!(std::abs(mean_rpm - d.speed_rpm) <= kMeanSpeedTolerance * d.speed_rpm))
      r.Fail(key, b,
             sg.instrument + " imports as " + std::to_string(mean_rpm) + " rpm (check " + key + " and clock_hz)");
    means.push_back({sg.instrument, mean_rpm});
  }
  if (means.size() == 2 && !(std::abs(means[0].second - means[1].second) <= kMeanSpeedTolerance * d.speed_rpm))
    r.Fail("rotec.pulses_per_rev",
           "instruments that agree on the mean speed within " + std::to_string(100 * kMeanSpeedTolerance) + " %",
           means[0].first + " " + std::to_string(means[0].second) + " rpm, " + means[1].first + " " +
               std::to_string(means[1].second) + " rpm");
  return d;
}

}  // namespace flywheel

namespace flywheel {

SpacingEstimate EstimateSpacingFromMotored(const RawRecord& raw, const EngineConfig& engine,
                                           const SolverOptions& solver_in) {
  const EngineModel& m = engine.model;
  JsonNode r(raw.meta, raw.file, "");
  if (!raw.has_pressure || !raw.has_rotec)
    r.Fail("pressure", "a motored record with its measured pressure on the Rotec time base", "none");
  // A fired record's speed variation is mostly combustion: it cannot give spacing errors.
  {
    const nlohmann::json& pv = raw.meta.contains("provenance") ? raw.meta["provenance"] : nlohmann::json::object();
    if (pv.is_object() && pv.contains("motored") && pv["motored"].is_boolean() && !pv["motored"].get<bool>())
      r.Fail("provenance.motored", "a motored record (no combustion)", "false: a fired record");
    if (r.Has("load_fraction") && r.Number("load_fraction") > 0)
      r.Fail("load_fraction", "a motored record (no load fraction)", Describe(raw.meta["load_fraction"]));
    const double lt = r.Child("mean_values").Number("load_torque");
    if (lt > 0)
      r.Fail("mean_values.load_torque", "a motored record (the dynamometer drives the engine: load_torque <= 0)",
             std::to_string(lt) + " N m (a braked, fired record)");
  }
  // The record's own pressure drives the model (the cylinders still compress).
  ImportOptions io;
  PointDataset d = ImportRecord(raw, m, io);
  OperatingPoint op = OperatingPointFromDataset(d, static_cast<int>(m.cylinders.size()));
  {
    // The model runs at the record's measured mean speed over its whole cycles (marks a
    // whole number of cycles apart sit on the same wheel position, so their spacing
    // errors cancel), not at the stated set-point.
    const RotecMap rm = RotecMapOf(raw, m, ImportOptions().rotec_decimate);
    const size_t per_cycle = static_cast<size_t>(2 * rm.per_rev);
    const size_t cycles = (rm.map.t.size() - 1) / per_cycle;
    if (cycles >= 1) op.mean_speed = 4 * M_PI * cycles / (rm.map.t[cycles * per_cycle] - rm.map.t[0]);
  }
  SolverOptions so = solver_in;
  so.output_step = 0.1 * kDeg;
  const PeriodicResult pss = SolvePeriodic(m, engine.params, op, so);
  if (!pss.status.ok) throw std::runtime_error("spacing: model of the motored record failed: " + pss.status.message);
  OperatingInputs in{&op.pressure, pss.load_torque, pss.friction_scale};
  const TraceSignals sig = ComputeSignals(m, engine.params, in, pss.trace);
  // Motion of one body over several periods of the model's cycle.
  auto motion_of = [&](const std::string& body, int periods) {
    int b = -1;
    for (int i = 0; i < m.num_masses(); ++i)
      if (m.masses[i].name == body) b = i;
    // A body the model does not have (a measurement disc in a model without one) is
    // stood in for by the model's encoder body.
    if (b < 0) b = m.encoder_mass;
    MotionRecord mr;
    mr.bodies = {body};
    mr.angle.assign(1, {});
    mr.speed.assign(1, {});
    const int np = static_cast<int>(pss.trace.theta.size());
    for (int c = -1; c < periods; ++c)
      for (int k = 0; k < np; ++k) {
        mr.t.push_back(sig.time[k] + c * pss.cycle_time);
        mr.angle[0].push_back(sig.theta(k, b) + 4 * M_PI * c * m.rho(b));
        mr.speed[0].push_back(sig.omega(k, b));
      }
    return mr;
  };
  SpacingEstimate est;
  auto estimate = [&](const std::string& inst, AngleMap map, int per_rev, const std::string& body, int virtual_mark) {
    const double t_last = map.t.back() - map.t.front();
    const double a_first = map.angle.front();
    const int periods =
        static_cast<int>(std::ceil((map.angle.back() - std::floor(a_first / (4 * M_PI)) * 4 * M_PI) / (4 * M_PI))) + 1;
    (void)t_last;
    MotionRecord mr = motion_of(body, periods + 1);
    // The model's interval-mean speed at each measured interval (nominal angles).
    std::vector<double> wtrue;
    for (size_t i = 1; i < map.angle.size(); ++i) {
      const double a0 = map.angle[i - 1], a1 = map.angle[i];
      const double base = 4 * M_PI * std::floor(a0 / (4 * M_PI));
      const double t0 = mr.TimeAt(0, a0 - base), t1 = mr.TimeAt(0, a1 - base);
      wtrue.push_back((a1 - a0) / (t1 - t0));
    }
    const std::vector<double> corr = EstimateSpacing(map, wtrue, per_rev, virtual_mark);
    double ss = 0;
    for (double c : corr) ss += c * c;
    est.correction[inst] = corr;
    est.rms[inst] = std::sqrt(ss / corr.size());
  };
  {
    // The same marks the import keeps (ImportOptions::rotec_decimate).
    const RotecMap rm = RotecMapOf(raw, m, ImportOptions().rotec_decimate);
    estimate("rotec", rm.map, rm.per_rev, r.Child("rotec").String("body", "flywheel"), -1);
  }
  if (raw.has_s6) {
    JsonNode s = r.Child("s6");
    const int bores = s.Integer("bores", 60);
    // Bore 0 is S6's virtual bore (bridged, not measured).
    estimate("s6", MapFromS6(S6Ticks(raw), bores, s.Positive("clock_hz")), bores, s.String("body", "flywheel"), 0);
  }
  return est;
}

nlohmann::json SpacingToJson(const SpacingCorrection& correction, const std::string& note, const std::string& source) {
  nlohmann::json j;
  j["format"] = "flywheel-spacing/1";
  j["note"] = note;
  for (const auto& [inst, c] : correction)
    j[inst] = {{"correction_rad", c}, {"marks_per_rev", c.size()}, {"source", source}};
  return j;
}

void WriteSpacing(const std::string& file, const SpacingCorrection& correction, const std::string& note,
                  const std::string& source) {
  WriteFileAtomic(file, SpacingToJson(correction, note, source).dump(1) + "\n");
}

SpacingCorrection ReadSpacing(const std::string& f) {
  const nlohmann::json j = ReadJsonFile(f);
  JsonNode r(j, f, "");
  r.ExpectObject({"format", "note", "s6", "rotec"});
  const std::string fmt = r.String("format");
  if (fmt != "flywheel-spacing/1")
    r.Fail("format", "\"flywheel-spacing/1\" (a file from flywheel spacing)", "\"" + fmt + "\"");
  SpacingCorrection out;
  for (const char* inst : {"s6", "rotec"}) {
    if (!r.Has(inst)) continue;
    JsonNode c = r.Child(inst);
    c.ExpectObject({"correction_rad", "marks_per_rev", "source"});
    std::vector<double> v;
    JsonNode arr = c.Child("correction_rad");
    for (size_t i = 0; i < arr.ArraySize(); ++i) {
      if (!arr.json()[i].is_number()) arr.Fail("[" + std::to_string(i) + "]", "a number", Describe(arr.json()[i]));
      v.push_back(arr.json()[i].get<double>());
      // A mark misplaced by 0.1 rad (5.7 degrees) is not a spacing error but a wrong file.
      if (!(std::abs(v.back()) < 0.1))
        arr.Fail("[" + std::to_string(i) + "]", "a correction below 0.1 rad in magnitude", Describe(arr.json()[i]));
    }
    if (v.empty()) arr.Fail("", "one correction per mark", "an empty array");
    if (c.Integer("marks_per_rev", static_cast<int>(v.size())) != static_cast<int>(v.size()))
      c.Fail("marks_per_rev", "the length of correction_rad (" + std::to_string(v.size()) + ")",
             Describe(c.json()["marks_per_rev"]));
    out[inst] = v;
  }
  if (out.empty()) r.Fail("", "corrections for s6 and/or rotec", "neither");
  return out;
}

}  // namespace flywheel
