#include "estimator/report.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include "io/output.h"

namespace flywheel {

namespace {
std::string Num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.10g", v);
  return b;
}
std::string XmlEscape(const std::string& s) {
  std::string o;
  for (char c : s) {
    switch (c) {
      case '<':
        o += "&lt;";
        break;
      case '>':
        o += "&gt;";
        break;
      case '&':
        o += "&amp;";
        break;
      case '"':
        o += "&quot;";
        break;
      default:
        o += c;
    }
  }
  return o;
}
}  // namespace

nlohmann::json FitResultJson(const FitSpec& spec, const FitResult& r) {
  using nlohmann::json;
  json j;
  j["format"] = "flywheel-fit-result/1";
  j["fit"] = spec.name;
  j["config"] = spec.file;
  j["campaign"] = spec.campaign;
  j["engine"] = spec.engine.model.name;
  j["ran"] = r.ran;
  j["converged"] = r.converged;
  j["termination"] = r.termination;
  j["message"] = r.message;
  j["iterations"] = r.iterations;
  j["initial_cost"] = r.initial_cost;
  j["final_cost"] = r.final_cost;
  j["wall_seconds"] = r.wall_seconds;
  j["failed_evaluations"] = r.failed_evaluations;
  j["work"] = {{"cycle_equivalents", r.cycle_equivalents},
               {"block_residual_solves", r.residual_solves},
               {"block_jacobian_solves", r.jacobian_solves},
               {"note",
                "summed over the fitted blocks during the optimisation; a cycle with N_s "
                "sensitivity directions counts 1 + N_s; cache hits integrate nothing"}};
  j["num_residuals"] = r.num_residuals;
  j["num_coordinates"] = r.num_coordinates;
  j["dof"] = r.dof;
  j["sigma2_hat"] = r.sigma2_hat;
  j["sigma_scaling"] = {{"mode", r.sigma_scaling},
                        {"covariance_scale", r.covariance_scale},
                        {"note",
                         "stated: the covariance is scaled by max(1, sigma2_hat) (the stated sigma is a floor); "
                         "estimated: by sigma2_hat"}};
  j["chi2_limit_999"] = r.chi2_limit;
  j["misfit"] = r.misfit;
  j["pressure_uncertainty"] = {
      {"mode", spec.pressure_nuisance ? "nuisance" : "off"},
      {"parameters", spec.pressure_nuisances},
      {"note", spec.pressure_nuisance
                   ? "pressure.offset (per point), pressure.scale and pressure.shift are free with priors of the "
                     "points' stated systematics: the intervals include the pressure's uncertainty"
                   : "OFF: the pressure is taken as exact; the intervals leave out its uncertainty"}};
  {
    json pm = json::array();
    for (const PressureMapping& m : r.pressure_mapping)
      pm.push_back({{"point", m.point},
                    {"cylinder", m.cylinder},
                    {"throw", m.throw_mass},
                    {"timebase", m.timebase_mass},
                    {"mapped", m.mapped},
                    {"twist_mean_deg", m.twist_mean * 180 / M_PI},
                    {"twist_min_deg", m.twist_min * 180 / M_PI},
                    {"twist_max_deg", m.twist_max * 180 / M_PI},
                    {"max_change_bar", m.max_change / 1e5},
                    {"rms_change_bar", m.rms_change / 1e5},
                    {"solves", m.passes},
                    {"last_solve_change_bar", m.last_pass_change / 1e5},
                    {"note", m.note}});
    j["pressure_angle"] = {
        {"mode", spec.pressure_angle == FitSpec::PressureAngle::kThrow ? "throw" : "timebase"},
        {"remaps", r.pressure_remaps},
        {"last_change_bar", r.pressure_mapping_change / 1e5},
        {"points", pm},
        {"note",
         "throw: each point's measured pressure is moved from its timebase body's angle (the Rotec disc's) to "
         "the measured throw's own angle along the periodic solution (forced by the mapped pressure itself: "
         "solves repeats the solve with each result as the forcing until it moves less than 1 Pa), at the start "
         "values and again at the "
         "estimate until it moves less than 0.005 bar; max_change_bar is the move against the pressure as "
         "measured"}};
  }
  j["note"] =
      "cost = 1/2 sum of squared whitened residuals (priors included); sd and intervals in the "
      "fit coordinate x (log p or p/scale), scaled by covariance_scale (sigma_scaling); ci95 = x +- 1.96 sd "
      "mapped to values";
  json est = json::array();
  for (const auto& e : r.estimates)
    est.push_back({{"name", e.name},
                   {"point", e.point},
                   {"unit", e.unit},
                   {"initial", e.initial},
                   {"value", e.value},
                   {"x", e.x},
                   {"sd_x", e.sd_x},
                   {"sd_value", e.sd_value},
                   {"ci95", {e.ci_low, e.ci_high}},
                   {"at_bound", e.at_bound},
                   {"prior", e.has_prior}});
  j["estimates"] = est;
  json corr = json::array();
  for (int i = 0; i < r.correlation.rows(); ++i) {
    json row = json::array();
    for (int k = 0; k < r.correlation.cols(); ++k) row.push_back(r.correlation(i, k));
    corr.push_back(row);
  }
  j["correlation"] = corr;
  j["covariance_ok"] = r.covariance_ok;
  std::vector<double> sv(r.singular_values.data(), r.singular_values.data() + r.singular_values.size());
  j["singular_values"] = sv;
  j["undetermined"] = r.undetermined;
  j["warnings"] = r.warnings;
  j["cost_history"] = r.cost_history;
  j["step_accepted"] = r.step_accepted;
  json bl = json::array();
  for (const auto& b : r.blocks) {
    json x = {{"point", b.point}, {"instrument", b.instrument}, {"body", b.body}, {"holdout", b.holdout},
              {"ok", b.ok},       {"samples", b.samples}};
    if (!b.ok) {
      x["error"] = b.error;
    } else {
      x["chi2"] = b.chi2;
      x["rms_whitened"] = b.rms_whitened;
      x["rms_rpm"] = b.rms_rpm;
      x["max_abs_rpm"] = b.max_abs_rpm;
      x["mean_speed_rpm"] = b.mean_speed_rpm;
      x["friction_scale"] = b.friction_scale;
      x["residual_orders"] = b.orders;
      x["residual_order_amplitude_rpm"] = b.order_residual_rpm;
      x["window_start_deg"] = b.window_start_deg;
      x["window_rms_rpm"] = b.window_rms_rpm;
      x["trace"] = {{"theta_deg", b.theta_deg},
                    {"measured_rpm", b.measured_rpm},
                    {"simulated_rpm", b.simulated_rpm},
                    {"sigma_rpm", b.sigma_rpm},
                    {"residual_rpm", b.residual_rpm}};
    }
    bl.push_back(x);
  }
  j["blocks"] = bl;
  return j;
}

