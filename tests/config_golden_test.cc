// Golden configs (tests/golden/): one of each kind, every parsed value asserted;
// the shipped configs load; the print-config templates parse back through the loaders.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "io/config.h"
#include "io/errors.h"
#include "io/json_reader.h"
#include "tests/test_utilities.h"

namespace {

namespace fs = std::filesystem;
using flywheel::EngineConfig;
using flywheel::OperatingPoint;
using flywheel::SolverOptions;

constexpr double kDeg = M_PI / 180.0;

using flywheel_test::Src;
std::string Norm(const std::string& p) {
  return fs::path(p).lexically_normal().string();
}

double Param(const EngineConfig& c, const std::string& name) {
  const int i = c.model.registry.Find(name);
  EXPECT_GE(i, 0) << "no registry entry " << name;
  return i >= 0 ? c.params[i] : std::nan("");
}

int MassIndex(const EngineConfig& c, const std::string& name) {
  for (int i = 0; i < c.model.num_masses(); ++i)
    if (c.model.masses[i].name == name) return i;
  ADD_FAILURE() << "no mass " << name;
  return -1;
}

// Runs a command line, returns stdout; *code gets the exit status.
std::string Capture(const std::string& cmd, int* code) {
  std::string out;
  FILE* p = popen((cmd + " 2>/dev/null").c_str(), "r");
  if (!p) {
    *code = -1;
    return out;
  }
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof buf, p)) > 0) out.append(buf, n);
  const int st = pclose(p);
  *code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return out;
}

