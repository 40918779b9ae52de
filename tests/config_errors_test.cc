// Strict config loading: every bad input is a flywheel::InputError that names the
// file, the key path and what was expected. Bad variants are made by mutating the
// golden configs (tests/golden/) in memory or by writing temp files.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <string>

#include "io/config.h"
#include "io/errors.h"
#include "io/json_reader.h"
#include "tests/test_utilities.h"

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

using flywheel_test::Src;

json Golden(const std::string& name) {
  return flywheel::ReadJsonFile(Src("tests/golden/" + name));
}

// Runs f; requires an InputError with exactly this file and key path and an
// expected() containing `expected_part`. Returns the error's found() ("" if none).
std::string CheckInputError(const std::function<void()>& f, const std::string& file, const std::string& path,
                            const std::string& expected_part) {
  try {
    f();
  } catch (const flywheel::InputError& e) {
    EXPECT_EQ(e.file(), file) << e.what();
    EXPECT_EQ(e.path(), path) << e.what();
    EXPECT_NE(e.expected().find(expected_part), std::string::npos)
        << "expected() = \"" << e.expected() << "\" lacks \"" << expected_part << "\"; " << e.what();
    // The message a user sees names all three.
    const std::string what = e.what();
    EXPECT_NE(what.find(file), std::string::npos) << what;
    if (!path.empty()) EXPECT_NE(what.find(path), std::string::npos) << what;
    return e.found();
  } catch (const std::exception& e) {
    ADD_FAILURE() << "expected flywheel::InputError at " << file << ": " << path
                  << ", got another exception: " << e.what();
    return "";
  }
  ADD_FAILURE() << "expected flywheel::InputError at " << file << ": " << path << " (" << expected_part
                << "), but it loaded";
  return "";
}

#define EXPECT_INPUT_ERROR(stmt, file, path, expected_part)    \
  do {                                                         \
    SCOPED_TRACE(#stmt);                                       \
    CheckInputError([&] { stmt; }, file, path, expected_part); \
  } while (0)

// ---------------------------------------------------------------------------
// Engine config

const std::string kEng = "bad_engine.json";

void ParseEngine(const json& j) {
  flywheel::ParseEngineConfig(j, kEng);
}

TEST(ConfigErrorsEngine, GoldenParses) {
  EXPECT_NO_THROW(ParseEngine(Golden("engine.json")));
}

TEST(ConfigErrorsEngine, UnknownTopLevelKey) {
  json j = Golden("engine.json");
  j["firing_intervall_deg"] = 120;
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "firing_intervall_deg", "a known key");
}

TEST(ConfigErrorsEngine, UnknownNestedKey) {
  json j = Golden("engine.json");
  j["masses"][3]["inertai"] = 0.1;
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "masses[3].inertai", "a known key");
  json g = Golden("engine.json");
  g["geometry"]["conrod"] = 0.26;
  EXPECT_INPUT_ERROR(ParseEngine(g), kEng, "geometry.conrod", "conrod_length");
  json e = Golden("engine.json");
  e["elements"][2]["stifness"] = 1e6;
  EXPECT_INPUT_ERROR(ParseEngine(e), kEng, "elements[2].stifness", "a known key");
}

TEST(ConfigErrorsEngine, MissingRequiredKey) {
  json a = Golden("engine.json");
  a.erase("name");
  EXPECT_INPUT_ERROR(ParseEngine(a), kEng, "name", "required");
  json b = Golden("engine.json");
  b["masses"][4].erase("inertia");
  EXPECT_INPUT_ERROR(ParseEngine(b), kEng, "masses[4].inertia", "required");
  json c = Golden("engine.json");
  c["geometry"].erase("bore");
  EXPECT_INPUT_ERROR(ParseEngine(c), kEng, "geometry.bore", "required");
  json d = Golden("engine.json");
  d.erase("geometry");
  EXPECT_INPUT_ERROR(ParseEngine(d), kEng, "geometry", "required");
  json e = Golden("engine.json");
  e["elements"][1].erase("stiffness");
  EXPECT_INPUT_ERROR(ParseEngine(e), kEng, "elements[1].stiffness", "required");
  json f = Golden("engine.json");
  f.erase("masses");
  EXPECT_INPUT_ERROR(ParseEngine(f), kEng, "masses", "required");
  json g = Golden("engine.json");
  g.erase("encoder_mass");
  EXPECT_INPUT_ERROR(ParseEngine(g), kEng, "encoder_mass", "required");
  json h = Golden("engine.json");
  h.erase("firing_order");
  EXPECT_INPUT_ERROR(ParseEngine(h), kEng, "firing_order", "required");
}

