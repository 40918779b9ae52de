#include "io/output.h"

#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>

#include "io/errors.h"

namespace flywheel {

namespace {
constexpr double kRpm = 30.0 / M_PI;
constexpr double kDeg = 180.0 / M_PI;
}  // namespace

nlohmann::json SimulationJson(const EngineConfig& cfg, const OperatingPoint& op, const PeriodicResult& r,
                              const TraceSignals& s) {
  const EngineModel& m = cfg.model;
  nlohmann::json j;
  j["format"] = "flywheel-simulation/1";
  j["engine"] = m.name;
  j["engine_file"] = cfg.file;
  j["operating_point"] = {{"name", op.name},
                          {"speed_rpm", op.mean_speed * kRpm},
                          {"load_torque_Nm", r.load_torque},
                          {"balance", BalanceName(op.balance)},
                          {"friction_scale", r.friction_scale},
                          {"pressure_source", op.pressure.source}};
  j["mean_speed_rpm"] = r.mean_speed * kRpm;
  j["cycle_time_s"] = r.cycle_time;
  nlohmann::json absd = nlohmann::json::object();
  for (const Mass& ms : m.masses)
    if (cfg.params[ms.absolute_damping] > 0) absd[ms.name] = r.friction_scale * cfg.params[ms.absolute_damping];
  j["absolute_damping_Nms_per_rad"] = absd;
  j["energy_per_cycle_J"] = {
      {"gas_work", r.gas_work},
      {"load_work", r.load_work},
      {"absolute_dissipation", r.dissipated_absolute},
      {"relative_dissipation", r.dissipated_relative},
      {"extension_work", r.extension_work},
      {"imbalance", r.gas_work + r.extension_work - r.load_work - r.dissipated_absolute - r.dissipated_relative}};
  j["periodic_solver"] = {{"iterations", r.iterations},
                          {"cycle_equivalents", r.cycle_equivalents},
                          {"residual_history_rpm", nlohmann::json::array()}};
  for (double v : r.residual_history) j["periodic_solver"]["residual_history_rpm"].push_back(v * kRpm);
  j["cycle_method"] = {{"method", r.method},
                       {"steps_per_cycle", r.steps_per_cycle},
                       {"error_estimate_rpm", std::isfinite(r.error_estimate) ? nlohmann::json(r.error_estimate * kRpm)
                                                                              : nlohmann::json(nullptr)},
                       {"lambda_max_per_rad", r.lambda_max},
                       {"note", r.method_note}};
  j["solver_stats"] = {{"steps", r.stats.steps},
                       {"rhs_evals", r.stats.rhs_evals},
                       {"jac_evals", r.stats.jac_evals},
                       {"error_test_fails", r.stats.error_test_fails},
                       {"nonlinear_iterations", r.stats.nonlin_iters}};
  const int np = static_cast<int>(r.trace.theta.size());
  const int e = m.encoder_mass;
  nlohmann::json tr;
  tr["encoder_mass"] = m.masses[e].name;
  std::vector<double> th(np), sp(np), tm(np);
  double smin = 1e300, smax = -1e300;
  for (int k = 0; k < np; ++k) {
    th[k] = r.trace.theta[k] * kDeg;
    sp[k] = s.omega(k, e) * kRpm;
    tm[k] = s.time[k];
    smin = std::min(smin, sp[k]);
    smax = std::max(smax, sp[k]);
  }
  tr["theta_deg"] = th;
  tr["time_s"] = tm;
  tr["speed_rpm"] = sp;
  j["speed_peak_to_peak_rpm"] = smax - smin;
  nlohmann::json masses = nlohmann::json::object();
  for (int i = 0; i < m.num_masses(); ++i) {
    std::vector<double> a(np), w(np);
    for (int k = 0; k < np; ++k) {
      a[k] = s.theta(k, i);
      w[k] = s.omega(k, i) * kRpm;
    }
    masses[m.masses[i].name] = {{"angle_rad", a}, {"speed_rpm", w}};
  }
  tr["masses"] = masses;
  nlohmann::json els = nlohmann::json::object();
  for (size_t k2 = 0; k2 < m.elements.size(); ++k2) {
    std::vector<double> t(np);
    for (int k = 0; k < np; ++k) t[k] = s.element_torque(k, k2);
    els[m.elements[k2].name] = {{"torque_Nm", t}};
  }
  tr["elements"] = els;
  j["trace"] = tr;
  return j;
}

std::string SimulationCsv(const EngineConfig& cfg, const PeriodicResult& r, const TraceSignals& s) {
  const EngineModel& m = cfg.model;
  std::ostringstream o;
  o.precision(10);
  o << "theta_deg,time_s,speed_rpm";
  for (const Mass& ms : m.masses) o << "," << ms.name << "_angle_rad," << ms.name << "_speed_rpm";
  for (const Element& el : m.elements) o << "," << el.name << "_torque_Nm";
  o << "\n";
  for (size_t k = 0; k < r.trace.theta.size(); ++k) {
    o << r.trace.theta[k] * kDeg << "," << s.time[k] << "," << s.omega(k, m.encoder_mass) * kRpm;
    for (int i = 0; i < m.num_masses(); ++i) o << "," << s.theta(k, i) << "," << s.omega(k, i) * kRpm;
    for (size_t e = 0; e < m.elements.size(); ++e) o << "," << s.element_torque(k, e);
    o << "\n";
  }
  return o.str();
}

nlohmann::json ModalJson(const EngineConfig& cfg, const ModalResult& r) {
  const EngineModel& m = cfg.model;
  nlohmann::json j;
  j["format"] = "flywheel-modal/1";
  j["engine"] = m.name;
  j["engine_file"] = cfg.file;
  std::vector<std::string> names;
  for (const Mass& ms : m.masses) names.push_back(ms.name);
  j["masses"] = names;
  j["mean_inertia_kgm2"] = std::vector<double>(r.mean_inertia.data(), r.mean_inertia.data() + r.mean_inertia.size());
  nlohmann::json modes = nlohmann::json::array();
  for (const Mode& md : r.modes)
    modes.push_back({{"frequency_hz", md.frequency_hz},
                     {"shape", std::vector<double>(md.shape.data(), md.shape.data() + md.shape.size())}});
  j["undamped_modes"] = modes;
  nlohmann::json dm = nlohmann::json::array();
  for (const DampedMode& d : r.damped_modes)
    dm.push_back({{"frequency_hz", d.frequency_hz}, {"natural_hz", d.natural_hz}, {"damping_ratio", d.damping_ratio}});
  j["damped_modes"] = dm;
  return j;
}

nlohmann::json OrdersJson(const OrderSpectrum& s, const std::string& unit) {
  nlohmann::json j;
  j["unit"] = unit;
  j["mean"] = s.mean;
  nlohmann::json a = nlohmann::json::array();
  for (const auto& o : s.orders)
    a.push_back({{"order", o.order}, {"amplitude", o.amplitude}, {"phase_deg", o.phase * kDeg}});
  j["orders"] = a;
  return j;
}

nlohmann::json ExportModel(const EngineConfig& cfg, const OperatingPoint& op, const PeriodicResult& r,
                           const SolverOptions& opt) {
  const EngineModel& m = cfg.model;
  const auto& p = cfg.params;
  // The peer implements the simple model's equations (with gear frames); refuse rather
  // than export a model whose extensions it would silently drop.
  // Every catalogued family but the structure itself (gear stages are the simple model's)
  // and the cylinder deviations (the peer reads g_c, o_c, δ_c).
  std::string ext;
  for (const FamilyInfo& f : Catalogue())
    if (f.name != "structural_coupling" && f.name != "cylinder_deviation" && f.present(m))
      ext = "the " + f.name + " extension";
  if (!ext.empty())
    throw InputError(cfg.file, "extensions", "a model the SciPy peer can reproduce (simple model, gear stages)",
                     ext + ", which --export-model does not export");
  nlohmann::json j;
  j["note"] = "Resolved model for the SciPy peer: SI units, angles in rad; state layout as model/engine.h";
  nlohmann::json masses = nlohmann::json::array();
  for (int i = 0; i < m.num_masses(); ++i)
    masses.push_back({{"name", m.masses[i].name},
                      {"J", p[m.masses[i].inertia]},
                      {"c_abs", r.friction_scale * p[m.masses[i].absolute_damping]},
                      {"rho", m.rho(i)},
                      {"q_index", m.q_index(i)},
                      {"omega_index", m.omega_index(i)}});
  j["masses"] = masses;
  nlohmann::json els = nlohmann::json::array();
  for (const Element& e : m.elements)
    els.push_back({{"from", e.from},
                   {"to", e.to},
                   {"ratio", e.ratio},
                   {"frame_to", e.frame_to},
                   {"k", p[e.stiffness]},
                   {"c", p[e.damping]}});
  j["elements"] = els;
  j["encoder_mass"] = m.encoder_mass;
  j["load_mass"] = m.load_mass;
  j["load_torque"] = r.load_torque;
  j["time_index"] = m.time_index();
  if (!m.cylinders.empty()) {
    j["geometry"] = {{"r", 0.5 * p[m.geometry.stroke]},
                     {"l", p[m.geometry.conrod_length]},
                     {"area", M_PI / 4.0 * p[m.geometry.bore] * p[m.geometry.bore]},
                     {"m_a", p[m.geometry.reciprocating_mass]},
                     {"m_b", p[m.geometry.rotating_mass]}};
    nlohmann::json cyl = nlohmann::json::array();
    for (size_t c = 0; c < m.cylinders.size(); ++c) {
      const Cylinder& cy = m.cylinders[c];
      cyl.push_back({{"mass", cy.mass},
                     {"phase", cy.phase},
                     {"trace", op.pressure.trace_of_cylinder[c]},
                     {"scale", p[m.pressure.scale] * (1.0 + p[cy.pressure_gain])},
                     {"offset", p[m.pressure.offset] + p[cy.pressure_offset]},
                     {"shift", p[m.pressure.shift] + p[cy.pressure_shift]}});
    }
    j["cylinders"] = cyl;
    nlohmann::json traces = nlohmann::json::array();
    for (const auto& t : op.pressure.traces)
      traces.push_back({{"x", t.x()}, {"y", t.y()}, {"d", t.slopes()}, {"period", t.period()}});
    j["traces"] = traces;
    j["crankcase_pressure"] = op.pressure.crankcase_pressure;
  }
  j["y0"] = std::vector<double>(r.y0.data(), r.y0.data() + r.y0.size());
  j["rtol"] = opt.rtol;
  j["atol_angle"] = opt.atol_angle;
  j["atol_speed"] = opt.atol_speed;
  j["atol_time"] = opt.atol_time;
  j["max_step"] = opt.max_step;
  j["output_step"] = opt.output_step;
  j["reference_theta"] = r.trace.theta;
  std::vector<double> sp(r.trace.theta.size());
  for (size_t k = 0; k < sp.size(); ++k) sp[k] = r.trace.y(k, m.omega_index(m.encoder_mass));
  j["reference_encoder_speed"] = sp;
  return j;
}

}  // namespace flywheel
