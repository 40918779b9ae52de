// The flywheel command line: exit codes (0 ok, 1 gate, 2 bad input/usage,
// 3 numerical failure), JSON outputs, and that failed runs write nothing.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "tests/test_utilities.h"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

using flywheel_test::Q;
using flywheel_test::Src;
using Result = flywheel_test::CliResult;

// Runs `flywheel ARGS` from the source root; returns exit code, stdout and stderr.
Result Flywheel(const std::string& args) {
  return flywheel_test::RunFlywheel(args);
}

std::set<std::string> Listing(const fs::path& dir) {
  std::set<std::string> s;
  if (!fs::exists(dir)) return s;
  for (const auto& e : fs::directory_iterator(dir)) s.insert(e.path().filename().string());
  return s;
}

std::string Slurp(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

class Cli : public ::testing::Test {
 protected:
  void SetUp() override {
    static int counter = 0;
    dir_ = fs::temp_directory_path() / ("flywheel_cli_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string File(const std::string& n) const { return (dir_ / n).string(); }
  std::string Write(const std::string& n, const std::string& text) const {
    std::ofstream f(File(n));
    f << text;
    return File(n);
  }
  // A bad engine config (negative flywheel inertia) that keeps a valid default point.
  std::string BadEngine() const {
    json j = json::parse(Slurp(Src("configs/d12_simple.json")));
    j["masses"][8]["inertia"] = -2.8;
    j["default_operating_point"] = Src("configs/operating_points/d12_1500rpm_1700Nm.json");
    return Write("bad_engine.json", j.dump(1));
  }
  fs::path dir_;
};

const std::string kEngine = "configs/d12_simple.json";

// Output of one simulate --out run, shared by the orders tests.
class CliOrders : public Cli {
 protected:
  static void SetUpTestSuite() {
    dir() = fs::temp_directory_path() / ("flywheel_cli_orders_" + std::to_string(::getpid()));
    fs::remove_all(dir());
    fs::create_directories(dir());
    const Result r = Flywheel("simulate " + kEngine + " --step-deg 10 --out " + Q((dir() / "sim").string()));
    code() = r.code;
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(dir(), ec);
  }
  static fs::path& dir() {
    static fs::path d;
    return d;
  }
  static int& code() {
    static int c = -1;
    return c;
  }
  static std::string Csv() { return (dir() / "sim.csv").string(); }
};

// ---------------------------------------------------------------------------
// Help and usage

TEST_F(Cli, TopLevelHelpExits0) {
  for (const char* h : {"--help", "-h"}) {
    const Result r = Flywheel(h);
    EXPECT_EQ(r.code, 0) << h;
    EXPECT_NE(r.out.find("usage: flywheel <command>"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("exit codes"), std::string::npos);
  }
}

TEST_F(Cli, NoArgumentsExits2) {
  const Result r = Flywheel("");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("usage"), std::string::npos);
}

TEST_F(Cli, HelpOfEachSubcommandExits0) {
  for (const std::string cmd : {"simulate", "modal", "orders", "print-config"}) {
    const Result r = Flywheel(cmd + " --help");
    EXPECT_EQ(r.code, 0) << cmd << ": " << r.err;
    EXPECT_NE(r.out.find("usage: flywheel " + cmd), std::string::npos) << cmd << ": " << r.out;
  }
}

TEST_F(Cli, UnknownCommandExits2) {
  const Result r = Flywheel("simulat " + kEngine);
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("unknown command"), std::string::npos) << r.err;
}

TEST_F(Cli, UnknownOptionExits2) {
  for (const std::string cmd : {"simulate", "modal", "orders", "print-config"}) {
    const Result r = Flywheel(cmd + " " + kEngine + " --no-such-option");
    EXPECT_EQ(r.code, 2) << cmd;
    EXPECT_NE(r.err.find("unknown option --no-such-option"), std::string::npos) << cmd << ": " << r.err;
  }
}

TEST_F(Cli, UsageErrorsExit2) {
  const std::vector<std::string> cases = {
      "simulate",                                   // no config
      "simulate " + kEngine + " " + kEngine,        // two configs
      "simulate " + kEngine + " --step-deg",        // option without value
      "simulate " + kEngine + " --step-deg abc",    // not a number
      "simulate " + kEngine + " --step-deg 7",      // does not divide 720
      "simulate " + kEngine + " --step-deg 0",      //
      "simulate " + kEngine + " --json=1",          // flag with a value
      "modal",                                      //
      "modal " + kEngine + " --friction-scale -1",  //
      "orders",                                     //
      "print-config",                               //
      "print-config engine solver",                 //
  };
  for (const auto& c : cases) {
    const Result r = Flywheel(c);
    EXPECT_EQ(r.code, 2) << c << "\n" << r.err;
    EXPECT_FALSE(r.err.empty()) << c << ": no message on stderr";
  }
}

// ---------------------------------------------------------------------------
// simulate

TEST_F(Cli, SimulateJson) {
  const Result r = Flywheel("simulate " + kEngine + " --step-deg 10 --json");
  ASSERT_EQ(r.code, 0) << r.err;
  json j;
  ASSERT_NO_THROW(j = json::parse(r.out)) << r.out.substr(0, 400);
  EXPECT_NEAR(j["mean_speed_rpm"].get<double>(), 1500.0, 0.01);
  ASSERT_TRUE(j["trace"]["speed_rpm"].is_array());
  EXPECT_EQ(j["trace"]["speed_rpm"].size(), 72u);
  ASSERT_EQ(j["trace"]["theta_deg"].size(), 72u);
  EXPECT_NEAR(j["trace"]["theta_deg"][0].get<double>(), 0.0, 1e-9);
  EXPECT_NEAR(j["trace"]["theta_deg"][1].get<double>(), 10.0, 1e-9);
  EXPECT_NEAR(j["trace"]["theta_deg"][71].get<double>(), 710.0, 1e-9);
  EXPECT_EQ(j["trace"]["encoder_mass"], "flywheel");
  EXPECT_EQ(j["engine"], "d12_simple");
  EXPECT_NEAR(j["operating_point"]["speed_rpm"].get<double>(), 1500.0, 1e-9);
  EXPECT_EQ(j["operating_point"]["balance"], "friction");
  // The trace itself: its time mean over the cycle, 720° / Σ Δθ/ω (the trapezoid rule on
  // the 10° grid is spectrally exact for a periodic trace whose orders stay below 36), is
  // the operating point's 1500 rpm within 0.05 rpm; and its peak-to-peak is that of a
  // six-cylinder's 3rd order at full load on a ~3.5 kg m² line: amplitude T₃/(J·3ω̄) with
  // T₃ ≈ 1–3 kN m gives 6–17 rpm, so 5–60 rpm peak to peak.
  double inv = 0, lo = 1e9, hi = -1e9;
  for (const auto& v : j["trace"]["speed_rpm"]) {
    const double w = v.get<double>();
    ASSERT_GT(w, 0.0);
    inv += 10.0 / w;
    lo = std::min(lo, w);
    hi = std::max(hi, w);
  }
  EXPECT_NEAR(720.0 / inv, 1500.0, 0.05);
  EXPECT_GT(hi - lo, 5.0);
  EXPECT_LT(hi - lo, 60.0);
}

TEST_F(Cli, SimulateOutWritesJsonAndCsvOnly) {
  const std::string prefix = File("x");
  const Result r = Flywheel("simulate " + kEngine + " --step-deg 10 --out " + Q(prefix));
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"x.json", "x.csv"}));  // no stray temp files
  json j;
  ASSERT_NO_THROW(j = json::parse(Slurp(prefix + ".json")));
  EXPECT_NEAR(j["mean_speed_rpm"].get<double>(), 1500.0, 0.01);
  EXPECT_EQ(j["trace"]["speed_rpm"].size(), 72u);
  std::istringstream csv(Slurp(prefix + ".csv"));
  std::string header, line;
  std::getline(csv, header);
  EXPECT_EQ(header.rfind("theta_deg,time_s,speed_rpm,", 0), 0u) << header;
  EXPECT_NE(header.find("flywheel_speed_rpm"), std::string::npos);
  EXPECT_NE(header.find("shaft_6_fw_torque_Nm"), std::string::npos);
  int rows = 0;
  while (std::getline(csv, line))
    if (!line.empty()) ++rows;
  EXPECT_EQ(rows, 72);
}