TEST(ConfigErrorsEngine, WrongTypeStringWhereNumber) {
  json a = Golden("engine.json");
  a["masses"][0]["inertia"] = "0.2";
  const std::string found = CheckInputError([&] { ParseEngine(a); }, kEng, "masses[0].inertia", "a number");
  EXPECT_NE(found.find("string"), std::string::npos) << found;
  json b = Golden("engine.json");
  b["elements"][1]["stiffness"] = "2.5e6";
  EXPECT_INPUT_ERROR(ParseEngine(b), kEng, "elements[1].stiffness", "a number");
  json c = Golden("engine.json");
  c["geometry"]["stroke"] = "0.16";
  EXPECT_INPUT_ERROR(ParseEngine(c), kEng, "geometry.stroke", "a number");
}

TEST(ConfigErrorsEngine, WrongTypeOther) {
  json a = Golden("engine.json");
  a["masses"] = json::object();
  EXPECT_INPUT_ERROR(ParseEngine(a), kEng, "masses", "an array");
  json b = Golden("engine.json");
  b["masses"][2] = 7;
  EXPECT_INPUT_ERROR(ParseEngine(b), kEng, "masses[2]", "an object");
  json c = Golden("engine.json");
  c["load_mass"] = 8;
  EXPECT_INPUT_ERROR(ParseEngine(c), kEng, "load_mass", "a string");
  EXPECT_INPUT_ERROR(ParseEngine(json::array()), kEng, "", "an object");
}

TEST(ConfigErrorsEngine, NegativeInertia) {
  json j = Golden("engine.json");
  j["masses"][8]["inertia"] = -2.5;
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "masses[8].inertia", "positive inertia");
}

TEST(ConfigErrorsEngine, ZeroInertia) {
  json j = Golden("engine.json");
  j["masses"][1]["inertia"] = 0;
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "masses[1].inertia", "positive inertia");
}

TEST(ConfigErrorsEngine, NegativeAbsoluteDamping) {
  json j = Golden("engine.json");
  j["masses"][2]["absolute_damping"] = -0.4;
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "masses[2].absolute_damping", ">= 0");
}

TEST(ConfigErrorsEngine, RodNotLongerThanCrankRadius) {
  json a = Golden("engine.json");
  a["geometry"]["conrod_length"] = 0.08;  // = stroke/2
  EXPECT_INPUT_ERROR(ParseEngine(a), kEng, "geometry.conrod_length", "longer than the crank radius");
  json b = Golden("engine.json");
  b["geometry"]["conrod_length"] = 0.05;
  EXPECT_INPUT_ERROR(ParseEngine(b), kEng, "geometry.conrod_length", "longer than the crank radius");
}

TEST(ConfigErrorsEngine, NonPositiveGeometry) {
  json a = Golden("engine.json");
  a["geometry"]["bore"] = 0;
  EXPECT_INPUT_ERROR(ParseEngine(a), kEng, "geometry.bore", "positive");
  json b = Golden("engine.json");
  b["geometry"]["reciprocating_mass"] = -4;
  EXPECT_INPUT_ERROR(ParseEngine(b), kEng, "geometry.reciprocating_mass", "positive");
}