class TempDir {
 public:
  TempDir() {
    static int counter = 0;
    path_ = fs::temp_directory_path() /
            ("flywheel_cfg_golden_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  std::string File(const std::string& name) const { return (path_ / name).string(); }
  void Write(const std::string& name, const std::string& text) const {
    std::ofstream f(File(name));
    f << text;
  }

 private:
  fs::path path_;
};

// ---------------------------------------------------------------------------
// Engine

TEST(ConfigGolden, EngineMassesAndStructure) {
  const std::string file = Src("tests/golden/engine.json");
  const EngineConfig c = flywheel::LoadEngineConfig(file);
  const auto& m = c.model;
  EXPECT_EQ(c.file, file);
  EXPECT_EQ(m.name, "golden_six");
  EXPECT_NE(m.description.find("Golden engine"), std::string::npos);

  const std::vector<std::string> names = {"damper_ring", "damper_hub", "throw1", "throw2",   "throw3",
                                          "throw4",      "throw5",     "throw6", "flywheel", "pump"};
  const std::vector<double> inertia = {0.2, 0.05, 0.1, 0.07, 0.1, 0.1, 0.07, 0.105, 2.5, 0.01};
  const std::vector<double> absd = {0, 0, 0.4, 0.4, 0.4, 0.4, 0.4, 0.4, 0, 0.05};
  ASSERT_EQ(m.num_masses(), 10);
  for (int i = 0; i < 10; ++i) {
    EXPECT_EQ(m.masses[i].name, names[i]);
    EXPECT_DOUBLE_EQ(c.params[m.masses[i].inertia], inertia[i]) << names[i];
    EXPECT_DOUBLE_EQ(c.params[m.masses[i].absolute_damping], absd[i]) << names[i];
  }
  EXPECT_EQ(m.num_states(), 20);

  ASSERT_EQ(m.elements.size(), 9u);
  EXPECT_EQ(m.elements[0].name, "damper");
  EXPECT_EQ(m.elements[4].name, "throw3-throw4");  // default name from-to
  EXPECT_EQ(m.elements[4].from, MassIndex(c, "throw3"));
  EXPECT_EQ(m.elements[4].to, MassIndex(c, "throw4"));
  EXPECT_EQ(m.elements[8].name, "pump_gear");
  EXPECT_DOUBLE_EQ(m.elements[8].ratio, 2.0);
  for (int e = 0; e < 8; ++e) EXPECT_DOUBLE_EQ(m.elements[e].ratio, 1.0) << e;
  EXPECT_DOUBLE_EQ(c.params[m.elements[0].stiffness], 0.0);
  EXPECT_DOUBLE_EQ(c.params[m.elements[0].damping], 40.0);
  EXPECT_DOUBLE_EQ(c.params[m.elements[6].stiffness], 2.2e6);
  EXPECT_DOUBLE_EQ(c.params[m.elements[6].damping], 0.0);  // damping omitted -> 0
  EXPECT_DOUBLE_EQ(c.params[m.elements[7].stiffness], 3.2e6);

  EXPECT_EQ(m.load_mass, MassIndex(c, "flywheel"));
  EXPECT_EQ(m.encoder_mass, MassIndex(c, "flywheel"));
  EXPECT_EQ(c.default_operating_point, Norm(Src("tests/golden/operating_point.json")));
}

TEST(ConfigGolden, EngineKinematicRatios) {
  const EngineConfig c = flywheel::LoadEngineConfig(Src("tests/golden/engine.json"));
  const auto& m = c.model;
  // Speed ratios to the encoder (flywheel): 1 along the shaft, 1/2 behind the pump gear.
  for (int i = 0; i < m.num_masses(); ++i) {
    const double want = m.masses[i].name == "pump" ? 0.5 : 1.0;
    EXPECT_DOUBLE_EQ(m.rho(i), want) << m.masses[i].name;
  }
  // State layout: the encoder has no q entry, the others are numbered in order.
  const int fw = MassIndex(c, "flywheel");
  EXPECT_EQ(m.q_index(fw), -1);
  int k = 0;
  for (int i = 0; i < m.num_masses(); ++i)
    if (i != fw) EXPECT_EQ(m.q_index(i), k++) << i;
  // Crank-slider ratio r/l.
  const double r = 0.5 * c.params[m.geometry.stroke], l = c.params[m.geometry.conrod_length];
  EXPECT_DOUBLE_EQ(r, 0.08);
  EXPECT_DOUBLE_EQ(l, 0.26);
  EXPECT_NEAR(r / l, 0.08 / 0.26, 1e-15);
}

TEST(ConfigGolden, EngineCylindersAndFiringPhases) {
  const EngineConfig c = flywheel::LoadEngineConfig(Src("tests/golden/engine.json"));
  const auto& m = c.model;
  ASSERT_EQ(m.cylinders.size(), 6u);
  // Firing order 1-5-3-6-2-4 at 120 deg: cylinder k's phase is its slot x 120 deg.
  const std::map<int, double> phase_deg = {{1, 0}, {5, 120}, {3, 240}, {6, 360}, {2, 480}, {4, 600}};
  for (const auto& [cyl, ph] : phase_deg) {
    const auto& cy = m.cylinders[cyl - 1];
    EXPECT_NEAR(cy.phase, ph * kDeg, 1e-12) << "cylinder " << cyl;
    EXPECT_EQ(cy.mass, MassIndex(c, "throw" + std::to_string(cyl))) << "cylinder " << cyl;
  }
  EXPECT_EQ(m.cylinders[0].name, "c1");
  EXPECT_EQ(m.cylinders[4].name, "c5");
  EXPECT_EQ(m.cylinders[5].name, "cyl6");  // default name
}

TEST(ConfigGolden, EngineRegistryNamesAndValues) {
  const EngineConfig c = flywheel::LoadEngineConfig(Src("tests/golden/engine.json"));
  const auto& reg = c.model.registry;
  // 10 masses x 2 + 9 elements x 2 + 5 geometry + 3 pressure + 6 cylinders x 3.
  EXPECT_EQ(reg.size(), 64);
  ASSERT_EQ(static_cast<int>(c.params.size()), reg.size());
  EXPECT_EQ(c.params, reg.Defaults());

  EXPECT_DOUBLE_EQ(Param(c, "mass.flywheel.inertia"), 2.5);
  EXPECT_DOUBLE_EQ(Param(c, "mass.pump.inertia"), 0.01);
  EXPECT_DOUBLE_EQ(Param(c, "mass.throw6.inertia"), 0.105);
  EXPECT_DOUBLE_EQ(Param(c, "mass.throw1.absolute_damping"), 0.4);
  EXPECT_DOUBLE_EQ(Param(c, "mass.damper_ring.absolute_damping"), 0.0);
  EXPECT_DOUBLE_EQ(Param(c, "element.shaft_hub_1.stiffness"), 2.5e6);
  EXPECT_DOUBLE_EQ(Param(c, "element.shaft_hub_1.damping"), 70.0);
  EXPECT_DOUBLE_EQ(Param(c, "element.throw3-throw4.stiffness"), 2.9e6);
  EXPECT_DOUBLE_EQ(Param(c, "element.pump_gear.stiffness"), 1.0e5);
  EXPECT_DOUBLE_EQ(Param(c, "element.damper.stiffness"), 0.0);
  EXPECT_DOUBLE_EQ(Param(c, "geometry.bore"), 0.13);
  EXPECT_DOUBLE_EQ(Param(c, "geometry.stroke"), 0.16);
  EXPECT_DOUBLE_EQ(Param(c, "geometry.conrod_length"), 0.26);
  EXPECT_DOUBLE_EQ(Param(c, "geometry.reciprocating_mass"), 4.0);
  EXPECT_DOUBLE_EQ(Param(c, "geometry.rotating_mass"), 2.5);
  EXPECT_DOUBLE_EQ(Param(c, "pressure.scale"), 1.0);
  EXPECT_DOUBLE_EQ(Param(c, "pressure.offset"), 0.0);
  EXPECT_DOUBLE_EQ(Param(c, "pressure.shift"), 0.0);
  for (int k = 1; k <= 6; ++k) {
    const std::string b = "cylinder." + std::to_string(k);
    EXPECT_DOUBLE_EQ(Param(c, b + ".pressure_gain"), 0.0);
    EXPECT_DOUBLE_EQ(Param(c, b + ".pressure_offset"), 0.0);
    EXPECT_DOUBLE_EQ(Param(c, b + ".pressure_shift"), 0.0);
  }

  // Units and parametrisation.
  const auto& J = reg.info(reg.Index("mass.flywheel.inertia"));
  EXPECT_EQ(J.unit, "kg m^2");
  EXPECT_EQ(J.param, flywheel::Parametrisation::kLog);
  EXPECT_FALSE(J.has_null);
  EXPECT_LE(J.lower, 2.5);
  EXPECT_GE(J.upper, 2.5);
  EXPECT_EQ(reg.info(reg.Index("element.shaft_1_2.stiffness")).unit, "N m/rad");
  EXPECT_EQ(reg.info(reg.Index("element.shaft_1_2.damping")).unit, "N m s/rad");
  EXPECT_EQ(reg.info(reg.Index("mass.throw1.absolute_damping")).unit, "N m s/rad");
  EXPECT_EQ(reg.info(reg.Index("geometry.bore")).unit, "m");
  EXPECT_EQ(reg.info(reg.Index("geometry.reciprocating_mass")).unit, "kg");
  EXPECT_EQ(reg.info(reg.Index("pressure.offset")).unit, "Pa");
  EXPECT_EQ(reg.info(reg.Index("cylinder.3.pressure_shift")).unit, "rad");
  // A stiffness of zero is a linear parameter with null 0 (log cannot hold it).
  const auto& k0 = reg.info(reg.Index("element.damper.stiffness"));
  EXPECT_EQ(k0.param, flywheel::Parametrisation::kLinear);
  EXPECT_TRUE(k0.has_null);
  EXPECT_EQ(reg.info(reg.Index("element.shaft_1_2.stiffness")).param, flywheel::Parametrisation::kLog);
  // Indices stored on the model point at the right entries.
  const auto& m = c.model;
  EXPECT_EQ(reg.info(m.masses[MassIndex(c, "pump")].inertia).name, "mass.pump.inertia");
  EXPECT_EQ(reg.info(m.geometry.conrod_length).name, "geometry.conrod_length");
  EXPECT_EQ(reg.info(m.cylinders[4].pressure_gain).name, "cylinder.5.pressure_gain");
}

// ---------------------------------------------------------------------------
// Operating point

TEST(ConfigGolden, OperatingPointValues) {
  const std::string file = Src("tests/golden/operating_point.json");
  const OperatingPoint op = flywheel::LoadOperatingPoint(file, 6);
  EXPECT_EQ(op.name, "golden_1200rpm_1500Nm");
  EXPECT_NEAR(op.mean_speed, 1200.0 * M_PI / 30.0, 1e-12);
  EXPECT_DOUBLE_EQ(op.load_torque, 1500.0);
  EXPECT_EQ(op.balance, flywheel::Balance::kLoad);
  EXPECT_DOUBLE_EQ(op.friction_scale, 0.8);
  EXPECT_DOUBLE_EQ(op.pressure.crankcase_pressure, 1.2e5);
  ASSERT_EQ(op.pressure.traces.size(), 1u);
  EXPECT_EQ(op.pressure.trace_of_cylinder, std::vector<int>(6, 0));
  EXPECT_NE(op.pressure.source.find("golden_pressure.csv"), std::string::npos) << op.pressure.source;
}

TEST(ConfigGolden, OperatingPointTraceClosedShiftedAndRescaled) {
  const OperatingPoint op = flywheel::LoadOperatingPoint(Src("tests/golden/operating_point.json"), 6);
  const auto& t = op.pressure.traces.at(0);
  // File samples [bar] at 0, 45, ..., 720 deg; closure "mean" sets 0 deg to (1.0 + 1.2)/2
  // and drops the 720 deg duplicate; peak_bar 150 rescales the 60 bar peak by 2.5;
  // firing_tdc_deg 360 moves file angle 360 to the cylinder's 0.
  const std::map<int, double> file_bar = {{0, 1.1},    {45, 0.9},   {90, 0.9},   {135, 1.2},  {180, 2.0},  {225, 5.0},
                                          {270, 12.0}, {315, 30.0}, {360, 60.0}, {405, 40.0}, {450, 15.0}, {495, 6.0},
                                          {540, 3.0},  {585, 1.5},  {630, 1.1},  {675, 1.0}};
  ASSERT_EQ(t.x().size(), 16u);
  ASSERT_EQ(t.y().size(), 16u);
  EXPECT_DOUBLE_EQ(t.period(), 4.0 * M_PI);
  for (int k = 0; k < 16; ++k) {
    const int phi = 45 * k;
    EXPECT_NEAR(t.x()[k], phi * kDeg, 1e-12) << k;
    const double want = 2.5 * file_bar.at((phi + 360) % 720) * 1e5;
    EXPECT_NEAR(t.y()[k], want, 1e-6 * want) << "cylinder angle " << phi;
  }
  EXPECT_NEAR(t.Max(), 150e5, 1e-6);         // the stated peak
  EXPECT_NEAR(t(0.0), 150e5, 1e-6);          // at the cylinder's firing TDC
  EXPECT_NEAR(t(4.0 * M_PI), t(0.0), 1e-6);  // periodic
  EXPECT_NEAR(t(2.0 * M_PI), 2.75e5, 1e-6);  // file 0 deg: the closed value 1.1 bar x 2.5
  // Continuous across the seam (720 deg -> 0).
  EXPECT_NEAR(t(4.0 * M_PI - 1e-9), t(1e-9), 1.0);
}

// ---------------------------------------------------------------------------
// Solver

TEST(ConfigGolden, SolverValues) {
  const SolverOptions o = flywheel::LoadSolverOptions(Src("tests/golden/solver.json"));
  EXPECT_DOUBLE_EQ(o.rtol, 1e-7);
  EXPECT_DOUBLE_EQ(o.atol_angle, 1e-9);
  EXPECT_DOUBLE_EQ(o.atol_speed, 1e-6);
  EXPECT_DOUBLE_EQ(o.atol_time, 1e-10);
  EXPECT_EQ(o.max_steps, 100000);
  EXPECT_EQ(o.max_error_test_failures, 10);
  EXPECT_NEAR(o.output_step, 2.5 * kDeg, 1e-15);
  EXPECT_NEAR(o.pss_tol_speed, 0.002 * M_PI / 30.0, 1e-15);
  EXPECT_DOUBLE_EQ(o.pss_tol_angle, 1e-6);
  EXPECT_EQ(o.pss_max_iterations, 30);
  EXPECT_DOUBLE_EQ(o.sens_rtol, 1e-5);
  EXPECT_DOUBLE_EQ(o.sens_atol_factor, 10.0);
  EXPECT_FALSE(o.sens_augmented);
}

TEST(ConfigGolden, EmptySolverConfigGivesDefaults) {
  const SolverOptions o = flywheel::ParseSolverOptions(nlohmann::json::object(), "empty.json");
  const SolverOptions d;
  EXPECT_EQ(o.rtol, d.rtol);
  EXPECT_EQ(o.max_steps, d.max_steps);
  EXPECT_EQ(o.output_step, d.output_step);
  EXPECT_EQ(o.pss_tol_speed, d.pss_tol_speed);
  EXPECT_EQ(o.pss_max_iterations, d.pss_max_iterations);
}

// ---------------------------------------------------------------------------
// Shipped configs

TEST(ConfigGolden, ShippedD12SimpleLoads) {
  const EngineConfig c = flywheel::LoadEngineConfig(Src("configs/d12_simple.json"));
  const auto& m = c.model;
  EXPECT_EQ(m.name, "d12_simple");
  EXPECT_EQ(m.num_masses(), 9);
  EXPECT_EQ(m.elements.size(), 8u);
  ASSERT_EQ(m.cylinders.size(), 6u);
  EXPECT_DOUBLE_EQ(Param(c, "mass.flywheel.inertia"), 2.8);
  EXPECT_DOUBLE_EQ(Param(c, "geometry.bore"), 0.127);
  const std::map<int, double> phase_deg = {{1, 0}, {5, 120}, {3, 240}, {6, 360}, {2, 480}, {4, 600}};
  for (const auto& [cyl, ph] : phase_deg) EXPECT_NEAR(m.cylinders[cyl - 1].phase, ph * kDeg, 1e-12) << cyl;
  for (int i = 0; i < m.num_masses(); ++i) EXPECT_DOUBLE_EQ(m.rho(i), 1.0);
  EXPECT_EQ(m.masses[m.encoder_mass].name, "flywheel");
  EXPECT_EQ(m.masses[m.load_mass].name, "flywheel");
  EXPECT_EQ(c.default_operating_point, Norm(Src("configs/operating_points/d12_1500rpm_1700Nm.json")));
}

TEST(ConfigGolden, ShippedD12OperatingPointLoads) {
  const OperatingPoint op = flywheel::LoadOperatingPoint(Src("configs/operating_points/d12_1500rpm_1700Nm.json"), 6);
  EXPECT_EQ(op.name, "d12_1500rpm_1700Nm");
  EXPECT_NEAR(op.mean_speed * 30.0 / M_PI, 1500.0, 1e-9);
  EXPECT_DOUBLE_EQ(op.load_torque, 1700.0);
  EXPECT_EQ(op.balance, flywheel::Balance::kFriction);
  EXPECT_DOUBLE_EQ(op.pressure.crankcase_pressure, 1e5);
  ASSERT_EQ(op.pressure.traces.size(), 1u);
  const auto& t = op.pressure.traces[0];
  EXPECT_NEAR(t.Max(), 170e5, 1e-3);
  EXPECT_EQ(t.x().size(), 71u);  // 72 samples, the 720 deg duplicate dropped
  // Closed by the mean of 0.26692 MPa (0 deg) and 0.25145 MPa (720 deg), rescaled:
  // the value at the cylinder's 360 deg (file 0 deg) is that mean times peak/max.
  double file_max = 0.0;
  {
    std::ifstream f(Src("datasets/mendes2008/pressure_data.csv"));
    std::string line;
    while (std::getline(f, line)) {
      const auto semi = line.find(';');
      if (semi != std::string::npos) file_max = std::max(file_max, std::stod(line.substr(semi + 1)));
    }
  }
  ASSERT_GT(file_max, 1.0);
  const double closed = 0.5 * (0.26692456479690563 + 0.2514506769825928) * 1e6 * (17.0 / file_max);
  EXPECT_NEAR(t(2.0 * M_PI), closed, 1e-6 * closed);
}

TEST(ConfigGolden, ShippedD12DefaultOperatingPointLoadsThroughEngine) {
  const EngineConfig c = flywheel::LoadEngineConfig(Src("configs/d12_simple.json"));
  ASSERT_FALSE(c.default_operating_point.empty());
  EXPECT_NO_THROW(flywheel::LoadOperatingPoint(c.default_operating_point, static_cast<int>(c.model.cylinders.size())));
}

// ---------------------------------------------------------------------------
// print-config templates parse back

std::string PrintConfig(const std::string& what) {
  int code = -1;
  const std::string out = Capture(std::string("'") + FLYWHEEL_CLI + "' print-config " + what, &code);
  EXPECT_EQ(code, 0) << "print-config " << what;
  return out;
}

TEST(ConfigGolden, EngineTemplateParses) {
  TempDir tmp;
  const std::string text = PrintConfig("engine");
  tmp.Write("engine.json", text);
  const EngineConfig c = flywheel::LoadEngineConfig(tmp.File("engine.json"));
  EXPECT_EQ(c.model.name, "my_engine");
  EXPECT_EQ(c.model.num_masses(), 3);
  EXPECT_EQ(c.model.elements.size(), 2u);
  ASSERT_EQ(c.model.cylinders.size(), 1u);
  EXPECT_DOUBLE_EQ(c.model.cylinders[0].phase, 0.0);
  EXPECT_EQ(c.model.masses[c.model.encoder_mass].name, "flywheel");
  EXPECT_EQ(c.default_operating_point, Norm(tmp.File("operating_points/my_point.json")));
  // The printed template is the library's own.
  EXPECT_EQ(nlohmann::json::parse(text), flywheel::EngineTemplate());
}

TEST(ConfigGolden, OperatingPointTemplateParses) {
  TempDir tmp;
  const std::string text = PrintConfig("operating-point");
  nlohmann::json j = nlohmann::json::parse(text);
  EXPECT_EQ(j, flywheel::OperatingPointTemplate());
  ASSERT_TRUE(j["pressure"]["file"].is_string());
  const std::string rel = j["pressure"]["file"];
  EXPECT_FALSE(fs::path(rel).is_absolute());
  EXPECT_NE(rel.find("datasets/mendes2008/pressure_data.csv"), std::string::npos) << rel;
  j["pressure"]["file"] = Src("datasets/mendes2008/pressure_data.csv");
  tmp.Write("op.json", j.dump(2));
  for (int nc : {1, 6}) {
    const OperatingPoint op = flywheel::LoadOperatingPoint(tmp.File("op.json"), nc);
    EXPECT_NEAR(op.mean_speed * 30.0 / M_PI, 1500.0, 1e-9);
    EXPECT_DOUBLE_EQ(op.load_torque, 1700.0);
    EXPECT_EQ(op.balance, flywheel::Balance::kFriction);
    ASSERT_EQ(op.pressure.traces.size(), 1u);
    EXPECT_NEAR(op.pressure.traces[0].Max(), 170e5, 1e-3);
    EXPECT_EQ(op.pressure.trace_of_cylinder.size(), static_cast<size_t>(nc));
  }
}

TEST(ConfigGolden, SolverTemplateParses) {
  TempDir tmp;
  const std::string text = PrintConfig("solver");
  EXPECT_EQ(nlohmann::json::parse(text), flywheel::SolverTemplate());
  tmp.Write("solver.json", text);
  const SolverOptions o = flywheel::LoadSolverOptions(tmp.File("solver.json"));
  EXPECT_DOUBLE_EQ(o.rtol, 1e-8);
  EXPECT_EQ(o.max_steps, 500000);
  EXPECT_NEAR(o.output_step, kDeg, 1e-15);
  EXPECT_EQ(o.pss_max_iterations, 25);
}

// `simulate --help` says the built-in solver settings are what `print-config solver`
// shows: the template's values must be the defaults.
TEST(ConfigGolden, SolverTemplateEqualsBuiltInDefaults) {
  const SolverOptions t = flywheel::ParseSolverOptions(flywheel::SolverTemplate(), "template");
  const SolverOptions d;
  EXPECT_DOUBLE_EQ(t.rtol, d.rtol);
  EXPECT_DOUBLE_EQ(t.atol_angle, d.atol_angle);
  EXPECT_DOUBLE_EQ(t.atol_speed, d.atol_speed);
  EXPECT_DOUBLE_EQ(t.atol_time, d.atol_time);
  EXPECT_EQ(t.max_steps, d.max_steps);
  EXPECT_EQ(t.max_error_test_failures, d.max_error_test_failures);
  EXPECT_DOUBLE_EQ(t.output_step, d.output_step);
  EXPECT_DOUBLE_EQ(t.pss_tol_speed, d.pss_tol_speed) << "template pss_tol_rpm 0.001 = " << 0.001 * M_PI / 30.0
                                                     << " rad/s, built-in default " << d.pss_tol_speed << " rad/s";
  EXPECT_DOUBLE_EQ(t.pss_tol_angle, d.pss_tol_angle);
  EXPECT_EQ(t.pss_max_iterations, d.pss_max_iterations);
  EXPECT_DOUBLE_EQ(t.sens_rtol, d.sens_rtol);
  EXPECT_DOUBLE_EQ(t.sens_atol_factor, d.sens_atol_factor);
  EXPECT_EQ(t.sens_augmented, d.sens_augmented);
}

}  // namespace