TEST_F(Cli, SimulateExportModelWritesOneFile) {
  const Result r = Flywheel("simulate " + kEngine + " --step-deg 10 --export-model " + Q(File("m.json")));
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"m.json"}));
  json j;
  ASSERT_NO_THROW(j = json::parse(Slurp(File("m.json"))));
  EXPECT_EQ(j["masses"].size(), 9u);
}

TEST_F(Cli, SimulateBadEngineExits2AndWritesNothing) {
  const std::string bad = BadEngine();
  const Result r =
      Flywheel("simulate " + Q(bad) + " --step-deg 10 --out " + Q(File("x")) + " --export-model " + Q(File("m.json")));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("bad_engine.json"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("masses[8].inertia"), std::string::npos) << r.err;
  EXPECT_FALSE(fs::exists(File("x.json")));
  EXPECT_FALSE(fs::exists(File("x.csv")));
  EXPECT_FALSE(fs::exists(File("m.json")));
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"bad_engine.json"}));
}

TEST_F(Cli, SimulateUnknownKeyExits2AndWritesNothing) {
  json j = json::parse(Slurp(Src("configs/d12_simple.json")));
  j["cylinder"] = j["cylinders"];
  j["default_operating_point"] = Src("configs/operating_points/d12_1500rpm_1700Nm.json");
  const std::string bad = Write("typo.json", j.dump(1));
  const Result r = Flywheel("simulate " + Q(bad) + " --out " + Q(File("x")));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("cylinder"), std::string::npos) << r.err;
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"typo.json"}));
}