TEST(ConfigErrorsEngine, CylinderOnUnknownMass) {
  json j = Golden("engine.json");
  j["cylinders"][2]["mass"] = "throw9";
  const std::string found = CheckInputError([&] { ParseEngine(j); }, kEng, "cylinders[2].mass", "the name of a mass");
  EXPECT_NE(found.find("throw9"), std::string::npos) << found;
}

TEST(ConfigErrorsEngine, ElementJoiningMassToItself) {
  json j = Golden("engine.json");
  j["elements"][3]["to"] = j["elements"][3]["from"];
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "elements[3].to", "a mass other than");
}

TEST(ConfigErrorsEngine, ElementOnUnknownMass) {
  json j = Golden("engine.json");
  j["elements"][2]["from"] = "trhow1";
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "elements[2].from", "the name of a mass");
}

TEST(ConfigErrorsEngine, MassesNotAllConnected) {
  // Removing shaft_3_4 splits the chain in two.
  json a = Golden("engine.json");
  a["elements"].erase(4);
  const std::string found = CheckInputError([&] { ParseEngine(a); }, kEng, "elements", "connected");
  EXPECT_NE(found.find("not connected"), std::string::npos) << found;
  // A mass that no element touches.
  json b = Golden("engine.json");
  b["masses"].push_back({{"name", "spare"}, {"inertia", 0.1}});
  const std::string found_b = CheckInputError([&] { ParseEngine(b); }, kEng, "elements", "connected");
  EXPECT_NE(found_b.find("spare"), std::string::npos) << found_b;
}

TEST(ConfigErrorsEngine, InconsistentGearLoop) {
  json j = Golden("engine.json");
  // A second path from the hub to the pump at a different ratio.
  j["elements"].push_back(
      {{"name", "pump_belt"}, {"from", "damper_hub"}, {"to", "pump"}, {"stiffness", 1e4}, {"ratio", 3.0}});
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "elements", "consistently geared");
}

TEST(ConfigErrorsEngine, NegativeStiffness) {
  json j = Golden("engine.json");
  j["elements"][2]["stiffness"] = -2.2e6;
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "elements[2].stiffness", ">= 0");
}

TEST(ConfigErrorsEngine, NegativeElementDampingAndRatio) {
  json a = Golden("engine.json");
  a["elements"][2]["damping"] = -60;
  EXPECT_INPUT_ERROR(ParseEngine(a), kEng, "elements[2].damping", ">= 0");
  json b = Golden("engine.json");
  b["elements"][8]["ratio"] = 0;
  EXPECT_INPUT_ERROR(ParseEngine(b), kEng, "elements[8].ratio", "positive");
  json c = Golden("engine.json");
  c["elements"][0]["stiffness"] = 0;
  c["elements"][0]["damping"] = 0;
  EXPECT_INPUT_ERROR(ParseEngine(c), kEng, "elements[0].stiffness", "stiffness or damping > 0");
}

TEST(ConfigErrorsEngine, DuplicateMassNames) {
  json j = Golden("engine.json");
  j["masses"][5]["name"] = "throw3";
  const std::string found = CheckInputError([&] { ParseEngine(j); }, kEng, "masses[5].name", "unique");
  EXPECT_NE(found.find("throw3"), std::string::npos) << found;
}

TEST(ConfigErrorsEngine, DuplicateElementNames) {
  json j = Golden("engine.json");
  j["elements"][3]["name"] = "shaft_1_2";
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "elements[3].name", "unique");
}

TEST(ConfigErrorsEngine, EmptyMassName) {
  json j = Golden("engine.json");
  j["masses"][0]["name"] = "";
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "masses[0].name", "non-empty");
}

TEST(ConfigErrorsEngine, FiringOrderRepeatsACylinder) {
  json j = Golden("engine.json");
  j["firing_order"] = {1, 5, 3, 6, 2, 2};
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "firing_order[5]", "not used before");
}

TEST(ConfigErrorsEngine, FiringOrderWrongLength) {
  json j = Golden("engine.json");
  j["firing_order"] = {1, 5, 3, 6, 2};
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "firing_order", "a permutation of the 6 cylinder numbers");
}

