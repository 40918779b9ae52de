// flywheel check on a diagnosis: the CI gate "the calibrated model leaves no significant gap
// on this campaign" (or: exactly these effect classes are found).
#include <glog/logging.h>

#include <filesystem>
#include <iostream>
#include <set>
#include <sstream>

#include "cli/common.h"
#include "estimator/diagnose.h"
#include "io/json_reader.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
std::string Xml(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '<')
      o += "&lt;";
    else if (c == '>')
      o += "&gt;";
    else if (c == '&')
      o += "&amp;";
    else if (c == '"')
      o += "&quot;";
    else
      o += c;
  }
  return o;
}
}  // namespace

bool IsDiagnosisCheck(const nlohmann::json& j) {
  return j.is_object() && j.contains("diagnose");
}

int RunDiagnosisCheck(const std::string& path, const nlohmann::json& j, const std::string& junit, bool quiet) {
  JsonNode root(j, path, "");
  root.ExpectObject({"format", "name", "description", "note", "diagnose", "thresholds"});
  const std::string fmt = root.String("format");
  if (fmt != "flywheel-check/1") root.Fail("format", "\"flywheel-check/1\"", "\"" + fmt + "\"");
  const std::string name = root.String("name");
  JsonNode t = root.Child("thresholds");
  t.ExpectObject({"max_significant_effects", "expect_classes", "note"});
  const bool has_max = t.Has("max_significant_effects"), has_expect = t.Has("expect_classes");
  if (!has_max && !has_expect) t.Fail("", "at least one of max_significant_effects, expect_classes", "neither");
  const int max_effects = has_max ? t.Integer("max_significant_effects") : -1;
  if (has_max && max_effects < 0) t.Fail("max_significant_effects", "an integer >= 0", std::to_string(max_effects));
  std::vector<std::string> expect;
  if (has_expect) {
    JsonNode e = t.Child("expect_classes");
    for (size_t i = 0; i < e.ArraySize(); ++i) {
      const auto& v = e.At(i).json();
      if (!v.is_string()) e.Fail("[" + std::to_string(i) + "]", "a candidate class label", Describe(v));
      expect.push_back(v.get<std::string>());
    }
  }
  DiagnoseSpec spec = LoadDiagnoseSpec(ResolvePath(path, root.String("diagnose")));
  spec.progress = !quiet;
  if (!junit.empty()) {
    std::error_code ec;
    const auto parent = std::filesystem::path(junit).parent_path();
    if (!parent.empty() && !std::filesystem::is_directory(parent, ec))
      throw InputError(junit, "--junit", "a file in an existing folder", "no folder " + parent.string());
  }
  const Diagnosis d = RunDiagnosis(spec);
  struct Outcome {
    std::string name;
    bool passed;
    std::string detail;
  };
  std::vector<Outcome> o;
  if (!d.ok) {
    o.push_back({"diagnosis_ran", false, d.message});
  } else {
    std::vector<std::string> got;
    for (const auto& [n, c] : d.selected) got.push_back(c);
    std::string list;
    for (size_t k = 0; k < d.selected.size(); ++k)
      list += (k ? ", " : "") + d.selected[k].first + " (" + d.selected[k].second + ")";
    if (list.empty()) list = "none";
    if (has_max)
      o.push_back({"max_significant_effects", static_cast<int>(got.size()) <= max_effects,
                   std::to_string(got.size()) + " significant effect(s) [" + list + "] against at most " +
                       std::to_string(max_effects)});
    if (has_expect) {
      const std::set<std::string> a(got.begin(), got.end()), b(expect.begin(), expect.end());
      std::string want;
      for (size_t k = 0; k < expect.size(); ++k) want += (k ? ", " : "") + expect[k];
      o.push_back({"expect_classes", a == b, "found [" + list + "], expected the classes [" + want + "]"});
    }
  }
  int fails = 0;
  for (const auto& x : o) {
    std::cout << (x.passed ? "PASS " : "FAIL ") << x.name << ": " << x.detail << "\n";
    fails += !x.passed;
  }
  std::cout << "check " << name << ": " << (o.size() - fails) << "/" << o.size() << " passed\n";
  if (!junit.empty()) {
    std::ostringstream x;
    x << "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<testsuite name=\"" << Xml(name) << "\" tests=\"" << o.size()
      << "\" failures=\"" << fails << "\">\n";
    for (const auto& c : o) {
      x << "  <testcase classname=\"flywheel.check." << Xml(name) << "\" name=\"" << Xml(c.name) << "\">";
      if (!c.passed) x << "<failure message=\"" << Xml(c.detail) << "\"/>";
      x << "<system-out>" << Xml(c.detail) << "</system-out></testcase>\n";
    }
    x << "</testsuite>\n";
    WriteFileAtomic(junit, x.str());
  }
  if (!d.ok) return kNumerical;
  return fails ? kGateFailed : kOk;
}

}  // namespace flywheel::cli