TEST_F(Cli, SimulateBadOperatingPointExits2AndWritesNothing) {
  json j = json::parse(Slurp(Src("configs/operating_points/d12_1500rpm_1700Nm.json")));
  j["speed_rpm"] = 0;
  j["pressure"]["file"] = Src("datasets/mendes2008/pressure_data.csv");
  const std::string bad = Write("bad_op.json", j.dump(1));
  const Result r = Flywheel("simulate " + kEngine + " --op " + Q(bad) + " --out " + Q(File("x")));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("speed_rpm"), std::string::npos) << r.err;
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"bad_op.json"}));
}

TEST_F(Cli, SimulateMissingPressureFileExits2AndWritesNothing) {
  json j = json::parse(Slurp(Src("configs/operating_points/d12_1500rpm_1700Nm.json")));
  j["pressure"]["file"] = "missing.csv";
  const std::string bad = Write("op.json", j.dump(1));
  const Result r = Flywheel("simulate " + kEngine + " --op " + Q(bad) + " --out " + Q(File("x")));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("pressure.file"), std::string::npos) << r.err;
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"op.json"}));
}

TEST_F(Cli, SimulateBadSolverExits2AndWritesNothing) {
  const std::string bad = Write("solver.json", R"({"output_step_deg": 7})");
  const Result r = Flywheel("simulate " + kEngine + " --solver " + Q(bad) + " --out " + Q(File("x")));
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.err.find("output_step_deg"), std::string::npos) << r.err;
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"solver.json"}));
}

TEST_F(Cli, SimulateMissingConfigExits2) {
  const Result r = Flywheel("simulate " + Q(File("nope.json")) + " --out " + Q(File("x")));
  EXPECT_EQ(r.code, 2);
  EXPECT_TRUE(Listing(dir_).empty());
}

TEST_F(Cli, SimulateNumericalFailureExits3AndWritesNothing) {
  const Result r = Flywheel("simulate " + kEngine + " --solver tests/data/solver_max_steps_5.json --out " +
                            Q(File("x")) + " --export-model " + Q(File("m.json")));
  EXPECT_EQ(r.code, 3) << r.err;
  EXPECT_NE(r.err.find("numerical failure"), std::string::npos) << r.err;
  EXPECT_TRUE(Listing(dir_).empty());
  // Also with --json: nothing on stdout that could pass for a result.
  const Result rj = Flywheel("simulate " + kEngine + " --solver tests/data/solver_max_steps_5.json --json");
  EXPECT_EQ(rj.code, 3);
  EXPECT_TRUE(rj.out.empty()) << rj.out.substr(0, 200);
}

TEST_F(Cli, SimulateOutIntoMissingDirectoryExits2) {
  const Result r = Flywheel("simulate " + kEngine + " --step-deg 10 --out " + Q(File("no/such/dir/x")));
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_TRUE(Listing(dir_).empty());
}

// Library bug: --out writes PREFIX.json, then PREFIX.csv; when the second write fails
// the first file stays behind, so a failed run leaves a partial result set.
TEST_F(Cli, SimulateOutSecondFileFailingLeavesNothing) {
  fs::create_directories(File("x.csv"));  // PREFIX.csv cannot be replaced by a file
  const Result r = Flywheel("simulate " + kEngine + " --step-deg 10 --out " + Q(File("x")));
  EXPECT_EQ(r.code, 2) << r.err;
  EXPECT_FALSE(fs::exists(File("x.json"))) << "x.json was written although the run failed";
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"x.csv"}));  // no temp files either
}

// ---------------------------------------------------------------------------
// modal