TEST(ConfigErrorsEngine, FiringOrderOutOfRangeOrNotInteger) {
  json a = Golden("engine.json");
  a["firing_order"] = {1, 5, 3, 7, 2, 4};
  EXPECT_INPUT_ERROR(ParseEngine(a), kEng, "firing_order[3]", "a cylinder number 1..6");
  json b = Golden("engine.json");
  b["firing_order"] = {0, 5, 3, 6, 2, 4};
  EXPECT_INPUT_ERROR(ParseEngine(b), kEng, "firing_order[0]", "a cylinder number 1..6");
  json c = Golden("engine.json");
  c["firing_order"] = {1, 5, 3.5, 6, 2, 4};
  EXPECT_INPUT_ERROR(ParseEngine(c), kEng, "firing_order[2]", "a cylinder number 1..6");
}

TEST(ConfigErrorsEngine, FiringIntervalTooWide) {
  json j = Golden("engine.json");
  j["firing_interval_deg"] = 144;  // 5 x 144 = 720: the last cylinder fires with the first
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "firing_interval_deg", "an interval in (0, 720/(N-1))");
  json z = Golden("engine.json");
  z["firing_interval_deg"] = 0;
  EXPECT_INPUT_ERROR(ParseEngine(z), kEng, "firing_interval_deg", "an interval");
}

TEST(ConfigErrorsEngine, UnknownLoadMass) {
  json j = Golden("engine.json");
  j["load_mass"] = "flywhel";
  const std::string found = CheckInputError([&] { ParseEngine(j); }, kEng, "load_mass", "the name of a mass");
  EXPECT_NE(found.find("flywhel"), std::string::npos) << found;
}

TEST(ConfigErrorsEngine, UnknownEncoderMass) {
  json j = Golden("engine.json");
  j["encoder_mass"] = "encoder";
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "encoder_mass", "the name of a mass");
}

TEST(ConfigErrorsEngine, EmptyMasses) {
  json j = Golden("engine.json");
  j["masses"] = json::array();
  EXPECT_INPUT_ERROR(ParseEngine(j), kEng, "masses", "at least one mass");
}

// Library bug: a large but valid damping value escapes as std::invalid_argument from
// ParameterRegistry::Add (default outside the registry's bounds [0, 1e4]) instead of
// loading or being an InputError naming the key.
TEST(ConfigErrorsEngine, RegistryBoundsNeverEscapeAsOtherExceptions) {
  auto loads_or_input_error = [](const json& j, const std::string& path) {
    try {
      ParseEngine(j);
    } catch (const flywheel::InputError& e) {
      EXPECT_EQ(e.file(), kEng);
      EXPECT_EQ(e.path(), path) << e.what();
    } catch (const std::exception& e) {
      ADD_FAILURE() << path << ": not an InputError: " << e.what();
    }
  };
  json a = Golden("engine.json");
  a["masses"][2]["absolute_damping"] = 2e4;
  loads_or_input_error(a, "masses[2].absolute_damping");
  json b = Golden("engine.json");
  b["elements"][1]["damping"] = 2e6;
  loads_or_input_error(b, "elements[1].damping");
  json c = Golden("engine.json");
  c["geometry"]["rotating_mass"] = 1500;
  loads_or_input_error(c, "geometry.rotating_mass");
}

// Through real files: the error names the file as given.
class ConfigErrorsFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    static int counter = 0;
    dir_ = fs::temp_directory_path() /
           ("flywheel_cfg_errors_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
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
  fs::path dir_;
};

TEST_F(ConfigErrorsFiles, EngineFileUnknownKeyNamesTheFile) {
  json j = Golden("engine.json");
  j["masses"][0]["intertia"] = 0.2;
  const std::string p = Write("engine.json", j.dump(1));
  EXPECT_INPUT_ERROR(flywheel::LoadEngineConfig(p), p, "masses[0].intertia", "a known key");
}

