// flywheel report: one self-contained HTML report from JSON results (issue 12), and the
// --report FILE option the six result-writing commands share.
#include <chrono>
#include <cstdio>
#include <iostream>

#include "cli/common.h"
#include "io/json_reader.h"
#include "io/output.h"
#include "report/html_report.h"
#include "report/plot_specs.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel report RESULT.json... --out REPORT.html [options]

Writes one self-contained HTML report (plots and tables; the plotting library and the
data inlined, so it opens offline from the file) of the JSON results that
  flywheel simulate --out P   (P.json)        flywheel modal --out F.json
  flywheel fit --out DIR      (DIR/fit.json)  flywheel check --out DIR (DIR/check.json)
  flywheel sensitivity --out DIR (DIR/sensitivity.json)
  flywheel diagnose --out DIR (DIR/diagnosis.json)
write, one section per result, in the order given. Each of those commands also takes
--report FILE, which writes the same report of its own result beside its outputs.

options:
  --out FILE   the HTML file to write (atomically)
  --force      replace an existing FILE (never an input)
  --help       this text

exit codes: 0 written, 2 bad input (a result that is not one of the above, or lacks a
            key its plots need: the message names the file and the key; nothing written)
)";
}  // namespace

void PlanReport(const Args& a, OutputPlan* plan) {
  if (a.Has("report")) plan->AddFile("--report", a.Get("report"));
}

void WriteCommandReport(const Args& a, int argc, char** argv, const std::vector<nlohmann::json>& results) {
  if (!a.Has("report")) return;
  std::vector<report::Section> sections;
  std::map<std::string, int> seen;
  for (const auto& r : results) {
    const std::string kind = report::ResultKind(r, "");
    const int n = seen[kind]++;
    sections.push_back(report::BuildSection(r, "", n ? kind + std::to_string(n) + "-" : ""));
  }
  report::WriteReport(a.Get("report"), sections, {report::CommandLine(argc, argv), {}});
  std::fprintf(stderr, "flywheel: wrote the HTML report %s\n", a.Get("report").c_str());
}

int RunReport(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"out"}, {"help", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  if (a.positional.empty()) throw UsageError("expected at least one JSON result");
  if (!a.Has("out")) throw UsageError("--out REPORT.html is required");
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<nlohmann::json> results;
  for (const auto& f : a.positional) results.push_back(ReadJsonFile(f));
  OutputPlan plan = Outputs(a);
  plan.AddFile("--out", a.Get("out"));
  plan.Check();
  // Every section is built (and every input checked) before anything is written.
  std::vector<report::Section> sections;
  std::map<std::string, int> seen;
  for (size_t k = 0; k < results.size(); ++k) {
    const std::string kind = report::ResultKind(results[k], a.positional[k]);
    const int n = seen[kind]++;
    sections.push_back(report::BuildSection(results[k], a.positional[k], n ? kind + std::to_string(n) + "-" : ""));
  }
  const std::string html = report::RenderHtml(sections, {report::CommandLine(argc, argv), a.positional});
  WriteFileAtomic(a.Get("out"), html);
  const double dt = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  size_t plots = 0;
  for (const auto& s : sections) plots += s.plots.size();
  std::fprintf(
      stderr, "report: wrote %s (%zu section(s), %zu plot(s), %.2f MB of which the plotting library %.2f MB, %.2f s)\n",
      a.Get("out").c_str(), sections.size(), plots, html.size() / 1e6, report::LibraryBytes() / 1e6, dt);
  return kOk;
}

}  // namespace flywheel::cli