TEST_F(Cli, ModalJsonRigidModeFirst) {
  const Result r = Flywheel("modal " + kEngine + " --json");
  ASSERT_EQ(r.code, 0) << r.err;
  json j;
  ASSERT_NO_THROW(j = json::parse(r.out));
  EXPECT_EQ(j["engine"], "d12_simple");
  ASSERT_EQ(j["masses"].size(), 9u);
  const auto& modes = j["undamped_modes"];
  ASSERT_EQ(modes.size(), 9u);
  EXPECT_NEAR(modes[0]["frequency_hz"].get<double>(), 0.0, 1e-6);
  // The rigid mode: all masses move together.
  const auto& shape = modes[0]["shape"];
  ASSERT_EQ(shape.size(), 9u);
  for (const auto& s : shape) EXPECT_NEAR(s.get<double>(), shape[0].get<double>(), 1e-6);
  for (size_t k = 1; k < modes.size(); ++k) {
    EXPECT_GT(modes[k]["frequency_hz"].get<double>(), 1.0) << k;
    EXPECT_GE(modes[k]["frequency_hz"].get<double>(), modes[k - 1]["frequency_hz"].get<double>()) << k;
  }
  EXPECT_FALSE(j["damped_modes"].empty());
  EXPECT_EQ(j["mean_inertia_kgm2"].size(), 9u);
}

TEST_F(Cli, ModalOutWritesOneFile) {
  const Result r = Flywheel("modal " + kEngine + " --out " + Q(File("modes.json")));
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(Listing(dir_), (std::set<std::string>{"modes.json"}));
  EXPECT_NO_THROW(json::parse(Slurp(File("modes.json"))));
}

TEST_F(Cli, ModalBadEngineExits2AndWritesNothing) {
  const std::string bad = BadEngine();
  const Result r = Flywheel("modal " + Q(bad) + " --out " + Q(File("modes.json")));
  EXPECT_EQ(r.code, 2);
  EXPECT_FALSE(fs::exists(File("modes.json")));
}

// ---------------------------------------------------------------------------
// orders

TEST_F(CliOrders, OrdersOfSimulatedSpeed) {
  ASSERT_EQ(code(), 0) << "simulate --out failed";
  const Result r = Flywheel("orders " + Q(Csv()) + " --json");
  ASSERT_EQ(r.code, 0) << r.err;
  json j;
  ASSERT_NO_THROW(j = json::parse(r.out));
  EXPECT_EQ(j["unit"], "speed_rpm");
  const auto& o = j["orders"];
  ASSERT_EQ(o.size(), 24u);  // 0.5, 1, ..., 12
  for (size_t k = 0; k < o.size(); ++k) {
    EXPECT_DOUBLE_EQ(o[k]["order"].get<double>(), 0.5 * (k + 1)) << k;
    EXPECT_GE(o[k]["amplitude"].get<double>(), 0.0);
  }
  EXPECT_DOUBLE_EQ(o.back()["order"].get<double>(), 12.0);
  // The mean is the mean of the speed column.
  std::istringstream csv(Slurp(Csv()));
  std::string line;
  std::getline(csv, line);
  int col = -1, idx = 0;
  {
    std::stringstream hs(line);
    std::string h;
    while (std::getline(hs, h, ',')) {
      if (h == "speed_rpm") col = idx;
      ++idx;
    }
  }
  ASSERT_GE(col, 0);
  double sum = 0.0;
  int n = 0;
  while (std::getline(csv, line)) {
    if (line.empty()) continue;
    std::stringstream ls(line);
    std::string f;
    for (int i = 0; i <= col; ++i) std::getline(ls, f, ',');
    sum += std::stod(f);
    ++n;
  }
  ASSERT_EQ(n, 72);
  EXPECT_NEAR(j["mean"].get<double>(), sum / n, 1e-9 * std::abs(sum / n));
  EXPECT_NEAR(j["mean"].get<double>(), 1500.0, 1.0);
}

TEST_F(CliOrders, OrdersOtherColumnAndMaxOrder) {
  ASSERT_EQ(code(), 0);
  const Result r = Flywheel("orders " + Q(Csv()) + " --column shaft_6_fw_torque_Nm --max-order 6 --json");
  ASSERT_EQ(r.code, 0) << r.err;
  const json j = json::parse(r.out);
  EXPECT_EQ(j["unit"], "shaft_6_fw_torque_Nm");
  EXPECT_EQ(j["orders"].size(), 12u);
}

TEST_F(CliOrders, OrdersNotWholeCyclesExits2) {
  ASSERT_EQ(code(), 0);
  std::string text = Slurp(Csv());
  text.pop_back();                   // trailing newline
  text.erase(text.rfind('\n') + 1);  // drop the last row: 71 samples, 710 deg
  const std::string cut = Write("cut.csv", text);
  const Result r = Flywheel("orders " + Q(cut) + " --json");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.err.find("whole 720 deg cycles"), std::string::npos) << r.err;
}