TEST_F(ConfigErrorsFiles, MissingConfigFile) {
  const std::string p = File("nope.json");
  EXPECT_INPUT_ERROR(flywheel::LoadEngineConfig(p), p, "", "a readable JSON file");
  EXPECT_INPUT_ERROR(flywheel::LoadOperatingPoint(p, 6), p, "", "a readable JSON file");
  EXPECT_INPUT_ERROR(flywheel::LoadSolverOptions(p), p, "", "a readable JSON file");
}

TEST_F(ConfigErrorsFiles, JsonSyntaxError) {
  const std::string p = Write("broken.json", "{\"name\": \"x\",\n \"masses\": [\n");
  EXPECT_INPUT_ERROR(flywheel::LoadEngineConfig(p), p, "", "valid JSON");
}

// ---------------------------------------------------------------------------
// Operating point (pressure traces as temp CSV files)

const char* kGoodCsv =
    "angle_deg;pressure_bar\n"
    "0;1.0\n45;0.9\n90;0.9\n135;1.2\n180;2.0\n225;5.0\n270;12.0\n315;30.0\n360;60.0\n"
    "405;40.0\n450;15.0\n495;6.0\n540;3.0\n585;1.5\n630;1.1\n675;1.0\n720;1.2\n";

class ConfigErrorsOp : public ConfigErrorsFiles {
 protected:
  void SetUp() override {
    ConfigErrorsFiles::SetUp();
    op_file_ = File("op.json");
    op_ = Golden("operating_point.json");
    UseCsv(kGoodCsv);
  }
  // Writes the CSV as trace.csv and points the operating point at it (relative path).
  std::string UseCsv(const std::string& text) {
    csv_ = Write("trace.csv", text);
    op_["pressure"]["file"] = "trace.csv";
    return csv_;
  }
  void Parse(int nc = 6) const { flywheel::ParseOperatingPoint(op_, op_file_, nc); }
  std::string op_file_, csv_;
  json op_;
};

TEST_F(ConfigErrorsOp, GoodVariantParses) {
  EXPECT_NO_THROW(Parse());
}

TEST_F(ConfigErrorsOp, UnknownKey) {
  op_["speed"] = 1500;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "speed", "a known key");
}

TEST_F(ConfigErrorsOp, UnknownPressureKey) {
  op_["pressure"]["peak"] = 150;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.peak", "peak_bar");
}

TEST_F(ConfigErrorsOp, MissingSpeed) {
  op_.erase("speed_rpm");
  EXPECT_INPUT_ERROR(Parse(), op_file_, "speed_rpm", "required");
}

TEST_F(ConfigErrorsOp, MissingLoadTorque) {
  op_.erase("load_torque");
  EXPECT_INPUT_ERROR(Parse(), op_file_, "load_torque", "required");
}

TEST_F(ConfigErrorsOp, MissingPressureBlock) {
  op_.erase("pressure");
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure", "required");
}

TEST_F(ConfigErrorsOp, MissingPressureFileKey) {
  op_["pressure"].erase("file");
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.file", "required");
}

TEST_F(ConfigErrorsOp, PressureBlockForEngineWithoutCylinders) {
  EXPECT_INPUT_ERROR(Parse(0), op_file_, "pressure", "no pressure for an engine without cylinders");
}

TEST_F(ConfigErrorsOp, SpeedWrongType) {
  op_["speed_rpm"] = "1200";
  EXPECT_INPUT_ERROR(Parse(), op_file_, "speed_rpm", "a number");
}

TEST_F(ConfigErrorsOp, SpeedZero) {
  op_["speed_rpm"] = 0;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "speed_rpm", "positive");
}

TEST_F(ConfigErrorsOp, SpeedNegative) {
  op_["speed_rpm"] = -1200;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "speed_rpm", "positive");
}

TEST_F(ConfigErrorsOp, UnknownBalanceMode) {
  op_["balance"] = "energy";
  const std::string found = CheckInputError([&] { Parse(); }, op_file_, "balance", "\"friction\"");
  EXPECT_NE(found.find("energy"), std::string::npos) << found;
}

