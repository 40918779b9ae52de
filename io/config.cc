#include "io/config.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "io/dataset.h"
#include "io/json_reader.h"
#include "io/limits.h"
#include "io/paths.h"

namespace flywheel {

namespace fs = std::filesystem;

const char* BalanceName(Balance b) {
  switch (b) {
    case Balance::kFriction:
      return "friction";
    case Balance::kLoad:
      return "load";
    case Balance::kNone:
      return "none";
  }
  return "?";
}

bool ParseBalance(const std::string& word, Balance* b) {
  for (Balance x : {Balance::kFriction, Balance::kLoad, Balance::kNone})
    if (word == BalanceName(x)) {
      *b = x;
      return true;
    }
  return false;
}

std::string ResolvePath(const std::string& base_file, const std::string& rel) {
  fs::path p(rel);
  if (p.is_absolute()) return p.string();
  return (fs::path(base_file).parent_path() / p).lexically_normal().string();
}

namespace {

constexpr double kDeg = M_PI / 180.0;

ParameterInfo LogParam(const std::string& name, const std::string& unit, double v, const std::string& doc) {
  return LogEntry(name, unit, v, doc);
}

ParameterInfo LinearParam(const std::string& name, const std::string& unit, double v, double lo, double hi,
                          double scale, const std::string& doc) {
  return LinearEntry(name, unit, v, lo, hi, scale, doc);
}

// Sets a registry default from a config value, within the entry's bounds.
void SetDefault(ParameterRegistry* reg, int idx, double v, const JsonNode& node, const std::string& key) {
  ParameterInfo& info = reg->mutable_info(idx);
  if (!(v >= info.lower && v <= info.upper))
    node.Fail(key,
              "a value within [" + std::to_string(info.lower) + ", " + std::to_string(info.upper) + "] (bounds of " +
                  info.name + ")",
              std::to_string(v));
  info.default_value = v;
}

// Element law: an object, or a string naming a preset file (relative to the config),
// mapped onto the damper-law builders (model/extensions/damper_law.h).
void ParseElementLaw(const JsonNode& ej, const std::string& file, int e, EngineModel* model) {
  ParameterRegistry* reg = &model->registry;
  const Element& el = model->elements[e];
  nlohmann::json preset;
  std::string lfile = file;
  const nlohmann::json* lj = &ej.json()["law"];
  std::string lpath = ej.KeyPath("law");
  if (lj->is_string()) {
    lfile = ResolvePath(file, lj->get<std::string>());
    preset = ReadJsonFile(lfile);
    lj = &preset;
    lpath = "";
  }
  JsonNode law(*lj, lfile, lpath);
  const std::string type = law.String("type");
  if (type == "staged") {
    law.ExpectObject({"type", "deflection_deg", "torque", "linearise_at_torque", "note"});
    JsonNode xs = law.Child("deflection_deg"), ys = law.Child("torque");
    if (xs.ArraySize() != ys.ArraySize() || xs.ArraySize() < 2)
      law.Fail("torque", "as many torques as deflections (at least 2 knots)", std::to_string(ys.ArraySize()));
    StagedLawSpec spec;
    std::vector<double>& x = spec.deflection;
    std::vector<double>& y = spec.torque;
    for (size_t i = 0; i < xs.ArraySize(); ++i) {
      if (!xs.json()[i].is_number()) xs.Fail("[" + std::to_string(i) + "]", "a number", Describe(xs.json()[i]));
      if (!ys.json()[i].is_number()) ys.Fail("[" + std::to_string(i) + "]", "a number", Describe(ys.json()[i]));
      x.push_back(xs.json()[i].get<double>() * kDeg);
      y.push_back(ys.json()[i].get<double>());
      if (i > 0 && !(x[i] > x[i - 1]))
        xs.Fail("[" + std::to_string(i) + "]", "increasing deflections", std::to_string(x[i] / kDeg));
      if (i > 0 && !(y[i] >= y[i - 1]))
        ys.Fail("[" + std::to_string(i) + "]", "non-decreasing torques (a monotone curve)", std::to_string(y[i]));
    }
    spec.linearise_at_torque = law.Number("linearise_at_torque", 0.0);
    SetStagedLaw(model, e, spec);
    return;
  }
  law.ExpectObject({"type", "k1", "c1", "k2", "c2", "eps_angle", "eps_speed", "note"});
  if (type != "nonlinear_damper") law.Fail("type", "\"nonlinear_damper\" or \"staged\"", "\"" + type + "\"");
  NonlinearDamperSpec spec;
  // A preset may set k1 and c1 (the linear part); they replace the element's values.
  if (law.Has("k1")) {
    const double k1 = law.NonNegative("k1", 0.0);
    if (k1 == 0.0) MakeStiffnessNullable(model, e);
    SetDefault(reg, el.stiffness, k1, law, "k1");
    spec.k1 = k1;
  }
  if (law.Has("c1")) {
    spec.c1 = law.NonNegative("c1", 0.0);
    SetDefault(reg, el.damping, *spec.c1, law, "c1");
  }
  spec.k2 = law.NonNegative("k2", 0.0);
  spec.c2 = law.NonNegative("c2", 0.0);
  spec.eps_angle = law.Has("eps_angle") ? law.Positive("eps_angle") : 1e-2;
  spec.eps_speed = law.Has("eps_speed") ? law.Positive("eps_speed") : 1e-1;
  SetNonlinearDamperLaw(model, e, spec);
}

template <typename FindMass>
void ParseExtension(const JsonNode& xj, const FindMass& find_mass, EngineModel* m) {
  ParameterRegistry& reg = m->registry;
  const std::string type = xj.String("type");
  if (type == "conrod_dynamic") {
    xj.ExpectObject({"type", "rod_mass", "cog_fraction", "rod_inertia", "note"});
    if (m->cylinders.empty()) xj.Fail("type", "an engine with cylinders", "none");
    const double mr = xj.Positive("rod_mass"), a = xj.Number("cog_fraction");
    if (!(a > 0.0 && a < 1.0))
      xj.Fail("cog_fraction", "a fraction in (0, 1) of the rod length from the big end", std::to_string(a));
    const double jr = xj.Positive("rod_inertia");
    const double l = reg.info(m->geometry.conrod_length).default_value;
    const double mb = reg.info(m->geometry.rotating_mass).default_value;
    const double ma = reg.info(m->geometry.reciprocating_mass).default_value;
    if (std::abs(mb - (1.0 - a) * mr) > 1e-6 * std::max(1.0, mb))
      xj.Fail("rod_mass",
              "geometry.rotating_mass = (1 - cog_fraction) * rod_mass = " + std::to_string((1.0 - a) * mr) +
                  " kg (the statically equivalent split)",
              "rotating_mass " + std::to_string(mb) + " kg");
    if (!(ma > a * mr))
      xj.Fail("rod_mass", "geometry.reciprocating_mass > cog_fraction * rod_mass (piston mass > 0)",
              "reciprocating_mass " + std::to_string(ma) + " kg");
    AddDynamicConrod(m, ConrodSpec{ConrodInertiaExcess(mr, a, jr, l)});
  } else if (type == "aux_torque") {
    xj.ExpectObject({"type", "name", "mass", "order", "cos_amplitude", "sin_amplitude", "note"});
    AuxTorqueSpec ax;
    ax.name = xj.String("name");
    ValidateName(xj, "name", ax.name);
    ax.mass = find_mass(xj, "mass");
    ax.order = xj.Number("order");
    if (!(ax.order > 0.0) || std::abs(2.0 * ax.order - std::round(2.0 * ax.order)) > 1e-9)
      xj.Fail("order", "a positive multiple of 0.5 (the cycle is 720 deg)", std::to_string(ax.order));
    ax.cos_amplitude = xj.Number("cos_amplitude", 0.0);
    ax.sin_amplitude = xj.Number("sin_amplitude", 0.0);
    AddAuxTorque(m, ax);
  } else if (type == "turbo_compound") {
    xj.ExpectObject({"type", "mass", "torque", "note"});
    TurboCompoundSpec tc;
    tc.mass = find_mass(xj, "mass");
    tc.torque = xj.Number("torque", 0.0);
    AddTurboCompound(m, tc);
  } else if (type == "sensor_offset") {
    xj.ExpectObject({"type", "offset_deg", "note"});
    AddSensorOffset(m, SensorOffsetSpec{xj.Number("offset_deg", 0.0) * kDeg});
  } else if (type == "friction") {
    xj.ExpectObject({"type", "coulomb", "quadratic", "piston_force", "piston_pressure_coefficient", "note"});
    FrictionSpec f;
    f.coulomb = xj.Number("coulomb", 0.0);
    f.quadratic = xj.Number("quadratic", 0.0);
    if (!m->cylinders.empty()) {
      f.piston_force = xj.Number("piston_force", 0.0);
      f.piston_pressure = xj.Number("piston_pressure_coefficient", 0.0);
    }
    AddFriction(m, f);
  } else if (type == "cylinder_deviation") {
    xj.ExpectObject({"type", "cylinder", "gain", "offset_bar", "shift_deg", "note"});
    const int c = xj.Integer("cylinder");
    if (c < 1 || c > static_cast<int>(m->cylinders.size()))
      xj.Fail("cylinder", "a cylinder number 1.." + std::to_string(m->cylinders.size()), std::to_string(c));
    const Cylinder& cy = m->cylinders[c - 1];
    CylinderDeviationSpec d;
    d.cylinder = c - 1;
    d.gain = xj.Number("gain", 0.0);
    d.offset = xj.Number("offset_bar", 0.0) * 1e5;
    d.shift = xj.Number("shift_deg", 0.0) * kDeg;
    // The bounds are checked here to name the key.
    SetDefault(&reg, cy.pressure_gain, d.gain, xj, "gain");
    SetDefault(&reg, cy.pressure_offset, d.offset, xj, "offset_bar");
    SetDefault(&reg, cy.pressure_shift, d.shift, xj, "shift_deg");
    SetCylinderDeviation(m, d);
  } else {
    xj.Fail("type", "one of conrod_dynamic, aux_torque, turbo_compound, sensor_offset, friction, cylinder_deviation",
            "\"" + type + "\"");
  }
}

}  // namespace

EngineConfig ParseEngineConfig(const nlohmann::json& j, const std::string& file) {
  EngineConfig cfg;
  cfg.file = file;
  JsonNode root(j, file, "");
  root.ExpectObject({"name", "description", "note", "geometry", "masses", "elements", "cylinders", "firing_order",
                     "firing_interval_deg", "load_mass", "encoder_mass", "default_operating_point", "extensions"});
  EngineModel& m = cfg.model;
  m.name = root.String("name");
  ValidateName(root, "name", m.name);
  m.description = root.String("description", "");
  ParameterRegistry& reg = m.registry;

  // Masses.
  JsonNode masses = root.Child("masses");
  const size_t nm = masses.ArraySize();
  if (nm == 0) masses.Fail("", "at least one mass", "an empty array");
  if (nm > static_cast<size_t>(kMaxMasses))
    masses.Fail("", "at most " + std::to_string(kMaxMasses) + " masses (README \"Limits\")", std::to_string(nm));
  std::map<std::string, int> mass_index;
  for (size_t i = 0; i < nm; ++i) {
    JsonNode mj = masses.At(i);
    mj.ExpectObject({"name", "inertia", "absolute_damping", "note"});
    Mass ms;
    ms.name = mj.String("name");
    ValidateName(mj, "name", ms.name);
    if (mass_index.count(ms.name)) mj.Fail("name", "a unique mass name", "a duplicate \"" + ms.name + "\"");
    const double J = mj.Number("inertia");
    if (!(J > 0.0)) mj.Fail("inertia", "a positive inertia [kg m^2]", Describe(mj.json()["inertia"]));
    const double ca = mj.NonNegative("absolute_damping", 0.0);
    mass_index[ms.name] = AddMass(&m, MassSpec{ms.name, J, ca});
  }
  auto find_mass = [&](const JsonNode& node, const std::string& key) {
    const std::string nmn = node.String(key);
    auto it = mass_index.find(nmn);
    if (it == mass_index.end()) node.Fail(key, "the name of a mass in \"masses\"", "\"" + nmn + "\"");
    return it->second;
  };

  // Elements.
  JsonNode els = root.Child("elements");
  if (els.ArraySize() > static_cast<size_t>(kMaxElements))
    els.Fail("", "at most " + std::to_string(kMaxElements) + " elements (README \"Limits\")",
             std::to_string(els.ArraySize()));
  std::set<std::string> el_names;
  for (size_t i = 0; i < els.ArraySize(); ++i) {
    JsonNode ej = els.At(i);
    ej.ExpectObject({"name", "from", "to", "stiffness", "damping", "ratio", "frame", "law", "null", "note"});
    ElementSpec el;
    el.from = find_mass(ej, "from");
    el.to = find_mass(ej, "to");
    el.name = ej.String("name", m.masses[el.from].name + "-" + m.masses[el.to].name);
    ValidateName(ej, "name", el.name);
    if (el_names.count(el.name)) ej.Fail("name", "a unique element name", "a duplicate \"" + el.name + "\"");
    el_names.insert(el.name);
    if (el.from == el.to)
      ej.Fail("to", "a mass other than \"from\" (an element joins two masses)",
              "the same mass \"" + m.masses[el.to].name + "\"");
    const double k = ej.NonNegative("stiffness", -1.0);
    if (k < 0) ej.Fail("stiffness", "a required stiffness >= 0 [N m/rad]", "nothing");
    const double c = ej.NonNegative("damping", 0.0);
    if (k == 0.0 && c == 0.0)
      ej.Fail("stiffness", "stiffness or damping > 0 (an element that transmits nothing)", "both zero");
    el.ratio = ej.Number("ratio", 1.0);
    const std::string frame = ej.String("frame", "from");
    if (frame != "from" && frame != "to")
      ej.Fail("frame", "\"from\" or \"to\": whose angle stiffness and damping are written in", "\"" + frame + "\"");
    el.frame_to = frame == "to";
    if (!(el.ratio > 0.0)) ej.Fail("ratio", "a positive speed ratio", Describe(ej.json()["ratio"]));
    el.stiffness = k;
    el.damping = c;
    if (ej.Has("null")) {
      // A structural extension (driveline, sensor disc): its null is the rigid limit.
      const std::string nl = ej.String("null");
      if (nl != "rigid") ej.Fail("null", "\"rigid\" (the coupling's null is the rigid limit)", "\"" + nl + "\"");
      el.rigid_null = true;
    }
    const int e = AddElement(&m, el);
    if (ej.Has("law")) ParseElementLaw(ej, file, e, &m);
  }

  // Cylinders and geometry.
  const size_t nc = root.Has("cylinders") ? root.Child("cylinders").ArraySize() : 0;
  if (nc > static_cast<size_t>(kMaxCylinders))
    root.Child("cylinders").Fail("", "at most " + std::to_string(kMaxCylinders) + " cylinders", std::to_string(nc));
  if (nc > 0) {
    JsonNode g = root.Child("geometry");
    g.ExpectObject({"bore", "stroke", "conrod_length", "reciprocating_mass", "rotating_mass", "note"});
    const double bore = g.Positive("bore"), stroke = g.Positive("stroke");
    const double len = g.Positive("conrod_length");
    if (!(len > 0.5 * stroke))
      g.Fail("conrod_length", "a connecting rod longer than the crank radius " + std::to_string(0.5 * stroke) + " m",
             Describe(g.json()["conrod_length"]));
    const double ma = g.Positive("reciprocating_mass");
    const double mb = g.NonNegative("rotating_mass", 0.0);
    m.geometry.bore = reg.Add(LogParam("geometry.bore", "m", bore, "cylinder bore"));
    m.geometry.stroke = reg.Add(LogParam("geometry.stroke", "m", stroke, "stroke (2 x crank radius)"));
    m.geometry.conrod_length = reg.Add(LogParam("geometry.conrod_length", "m", len, "connecting-rod length"));
    m.geometry.reciprocating_mass =
        reg.Add(LogParam("geometry.reciprocating_mass", "kg", ma, "reciprocating mass m_A per cylinder"));
    m.geometry.rotating_mass = reg.Add(LinearParam("geometry.rotating_mass", "kg", mb, 0.0, 1e3, std::max(mb, 1.0),
                                                   "rotating mass m_B per cylinder at crank-pin radius"));
    m.pressure.scale = reg.Add(LogParam("pressure.scale", "-", 1.0, "scale of every cylinder's pressure"));
    m.pressure.offset = reg.Add(
        LinearParam("pressure.offset", "Pa", 0.0, -50e5, 50e5, 1e5, "offset added to every cylinder's pressure"));
    m.pressure.shift = reg.Add(LinearParam("pressure.shift", "rad", 0.0, -10 * kDeg, 10 * kDeg, kDeg,
                                           "crank-angle delay of every cylinder's pressure"));
    JsonNode fo = root.Child("firing_order");
    if (fo.ArraySize() != nc)
      fo.Fail("", "a permutation of the " + std::to_string(nc) + " cylinder numbers",
              "an array of " + std::to_string(fo.ArraySize()));
    std::vector<int> slot(nc, -1);
    for (size_t k = 0; k < nc; ++k) {
      const auto& v = fo.json()[k];
      if (!v.is_number_integer() || v.get<int>() < 1 || v.get<int>() > static_cast<int>(nc) ||
          slot[v.get<int>() - 1] >= 0)
        fo.Fail("[" + std::to_string(k) + "]", "a cylinder number 1.." + std::to_string(nc) + " not used before",
                Describe(v));
      slot[v.get<int>() - 1] = static_cast<int>(k);
    }
    const double interval = root.Number("firing_interval_deg", 720.0 / nc);
    if (!(interval > 0.0 && interval * (nc - 1) < 720.0))
      root.Fail("firing_interval_deg", "an interval in (0, 720/(N-1)) deg", Describe(j["firing_interval_deg"]));
    JsonNode cyl = root.Child("cylinders");
    for (size_t c = 0; c < nc; ++c) {
      JsonNode cj = cyl.At(c);
      cj.ExpectObject({"name", "mass", "note"});
      Cylinder cy;
      cy.name = cj.String("name", "cyl" + std::to_string(c + 1));
      ValidateName(cj, "name", cy.name);
      cy.mass = find_mass(cj, "mass");
      cy.phase = slot[c] * interval * kDeg;
      m.cylinders.push_back(cy);
      AddCylinderDeviationEntries(&m, static_cast<int>(c));
    }
  } else if (root.Has("geometry")) {
    root.Child("geometry")
        .ExpectObject({"bore", "stroke", "conrod_length", "reciprocating_mass", "rotating_mass", "note"});
  }
  if (root.Has("extensions")) {
    JsonNode ex = root.Child("extensions");
    for (size_t i = 0; i < ex.ArraySize(); ++i) ParseExtension(ex.At(i), find_mass, &m);
  }
  m.load_mass = find_mass(root, "load_mass");
  m.encoder_mass = find_mass(root, "encoder_mass");
  if (root.Has("default_operating_point"))
    cfg.default_operating_point = ResolvePath(file, root.String("default_operating_point"));
  try {
    m.Finalize();
  } catch (const std::invalid_argument& e) {
    throw InputError(file, "elements", "all masses connected, consistently geared", e.what());
  }
  cfg.params = reg.Defaults();
  return cfg;
}

// "base": another engine config this one extends. Arrays (masses, elements, cylinders,
// extensions) are appended to the base's; other keys replace the base's. Bases chain.
static nlohmann::json MergeBase(const nlohmann::json& j, const std::string& path, int depth) {
  if (!j.is_object() || !j.contains("base")) return j;
  if (depth > 8) throw InputError(path, "base", "a chain of at most 8 base configs", "a longer chain or a cycle");
  if (!j["base"].is_string()) throw InputError(path, "base", "a path to the base engine config", Describe(j["base"]));
  const std::string bpath = ResolvePath(path, j["base"].get<std::string>());
  nlohmann::json merged = MergeBase(ReadJsonFile(bpath), bpath, depth + 1);
  if (!merged.is_object()) throw InputError(bpath, "", "an object", Describe(merged));
  // A base's default operating point is relative to the base's folder.
  if (merged.contains("default_operating_point") && merged["default_operating_point"].is_string())
    merged["default_operating_point"] =
        fs::absolute(ResolvePath(bpath, merged["default_operating_point"].get<std::string>()))
            .lexically_normal()
            .string();
  nlohmann::json layer = j;
  layer.erase("base");
  return MergeConfigLayer(std::move(merged), layer);
}

nlohmann::json MergeConfigLayer(nlohmann::json merged, const nlohmann::json& layer, bool skip_identical) {
  if (!merged.is_object()) merged = nlohmann::json::object();
  for (auto it = layer.begin(); it != layer.end(); ++it) {
    const bool append =
        (it.key() == "masses" || it.key() == "elements" || it.key() == "cylinders" || it.key() == "extensions");
    if (append && it.value().is_array() && (!merged.contains(it.key()) || merged[it.key()].is_array())) {
      if (!merged.contains(it.key())) merged[it.key()] = nlohmann::json::array();
      // An entry whose "name" matches one of the base's updates that entry (keys merged);
      // any other entry is appended (an identical one skipped, if asked).
      for (const auto& v : it.value()) {
        bool updated = false;
        if (skip_identical)
          for (const auto& b : merged[it.key()]) updated |= b == v;
        if (!updated && v.is_object() && v.contains("name"))
          for (auto& b : merged[it.key()])
            if (b.is_object() && b.contains("name") && b["name"] == v["name"]) {
              for (auto kv = v.begin(); kv != v.end(); ++kv) b[kv.key()] = kv.value();
              updated = true;
            }
        if (!updated) merged[it.key()].push_back(v);
      }
    } else {
      merged[it.key()] = it.value();
    }
  }
  return merged;
}

EngineConfig LoadEngineConfig(const std::string& path) {
  return ParseEngineConfig(MergeBase(ReadJsonFile(path), path, 0), path);
}

EngineConfig LoadEngineConfigWith(const std::string& path, nlohmann::json overlay) {
  overlay["base"] = fs::absolute(path).lexically_normal().string();
  return ParseEngineConfig(MergeBase(overlay, path, 0), path);
}

PeriodicHermite LoadPressureTrace(const TraceOptions& o) {
  const std::string where = o.key_path + ".file";
  if (!std::filesystem::is_regular_file(o.file))
    throw InputError(o.config_file, where, "a readable pressure trace file", "\"" + o.file + "\" not found");
  std::istringstream f(ReadInputFile(o.file, "a readable pressure trace file", kMaxTextFileBytes));
  double angle_factor = o.angle_unit == "deg" ? 1.0 : 180.0 / M_PI;  // to degrees
  double pu;
  if (o.pressure_unit == "Pa")
    pu = 1.0;
  else if (o.pressure_unit == "kPa")
    pu = 1e3;
  else if (o.pressure_unit == "bar")
    pu = 1e5;
  else if (o.pressure_unit == "MPa")
    pu = 1e6;
  else
    throw InputError(o.config_file, o.key_path + ".pressure_unit", "Pa, kPa, bar or MPa",
                     "\"" + o.pressure_unit + "\"");
  if (o.closure != "none" && o.closure != "mean" && o.closure != "drift")
    throw InputError(o.config_file, o.key_path + ".closure", "none, mean or drift", "\"" + o.closure + "\"");
  // A field is a number only if strtod reads all of it (surrounding blanks allowed).
  auto read_number = [](const std::string& s, double* v) {
    const char* c = s.c_str();
    char* end = nullptr;
    *v = std::strtod(c, &end);
    if (end == c) return false;
    while (*end == ' ' || *end == '\t') ++end;
    return *end == '\0';
  };
  std::vector<std::pair<double, double>> pts;
  std::string line;
  int lineno = 0;
  while (std::getline(f, line)) {
    ++lineno;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto first = line.find_first_not_of(" \t");
    if (first == std::string::npos || line[first] == '#') continue;
    std::stringstream ls(line);
    std::string a, b, extra;
    if (!std::getline(ls, a, o.delimiter) || !std::getline(ls, b, o.delimiter) || std::getline(ls, extra, o.delimiter))
      throw InputError(o.file, "line " + std::to_string(lineno),
                       std::string("exactly two fields separated by '") + o.delimiter + "' (angle, pressure)",
                       "\"" + line + "\"");
    double x = 0.0, y = 0.0;
    const bool okx = read_number(a, &x);
    const bool oky = read_number(b, &y);
    if (!okx || !oky) {
      if (pts.empty() && lineno == 1) continue;  // a header line
      throw InputError(o.file, "line " + std::to_string(lineno), "numbers (angle, pressure)", "\"" + line + "\"");
    }
    if (!std::isfinite(x) || !std::isfinite(y))
      throw InputError(o.file, "line " + std::to_string(lineno), "finite numbers", "\"" + line + "\"");
    pts.push_back({x * angle_factor, y * pu * o.scale});
  }
  if (pts.size() < 4) throw InputError(o.file, "", "at least 4 samples (angle, pressure)", std::to_string(pts.size()));
  for (size_t i = 1; i < pts.size(); ++i)
    if (!(pts[i].first > pts[i - 1].first))
      throw InputError(o.file, "sample " + std::to_string(i + 1), "strictly increasing angles",
                       std::to_string(pts[i].first) + " deg after " + std::to_string(pts[i - 1].first));
  const double span = pts.back().first - pts.front().first;
  double max_gap = 0.0;
  for (size_t i = 1; i < pts.size(); ++i) max_gap = std::max(max_gap, pts[i].first - pts[i - 1].first);
  if (span > 720.0 + 1e-9)
    throw InputError(o.file, "", "angles within one 720 deg cycle", "a span of " + std::to_string(span) + " deg");
  // The seam gap (last sample to first + 720) must be no wider than the largest gap inside.
  const double seam = 720.0 - span;
  if (seam > std::max(max_gap, 1e-9) + 1e-9)
    throw InputError(o.file, "", "samples covering the whole 720 deg cycle",
                     "a gap of " + std::to_string(seam) + " deg between the last and first sample");
  for (const auto& p : pts)
    if (p.second < 0.0) throw InputError(o.file, "", "absolute pressures >= 0", std::to_string(p.second) + " Pa");
  // Closure: a sample at 720 deg duplicates the one at 0 deg.
  if (std::abs(seam) <= 1e-9) {
    const double y0 = pts.front().second, y1 = pts.back().second;
    const double mism = std::abs(y1 - y0);
    const double ref = std::max(std::abs(y0), std::abs(y1));
    if (mism > o.closure_tolerance * ref) {
      if (o.closure == "none")
        throw InputError(o.config_file, o.key_path + ".closure",
                         "\"mean\" or \"drift\": the trace does not close (" + std::to_string(y0 / pu) +
                             " at the start against " + std::to_string(y1 / pu) + " " + o.pressure_unit +
                             " at the end)",
                         "\"none\"");
      if (o.closure == "mean") {
        const double mval = 0.5 * (y0 + y1);
        pts.front().second = mval;
      } else if (o.closure == "drift") {
        const double x0 = pts.front().first;
        for (auto& p : pts) p.second -= (y1 - y0) * (p.first - x0) / 720.0;
      } else {
        throw InputError(o.config_file, o.key_path + ".closure", "none, mean or drift", "\"" + o.closure + "\"");
      }
    }
    pts.pop_back();
  } else if (o.closure != "none" && o.closure != "mean" && o.closure != "drift") {
    throw InputError(o.config_file, o.key_path + ".closure", "none, mean or drift", "\"" + o.closure + "\"");
  }
  if (o.peak > 0.0) {
    double mx = 0.0;
    for (const auto& p : pts) mx = std::max(mx, p.second);
    if (!(mx > 0.0)) throw InputError(o.file, "", "a trace with positive pressure to rescale", "all zero");
    for (auto& p : pts) p.second *= o.peak / mx;
  }
  // To the cylinder's own angle: 0 at its firing TDC, wrapped into [0, 4π).
  std::vector<std::pair<double, double>> w;
  for (const auto& p : pts) {
    double a = std::fmod(p.first - o.firing_tdc * angle_factor, 720.0);
    if (a < 0) a += 720.0;
    if (a >= 720.0) a -= 720.0;
    w.push_back({a * kDeg, p.second});
  }
  std::sort(w.begin(), w.end());
  std::vector<double> xs, ys;
  for (const auto& p : w) {
    if (!xs.empty() && std::abs(p.first - xs.back()) < 1e-12)
      throw InputError(o.file, "", "one sample per angle", "two samples at " + std::to_string(p.first / kDeg) + " deg");
    xs.push_back(p.first);
    ys.push_back(p.second);
  }
  // A sample at 720 deg duplicates the one at 0 and was dropped above.
  if (xs.size() < 4)
    throw InputError(o.file, "", "at least 4 distinct samples within one 720 deg cycle", std::to_string(xs.size()));
  try {
    return PeriodicHermite(xs, ys, 4.0 * M_PI);
  } catch (const std::invalid_argument& e) {
    throw InputError(o.file, "", "a pressure trace the periodic interpolation accepts", e.what());
  }
}

OperatingPoint ParseOperatingPoint(const nlohmann::json& j, const std::string& file, int nc) {
  OperatingPoint op;
  JsonNode root(j, file, "");
  root.ExpectObject({"name", "note", "speed_rpm", "load_torque", "balance", "friction_scale", "pressure"});
  op.name = root.String("name", fs::path(file).stem().string());
  op.mean_speed = root.Positive("speed_rpm") * M_PI / 30.0;
  op.load_torque = root.Number("load_torque");
  const std::string bal = root.String("balance", "friction");
  if (!ParseBalance(bal, &op.balance)) root.Fail("balance", "\"friction\", \"load\" or \"none\"", "\"" + bal + "\"");
  op.friction_scale = root.Has("friction_scale") ? root.Positive("friction_scale") : 1.0;
  if (op.balance == Balance::kFriction && root.Has("friction_scale"))
    root.Fail("friction_scale", "no friction_scale under \"balance\": \"friction\" (the energy balance sets it)",
              Describe(j["friction_scale"]));
  if (nc > 0 && root.Has("pressure") && root.Child("pressure").Has("dataset")) {
    // Pressure from an angle-domain dataset (flywheel import / synth).
    JsonNode pj = root.Child("pressure");
    pj.ExpectObject({"dataset", "cylinder", "crankcase_pressure_bar", "note"});
    const PointDataset d = ReadPoint(ResolvePath(file, pj.String("dataset")));
    op.pressure = PressureFromPoint(d, nc, pj.Integer("cylinder", 0));
    op.pressure.crankcase_pressure = pj.NonNegative("crankcase_pressure_bar", 1.0) * 1e5;
  } else if (nc > 0) {
    JsonNode pj = root.Child("pressure");
    pj.ExpectObject({"file", "delimiter", "angle_unit", "pressure_unit", "firing_tdc_deg", "closure", "peak_bar",
                     "scale", "crankcase_pressure_bar", "measured_cylinder", "note"});
    TraceOptions t;
    t.config_file = file;
    t.key_path = "pressure";
    t.file = ResolvePath(file, pj.String("file"));
    const std::string d = pj.String("delimiter", ",");
    if (d.size() != 1) pj.Fail("delimiter", "a single character", "\"" + d + "\"");
    t.delimiter = d[0];
    t.angle_unit = pj.String("angle_unit", "deg");
    if (t.angle_unit != "deg" && t.angle_unit != "rad")
      pj.Fail("angle_unit", "\"deg\" or \"rad\"", "\"" + t.angle_unit + "\"");
    t.pressure_unit = pj.String("pressure_unit", "bar");
    t.firing_tdc = pj.Number("firing_tdc_deg", 0.0);
    if (!(std::abs(t.firing_tdc) <= (t.angle_unit == "deg" ? 720.0 : 4 * M_PI)))
      pj.Fail("firing_tdc_deg", "an angle within +-720 deg of the file's zero", Describe(pj.json()["firing_tdc_deg"]));
    t.closure = pj.String("closure", "none");
    t.peak = pj.Has("peak_bar") ? pj.Positive("peak_bar") * 1e5 : 0.0;
    t.scale = pj.Has("scale") ? pj.Positive("scale") : 1.0;
    if (pj.Has("peak_bar") && pj.Has("scale")) pj.Fail("scale", "either peak_bar or scale, not both", "both");
    op.pressure.crankcase_pressure = pj.NonNegative("crankcase_pressure_bar", 1.0) * 1e5;
    const int meas = pj.Integer("measured_cylinder", 1);
    if (meas < 1 || meas > nc)
      pj.Fail("measured_cylinder", "a cylinder number 1.." + std::to_string(nc), std::to_string(meas));
    op.pressure.traces.push_back(LoadPressureTrace(t));
    op.pressure.trace_of_cylinder.assign(nc, 0);
    op.pressure.source = t.file + " (cylinder " + std::to_string(meas) + ", replicated to all with their phase)";
    if (op.pressure.traces[0].Max() <= op.pressure.crankcase_pressure)
      pj.Fail("file", "a trace whose peak exceeds the crankcase pressure",
              "a peak of " + std::to_string(op.pressure.traces[0].Max() / 1e5) + " bar");
  } else if (root.Has("pressure")) {
    root.Fail("pressure", "no pressure for an engine without cylinders", "a pressure block");
  }
  return op;
}

OperatingPoint LoadOperatingPoint(const std::string& path, int nc) {
  return ParseOperatingPoint(ReadJsonFile(path), path, nc);
}

SolverOptions ParseSolverOptions(const nlohmann::json& j, const std::string& file) {
  SolverOptions o;
  JsonNode root(j, file, "");
  root.ExpectObject({"note",
                     "rtol",
                     "atol_angle",
                     "atol_speed",
                     "atol_time",
                     "max_steps",
                     "max_error_test_failures",
                     "output_step_deg",
                     "pss_tol_rpm",
                     "pss_tol_angle",
                     "pss_max_iterations",
                     "method",
                     "max_step_deg",
                     "sens_rtol",
                     "sens_atol_factor",
                     "sens_method",
                     "trace_tol_rpm",
                     "fixed_steps",
                     "max_fixed_steps",
                     "certify"});
  if (root.Has("rtol")) {
    o.rtol = root.Positive("rtol");
    if (!(o.rtol >= 1e-14 && o.rtol <= 1e-3))
      root.Fail("rtol", "a relative tolerance in [1e-14, 1e-3]", Describe(j["rtol"]));
  }
  if (root.Has("atol_angle")) o.atol_angle = root.Positive("atol_angle");
  if (root.Has("atol_speed")) o.atol_speed = root.Positive("atol_speed");
  if (root.Has("atol_time")) o.atol_time = root.Positive("atol_time");
  if (root.Has("max_steps")) {
    o.max_steps = root.Integer("max_steps");
    if (o.max_steps < 1) root.Fail("max_steps", "a positive integer", std::to_string(o.max_steps));
  }
  if (root.Has("max_error_test_failures")) {
    o.max_error_test_failures = root.Integer("max_error_test_failures");
    if (o.max_error_test_failures < 1)
      root.Fail("max_error_test_failures", "a positive integer", std::to_string(o.max_error_test_failures));
  }
  if (root.Has("output_step_deg")) {
    const double s = root.Positive("output_step_deg");
    const double n = 720.0 / s;
    if (std::abs(n - std::round(n)) > 1e-9 || s < kMinStepDeg)
      root.Fail("output_step_deg", "a step that divides 720 deg into whole samples", Describe(j["output_step_deg"]));
    o.output_step = s * kDeg;
  }
  const std::string method = root.String("method", "auto");
  if (method != "bdf" && method != "adams" && method != "rk4" && method != "abm4" && method != "auto")
    root.Fail("method", "\"auto\", \"rk4\", \"abm4\", \"bdf\" or \"adams\"", "\"" + method + "\"");
  o.adams = method == "adams";
  o.method = method == "auto"   ? SolverOptions::Method::kAuto
             : method == "rk4"  ? SolverOptions::Method::kRk4
             : method == "abm4" ? SolverOptions::Method::kAbm4
                                : SolverOptions::Method::kCvodes;
  if (root.Has("trace_tol_rpm")) o.trace_tol_speed = root.Positive("trace_tol_rpm") * M_PI / 30.0;
  if (root.Has("fixed_steps")) {
    const long v = root.Integer("fixed_steps");
    if (v < 0 || v > 1000000)
      root.Fail("fixed_steps", "0 (chosen and certified) or a step count per cycle up to 1e6", std::to_string(v));
    o.fixed_steps = static_cast<int>(v);
  }
  if (root.Has("max_fixed_steps")) {
    const long v = root.Integer("max_fixed_steps");
    if (v < 1 || v > 1000000)
      root.Fail("max_fixed_steps", "a positive step count per cycle up to 1e6", std::to_string(v));
    o.max_fixed_steps = static_cast<int>(v);
  }
  o.certify = root.Bool("certify", true);
  if (root.Has("max_step_deg")) o.max_step = root.NonNegative("max_step_deg", 1.0) * kDeg;
  if (root.Has("pss_tol_rpm")) o.pss_tol_speed = root.Positive("pss_tol_rpm") * M_PI / 30.0;
  if (root.Has("pss_tol_angle")) o.pss_tol_angle = root.Positive("pss_tol_angle");
  if (root.Has("pss_max_iterations")) {
    o.pss_max_iterations = root.Integer("pss_max_iterations");
    if (o.pss_max_iterations < 1)
      root.Fail("pss_max_iterations", "a positive integer", std::to_string(o.pss_max_iterations));
  }
  if (root.Has("sens_rtol")) {
    o.sens_rtol = root.Positive("sens_rtol");
    if (!(o.sens_rtol >= 1e-14 && o.sens_rtol <= 1e-2))
      root.Fail("sens_rtol", "a relative tolerance in [1e-14, 1e-2]", Describe(j["sens_rtol"]));
  }
  if (root.Has("sens_atol_factor")) o.sens_atol_factor = root.Positive("sens_atol_factor");
  const std::string sm = root.String("sens_method", "augmented");
  if (sm != "augmented" && sm != "staggered")
    root.Fail("sens_method", "\"augmented\" or \"staggered\"", "\"" + sm + "\"");
  o.sens_augmented = sm == "augmented";
  return o;
}

SolverOptions LoadSolverOptions(const std::string& path) {
  return ParseSolverOptions(ReadJsonFile(path), path);
}

nlohmann::json EngineTemplate() {
  return nlohmann::json::parse(R"J({
  "name": "my_engine",
  "description": "free text",
  "geometry": {
    "bore": 0.127, "stroke": 0.154, "conrod_length": 0.255,
    "reciprocating_mass": 4.5, "rotating_mass": 3.0,
    "note": "m, m, m, kg (piston + small-end share of the rod), kg (big-end share, at crank-pin radius)"
  },
  "masses": [
    {"name": "front", "inertia": 0.05, "note": "kg m^2; optional absolute_damping [N m s/rad]"},
    {"name": "throw1", "inertia": 0.1, "absolute_damping": 0.3},
    {"name": "flywheel", "inertia": 2.8}
  ],
  "elements": [
    {"name": "shaft1", "from": "front", "to": "throw1", "stiffness": 2.0e6, "damping": 50.0,
     "note": "N m/rad, N m s/rad; optional ratio = speed(from)/speed(to), default 1"},
    {"name": "shaft2", "from": "throw1", "to": "flywheel", "stiffness": 3.0e6, "damping": 50.0}
  ],
  "cylinders": [ {"name": "cyl1", "mass": "throw1"} ],
  "firing_order": [1],
  "firing_interval_deg": 720,
  "load_mass": "flywheel",
  "encoder_mass": "flywheel",
  "default_operating_point": "operating_points/my_point.json"
})J");
}