TEST_F(CliOrders, OrdersBadInputsExit2) {
  ASSERT_EQ(code(), 0);
  EXPECT_EQ(Flywheel("orders " + Q(Csv()) + " --column nope").code, 2);
  EXPECT_EQ(Flywheel("orders " + Q(Csv()) + " --angle nope").code, 2);
  EXPECT_EQ(Flywheel("orders " + Q(Csv()) + " --max-order 18").code, 2);  // Nyquist at 72 samples
  EXPECT_EQ(Flywheel("orders " + Q(File("missing.csv"))).code, 2);
  EXPECT_EQ(Flywheel("orders " + Q(Write("empty.csv", ""))).code, 2);
  // A row with an extra field.
  std::string text = Slurp(Csv());
  const auto second = text.find('\n', text.find('\n') + 1);
  text.insert(second, ",1");
  EXPECT_EQ(Flywheel("orders " + Q(Write("extra.csv", text))).code, 2);
}

// Library bug: orders reads fields with strtod and never checks that anything was
// read, so a non-numeric value is taken as 0 and the analysis "succeeds".
TEST_F(CliOrders, OrdersNonNumericValueExits2) {
  ASSERT_EQ(code(), 0);
  std::istringstream in(Slurp(Csv()));
  std::string header, row, out;
  std::getline(in, header);
  out = header + "\n";
  int k = 0;
  while (std::getline(in, row)) {
    if (k++ == 5) {
      // Replace the third field (speed_rpm) with text.
      const auto a = row.find(',');
      const auto b = row.find(',', a + 1);
      const auto c = row.find(',', b + 1);
      row = row.substr(0, b + 1) + "n/a" + row.substr(c);
    }
    out += row + "\n";
  }
  const Result r = Flywheel("orders " + Q(Write("text.csv", out)) + " --json");
  EXPECT_EQ(r.code, 2) << "orders accepted \"n/a\" as a number; stdout: " << r.out.substr(0, 120);
}

// ---------------------------------------------------------------------------
// print-config

TEST_F(Cli, PrintConfigRegistryJson) {
  const Result r = Flywheel("print-config " + kEngine + " --json");
  ASSERT_EQ(r.code, 0) << r.err;
  json j;
  ASSERT_NO_THROW(j = json::parse(r.out));
  ASSERT_TRUE(j.is_array());
  EXPECT_EQ(j.size(), 60u);  // 9 masses x 2 + 8 elements x 2 + 5 geometry + 3 pressure + 6 x 3
  bool found = false;
  std::set<std::string> names;
  for (const auto& e : j) {
    names.insert(e["name"].get<std::string>());
    for (const char* k : {"name", "unit", "default", "lower", "upper", "scale", "parametrisation", "null",
                          "differentiable_at_null", "doc"})
      EXPECT_TRUE(e.contains(k)) << e.dump();
    if (e["name"] == "mass.flywheel.inertia") {
      found = true;
      EXPECT_EQ(e["unit"], "kg m^2");
      EXPECT_DOUBLE_EQ(e["default"].get<double>(), 2.8);
      EXPECT_EQ(e["parametrisation"], "log");
      EXPECT_TRUE(e["null"].is_null());
    }
  }
  EXPECT_TRUE(found) << "mass.flywheel.inertia not listed";
  for (const char* n : {"mass.throw1.absolute_damping", "element.shaft_6_fw.stiffness", "element.damper.damping",
                        "geometry.conrod_length", "pressure.scale", "cylinder.6.pressure_shift"})
    EXPECT_TRUE(names.count(n)) << n;
}

TEST_F(Cli, PrintConfigTableAndTemplates) {
  const Result t = Flywheel("print-config " + kEngine);
  ASSERT_EQ(t.code, 0);
  EXPECT_NE(t.out.find("mass.flywheel.inertia"), std::string::npos);
  for (const char* w : {"engine", "operating-point", "solver"}) {
    const Result r = Flywheel(std::string("print-config ") + w);
    EXPECT_EQ(r.code, 0) << w;
    EXPECT_NO_THROW(json::parse(r.out)) << w;
  }
}

TEST_F(Cli, PrintConfigBadEngineExits2) {
  const Result r = Flywheel("print-config " + Q(BadEngine()) + " --json");
  EXPECT_EQ(r.code, 2);
  EXPECT_TRUE(r.out.empty());
  EXPECT_NE(r.err.find("masses[8].inertia"), std::string::npos) << r.err;
}

}  // namespace