std::string FitParametersCsv(const FitResult& r) {
  std::ostringstream o;
  o << "name,point,unit,initial,value,sd_value,ci95_low,ci95_high,x,sd_x,at_bound\n";
  for (const auto& e : r.estimates)
    o << e.name << "," << e.point << "," << e.unit << "," << Num(e.initial) << "," << Num(e.value) << ","
      << Num(e.sd_value) << "," << Num(e.ci_low) << "," << Num(e.ci_high) << "," << Num(e.x) << "," << Num(e.sd_x)
      << "," << e.at_bound << "\n";
  return o.str();
}

std::string FitPointsCsv(const FitResult& r) {
  std::ostringstream o;
  o << "point,instrument,holdout,ok,samples,chi2,rms_whitened,rms_rpm,max_abs_rpm,mean_speed_rpm,friction_scale";
  const BlockReport* any = nullptr;
  for (const auto& b : r.blocks)
    if (b.ok) {
      any = &b;
      break;
    }
  if (any)
    for (double n : any->orders) o << ",order_" << Num(n) << "_rpm";
  o << "\n";
  for (const auto& b : r.blocks) {
    o << b.point << "," << b.instrument << "," << (b.holdout ? 1 : 0) << "," << (b.ok ? 1 : 0) << "," << b.samples
      << "," << Num(b.chi2) << "," << Num(b.rms_whitened) << "," << Num(b.rms_rpm) << "," << Num(b.max_abs_rpm) << ","
      << Num(b.mean_speed_rpm) << "," << Num(b.friction_scale);
    if (any)
      for (size_t k = 0; k < any->orders.size(); ++k)
        o << "," << (k < b.order_residual_rpm.size() ? Num(b.order_residual_rpm[k]) : "");
    o << "\n";
  }
  return o.str();
}