TEST_F(ConfigErrorsOp, FrictionScaleNotPositive) {
  op_["friction_scale"] = 0;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "friction_scale", "positive");
}

TEST_F(ConfigErrorsOp, PressureFileMissing) {
  op_["pressure"]["file"] = "no_such_trace.csv";
  const std::string found =
      CheckInputError([&] { Parse(); }, op_file_, "pressure.file", "a readable pressure trace file");
  EXPECT_NE(found.find("no_such_trace.csv"), std::string::npos) << found;
}

TEST_F(ConfigErrorsOp, CsvLineNotNumbers) {
  std::string text = kGoodCsv;
  text.replace(text.find("90;0.9"), 6, "ninety;x");  // line 4
  const std::string csv = UseCsv(text);
  const std::string found = CheckInputError([&] { Parse(); }, csv, "line 4", "numbers (angle, pressure)");
  EXPECT_NE(found.find("ninety"), std::string::npos) << found;
}

TEST_F(ConfigErrorsOp, CsvLineWithOneField) {
  std::string text = kGoodCsv;
  text.replace(text.find("90;0.9"), 6, "90");
  const std::string csv = UseCsv(text);
  EXPECT_INPUT_ERROR(Parse(), csv, "line 4", "two fields separated by ';'");
}

TEST_F(ConfigErrorsOp, CsvWrongDelimiter) {
  op_["pressure"]["delimiter"] = ",";
  EXPECT_INPUT_ERROR(Parse(), csv_, "line 1", "two fields separated by ','");
}

TEST_F(ConfigErrorsOp, CsvNotFinite) {
  std::string text = kGoodCsv;
  text.replace(text.find("90;0.9"), 6, "90;nan");
  const std::string csv = UseCsv(text);
  EXPECT_INPUT_ERROR(Parse(), csv, "line 4", "finite numbers");
}

// Library bug: strtod stops at the first character it cannot read and the rest of the
// field is ignored, so "0,9" (a decimal comma) is read as 0 bar and "0.9 bar" as 0.9.
TEST_F(ConfigErrorsOp, CsvFieldWithTrailingTextIsRejected) {
  std::string text = kGoodCsv;
  text.replace(text.find("90;0.9"), 6, "90;0,9");
  const std::string csv = UseCsv(text);
  EXPECT_INPUT_ERROR(Parse(), csv, "line 4", "numbers (angle, pressure)");
  std::string text2 = kGoodCsv;
  text2.replace(text2.find("90;0.9"), 6, "90deg;0.9");
  const std::string csv2 = UseCsv(text2);
  EXPECT_INPUT_ERROR(Parse(), csv2, "line 4", "numbers (angle, pressure)");
}

TEST_F(ConfigErrorsOp, NonIncreasingAngles) {
  std::string text = kGoodCsv;
  text.replace(text.find("135;1.2"), 7, "80;1.2");  // sample 4 at 80 after 90
  const std::string csv = UseCsv(text);
  const std::string found = CheckInputError([&] { Parse(); }, csv, "sample 4", "strictly increasing angles");
  EXPECT_NE(found.find("80"), std::string::npos) << found;
}

TEST_F(ConfigErrorsOp, RepeatedAngle) {
  std::string text = kGoodCsv;
  text.replace(text.find("135;1.2"), 7, "90;1.2");
  const std::string csv = UseCsv(text);
  EXPECT_INPUT_ERROR(Parse(), csv, "sample 4", "strictly increasing angles");
}

TEST_F(ConfigErrorsOp, TraceNotCovering720) {
  const std::string csv = UseCsv("0;1\n45;2\n90;5\n135;20\n180;60\n225;30\n270;10\n315;3\n360;1.5\n");
  EXPECT_INPUT_ERROR(Parse(), csv, "", "samples covering the whole 720 deg cycle");
}

TEST_F(ConfigErrorsOp, TraceSpanningMoreThan720) {
  std::string text = kGoodCsv;
  text += "765;1.0\n";
  const std::string csv = UseCsv(text);
  EXPECT_INPUT_ERROR(Parse(), csv, "", "within one 720 deg cycle");
}

