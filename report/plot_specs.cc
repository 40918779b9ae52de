#include "report/plot_specs.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <map>
#include <set>

#include "io/errors.h"
#include "io/json_reader.h"
#include "model/orders.h"

namespace flywheel::report {

using nlohmann::json;

namespace {

// ---- reading the result -------------------------------------------------------------------
std::vector<double> Numbers(const JsonNode& n, const std::string& key) {
  const JsonNode a = n.Child(key);
  if (!a.json().is_array()) a.Fail("", "an array of numbers", Describe(a.json()));
  std::vector<double> v;
  v.reserve(a.json().size());
  for (size_t i = 0; i < a.json().size(); ++i) {
    const json& e = a.json()[i];
    if (!e.is_number()) n.Fail(key + "[" + std::to_string(i) + "]", "a number", Describe(e));
    v.push_back(e.get<double>());
  }
  return v;
}
std::vector<std::string> Strings(const JsonNode& n, const std::string& key) {
  std::vector<std::string> v;
  if (!n.Has(key)) return v;
  const JsonNode a = n.Child(key);
  for (size_t i = 0; i < a.ArraySize(); ++i) {
    const json& e = a.json()[i];
    if (!e.is_string()) n.Fail(key + "[" + std::to_string(i) + "]", "a string", Describe(e));
    v.push_back(e.get<std::string>());
  }
  return v;
}
bool Flag(const JsonNode& n, const std::string& key, bool fallback) {
  return n.Bool(key, fallback);
}
// A number that may be null (NaN/inf are written as null by the JSON library).
double NumberOrNaN(const JsonNode& n, const std::string& key) {
  if (!n.Has(key) || n.json().at(key).is_null()) return std::numeric_limits<double>::quiet_NaN();
  return n.Number(key);
}
void RequireEqualSize(const JsonNode& n, const std::string& a, size_t na, const std::string& b, size_t nb) {
  if (na != nb)
    n.Fail(b, "as many values as " + n.KeyPath(a) + " (" + std::to_string(na) + ")", std::to_string(nb) + " values");
}

// ---- formatting ---------------------------------------------------------------------------
std::string Fmt(double v, const char* f = "%.4g") {
  if (!std::isfinite(v)) return "–";
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}
// A number for a spec: JSON has no NaN/inf; a non-finite value becomes null (Vega skips it).
json Val(double v) {
  return std::isfinite(v) ? json(v) : json(nullptr);
}

// ---- Vega-Lite building blocks ------------------------------------------------------------
json Field(const std::string& field, const std::string& type, const std::string& title) {
  return {{"field", field}, {"type", type}, {"title", title}};
}
json Title(const std::string& text, const std::string& subtitle = "") {
  json t = {{"text", text}, {"anchor", "start"}, {"fontSize", 13}};
  if (!subtitle.empty()) t["subtitle"] = subtitle;
  return t;
}
json Base(const std::string& title, const std::string& subtitle = "") {
  return {{"$schema", "https://vega.github.io/schema/vega-lite/v6.json"},
          {"title", Title(title, subtitle)},
          {"config", {{"view", {{"stroke", "#ddd"}}}, {"axis", {{"labelFontSize", 11}, {"titleFontSize", 12}}}}}};
}
// The selector: a point parameter bound to a drop-down of `options`, starting at the first.
json Selector(const std::vector<std::string>& options, const std::string& label) {
  return json::array({{{"name", "sel"},
                       {"value", options.empty() ? "" : options.front()},
                       {"bind", {{"input", "select"}, {"options", options}, {"name", label + " "}}}}});
}
json FilterSel(const std::string& field) {
  return {{"filter", "datum['" + field + "'] === sel"}};
}

Plot MakePlot(const std::string& id, const std::string& title, json spec, const std::string& caption = "") {
  Plot p{id, title, caption, std::move(spec)};
  return p;
}

std::string BlockLabel(const std::string& point, const std::string& instrument, bool holdout) {
  return point + " / " + instrument + (holdout ? " (held out)" : "");
}

void AddFact(Section* s, const std::string& k, const std::string& v) {
  if (!v.empty()) s->facts.push_back({k, v});
}

}  // namespace

double OrderNoiseUnit(const std::vector<double>& sigma_rpm) {
  if (sigma_rpm.empty()) return 0.0;
  double s2 = 0.0;
  for (double s : sigma_rpm) s2 += s * s;
  const double n = static_cast<double>(sigma_rpm.size());
  return std::sqrt(s2 / n) * std::sqrt(2.0 / n);
}

std::string ResultKind(const json& j, const std::string& file) {
  if (!j.is_object())
    throw InputError(file, "", "a JSON result of flywheel simulate, modal, fit, check, sensitivity or diagnose",
                     Describe(j));
  if (j.contains("format") && j["format"].is_string()) {
    const std::string f = j["format"].get<std::string>();
    if (f == "flywheel-simulation/1") return "simulate";
    if (f == "flywheel-modal/1") return "modal";
    if (f == "flywheel-fit-result/1") return "fit";
    if (f == "flywheel-check-result/1") return "check";
    if (f == "flywheel-sensitivity/1") return "sensitivity";
    if (f == "flywheel-diagnosis/1") return "diagnose";
    throw InputError(file, "format",
                     "a result format of flywheel (flywheel-simulation/1, flywheel-modal/1, flywheel-fit-result/1, "
                     "flywheel-check-result/1, flywheel-sensitivity/1 or flywheel-diagnosis/1)",
                     "\"" + f + "\"");
  }
  // Results written before they carried a format key.
  if (j.contains("trace") && j.contains("mean_speed_rpm")) return "simulate";
  if (j.contains("undamped_modes") && j.contains("damped_modes")) return "modal";
  if (j.contains("points") && j.contains("parameters") && j.contains("encoder_body")) return "sensitivity";
  throw InputError(file, "format", "a JSON result of flywheel simulate, modal, fit, check, sensitivity or diagnose",
                   "an object without a format key that matches none of them");
}

Section BuildSection(const json& j, const std::string& file, const std::string& p) {
  const std::string k = ResultKind(j, file);
  if (k == "simulate") return SimulateSection(j, file, p);
  if (k == "modal") return ModalSection(j, file, p);
  if (k == "fit") return FitSection(j, file, p);
  if (k == "check") return CheckSection(j, file, p);
  if (k == "sensitivity") return SensitivitySection(j, file, p);
  return DiagnoseSection(j, file, p);
}

// ============================================================================================
// simulate
// ============================================================================================
Section SimulateSection(const json& j, const std::string& file, const std::string& p) {
  const JsonNode root(j, file, "");
  Section s;
  s.kind = "simulate";
  s.file = file;
  const std::string engine = root.String("engine");
  const JsonNode op = root.Child("operating_point");
  s.title = "Simulation: " + engine + " at " + op.String("name");
  AddFact(&s, "result of", "flywheel simulate");
  AddFact(&s, "engine", engine + (root.Has("engine_file") ? " (" + root.String("engine_file") + ")" : ""));
  AddFact(&s, "operating point",
          op.String("name") + ": " + Fmt(op.Number("speed_rpm"), "%.1f") + " rpm, load " +
              Fmt(op.Number("load_torque_Nm"), "%.1f") + " N m, " + op.String("balance") + " balance");
  AddFact(&s, "pressure", op.String("pressure_source", ""));
  const JsonNode tr = root.Child("trace");
  const std::vector<double> th = Numbers(tr, "theta_deg"), sp = Numbers(tr, "speed_rpm");
  RequireEqualSize(tr, "theta_deg", th.size(), "speed_rpm", sp.size());
  if (th.size() < 4) tr.Fail("theta_deg", "a cycle of at least 4 samples", std::to_string(th.size()) + " samples");
  const double mean = root.Number("mean_speed_rpm");
  const double p2p = root.Number("speed_peak_to_peak_rpm");
  const std::string body = tr.String("encoder_mass");

  {
    json values = json::array();
    for (size_t k = 0; k < th.size(); ++k) values.push_back({{"theta_deg", th[k]}, {"speed_rpm", sp[k]}});
    const std::string t = "Encoder (" + body + ") speed over the cycle: mean " + Fmt(mean, "%.2f") +
                          " rpm, peak-to-peak " + Fmt(p2p, "%.3f") + " rpm";
    json spec = Base(t);
    spec["width"] = 640;
    spec["height"] = 260;
    spec["data"] = {{"values", values}};
    json line = {{"mark", {{"type", "line"}, {"point", th.size() <= 180}, {"tooltip", true}}},
                 {"encoding",
                  {{"x", Field("theta_deg", "quantitative", "crank angle [deg]")},
                   {"y", Field("speed_rpm", "quantitative", "speed [rpm]")}}}};
    line["encoding"]["x"]["scale"] = {{"domain", {0, 720}}};
    line["encoding"]["x"]["axis"] = {{"values", {0, 90, 180, 270, 360, 450, 540, 630, 720}}};
    line["encoding"]["y"]["scale"] = {{"zero", false}};
    json rule = {{"data", {{"values", {{{"mean", mean}, {"label", "mean " + Fmt(mean, "%.2f") + " rpm"}}}}}},
                 {"mark", {{"type", "rule"}, {"strokeDash", {6, 4}}, {"color", "#888"}}},
                 {"encoding", {{"y", {{"field", "mean"}, {"type", "quantitative"}}}}}};
    spec["layer"] = json::array({line, rule});
    s.plots.push_back(MakePlot(p + "sim-speed", t, spec,
                               "dashed: the time-mean speed; peak-to-peak is taken on a 0.05° grid of the solution"));
  }
  {
    // Order amplitudes of the trace (one 720° cycle), up to order 12 or the grid's Nyquist order.
    const double nyquist = std::floor(static_cast<double>(th.size()) / 4.0 * 2.0) / 2.0 - 0.5;
    const double max_order = std::min(12.0, nyquist);
    json values = json::array();
    if (max_order >= 0.5) {
      const OrderSpectrum os = ComputeOrders(sp, 1, max_order);
      for (const auto& o : os.orders) values.push_back({{"order", o.order}, {"amplitude_rpm", o.amplitude}});
    }
    const std::string t = "Order amplitudes of the encoder speed, orders 0.5–" + Fmt(max_order, "%g");
    json spec = Base(t, max_order < 12 ? "the output grid (" + std::to_string(th.size()) +
                                             " samples per cycle) resolves orders up to " + Fmt(max_order, "%g")
                                       : "");
    spec["width"] = 640;
    spec["height"] = 220;
    spec["data"] = {{"values", values}};
    spec["mark"] = {{"type", "bar"}, {"tooltip", true}};
    spec["encoding"] = {{"x", Field("order", "ordinal", "order [periods per revolution]")},
                        {"y", Field("amplitude_rpm", "quantitative", "amplitude [rpm]")}};
    s.plots.push_back(MakePlot(p + "sim-orders", t, spec));
  }
  {
    const JsonNode els = tr.Child("elements");
    json values = json::array();
    if (!els.json().is_object()) els.Fail("", "an object of element traces", Describe(els.json()));
    for (auto it = els.json().begin(); it != els.json().end(); ++it) {
      const JsonNode e = els.Child(it.key());
      const std::vector<double> tq = Numbers(e, "torque_Nm");
      RequireEqualSize(e, "../theta_deg", th.size(), "torque_Nm", tq.size());
      for (size_t k = 0; k < th.size(); ++k)
        values.push_back({{"element", it.key()}, {"theta_deg", th[k]}, {"torque_Nm", tq[k]}});
    }
    const std::string t = "Element torques over the cycle (T = kΔ + cΔ̇ of every element)";
    json spec = Base(t);
    spec["width"] = 640;
    spec["height"] = 260;
    spec["data"] = {{"values", values}};
    spec["mark"] = {{"type", "line"}, {"tooltip", true}};
    spec["encoding"] = {{"x", Field("theta_deg", "quantitative", "crank angle [deg]")},
                        {"y", Field("torque_Nm", "quantitative", "torque [N m]")},
                        {"color", Field("element", "nominal", "element")}};
    spec["encoding"]["x"]["scale"] = {{"domain", {0, 720}}};
    spec["encoding"]["x"]["axis"] = {{"values", {0, 90, 180, 270, 360, 450, 540, 630, 720}}};
    s.plots.push_back(MakePlot(p + "sim-torques", t, spec));
  }
  return s;
}

// ============================================================================================
// modal
// ============================================================================================
Section ModalSection(const json& j, const std::string& file, const std::string& p) {
  const JsonNode root(j, file, "");
  Section s;
  s.kind = "modal";
  s.file = file;
  const std::string engine = root.String("engine");
  s.title = "Modes: " + engine;
  AddFact(&s, "result of", "flywheel modal");
  AddFact(&s, "engine", engine + (root.Has("engine_file") ? " (" + root.String("engine_file") + ")" : ""));
  const std::vector<std::string> masses = Strings(root, "masses");
  {
    const JsonNode dm = root.Child("damped_modes");
    json values = json::array();
    for (size_t k = 0; k < dm.ArraySize(); ++k) {
      const JsonNode m = dm.At(k);
      const double f = m.Number("natural_hz"), fd = m.Number("frequency_hz");
      const double z = NumberOrNaN(m, "damping_ratio");
      if (!(f > 0) || !std::isfinite(z)) continue;  // the rigid mode has no frequency
      values.push_back({{"mode", "mode " + std::to_string(k)}, {"natural_hz", f}, {"damped_hz", fd}, {"zeta", z}});
    }
    const std::string t = "Natural frequencies and damping ratios (damped modes, mean inertias)";
    json spec = Base(t);
    spec["width"] = 640;
    spec["height"] = 240;
    spec["data"] = {{"values", values}};
    json pts = {{"name", "modes"},
                {"mark", {{"type", "point"}, {"filled", true}, {"size", 90}, {"tooltip", true}}},
                {"encoding",
                 {{"x", Field("natural_hz", "quantitative", "natural frequency [Hz]")},
                  {"y", Field("zeta", "quantitative", "damping ratio ζ [-]")}}}};
    pts["encoding"]["x"]["scale"] = {{"type", "log"}};
    json lab = {
        {"mark", {{"type", "text"}, {"dy", -10}, {"fontSize", 10}}},
        {"encoding",
         {{"x", {{"field", "natural_hz"}, {"type", "quantitative"}}},
          {"y", {{"field", "zeta"}, {"type", "quantitative"}}},
          {"text", {{"field", "label"}}}}},
        {"transform", json::array({{{"calculate", "format(datum.natural_hz, '.1f') + ' Hz'"}, {"as", "label"}}})}};
    spec["layer"] = json::array({pts, lab});
    s.plots.push_back(MakePlot(p + "modal-frequencies", t, spec));
  }
  {
    const JsonNode um = root.Child("undamped_modes");
    json values = json::array();
    std::vector<std::string> order;
    for (size_t k = 0; k < um.ArraySize(); ++k) {
      const JsonNode m = um.At(k);
      const double f = m.Number("frequency_hz");
      const std::vector<double> sh = Numbers(m, "shape");
      if (sh.size() != masses.size())
        m.Fail("shape", "one value per mass (" + std::to_string(masses.size()) + ")", std::to_string(sh.size()));
      const std::string label = "mode " + std::to_string(k) + ": " + Fmt(f, "%.1f") + " Hz";
      for (size_t i = 0; i < sh.size(); ++i)
        values.push_back({{"mode", label}, {"mass", masses[i]}, {"index", static_cast<int>(i)}, {"amplitude", sh[i]}});
    }
    const std::string t = "Mode shapes along the masses (undamped, normalised)";
    json spec = Base(t);
    spec["width"] = 640;
    spec["height"] = 260;
    spec["data"] = {{"values", values}};
    spec["mark"] = {{"type", "line"}, {"point", true}, {"tooltip", true}};
    spec["encoding"] = {{"x", Field("mass", "ordinal", "mass (front end → load)")},
                        {"y", Field("amplitude", "quantitative", "relative amplitude [-]")},
                        {"color", Field("mode", "nominal", "mode")}};
    spec["encoding"]["x"]["sort"] = masses;
    s.plots.push_back(MakePlot(p + "modal-shapes", t, spec));
  }
  return s;
}

// ============================================================================================
// fit
// ============================================================================================
Section FitSection(const json& j, const std::string& file, const std::string& p) {
  const JsonNode root(j, file, "");
  Section s;
  s.kind = "fit";
  s.file = file;
  s.title = "Fit: " + root.String("fit") + " (" + root.String("engine") + ")";
  AddFact(&s, "result of", "flywheel fit");
  AddFact(&s, "config", root.String("config", ""));
  AddFact(&s, "campaign", root.String("campaign", ""));
  AddFact(&s, "engine", root.String("engine"));
  AddFact(&s, "outcome",
          root.String("termination") + " after " + std::to_string(root.Integer("iterations")) + " iterations (" +
              root.String("message") + ")");
  AddFact(&s, "cost",
          Fmt(root.Number("initial_cost"), "%.6g") + " → " + Fmt(root.Number("final_cost"), "%.6g") + "; χ²/dof " +
              Fmt(root.Number("sigma2_hat")) + " with " + std::to_string(root.Integer("dof")) + " dof");
  if (root.Has("pressure_uncertainty")) AddFact(&s, "pressure", root.Child("pressure_uncertainty").String("note", ""));
  s.warnings = Strings(root, "warnings");  // the fit's own, misfit and correlation warnings among them

  // ---- per block: traces, residual orders ---------------------------------------------
  const JsonNode blocks = root.Child("blocks");
  std::vector<std::string> labels;
  json trace = json::array(), orders = json::array(), cells = json::array();
  std::vector<double> all_orders;
  for (size_t b = 0; b < blocks.ArraySize(); ++b) {
    const JsonNode bl = blocks.At(b);
    const bool holdout = Flag(bl, "holdout", false);
    const std::string label = BlockLabel(bl.String("point"), bl.String("instrument"), holdout);
    if (!Flag(bl, "ok", false)) {
      s.warnings.push_back(label + ": simulation failed: " + bl.String("error", ""));
      continue;
    }
    labels.push_back(label);
    const JsonNode t = bl.Child("trace");
    const std::vector<double> th = Numbers(t, "theta_deg"), me = Numbers(t, "measured_rpm"),
                              si = Numbers(t, "simulated_rpm"), sg = Numbers(t, "sigma_rpm"),
                              re = Numbers(t, "residual_rpm");
    RequireEqualSize(t, "theta_deg", th.size(), "measured_rpm", me.size());
    RequireEqualSize(t, "theta_deg", th.size(), "simulated_rpm", si.size());
    RequireEqualSize(t, "theta_deg", th.size(), "sigma_rpm", sg.size());
    RequireEqualSize(t, "theta_deg", th.size(), "residual_rpm", re.size());
    // One row per block with its samples as arrays (flattened in the chart after the
    // selector's filter): no key repeated per sample, so a large campaign stays small.
    trace.push_back({{"block", label},
                     {"theta_deg", th},
                     {"measured_rpm", me},
                     {"simulated_rpm", si},
                     {"sigma_rpm", sg},
                     {"residual_rpm", re}});
    const std::vector<double> on = Numbers(bl, "residual_orders"), oa = Numbers(bl, "residual_order_amplitude_rpm");
    RequireEqualSize(bl, "residual_orders", on.size(), "residual_order_amplitude_rpm", oa.size());
    const double unit = OrderNoiseUnit(sg);
    for (size_t k = 0; k < on.size(); ++k) {
      const double chi2 = unit > 0 ? (oa[k] / unit) * (oa[k] / unit) : 0.0;
      orders.push_back({{"block", label}, {"order", on[k]}, {"amplitude_rpm", oa[k]}, {"floor_rpm", unit}});
      cells.push_back({{"block", label}, {"order", on[k]}, {"chi2", chi2}, {"amplitude_rpm", oa[k]}});
      if (b == 0) all_orders.push_back(on[k]);
    }
  }
  const std::string sel_label = "operating point / instrument:";
  {
    const std::string t = "Measured against simulated interval-mean speed (±2σ band) and the residual";
    json spec = Base(t, "one block (operating point × instrument) at a time: choose it below the chart");
    spec["params"] = Selector(labels, sel_label);
    spec["data"] = {{"values", trace}};
    spec["transform"] =
        json::array({FilterSel("block"),
                     {{"flatten", {"theta_deg", "measured_rpm", "simulated_rpm", "sigma_rpm", "residual_rpm"}}},
                     {{"calculate", "datum.measured_rpm - 2 * datum.sigma_rpm"}, {"as", "lo"}},
                     {{"calculate", "datum.measured_rpm + 2 * datum.sigma_rpm"}, {"as", "hi"}}});
    json x = Field("theta_deg", "quantitative", "crank angle [deg]");
    x["scale"] = {{"domain", {0, 720}}};
    x["axis"] = {{"values", {0, 90, 180, 270, 360, 450, 540, 630, 720}}};
    json band = {
        {"mark", {{"type", "area"}, {"opacity", 0.25}, {"color", "#4c78a8"}}},
        {"encoding",
         {{"x", x},
          {"y", {{"field", "lo"}, {"type", "quantitative"}, {"title", "speed [rpm]"}, {"scale", {{"zero", false}}}}},
          {"y2", {{"field", "hi"}}}}}};
    json meas = {{"name", "measured"},
                 {"mark", {{"type", "point"}, {"size", 14}, {"filled", true}, {"color", "#4c78a8"}, {"tooltip", true}}},
                 {"encoding", {{"x", x}, {"y", {{"field", "measured_rpm"}, {"type", "quantitative"}}}}}};
    json sim = {{"mark", {{"type", "line"}, {"color", "#e45756"}, {"strokeWidth", 1.5}}},
                {"encoding", {{"x", x}, {"y", {{"field", "simulated_rpm"}, {"type", "quantitative"}}}}}};
    json top = {{"width", 640}, {"height", 240}, {"layer", json::array({band, meas, sim})}};
    json res = {
        {"width", 640},
        {"height", 120},
        {"layer",
         json::array({{{"mark", {{"type", "rule"}, {"color", "#999"}}},
                       {"encoding", {{"y", {{"datum", 0}, {"type", "quantitative"}}}}}},
                      {{"mark", {{"type", "line"}, {"point", {{"size", 10}}}, {"color", "#54a24b"}, {"tooltip", true}}},
                       {"encoding", {{"x", x}, {"y", Field("residual_rpm", "quantitative", "residual [rpm]")}}}}})}};
    spec["vconcat"] = json::array({top, res});
    s.plots.push_back(
        MakePlot(p + "fit-trace", t, spec,
                 "points: measured interval means with the ±2σ band of their stated uncertainty; red line: "
                 "the model at the estimate; below: residual = measured − simulated"));
  }
  {
    const std::string t = "Residual order spectrum against its noise floor";
    json spec = Base(t, "bars: residual order amplitudes; line: the white-noise unit σ_rms·√(2/N) of the block");
    spec["params"] = Selector(labels, sel_label);
    spec["data"] = {{"values", orders}};
    spec["transform"] = json::array({FilterSel("block")});
    spec["width"] = 640;
    spec["height"] = 220;
    json x = Field("order", "ordinal", "order [periods per revolution]");
    spec["layer"] = json::array(
        {{{"mark", {{"type", "bar"}, {"tooltip", true}}},
          {"encoding", {{"x", x}, {"y", Field("amplitude_rpm", "quantitative", "amplitude [rpm]")}}}},
         {{"mark", {{"type", "line"}, {"color", "#e45756"}, {"strokeDash", {5, 3}}, {"interpolate", "step"}}},
          {"encoding", {{"x", x}, {"y", {{"field", "floor_rpm"}, {"type", "quantitative"}}}}}}});
    s.plots.push_back(MakePlot(p + "fit-orders", t, spec));
  }
  {
    const std::string t = "Residual order × operating point: χ² per cell";
    json spec = Base(t,
                     "χ² = (A / σ_rms·√(2/N))², 2 dof per cell under white noise (flywheel diagnose gives the "
                     "correlated-noise map with the fit projected out)");
    spec["data"] = {{"values", cells}};
    spec["width"] = std::max<int>(320, 26 * static_cast<int>(all_orders.size()));
    spec["height"] = {{"step", 16}};
    spec["mark"] = {{"type", "rect"}, {"tooltip", true}};
    spec["encoding"] = {{"x", Field("order", "ordinal", "order [periods per revolution]")},
                        {"y", Field("block", "nominal", "operating point / instrument")},
                        {"color", Field("chi2", "quantitative", "χ² (2 dof)")}};
    spec["encoding"]["y"]["sort"] = labels;
    spec["encoding"]["color"]["scale"] = {{"type", "symlog"}, {"scheme", "orangered"}};
    s.plots.push_back(
        MakePlot(p + "fit-order-map", t, spec, "χ² above 13.8 is beyond the 99.9 % quantile of one cell"));
  }
  // ---- parameters ------------------------------------------------------------------------
  const JsonNode est = root.Child("estimates");
  std::vector<std::string> names;
  {
    Table tb;
    tb.id = p + "fit-parameters";
    tb.title = "Estimates with 95 % intervals";
    tb.header = {"parameter", "point", "unit", "initial", "estimate", "sd", "95 % interval", "prior", "bound"};
    for (size_t k = 0; k < est.ArraySize(); ++k) {
      const JsonNode e = est.At(k);
      const std::vector<double> ci = Numbers(e, "ci95");
      if (ci.size() != 2) e.Fail("ci95", "two numbers [low, high]", std::to_string(ci.size()) + " values");
      const std::string pt = e.String("point", ""), bound = e.String("at_bound", "");
      names.push_back(pt.empty() ? e.String("name") : e.String("name") + "@" + pt);
      tb.rows.push_back({e.String("name"), pt, e.String("unit", ""), Fmt(e.Number("initial"), "%.6g"),
                         Fmt(e.Number("value"), "%.6g"), Fmt(NumberOrNaN(e, "sd_value"), "%.3g"),
                         "[" + Fmt(ci[0], "%.5g") + ", " + Fmt(ci[1], "%.5g") + "]",
                         e.Bool("prior", false) ? "yes" : "", bound.empty() ? "" : "AT " + bound + " BOUND"});
      tb.row_class.push_back(bound.empty() ? "" : "bad");
      if (!bound.empty()) s.warnings.push_back(names.back() + " is at its " + bound + " bound");
    }
    s.tables.push_back(tb);
  }
  {
    const JsonNode corr = root.Child("correlation");
    json values = json::array();
    if (corr.ArraySize() != names.size() && corr.ArraySize() != 0)
      corr.Fail("", "a square matrix of " + std::to_string(names.size()) + " rows (one per estimate)",
                std::to_string(corr.ArraySize()) + " rows");
    for (size_t r = 0; r < corr.ArraySize(); ++r) {
      const JsonNode row = corr.At(r);
      if (row.ArraySize() != names.size())
        row.Fail("", std::to_string(names.size()) + " values", std::to_string(row.ArraySize()));
      for (size_t c = 0; c < names.size(); ++c) {
        const json& v = row.json()[c];
        values.push_back(
            {{"a", names[r]}, {"b", names[c]}, {"r", v.is_number() ? json(v.get<double>()) : json(nullptr)}});
      }
    }
    const std::string t = "Correlation matrix of the estimates";
    json spec = Base(t, Flag(root, "covariance_ok", true) ? "" : "the covariance could not be computed");
    spec["data"] = {{"values", values}};
    spec["width"] = {{"step", 22}};
    spec["height"] = {{"step", 22}};
    json enc = {{"x", Field("b", "nominal", "parameter")}, {"y", Field("a", "nominal", "parameter")}};
    enc["x"]["sort"] = names;
    enc["y"]["sort"] = names;
    json rect = {{"mark", {{"type", "rect"}, {"tooltip", true}}}, {"encoding", enc}};
    rect["encoding"]["color"] = Field("r", "quantitative", "correlation");
    rect["encoding"]["color"]["scale"] = {{"domain", {-1, 1}}, {"scheme", "redblue"}, {"reverse", true}};
    json text = {{"mark", {{"type", "text"}, {"fontSize", 8}}}, {"encoding", enc}};
    text["encoding"]["text"] = {{"field", "r"}, {"type", "quantitative"}, {"format", ".2f"}};
    spec["layer"] = json::array({rect, text});
    s.plots.push_back(MakePlot(p + "fit-correlation", t, spec));
  }
  {
    const std::vector<double> sv = Numbers(root, "singular_values");
    const std::vector<std::string> und = Strings(root, "undetermined");
    json values = json::array();
    for (size_t k = 0; k < sv.size(); ++k)
      values.push_back({{"index", static_cast<int>(k + 1)}, {"sigma", Val(sv[k])}});
    std::string sub = und.empty() ? "no combination below 1e-6·σ_max: every fitted coordinate is determined"
                                  : std::to_string(und.size()) + " undetermined combination(s): ";
    for (size_t k = 0; k < und.size(); ++k) sub += (k ? "; " : "") + und[k];
    const std::string t = "Singular values of the whitened Jacobian";
    json spec = Base(t, sub);
    spec["data"] = {{"values", values}};
    spec["width"] = 480;
    spec["height"] = 200;
    spec["mark"] = {{"type", "bar"}, {"tooltip", true}};
    spec["encoding"] = {{"x", Field("index", "ordinal", "singular value number")},
                        {"y", Field("sigma", "quantitative", "singular value [-]")}};
    spec["encoding"]["y"]["scale"] = {{"type", "log"}};
    s.plots.push_back(MakePlot(p + "fit-singular", t, spec));
    if (!und.empty()) {
      Table tb;
      tb.id = p + "fit-undetermined";
      tb.title = "Undetermined combinations (below 1e-6·σ_max)";
      tb.header = {"combination"};
      for (const auto& u : und) {
        tb.rows.push_back({u});
        tb.row_class.push_back("bad");
      }
      s.tables.push_back(tb);
    }
  }
  {
    const std::vector<double> cost = root.Has("cost_history") ? Numbers(root, "cost_history") : std::vector<double>{};
    std::vector<bool> acc(cost.size(), true);
    if (root.Has("step_accepted")) {
      const JsonNode a = root.Child("step_accepted");
      RequireEqualSize(root, "cost_history", cost.size(), "step_accepted", a.ArraySize());
      for (size_t k = 0; k < cost.size(); ++k) acc[k] = a.json()[k].is_boolean() && a.json()[k].get<bool>();
    }
    json values = json::array();
    for (size_t k = 0; k < cost.size(); ++k)
      values.push_back({{"iteration", static_cast<int>(k)},
                        {"cost", Val(cost[k])},
                        {"step", k == 0 ? "start" : (acc[k] ? "accepted" : "rejected")}});
    const std::string t = "Optimiser cost per iteration (½ Σ whitened residual², priors included)";
    json spec = Base(t, cost.empty() ? "this result predates the cost history" : "");
    spec["data"] = {{"values", values}};
    spec["width"] = 480;
    spec["height"] = 200;
    json x = Field("iteration", "quantitative", "iteration");
    x["axis"] = {{"tickMinStep", 1}};
    spec["layer"] = json::array({{{"mark", {{"type", "line"}, {"color", "#999"}}},
                                  {"encoding", {{"x", x}, {"y", Field("cost", "quantitative", "cost [-]")}}}},
                                 {{"mark", {{"type", "point"}, {"filled", true}, {"size", 50}, {"tooltip", true}}},
                                  {"encoding",
                                   {{"x", x},
                                    {"y", {{"field", "cost"}, {"type", "quantitative"}, {"scale", {{"type", "log"}}}}},
                                    {"color", Field("step", "nominal", "step")}}}}});
    spec["layer"][0]["encoding"]["y"]["scale"] = {{"type", "log"}};
    s.plots.push_back(MakePlot(p + "fit-cost", t, spec));
  }
  return s;
}

// ============================================================================================
// check
// ============================================================================================
Section CheckSection(const json& j, const std::string& file, const std::string& p) {
  const JsonNode root(j, file, "");
  Section s;
  s.kind = "check";
  s.file = file;
  s.title = "Check: " + root.String("name");
  AddFact(&s, "result of", "flywheel check");
  AddFact(&s, "config", root.String("config", ""));
  AddFact(&s, "fit config", root.String("fit_config", ""));
  AddFact(&s, "campaign", root.String("campaign", ""));
  const JsonNode o = root.Child("outcomes");
  Table tb;
  tb.id = p + "check-outcomes";
  tb.header = {"threshold", "result", "measured against threshold"};
  int fails = 0;
  for (size_t k = 0; k < o.ArraySize(); ++k) {
    const JsonNode c = o.At(k);
    const bool ok = c.Bool("passed", false);
    fails += !ok;
    tb.rows.push_back({c.String("name"), ok ? "PASS" : "FAIL", c.String("detail", "")});
    tb.row_class.push_back(ok ? "" : "bad");
  }
  tb.title =
      "Thresholds: " + std::to_string(o.ArraySize() - fails) + " of " + std::to_string(o.ArraySize()) + " passed";
  AddFact(&s, "verdict", fails ? "FAILED (" + std::to_string(fails) + " threshold(s))" : "passed");
  s.tables.push_back(tb);
  s.warnings = Strings(root, "warnings");
  return s;
}

// ============================================================================================
// sensitivity
// ============================================================================================
Section SensitivitySection(const json& j, const std::string& file, const std::string& p) {
  const JsonNode root(j, file, "");
  Section s;
  s.kind = "sensitivity";
  s.file = file;
  s.title = "Sensitivities: " + root.String("engine") + " (encoder body " + root.String("encoder_body") + ")";
  AddFact(&s, "result of", "flywheel sensitivity");
  AddFact(&s, "engine", root.String("engine") + " (" + root.String("engine_file", "") + ")");
  AddFact(&s, "campaign", root.String("campaign", ""));
  AddFact(&s, "coordinates",
          "ln p for log parameters (a unit is an e-fold), p/scale for linear ones; derivatives in "
          "rpm of each order's cosine and sine part");
  const JsonNode pts = root.Child("points");
  std::vector<std::string> labels;
  json ranked = json::array(), heat = json::array();
  for (size_t k = 0; k < pts.ArraySize(); ++k) {
    const JsonNode pt = pts.At(k);
    const std::string label = pt.String("point");
    if (!pt.Bool("ok", true)) {
      s.warnings.push_back(label + ": the sensitivity solve failed");
      continue;
    }
    labels.push_back(label);
    const std::vector<double> ord = Numbers(pt, "orders");
    const JsonNode se = pt.Child("sensitivities");
    for (size_t i = 0; i < se.ArraySize(); ++i) {
      const JsonNode d = se.At(i);
      const std::string par = d.String("parameter");
      ranked.push_back({{"point", label},
                        {"parameter", par},
                        {"norm_rpm", d.Number("norm_rpm")},
                        {"dominant_order", d.Number("dominant_order")}});
      const std::vector<double> dc = Numbers(d, "d_cos_rpm"), ds = Numbers(d, "d_sin_rpm");
      RequireEqualSize(pt, "orders", ord.size(), "sensitivities[" + std::to_string(i) + "].d_cos_rpm", dc.size());
      RequireEqualSize(pt, "orders", ord.size(), "sensitivities[" + std::to_string(i) + "].d_sin_rpm", ds.size());
      for (size_t o = 0; o < ord.size(); ++o)
        heat.push_back(
            {{"point", label}, {"parameter", par}, {"order", ord[o]}, {"magnitude_rpm", std::hypot(dc[o], ds[o])}});
    }
  }
  {
    const std::string t = "Ranked sensitivities per point (the 15 largest)";
    json spec = Base(t, "norm over all orders of d(cos, sin parts)/dx [rpm per unit coordinate]");
    spec["params"] = Selector(labels, "operating point:");
    spec["data"] = {{"values", ranked}};
    spec["transform"] = json::array({FilterSel("point"),
                                     {{"window", json::array({{{"op", "rank"}, {"as", "rank"}}})},
                                      {"sort", json::array({{{"field", "norm_rpm"}, {"order", "descending"}}})}},
                                     {{"filter", "datum.rank <= 15"}}});
    spec["width"] = 480;
    spec["height"] = {{"step", 16}};
    spec["mark"] = {{"type", "bar"}, {"tooltip", true}};
    spec["encoding"] = {{"y", Field("parameter", "nominal", "parameter")},
                        {"x", Field("norm_rpm", "quantitative", "sensitivity norm [rpm]")},
                        {"color", Field("dominant_order", "ordinal", "dominant order")}};
    spec["encoding"]["y"]["sort"] = "-x";
    s.plots.push_back(MakePlot(p + "sens-ranked", t, spec));
  }
  {
    const std::string t = "Parameter × order: |d speed order / dx| per point";
    json spec = Base(t, "magnitude of the cosine and sine parts' derivatives [rpm per unit coordinate]");
    spec["params"] = Selector(labels, "operating point:");
    spec["data"] = {{"values", heat}};
    spec["transform"] = json::array({FilterSel("point")});
    spec["width"] = {{"step", 22}};
    spec["height"] = {{"step", 11}};
    spec["mark"] = {{"type", "rect"}, {"tooltip", true}};
    spec["encoding"] = {{"x", Field("order", "ordinal", "order [periods per revolution]")},
                        {"y", Field("parameter", "nominal", "parameter")},
                        {"color", Field("magnitude_rpm", "quantitative", "|d/dx| [rpm]")}};
    spec["encoding"]["color"]["scale"] = {{"type", "symlog"}, {"scheme", "viridis"}};
    s.plots.push_back(MakePlot(p + "sens-heatmap", t, spec));
  }
  if (root.Has("identifiability")) {
    const JsonNode id = root.Child("identifiability");
    AddFact(&s, "identifiability",
            std::to_string(id.Integer("weak", 0)) + " weak and " + std::to_string(id.Integer("structurally_null", 0)) +
                " structurally null combination(s) of " + std::to_string(id.Integer("columns", 0)) + " coordinates");
  }
  if (root.Has("perturbation_study") && !root.json()["perturbation_study"].is_null()) {
    const JsonNode st = root.Child("perturbation_study");
    std::vector<std::string> cases;
    json values = json::array();
    const JsonNode cs = st.Child("cases");
    for (size_t k = 0; k < cs.ArraySize(); ++k) {
      const JsonNode c = cs.At(k);
      if (!c.Bool("ok", true)) continue;
      const std::string label = c.String("description", c.String("name"));
      cases.push_back(label);
      for (const char* which : {"nonlinear", "linear"}) {
        const JsonNode os = c.Child(which).Child("orders");
        for (size_t o = 0; o < os.ArraySize(); ++o) {
          const JsonNode oo = os.At(o);
          values.push_back({{"case", label},
                            {"kind", std::string(which) == "linear" ? "linear prediction" : "re-simulated"},
                            {"order", oo.Number("order")},
                            {"amplitude_rpm", oo.Number("amplitude_rpm")}});
        }
      }
    }
    const std::string t = "Perturbation study at " + st.String("point") + ": re-simulated beside the linear prediction";
    json spec = Base(t, "order amplitudes of the perturbed engine's encoder speed");
    spec["params"] = Selector(cases, "case:");
    spec["data"] = {{"values", values}};
    spec["transform"] = json::array({FilterSel("case")});
    spec["width"] = {{"step", 36}};
    spec["height"] = 220;
    spec["mark"] = {{"type", "bar"}, {"tooltip", true}};
    spec["encoding"] = {{"x", Field("order", "ordinal", "order [periods per revolution]")},
                        {"xOffset", {{"field", "kind"}, {"type", "nominal"}}},
                        {"y", Field("amplitude_rpm", "quantitative", "amplitude [rpm]")},
                        {"color", Field("kind", "nominal", "")}};
    s.plots.push_back(MakePlot(p + "sens-perturbation", t, spec));
  }
  return s;
}

// ============================================================================================
// diagnose
// ============================================================================================
Section DiagnoseSection(const json& j, const std::string& file, const std::string& p) {
  const JsonNode root(j, file, "");
  Section s;
  s.kind = "diagnose";
  s.file = file;
  s.title = "Diagnosis: " + root.String("name");
  AddFact(&s, "result of", "flywheel diagnose");
  AddFact(&s, "config", root.String("config", ""));
  AddFact(&s, "fit config", root.String("fit_config", ""));
  AddFact(&s, "campaign", root.String("campaign", ""));
  s.warnings = Strings(root, "warnings");
  if (!root.Bool("ok", false)) {
    s.warnings.push_back("the diagnosis did not complete: " + root.String("message", ""));
    return s;
  }
  if (root.Has("gap")) AddFact(&s, "gap", root.Child("gap").String("summary", ""));
  if (root.Has("verdict")) {
    const JsonNode v = root.Child("verdict");
    std::string cls;
    for (const auto& c : Strings(v, "classes")) cls += (cls.empty() ? "" : ", ") + c;
    AddFact(&s, "verdict",
            (cls.empty() ? std::string("no effect added") : "effects added: " + cls) + "; χ² " +
                Fmt(v.Number("initial_chi2"), "%.1f") + " → " + Fmt(v.Number("final_chi2"), "%.1f") +
                ", fraction of the significant cells' χ² explained " + Fmt(v.Number("fraction_explained", 0), "%.2f"));
  }
  const double alpha = root.Number("alpha", 0.01);
  const JsonNode steps = root.Child("steps");
  // Step labels: "baseline", "after +effect", ...
  std::vector<std::string> step_labels;
  for (size_t k = 0; k < steps.ArraySize(); ++k) {
    if (k == 0) {
      step_labels.push_back("step 0: baseline");
    } else {
      const JsonNode prev = steps.At(k - 1);
      step_labels.push_back("step " + std::to_string(k) + ": + " + prev.String("winner", "?"));
    }
  }
  json gap = json::array();
  std::vector<std::string> blocks;
  std::set<std::string> seen;
  for (size_t k = 0; k < steps.ArraySize(); ++k) {
    const JsonNode cells = steps.At(k).Child("cells");
    for (size_t c = 0; c < cells.ArraySize(); ++c) {
      const JsonNode cell = cells.At(c);
      const std::string b = BlockLabel(cell.String("point"), cell.String("instrument"), cell.Bool("holdout", false));
      if (seen.insert(b).second) blocks.push_back(b);
      const double pa = NumberOrNaN(cell, "p_adjusted");
      const double sig = std::isfinite(pa) ? std::min(16.0, -std::log10(std::max(pa, 1e-16))) : 0.0;
      gap.push_back({{"step", step_labels[k]},
                     {"block", b},
                     {"order", cell.Number("order")},
                     {"amplitude_rpm", cell.Number("amplitude_rpm")},
                     {"floor_rpm", cell.Number("floor_rpm")},
                     {"chi2", cell.Number("chi2")},
                     {"p_adjusted", Val(pa)},
                     {"significance", sig},
                     {"significant", std::isfinite(pa) && pa < alpha}});
    }
  }
  {
    const std::string t = "Gap map: order × point × instrument, significance of the residual per cell";
    json spec = Base(t, "colour: −log10 of the Holm-adjusted p (capped at 16); outlined: significant at α = " +
                            Fmt(alpha, "%g") + "; choose the step below the chart");
    spec["params"] = Selector(step_labels, "step:");
    spec["data"] = {{"values", gap}};
    spec["transform"] = json::array({FilterSel("step")});
    spec["width"] = {{"step", 24}};
    spec["height"] = {{"step", 16}};
    json enc = {{"x", Field("order", "ordinal", "order [periods per revolution]")},
                {"y", Field("block", "nominal", "operating point / instrument")}};
    enc["y"]["sort"] = blocks;
    json rect = {{"mark", {{"type", "rect"}, {"tooltip", true}}}, {"encoding", enc}};
    rect["encoding"]["color"] = Field("significance", "quantitative", "−log10 p_adj");
    rect["encoding"]["color"]["scale"] = {{"domain", {0, 16}}, {"scheme", "orangered"}};
    json out = {{"mark", {{"type", "rect"}, {"fill", nullptr}, {"stroke", "black"}, {"strokeWidth", 1.5}}},
                {"transform", json::array({{{"filter", "datum.significant"}}})},
                {"encoding", enc}};
    spec["layer"] = json::array({rect, out});
    s.plots.push_back(MakePlot(p + "diag-gap-map", t, spec));
  }
  {
    // Shrinkage: every step's amplitudes per order at one block.
    const std::string t = "Shrinkage per step: residual order amplitudes before and after each effect";
    json spec = Base(t, "one block at a time: choose it below the chart; dashed: the noise floor of the cell");
    spec["params"] = Selector(blocks, "operating point / instrument:");
    spec["data"] = {{"values", gap}};
    spec["transform"] = json::array({FilterSel("block")});
    spec["width"] = {{"step", 40}};
    spec["height"] = 220;
    json x = Field("order", "ordinal", "order [periods per revolution]");
    spec["layer"] = json::array(
        {{{"mark", {{"type", "bar"}, {"tooltip", true}}},
          {"encoding",
           {{"x", x},
            {"xOffset", {{"field", "step"}, {"type", "nominal"}, {"sort", step_labels}}},
            {"y", Field("amplitude_rpm", "quantitative", "amplitude [rpm]")},
            {"color", {{"field", "step"}, {"type", "nominal"}, {"title", "step"}, {"sort", step_labels}}}}}},
         {{"mark", {{"type", "tick"}, {"color", "#333"}, {"strokeDash", {3, 2}}}},
          {"transform", json::array({{{"filter", {{"field", "step"}, {"equal", step_labels.front()}}}}})},
          {"encoding", {{"x", x}, {"y", {{"field", "floor_rpm"}, {"type", "quantitative"}}}}}}});
    s.plots.push_back(MakePlot(p + "diag-shrinkage", t, spec));
  }
  // Candidate ranking (the refits, per step) and the steps.
  {
    json values = json::array();
    Table tb;
    tb.id = p + "diag-candidate-table";
    tb.title = "Candidate ranking per step (refitted candidates, by ΔBIC)";
    tb.header = {"step",     "candidate", "class",       "dof",  "score",
                 "p (adj.)", "LR",        "LR p (adj.)", "ΔBIC", "held-out χ² change"};
    for (size_t k = 0; k < steps.ArraySize(); ++k) {
      const JsonNode cands = steps.At(k).Child("candidates");
      struct Row {
        double bic;
        std::vector<std::string> cells;
        json v;
      };
      std::vector<Row> rows;
      for (size_t c = 0; c < cands.ArraySize(); ++c) {
        const JsonNode cand = cands.At(c);
        if (!cand.Has("refit") || cand.json()["refit"].is_null()) continue;
        const JsonNode r = cand.Child("refit");
        if (!r.Bool("ok", false)) continue;
        const double dbic = r.Number("delta_bic"),
                     dh = r.Number("holdout_chi2_after") - r.Number("holdout_chi2_before");
        Row row;
        row.bic = dbic;
        row.cells = {step_labels[k],
                     cand.String("name"),
                     cand.String("class"),
                     std::to_string(cand.Integer("dof")),
                     Fmt(cand.Number("score"), "%.4g"),
                     Fmt(NumberOrNaN(cand, "p_adjusted"), "%.3g"),
                     Fmt(r.Number("lr"), "%.4g"),
                     Fmt(NumberOrNaN(r, "lr_p_adjusted"), "%.3g"),
                     Fmt(dbic, "%.4g"),
                     Fmt(dh, "%+.4g")};
        row.v = {{"step", step_labels[k]},        {"candidate", cand.String("name")},
                 {"class", cand.String("class")}, {"score", cand.Number("score")},
                 {"lr", r.Number("lr")},          {"delta_bic", dbic},
                 {"holdout_change", dh}};
        rows.push_back(row);
      }
      std::sort(rows.begin(), rows.end(), [](const Row& a, const Row& b) { return a.bic < b.bic; });
      for (auto& r : rows) {
        tb.rows.push_back(r.cells);
        tb.row_class.push_back("");
        values.push_back(r.v);
      }
    }
    const std::string t = "Candidate ranking: score, likelihood ratio and held-out change of the refits";
    json spec = Base(t, "per step; ΔBIC < 0 favours the candidate; choose the step below the chart");
    spec["params"] = Selector(step_labels, "step:");
    spec["data"] = {{"values", values}};
    spec["transform"] = json::array({FilterSel("step")});
    json y = Field("candidate", "nominal", "candidate");
    y["sort"] = {{"field", "delta_bic"}, {"order", "ascending"}};
    json one = [&](const std::string& f, const std::string& title) {
      return json{{"width", 180},
                  {"height", {{"step", 18}}},
                  {"mark", {{"type", "bar"}, {"tooltip", true}}},
                  {"encoding",
                   {{"y", y}, {"x", Field(f, "quantitative", title)}, {"color", Field("class", "nominal", "class")}}}};
    }("delta_bic", "ΔBIC");
    json two = one;
    two["encoding"]["x"] = Field("lr", "quantitative", "likelihood ratio LR");
    two["encoding"]["y"]["axis"] = nullptr;
    json three = one;
    three["encoding"]["x"] = Field("holdout_change", "quantitative", "held-out χ² change");
    three["encoding"]["y"]["axis"] = nullptr;
    json four = one;
    four["encoding"]["x"] = Field("score", "quantitative", "score statistic");
    four["encoding"]["y"]["axis"] = nullptr;
    spec["hconcat"] = json::array({one, four, two, three});
    s.plots.push_back(MakePlot(p + "diag-candidates", t, spec));
    s.tables.push_back(tb);
  }
  {
    Table tb;
    tb.id = p + "diag-steps";
    tb.title = "Steps: χ² before and after each effect";
    tb.header = {
        "step",       "effect", "class", "χ² before", "χ² after", "ratio", "held-out χ² before", "held-out χ² after",
        "stop reason"};
    for (size_t k = 0; k < steps.ArraySize(); ++k) {
      const JsonNode st = steps.At(k);
      if (st.Has("effect"))
        tb.rows.push_back({step_labels[k], st.String("effect"), st.String("class", ""),
                           Fmt(st.Number("chi2_before"), "%.2f"), Fmt(st.Number("chi2_after"), "%.2f"),
                           Fmt(st.Number("ratio"), "%.3f"), Fmt(st.Number("holdout_chi2_before"), "%.2f"),
                           Fmt(st.Number("holdout_chi2_after"), "%.2f"), ""});
      else
        tb.rows.push_back({step_labels[k], "", "", Fmt(st.Number("chi2"), "%.2f"), "", "",
                           Fmt(st.Number("holdout_chi2"), "%.2f"), "", st.String("stop_reason", "")});
      tb.row_class.push_back("");
    }
    s.tables.push_back(tb);
  }
  {
    Table tb;
    tb.id = p + "diag-indistinguishable";
    tb.title = "Indistinguishable candidates and the experiment that separates them";
    tb.header = {"step", "a", "b", "largest principal cosine", "why", "separating experiment"};
    for (size_t k = 0; k < steps.ArraySize(); ++k) {
      const JsonNode st = steps.At(k);
      if (!st.Has("indistinguishable")) continue;
      const JsonNode in = st.Child("indistinguishable");
      for (size_t i = 0; i < in.ArraySize(); ++i) {
        const JsonNode x = in.At(i);
        tb.rows.push_back({step_labels[k], x.String("a"), x.String("b"), Fmt(x.Number("cosine"), "%.4f"),
                           x.String("reason", ""), x.String("proposal", "")});
        tb.row_class.push_back("");
      }
    }
    if (tb.rows.empty()) {
      tb.rows.push_back(
          {"", "none", "", "", "no pair of top candidates from different classes is indistinguishable", ""});
      tb.row_class.push_back("");
    }
    s.tables.push_back(tb);
  }
  return s;
}

}  // namespace flywheel::report