std::string FitTracesCsv(const FitResult& r) {
  std::ostringstream o;
  o << "point,instrument,holdout,theta_deg,measured_rpm,simulated_rpm,sigma_rpm,residual_rpm\n";
  for (const auto& b : r.blocks)
    for (size_t k = 0; k < b.theta_deg.size(); ++k)
      o << b.point << "," << b.instrument << "," << (b.holdout ? 1 : 0) << "," << Num(b.theta_deg[k]) << ","
        << Num(b.measured_rpm[k]) << "," << Num(b.simulated_rpm[k]) << "," << Num(b.sigma_rpm[k]) << ","
        << Num(b.residual_rpm[k]) << "\n";
  return o.str();
}

std::string FitSummaryText(const FitSpec& spec, const FitResult& r) {
  std::ostringstream o;
  char b[512];
  o << "fit " << spec.name << " (" << spec.engine.model.name << "): " << r.termination << " after " << r.iterations
    << " iterations, " << Num(r.wall_seconds) << " s\n";
  std::snprintf(b, sizeof b, "cost %.6g -> %.6g, %d residuals, %d coordinates, sigma2_hat %.4g (chi2/dof)\n",
                r.initial_cost, r.final_cost, r.num_residuals, r.num_coordinates, r.sigma2_hat);
  o << b;
  std::snprintf(b, sizeof b, "covariance scaled by %.4g (sigma: %s)\n", r.covariance_scale, r.sigma_scaling.c_str());
  o << b;
  if (!spec.pressure_nuisance)
    o << "pressure uncertainty OFF: the pressure is taken as exact, the intervals leave out its uncertainty\n";
  else
    for (const auto& n : spec.pressure_nuisances) o << "pressure uncertainty: " << n << "\n";
  if (spec.pressure_angle == FitSpec::PressureAngle::kTimebase)
    o << "pressure angle: as measured (the timebase body's angle, not the throw's)\n";
  for (const PressureMapping& m : r.pressure_mapping) {
    if (m.mapped)
      std::snprintf(b, sizeof b,
                    "pressure angle: %s cylinder %d moved from %s's angle to %s's (twist %.3f deg mean, %.3f to %.3f; "
                    "pressure moved up to %.3f bar, %.4f rms)\n",
                    m.point.c_str(), m.cylinder, m.timebase_mass.c_str(), m.throw_mass.c_str(),
                    m.twist_mean * 180 / M_PI, m.twist_min * 180 / M_PI, m.twist_max * 180 / M_PI, m.max_change / 1e5,
                    m.rms_change / 1e5);
    else
      std::snprintf(b, sizeof b, "pressure angle: %s not mapped (%s)\n", m.point.c_str(), m.note.c_str());
    o << b;
  }
  if (!r.pressure_mapping.empty()) {
    std::snprintf(b, sizeof b, "pressure angle: %d remap(s) at the estimate; last move %.4f bar\n", r.pressure_remaps,
                  r.pressure_mapping_change / 1e5);
    o << b;
  }
  std::snprintf(b, sizeof b, "%-44s %14s %14s %12s  %-29s %s\n", "parameter", "initial", "estimate", "sd",
                "95 % interval", "");
  o << b;
  for (const auto& e : r.estimates) {
    char ci[64];
    std::snprintf(ci, sizeof ci, "[%.5g, %.5g]", e.ci_low, e.ci_high);
    std::snprintf(b, sizeof b, "%-44s %14.6g %14.6g %12.3g  %-29s %s%s\n", e.label().c_str(), e.initial, e.value,
                  e.sd_value, ci, e.unit.c_str(), e.at_bound.empty() ? "" : ("  AT " + e.at_bound + " BOUND").c_str());
    o << b;
  }
  if (r.singular_values.size()) {
    o << "singular values of the whitened Jacobian:";
    for (int i = 0; i < r.singular_values.size(); ++i) o << " " << Num(r.singular_values[i]);
    o << "\n";
  }
  for (const auto& u : r.undetermined) o << "undetermined: " << u << "\n";
  std::snprintf(b, sizeof b, "%-22s %-6s %5s %8s %10s %10s %10s  %s\n", "point", "instr", "role", "samples",
                "rms [rpm]", "chi2/n", "max [rpm]", "largest residual orders [rpm]");
  o << b;
  for (const auto& bl : r.blocks) {
    if (!bl.ok) {
      o << bl.point << " " << bl.instrument << ": simulation failed: " << bl.error << "\n";
      continue;
    }
    std::vector<size_t> idx(bl.orders.size());
    for (size_t k = 0; k < idx.size(); ++k) idx[k] = k;
    std::sort(idx.begin(), idx.end(),
              [&](size_t a, size_t c) { return bl.order_residual_rpm[a] > bl.order_residual_rpm[c]; });
    std::string ord;
    for (size_t k = 0; k < std::min<size_t>(3, idx.size()); ++k) {
      char t[48];
      std::snprintf(t, sizeof t, "%s%g: %.3f", k ? ", " : "", bl.orders[idx[k]], bl.order_residual_rpm[idx[k]]);
      ord += t;
    }
    std::snprintf(b, sizeof b, "%-22s %-6s %5s %8d %10.4f %10.3f %10.3f  %s\n", bl.point.c_str(), bl.instrument.c_str(),
                  bl.holdout ? "held" : "fit", bl.samples, bl.rms_rpm, bl.chi2 / std::max(1, bl.samples),
                  bl.max_abs_rpm, ord.c_str());
    o << b;
  }
  for (const auto& w : r.warnings) o << "warning: " << w << "\n";
  return o.str();
}