TEST_F(ConfigErrorsOp, TraceTooShort) {
  const std::string csv = UseCsv("0;1\n360;60\n720;1\n");
  EXPECT_INPUT_ERROR(Parse(), csv, "", "at least 4 samples");
}

TEST_F(ConfigErrorsOp, TraceDoesNotCloseWithoutStatedClosure) {
  op_["pressure"].erase("closure");  // default "none"; the trace has 1.0 bar at 0, 1.2 at 720
  const std::string found = CheckInputError([&] { Parse(); }, op_file_, "pressure.closure", "does not close");
  EXPECT_NE(found.find("none"), std::string::npos) << found;
  op_["pressure"]["closure"] = "none";
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.closure", "\"mean\" or \"drift\"");
}

TEST_F(ConfigErrorsOp, ClosedTraceNeedsNoClosure) {
  std::string text = kGoodCsv;
  text.replace(text.find("720;1.2"), 7, "720;1.0");
  UseCsv(text);
  op_["pressure"].erase("closure");
  EXPECT_NO_THROW(Parse());
  op_["pressure"]["closure"] = "drift";
  EXPECT_NO_THROW(Parse());
}

TEST_F(ConfigErrorsOp, UnknownClosureOnOpenTrace) {
  op_["pressure"]["closure"] = "average";
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.closure", "none, mean or drift");
}

// Library bug: the closure value is only checked when the trace needs closing; a typo
// on a trace that happens to close (or has no 720 deg sample) loads silently.
TEST_F(ConfigErrorsOp, UnknownClosureOnClosedTrace) {
  std::string text = kGoodCsv;
  text.replace(text.find("720;1.2"), 7, "720;1.0");
  UseCsv(text);
  op_["pressure"]["closure"] = "average";
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.closure", "none, mean or drift");
}

TEST_F(ConfigErrorsOp, NegativePressure) {
  std::string text = kGoodCsv;
  text.replace(text.find("90;0.9"), 6, "90;-0.9");
  const std::string csv = UseCsv(text);
  EXPECT_INPUT_ERROR(Parse(), csv, "", "absolute pressures >= 0");
}

TEST_F(ConfigErrorsOp, PressureUnitAngleUnitDelimiter) {
  json base = op_;
  op_["pressure"]["pressure_unit"] = "psi";
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.pressure_unit", "Pa, kPa, bar or MPa");
  op_ = base;
  op_["pressure"]["angle_unit"] = "grad";
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.angle_unit", "\"deg\" or \"rad\"");
  op_ = base;
  op_["pressure"]["delimiter"] = ";;";
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.delimiter", "a single character");
}

TEST_F(ConfigErrorsOp, PeakAndScaleBoth) {
  op_["pressure"]["scale"] = 2.0;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.scale", "either peak_bar or scale");
}

TEST_F(ConfigErrorsOp, PeakNotPositive) {
  op_["pressure"]["peak_bar"] = 0;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.peak_bar", "positive");
}

TEST_F(ConfigErrorsOp, PeakBelowCrankcasePressure) {
  op_["pressure"]["peak_bar"] = 1.0;  // crankcase 1.2 bar
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.file", "peak exceeds the crankcase pressure");
}

TEST_F(ConfigErrorsOp, NegativeCrankcasePressure) {
  op_["pressure"]["crankcase_pressure_bar"] = -1;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.crankcase_pressure_bar", ">= 0");
}

TEST_F(ConfigErrorsOp, MeasuredCylinderOutOfRange) {
  op_["pressure"]["measured_cylinder"] = 7;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.measured_cylinder", "a cylinder number 1..6");
  op_["pressure"]["measured_cylinder"] = 2.5;
  EXPECT_INPUT_ERROR(Parse(), op_file_, "pressure.measured_cylinder", "an integer");
}

// ---------------------------------------------------------------------------
// Solver options