nlohmann::json OperatingPointTemplate() {
  return nlohmann::json::parse(R"J({
  "name": "1500rpm_1700Nm",
  "speed_rpm": 1500,
  "load_torque": 1700,
  "balance": "friction",
  "note": "load_torque in N m, > 0 brakes; balance: friction (energy balance sets absolute damping), load (load solved) or none; friction_scale multiplies absolute damping when balance is not friction",
  "pressure": {
    "file": "../datasets/mendes2008/pressure_data.csv",
    "delimiter": ";",
    "angle_unit": "deg",
    "pressure_unit": "MPa",
    "firing_tdc_deg": 360,
    "closure": "mean",
    "peak_bar": 170,
    "crankcase_pressure_bar": 1.0,
    "measured_cylinder": 1
  }
})J");
}

nlohmann::json SolverTemplate() {
  return nlohmann::json::parse(R"J({
  "rtol": 1e-8,
  "atol_angle": 1e-10,
  "atol_speed": 1e-7,
  "atol_time": 1e-11,
  "max_steps": 500000,
  "max_error_test_failures": 20,
  "output_step_deg": 1.0,
  "pss_tol_rpm": 0.001,
  "pss_tol_angle": 1e-7,
  "pss_max_iterations": 25,
  "sens_rtol": 1e-6,
  "sens_atol_factor": 100,
  "sens_method": "augmented",
  "method": "auto",
  "trace_tol_rpm": 0.01,
  "fixed_steps": 0,
  "max_fixed_steps": 6000,
  "certify": true
})J");
}

}  // namespace flywheel