void WriteFitOutputs(const std::string& dir, const FitSpec& spec, const FitResult& r,
                     const std::vector<std::pair<std::string, std::string>>& extra) {
  // All four files or none: staged in a hidden sibling folder, put in place by one rename.
  std::vector<std::pair<std::string, std::string>> files = {{"fit.json", FitResultJson(spec, r).dump(1) + "\n"},
                                                            {"fit_parameters.csv", FitParametersCsv(r)},
                                                            {"fit_points.csv", FitPointsCsv(r)},
                                                            {"fit_traces.csv", FitTracesCsv(r)}};
  files.insert(files.end(), extra.begin(), extra.end());
  WriteDirectoryAtomic(dir, "fit", files);
}

std::vector<CheckOutcome> EvaluateChecks(const CheckSpec& c, const FitResult& r) {
  std::vector<CheckOutcome> out;
  char b[256];
  if (c.require_convergence) {
    out.push_back({"converged", r.converged, r.termination + ": " + r.message});
  }
  if (c.max_global_chi2_per_dof > 0) {
    const double v = r.dof > 0 ? 2.0 * r.final_cost / r.dof : INFINITY;
    std::snprintf(b, sizeof b, "chi2/dof %.4g over %d dof (threshold %.4g; 99.9 %% quantile %.4g)", v, r.dof,
                  c.max_global_chi2_per_dof, r.dof > 0 ? r.chi2_limit / r.dof : 0.0);
    out.push_back({"chi2_per_dof", v <= c.max_global_chi2_per_dof, b});
  }
  for (const auto& bl : r.blocks) {
    const std::string id = bl.point + "/" + bl.instrument;
    if (!bl.ok) {
      out.push_back({"simulation[" + id + "]", false, bl.error});
      continue;
    }
    if (!bl.holdout && c.max_chi2_per_dof > 0) {
      const double v = bl.chi2 / std::max(1, bl.samples);
      std::snprintf(b, sizeof b, "chi2/n %.4g (threshold %.4g)", v, c.max_chi2_per_dof);
      out.push_back({"chi2_per_sample[" + id + "]", v <= c.max_chi2_per_dof, b});
    }
    if (!bl.holdout && c.max_order_sigmas > 0 && bl.samples > 0 && !bl.orders.empty()) {
      double s2 = 0.0;
      for (double sg : bl.sigma_rpm) s2 += sg * sg;
      const double unit = std::sqrt(s2 / bl.samples) * std::sqrt(2.0 / bl.samples);
      double worst = 0.0, at = 0.0;
      for (size_t k = 0; k < bl.orders.size(); ++k)
        if (bl.order_residual_rpm[k] / unit > worst) worst = bl.order_residual_rpm[k] / unit, at = bl.orders[k];
      std::snprintf(b, sizeof b, "largest residual order %g: %.3g noise units of %.3g rpm (threshold %.3g)", at, worst,
                    unit, c.max_order_sigmas);
      out.push_back({"order_residual[" + id + "]", worst <= c.max_order_sigmas, b});
    }
    const double lim = bl.holdout ? c.max_holdout_rms_rpm : c.max_rms_rpm;
    if (lim > 0) {
      std::snprintf(b, sizeof b, "rms %.4g rpm (threshold %.4g rpm)", bl.rms_rpm, lim);
      out.push_back({std::string(bl.holdout ? "holdout_rms[" : "rms[") + id + "]", bl.rms_rpm <= lim, b});
    }
  }
  // Every threshold that was set must have been tested at least once.
  {
    int chi2 = 0, rms = 0, held = 0;
    for (const auto& bl : r.blocks) {
      if (!bl.ok) continue;
      chi2 += !bl.holdout;
      rms += !bl.holdout;
      held += bl.holdout;
    }
    if (c.max_chi2_per_dof > 0 && chi2 == 0)
      out.push_back({"chi2_per_sample", false, "not evaluated: no fitted block"});
    if (c.max_rms_rpm > 0 && rms == 0) out.push_back({"rms", false, "not evaluated: no fitted block"});
    if (c.max_holdout_rms_rpm > 0 && held == 0)
      out.push_back({"holdout_rms", false, "not evaluated: no held-out block was simulated"});
  }
  for (const auto& cp : c.parameters) {
    const EstimateRow* e = nullptr;
    for (const auto& x : r.estimates)
      if (x.name == cp.name && x.point.empty()) e = &x;
    if (!e) {
      out.push_back({"parameter[" + cp.name + "]", false, "not estimated"});
      continue;
    }
    if (cp.max_rel_error > 0) {
      const FreeParameter& f = c.fit.params[e->param];
      const double den = cp.truth != 0.0 ? std::abs(cp.truth) : f.scale;
      const double v = std::abs(e->value - cp.truth) / den;
      std::snprintf(b, sizeof b, "estimate %.8g, truth %.8g: relative error %.3g (threshold %.3g)", e->value, cp.truth,
                    v, cp.max_rel_error);
      out.push_back({"recovery[" + cp.name + "]", v <= cp.max_rel_error, b});
    }
    if (cp.max_sigmas > 0) {
      const FreeParameter& f = c.fit.params[e->param];
      const double z = e->sd_x > 0 ? std::abs(e->x - f.ToX(cp.truth)) / e->sd_x : INFINITY;
      std::snprintf(b, sizeof b, "estimate %.8g, truth %.8g: %.3g sd away (threshold %.3g)", e->value, cp.truth, z,
                    cp.max_sigmas);
      out.push_back({"within_sigmas[" + cp.name + "]", z <= cp.max_sigmas, b});
    }
  }
  return out;
}

std::string JUnitXml(const CheckSpec& c, const FitResult& r, const std::vector<CheckOutcome>& o) {
  int fails = 0;
  for (const auto& x : o) fails += !x.passed;
  std::ostringstream s;
  s << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n";
  s << "<testsuites name=\"flywheel check\" tests=\"" << o.size() << "\" failures=\"" << fails << "\">\n";
  s << " <testsuite name=\"" << XmlEscape(c.name) << "\" tests=\"" << o.size() << "\" failures=\"" << fails
    << "\" time=\"" << Num(r.wall_seconds) << "\">\n";
  for (const auto& x : o) {
    s << "  <testcase classname=\"" << XmlEscape(c.name) << "\" name=\"" << XmlEscape(x.name) << "\"";
    if (x.passed) {
      s << "/>\n";
    } else {
      s << ">\n   <failure message=\"" << XmlEscape(x.detail) << "\"/>\n  </testcase>\n";
    }
  }
  s << " </testsuite>\n</testsuites>\n";
  return s.str();
}

}  // namespace flywheel
