#include "estimator/fit_config.h"

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <set>

#include "estimator/pressure_mapping.h"
#include "io/dataset.h"
#include "io/json_reader.h"

namespace flywheel {

std::vector<SpeedSamples> SamplesFromPoint(const PointDataset& d) {
  std::vector<SpeedSamples> out;
  for (const SpeedSignal& s : d.speed) {
    SpeedSamples x;
    x.instrument = s.instrument;
    x.body = s.body;
    x.interval = s.interval;
    x.angle = s.angle;
    x.speed = s.speed;
    x.sigma = s.sigma;
    x.lag1 = s.lag1_correlation;
    out.push_back(x);
  }
  return out;
}

void AddPressureNuisances(FitSpec* S, double sys_offset, double sys_scale_rel, double sys_phase, bool all_stated) {
  const EngineModel& m = S->engine.model;
  struct N {
    const char* name;
    double sigma;  // SI (offset Pa, shift rad) or relative (scale)
    bool per_point;
  };
  for (const N& n : {N{"pressure.offset", sys_offset, true}, N{"pressure.scale", sys_scale_rel, false},
                     N{"pressure.shift", sys_phase, false}}) {
    const int index = m.registry.Find(n.name);
    if (index < 0) continue;
    bool listed = false;
    for (const FreeParameter& f : S->params) listed |= f.index == index;
    if (listed) {
      S->pressure_nuisances.push_back(std::string(n.name) + ": as the config lists it");
      continue;
    }
    if (!(n.sigma > 0.0) || (n.per_point && !all_stated)) {
      S->pressure_nuisances.push_back(std::string(n.name) + ": not added (a fitted point states no systematic for it)");
      continue;
    }
    FreeParameter f = FreeParameterFor(S->engine, index);
    f.per_point = n.per_point;
    f.has_prior = true;
    f.prior_value = S->engine.params[index];
    f.prior_sigma = f.param == Parametrisation::kLog ? n.sigma : n.sigma / f.scale;
    S->params.push_back(f);
    char b[160];
    if (f.param == Parametrisation::kLog)
      std::snprintf(b, sizeof b, "%s: nuisance, prior sigma %.3g (relative)", n.name, n.sigma);
    else
      std::snprintf(b, sizeof b, "%s: nuisance%s, prior sigma %.4g %s", n.name, n.per_point ? " per point" : "",
                    n.sigma, f.unit.c_str());
    S->pressure_nuisances.push_back(b);
  }
}

FitSpec ParseFitSpec(const nlohmann::json& j, const std::string& file, bool map_pressures) {
  FitSpec S;
  S.file = file;
  JsonNode root(j, file, "");
  root.ExpectObject({"format", "name", "description", "note", "engine", "solver", "data", "instruments", "friction",
                     "parameters", "options", "unmodelled_bodies", "sigma", "pressure_uncertainty", "pressure_angle"});
  const std::string fmt = root.String("format");
  if (fmt != "flywheel-fit/1") root.Fail("format", "\"flywheel-fit/1\"", "\"" + fmt + "\"");
  S.name = root.String("name");
  S.description = root.String("description", "");
  S.engine = LoadEngineConfig(ResolvePath(file, root.String("engine")));
  const EngineModel& m = S.engine.model;
  const int nc = static_cast<int>(m.cylinders.size());
  // Solver: defaults tuned for fitting, a file, or inline settings.
  // Fit defaults: a periodic solve ten times tighter than the simulator's default, so
  // that its convergence noise (residuals move by ~tol between neighbouring x) stays
  // far below the measurement σ and below the optimiser's stopping tolerances.
  S.solver.pss_tol_speed = 1e-5;
  S.solver.pss_tol_angle = 1e-8;
  if (root.Has("solver")) {
    const auto& sj = root.json().at("solver");
    if (sj.is_string())
      S.solver = LoadSolverOptions(ResolvePath(file, sj.get<std::string>()));
    else if (sj.is_object())
      S.solver = ParseSolverOptions(sj, file + " (solver)");
    else
      root.Fail("solver", "a solver file name or an object of solver settings", Describe(sj));
  }
  // Friction.
  const std::string fr = root.String("friction", "energy_balance");
  if (fr == "energy_balance")
    S.balance = Balance::kFriction;
  else if (fr == "fitted")
    S.balance = Balance::kNone;
  else
    root.Fail("friction", "\"energy_balance\" or \"fitted\"", "\"" + fr + "\"");
  // Instruments.
  std::set<std::string> instruments = {"s6"};
  if (root.Has("instruments")) {
    instruments.clear();
    JsonNode in = root.Child("instruments");
    for (size_t i = 0; i < in.ArraySize(); ++i) {
      const auto& v = in.At(i).json();
      if (!v.is_string()) in.Fail("[" + std::to_string(i) + "]", "an instrument name (s6, rotec)", Describe(v));
      instruments.insert(v.get<std::string>());
    }
    if (instruments.empty()) root.Fail("instruments", "at least one instrument", "an empty list");
  }
  // Instrument bodies the engine does not model: an input error, or taken as rigidly on the
  // engine's encoder mass (the diagnosis then offers the compliant mount as a candidate).
  const std::string ub = root.String("unmodelled_bodies", "error");
  if (ub != "error" && ub != "rigid") root.Fail("unmodelled_bodies", "\"error\" or \"rigid\"", "\"" + ub + "\"");
  // Data.
  JsonNode data = root.Child("data");
  data.ExpectObject({"campaign", "points", "holdout", "files", "holdout_files", "note"});
  struct Src {
    std::string file, name;
    bool holdout;
    bool named = true;
  };
  std::vector<Src> srcs;
  if (data.Has("campaign")) {
    const std::string cf = ResolvePath(file, data.String("campaign"));
    S.campaign = cf;
    std::vector<Src> all;
    for (const CampaignEntry& e : ReadCampaignIndex(cf))
      if (!e.motored) all.push_back({e.file, e.name, false});
    auto names = [&](const char* key) {
      std::vector<std::string> v;
      if (!data.Has(key)) return v;
      JsonNode a = data.Child(key);
      for (size_t i = 0; i < a.ArraySize(); ++i) {
        const auto& e = a.At(i).json();
        if (!e.is_string()) a.Fail("[" + std::to_string(i) + "]", "a point name of the campaign", Describe(e));
        const std::string nm = e.get<std::string>();
        bool found = false;
        for (const auto& s : all) found |= s.name == nm;
        if (!found) a.Fail("[" + std::to_string(i) + "]", "a fired point of campaign " + cf, "\"" + nm + "\"");
        v.push_back(nm);
      }
      return v;
    };
    const std::vector<std::string> fit = names("points"), hold = names("holdout");
    for (const auto& s : all) {
      const bool h = std::find(hold.begin(), hold.end(), s.name) != hold.end();
      const bool f = data.Has("points") ? std::find(fit.begin(), fit.end(), s.name) != fit.end() : !h;
      if (f && h) data.Fail("holdout", "points not also listed under points", "\"" + s.name + "\" in both");
      if (f || h) srcs.push_back({s.file, s.name, h, data.Has("points") || h});
    }
  }
  for (const char* key : {"files", "holdout_files"}) {
    if (!data.Has(key)) continue;
    JsonNode a = data.Child(key);
    for (size_t i = 0; i < a.ArraySize(); ++i) {
      const auto& e = a.At(i).json();
      if (!e.is_string()) a.Fail("[" + std::to_string(i) + "]", "a point dataset file name", Describe(e));
      srcs.push_back({ResolvePath(file, e.get<std::string>()), "", std::string(key) == "holdout_files"});
    }
  }
  if (srcs.empty()) data.Fail("", "at least one operating point (campaign points or files)", "none");
  bool any_fitted = false;
  for (const Src& s : srcs) any_fitted |= !s.holdout;
  if (!any_fitted) data.Fail("holdout", "at least one point that is fitted, not held out", "every point held out");
  std::vector<bool> named;
  std::map<std::string, std::string> other_engine;  // engine a point was recorded on -> its points
  // The largest stated pressure systematics of the fitted points (0 where one is not stated).
  double sys_offset = 0.0, sys_scale = 0.0, sys_phase = 0.0;
  bool sys_all = true;
  for (const Src& s : srcs) {
    named.push_back(s.named);
    const PointDataset d = ReadPoint(s.file);
    if (!d.engine.empty() && d.engine != m.name)
      other_engine[d.engine] += (other_engine[d.engine].empty() ? "" : ", ") + d.name;
    for (const FitPoint& q : S.points)
      if (q.name == d.name)
        throw InputError(s.file, "name", "a point name not used by another point of the fit",
                         "\"" + d.name + "\" again");
    if (!s.holdout) {
      if (d.pressure.empty() || d.pressure[0].systematic <= 0.0) sys_all = false;
      if (!d.pressure.empty()) {
        sys_offset = std::max(sys_offset, d.pressure[0].systematic);
        sys_scale = std::max(sys_scale, d.pressure[0].systematic_scale_rel);
        sys_phase = std::max(sys_phase, d.pressure[0].systematic_phase);
      }
    }
    FitPoint fp;
    fp.name = d.name;
    fp.file = s.file;
    fp.holdout = s.holdout;
    fp.op = OperatingPointFromDataset(d, nc);
    fp.op.balance = S.balance;
    if (!d.pressure.empty()) {
      fp.pressure_cylinder = d.pressure[0].cylinder;
      for (const SpeedSignal& sg : d.speed)
        if (sg.instrument == "rotec") fp.pressure_timebase = sg.body;
    }
    for (SpeedSamples x : SamplesFromPoint(d)) {
      if (!instruments.count(x.instrument)) continue;
      if (m.mass_index(x.body) < 0 && ub == "rigid") {
        S.unmodelled_bodies[x.instrument] = x.body;
        x.body = m.masses[m.encoder_mass].name;
      }
      if (m.mass_index(x.body) < 0)
        throw InputError(s.file, "speed (instrument " + x.instrument + ").body",
                         "a mass of engine '" + m.name + "' (the instrument's marks must be on a modelled body)",
                         "\"" + x.body + "\"");
      for (double sg : x.sigma)
        if (!(sg > 0.0))
          throw InputError(s.file, "speed (instrument " + x.instrument + ").sigma_rpm", "positive values",
                           "a value <= 0");
      if (!(std::abs(x.lag1) < 1.0))
        throw InputError(s.file, "speed (instrument " + x.instrument + ").lag1_correlation", "a value in (-1, 1)",
                         std::to_string(x.lag1));
      fp.signals.push_back(x);
    }
    if (fp.signals.empty()) throw InputError(s.file, "speed", "a signal of the fit's instruments", "none of them");
    S.points.push_back(fp);
  }
  for (const auto& [eng, pts] : other_engine)
    S.load_warnings.push_back("points recorded on engine '" + eng + "' are fitted with engine '" + m.name +
                              "': " + pts);
  // Parameters.
  JsonNode ps = root.Child("parameters");
  if (ps.ArraySize() == 0) root.Fail("parameters", "at least one free parameter", "an empty list");
  std::set<std::string> seen;
  for (size_t i = 0; i < ps.ArraySize(); ++i) {
    JsonNode p = ps.At(i);
    p.ExpectObject({"name", "initial", "initial_factor", "lower", "upper", "per_point", "prior", "note"});
    const std::string name = p.String("name");
    const int index = m.registry.Find(name);
    if (index < 0)
      p.Fail("name", "a parameter of engine '" + m.name + "' (flywheel print-config ENGINE lists them)",
             "\"" + name + "\"");
    if (!seen.insert(name).second) p.Fail("name", "each parameter once", "\"" + name + "\" again");
    const ParameterInfo& info = m.registry.info(index);
    FreeParameter f = FreeParameterFor(S.engine, index);
    f.lower = p.Number("lower", info.lower);
    f.upper = p.Number("upper", info.upper);
    if (!(f.upper > f.lower))
      p.Fail("upper", "a value above lower (" + std::to_string(f.lower) + ")", std::to_string(f.upper));
    if (f.param == Parametrisation::kLog && !(f.upper > 0))
      p.Fail("upper", "a positive bound (log-parametrised)", std::to_string(f.upper));
    if (p.Has("initial")) f.initial = p.Number("initial");
    if (p.Has("initial_factor")) {
      if (p.Has("initial")) p.Fail("initial_factor", "either initial or initial_factor", "both");
      f.initial *= p.Positive("initial_factor");
    }
    if (!(f.initial >= f.lower && f.initial <= f.upper))
      p.Fail("initial", "a start within [" + std::to_string(f.lower) + ", " + std::to_string(f.upper) + "]",
             std::to_string(f.initial));
    if (f.param == Parametrisation::kLog && !(f.initial > 0))
      p.Fail("initial", "a positive start (log-parametrised)", std::to_string(f.initial));
    f.per_point = p.Bool("per_point", false);
    if (p.Has("prior")) {
      JsonNode pr = p.Child("prior");
      pr.ExpectObject({"value", "sigma", "sigma_rel", "note"});
      f.has_prior = true;
      f.prior_value = pr.Number("value", S.engine.params[f.index]);
      if (f.param == Parametrisation::kLog) {
        if (!pr.Has("sigma_rel"))
          pr.Fail("sigma_rel", "the prior's relative spread (log-parametrised parameter)", "missing");
        f.prior_sigma = pr.Positive("sigma_rel");
        if (!(f.prior_value > 0)) pr.Fail("value", "a positive value", std::to_string(f.prior_value));
      } else {
        if (!pr.Has("sigma")) pr.Fail("sigma", "the prior's spread in " + info.unit + " (linear parameter)", "missing");
        f.prior_sigma = pr.Positive("sigma") / f.scale;
      }
    }
    S.params.push_back(f);
  }
  // Pressure nuisances.
  {
    const std::string pu = root.String("pressure_uncertainty", "nuisance");
    if (pu != "nuisance" && pu != "off") root.Fail("pressure_uncertainty", "\"nuisance\" or \"off\"", "\"" + pu + "\"");
    S.pressure_nuisance = pu == "nuisance";
    const std::string pa = root.String("pressure_angle", "throw");
    if (pa != "throw" && pa != "timebase")
      root.Fail("pressure_angle", "\"throw\" (the pressure mapped to the measured throw's own angle) or \"timebase\"",
                "\"" + pa + "\"");
    S.pressure_angle = pa == "throw" ? FitSpec::PressureAngle::kThrow : FitSpec::PressureAngle::kTimebase;
    const std::string sg = root.String("sigma", "stated");
    if (sg == "stated")
      S.sigma = FitSpec::Sigma::kStated;
    else if (sg == "estimated")
      S.sigma = FitSpec::Sigma::kEstimated;
    else
      root.Fail("sigma", "\"stated\" or \"estimated\"", "\"" + sg + "\"");
  }
  if (S.pressure_nuisance) AddPressureNuisances(&S, sys_offset, sys_scale, sys_phase, sys_all);
  if (S.balance == Balance::kFriction)
    for (const FreeParameter& f : S.params)
      for (const Mass& ms : m.masses)
        if (f.index == ms.absolute_damping)
          throw InputError(file, "parameters (" + f.name + ")",
                           "no absolute damping under friction: energy_balance (the balance sets its scale); "
                           "use \"friction\": \"fitted\" to fit it",
                           "a free absolute damping");
  // A point the model cannot balance at the start (under energy_balance its indicated
  // torque must exceed the load, or friction would be <= 0): left out of a default
  // campaign selection with a warning naming it. A point named explicitly stays: the
  // fit then fails at its start (exit 3), naming the point.
  if (S.balance == Balance::kFriction && nc > 0) {
    std::vector<double> p0 = S.engine.params;
    for (const FreeParameter& f : S.params) p0[f.index] = f.initial;
    std::vector<FitPoint> kept;
    for (size_t k = 0; k < S.points.size(); ++k) {
      const FitPoint& fp = S.points[k];
      const OperatingInputs in{&fp.op.pressure, fp.op.load_torque, 1.0};
      const std::vector<double> tg = MeanRigidTorque(m, p0, in, fp.op.mean_speed);
      double gas = 0.0;
      for (int i = 0; i < m.num_masses(); ++i) gas += m.rho(i) * tg[i];
      const double load = m.rho(m.load_mass) * fp.op.load_torque;
      if (gas > load) {
        kept.push_back(fp);
        continue;
      }
      char b[320];
      std::snprintf(b, sizeof b,
                    "point %s: its indicated torque %.1f N m (engine '%s' at the start values) does not exceed "
                    "its load %.1f N m, so friction by energy balance would be <= 0",
                    fp.name.c_str(), gas, m.name.c_str(), load);
      if (named[k]) {
        kept.push_back(fp);
        continue;
      }
      S.load_warnings.push_back(std::string("left out of the default selection: ") + b);
    }
    S.points = kept;
    bool fitted = false;
    for (const FitPoint& fp : S.points) fitted |= !fp.holdout;
    if (!fitted)
      data.Fail("", "at least one fitted point the model can balance",
                "none: " + (S.load_warnings.empty() ? std::string("every point held out") : S.load_warnings.back()));
  }
  if (root.Has("options")) {
    JsonNode o = root.Child("options");
    o.ExpectObject({"max_iterations", "threads", "function_tolerance", "gradient_tolerance", "parameter_tolerance",
                    "whiten", "progress", "warm_start", "max_seconds", "pressure_remaps", "note"});
    S.max_iterations = o.Integer("max_iterations", S.max_iterations);
    if (S.max_iterations < 1) o.Fail("max_iterations", "at least 1", std::to_string(S.max_iterations));
    S.threads = o.Integer("threads", S.threads);
    if (S.threads < 1) o.Fail("threads", "at least 1", std::to_string(S.threads));
    for (auto [key, v] : {std::pair<const char*, double*>{"function_tolerance", &S.function_tolerance},
                          {"gradient_tolerance", &S.gradient_tolerance},
                          {"parameter_tolerance", &S.parameter_tolerance}}) {
      if (!o.Has(key)) continue;
      *v = o.Number(key);
      if (!(*v > 0 && *v < 1)) o.Fail(key, "a tolerance in (0, 1)", Describe(o.json()[key]));
    }
    if (S.max_iterations > 10000) o.Fail("max_iterations", "at most 10000", std::to_string(S.max_iterations));
    if (S.threads > 256) o.Fail("threads", "at most 256", std::to_string(S.threads));
    S.whiten = o.Bool("whiten", S.whiten);
    S.progress = o.Bool("progress", S.progress);
    S.warm_start = o.Bool("warm_start", S.warm_start);
    S.pressure_remaps = o.Integer("pressure_remaps", S.pressure_remaps);
    if (S.pressure_remaps < 0 || S.pressure_remaps > 20)
      o.Fail("pressure_remaps", "an integer in [0, 20]", std::to_string(S.pressure_remaps));
    if (o.Has("max_seconds")) {
      S.max_seconds = o.Number("max_seconds");
      if (!(S.max_seconds > 0 && S.max_seconds <= 1e6))
        o.Fail("max_seconds", "a time limit in (0, 1e6] seconds", Describe(o.json()["max_seconds"]));
    }
  }
  if (map_pressures && S.pressure_angle == FitSpec::PressureAngle::kThrow) MapFitPressures(&S);
  return S;
}

void MapFitPressures(FitSpec* S) {
  double change = 0.0;
  for (const std::string& w : RemapFitPressures(S, {}, &change)) S->load_warnings.push_back(w);
}

FitSpec LoadFitSpec(const std::string& path) {
  return ParseFitSpec(ReadJsonFile(path), path);
}

FitSpec LoadFitSpecWithData(const std::string& path, const std::string& campaign, const std::string& points,
                            const std::string& holdout) {
  nlohmann::json j = ReadJsonFile(path);
  if (campaign.empty() && points.empty() && holdout.empty()) return ParseFitSpec(j, path);
  auto names = [](const std::string& csv) {
    nlohmann::json a = nlohmann::json::array();
    std::string cur;
    for (char c : csv + ",") {
      if (c == ',') {
        if (!cur.empty()) a.push_back(cur);
        cur.clear();
      } else {
        cur += c;
      }
    }
    return a;
  };
  if (!j.is_object()) return ParseFitSpec(j, path);  // let the parser name the problem
  nlohmann::json& data = j["data"];
  if (!campaign.empty()) {
    if (!std::filesystem::exists(campaign))
      throw InputError(campaign, "--campaign", "a campaign index (campaign.json)", "no such file");
    data = {{"campaign", std::filesystem::absolute(campaign).string()}};
  } else if (!data.is_object() || !data.contains("campaign")) {
    throw InputError(path, "data.campaign", "a campaign for --points/--holdout to choose from (or --campaign)", "none");
  }
  if (!points.empty()) data["points"] = names(points);
  if (!holdout.empty())
    data["holdout"] = names(holdout);
  else if (!points.empty() && data.contains("holdout")) {
    // Keep only the held-out points not now fitted.
    nlohmann::json keep = nlohmann::json::array();
    const nlohmann::json p = names(points);
    for (const auto& h : data["holdout"])
      if (std::find(p.begin(), p.end(), h) == p.end()) keep.push_back(h);
    data["holdout"] = keep;
  }
  return ParseFitSpec(j, path);
}

CheckSpec LoadCheckSpec(const std::string& path) {
  return ParseCheckSpec(ReadJsonFile(path), path);
}

CheckSpec ParseCheckSpec(const nlohmann::json& j, const std::string& path, bool map_pressures) {
  CheckSpec C;
  C.file = path;
  JsonNode root(j, path, "");
  root.ExpectObject({"format", "name", "description", "note", "fit", "thresholds"});
  const std::string fmt = root.String("format");
  if (fmt != "flywheel-check/1") root.Fail("format", "\"flywheel-check/1\"", "\"" + fmt + "\"");
  C.name = root.String("name");
  {
    const std::string fit_file = ResolvePath(path, root.String("fit"));
    C.fit = ParseFitSpec(ReadJsonFile(fit_file), fit_file, map_pressures);
  }
  JsonNode t = root.Child("thresholds");
  t.ExpectObject({"max_chi2_per_dof", "max_global_chi2_per_dof", "max_order_sigmas", "max_rms_rpm",
                  "max_holdout_rms_rpm", "require_convergence", "parameters", "note"});
  C.max_chi2_per_dof = t.Has("max_chi2_per_dof") ? t.Positive("max_chi2_per_dof") : -1.0;
  C.max_global_chi2_per_dof = t.Has("max_global_chi2_per_dof") ? t.Positive("max_global_chi2_per_dof") : -1.0;
  C.max_order_sigmas = t.Has("max_order_sigmas") ? t.Positive("max_order_sigmas") : -1.0;
  C.max_rms_rpm = t.Has("max_rms_rpm") ? t.Positive("max_rms_rpm") : -1.0;
  C.max_holdout_rms_rpm = t.Has("max_holdout_rms_rpm") ? t.Positive("max_holdout_rms_rpm") : -1.0;
  C.require_convergence = t.Bool("require_convergence", true);
  // A gate passes only on what it tested: a threshold with nothing to test is an error.
  if (C.max_holdout_rms_rpm > 0) {
    bool held = false;
    for (const FitPoint& p : C.fit.points) held |= p.holdout;
    if (!held)
      t.Fail("max_holdout_rms_rpm", "held-out points in the fit (data.holdout or data.holdout_files) to test it on",
             "a fit with no held-out point");
  }
  if (t.Has("parameters")) {
    JsonNode ps = t.Child("parameters");
    for (size_t i = 0; i < ps.ArraySize(); ++i) {
      JsonNode p = ps.At(i);
      p.ExpectObject({"name", "truth", "max_rel_error", "max_sigmas", "note"});
      CheckParameter cp;
      cp.name = p.String("name");
      bool free = false;
      for (const auto& f : C.fit.params) free |= f.name == cp.name && !f.per_point;
      if (!free) p.Fail("name", "a shared free parameter of the fit", "\"" + cp.name + "\"");
      cp.truth = p.Number("truth");
      cp.max_rel_error = p.Has("max_rel_error") ? p.Positive("max_rel_error") : -1.0;
      cp.max_sigmas = p.Has("max_sigmas") ? p.Positive("max_sigmas") : -1.0;
      if (cp.max_rel_error < 0 && cp.max_sigmas < 0)
        p.Fail("max_rel_error", "max_rel_error and/or max_sigmas", "neither");
      C.parameters.push_back(cp);
    }
    if (C.parameters.empty())
      t.Fail("parameters", "at least one parameter check, or no \"parameters\" key", "an empty array");
  }
  if (C.max_chi2_per_dof < 0 && C.max_rms_rpm < 0 && C.max_holdout_rms_rpm < 0 && C.parameters.empty())
    t.Fail("", "at least one threshold (max_chi2_per_dof, max_rms_rpm, max_holdout_rms_rpm or parameters)",
           "none: a gate that tests nothing cannot pass");
  return C;
}

}  // namespace flywheel