const std::string kSol = "bad_solver.json";
void ParseSolver(const json& j) {
  flywheel::ParseSolverOptions(j, kSol);
}

TEST(ConfigErrorsSolver, GoldenParses) {
  EXPECT_NO_THROW(ParseSolver(Golden("solver.json")));
}

TEST(ConfigErrorsSolver, UnknownKey) {
  json j = Golden("solver.json");
  j["rtoll"] = 1e-6;
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "rtoll", "a known key");
}

TEST(ConfigErrorsSolver, SensitivitySettings) {
  json j = Golden("solver.json");
  j["sens_method"] = "simultaneous";
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "sens_method", "\"augmented\" or \"staggered\"");
  j = Golden("solver.json");
  j["sens_rtol"] = 0;
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "sens_rtol", "positive");
  j = Golden("solver.json");
  j["sens_atol_factor"] = "big";
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "sens_atol_factor", "number");
}

TEST(ConfigErrorsSolver, ZeroOutputStep) {
  json j = Golden("solver.json");
  j["output_step_deg"] = 0;
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "output_step_deg", "positive");
  j["output_step_deg"] = -1;
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "output_step_deg", "positive");
}

TEST(ConfigErrorsSolver, OutputStepNotDividing720) {
  json j = Golden("solver.json");
  j["output_step_deg"] = 7;
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "output_step_deg", "divides 720");
  j["output_step_deg"] = 1000;
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "output_step_deg", "divides 720");
}

TEST(ConfigErrorsSolver, WrongTypes) {
  json j = Golden("solver.json");
  j["output_step_deg"] = "1";
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "output_step_deg", "a number");
  json k = Golden("solver.json");
  k["max_steps"] = 1000.5;
  EXPECT_INPUT_ERROR(ParseSolver(k), kSol, "max_steps", "an integer");
  EXPECT_INPUT_ERROR(ParseSolver(json::array()), kSol, "", "an object");
}

TEST(ConfigErrorsSolver, NonPositiveTolerancesAndSteps) {
  for (const char* key : {"rtol", "atol_angle", "atol_speed", "atol_time", "pss_tol_rpm", "pss_tol_angle"}) {
    json j = Golden("solver.json");
    j[key] = 0;
    EXPECT_INPUT_ERROR(ParseSolver(j), kSol, key, "positive");
  }
  json j = Golden("solver.json");
  j["max_steps"] = 0;
  EXPECT_INPUT_ERROR(ParseSolver(j), kSol, "max_steps", "a positive integer");
}

// Library bug: the iteration and failure counts are read with no range check; 0 or
// a negative count loads and only surfaces later (CVODES treats <= 0 as "default").
TEST(ConfigErrorsSolver, NonPositiveCounts) {
  json a = Golden("solver.json");
  a["pss_max_iterations"] = 0;
  EXPECT_INPUT_ERROR(ParseSolver(a), kSol, "pss_max_iterations", "a positive integer");
  json b = Golden("solver.json");
  b["max_error_test_failures"] = -1;
  EXPECT_INPUT_ERROR(ParseSolver(b), kSol, "max_error_test_failures", "a positive integer");
}

// Library bug: integers are read as int; 5000000000 wraps to 705032704 and loads.
TEST(ConfigErrorsSolver, IntegerOutOfRangeIsNotTruncated) {
  json j = Golden("solver.json");
  j["max_steps"] = 5000000000LL;
  try {
    const flywheel::SolverOptions o = flywheel::ParseSolverOptions(j, kSol);
    EXPECT_EQ(o.max_steps, 5000000000LL) << "max_steps silently became " << o.max_steps;
  } catch (const flywheel::InputError& e) {
    EXPECT_EQ(e.path(), "max_steps") << e.what();
  }
  json k = Golden("solver.json");
  k["pss_max_iterations"] = 4294967326LL;  // 2^32 + 30: wraps to 30
  EXPECT_INPUT_ERROR(ParseSolver(k), kSol, "pss_max_iterations", "integer");
}

}  // namespace
