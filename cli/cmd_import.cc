// flywheel import: raw instrument records to angle-domain operating-point data.
#include <cmath>
#include <iostream>

#include "cli/common.h"
#include "io/dataset.h"
#include "io/json_reader.h"
#include "io/limits.h"
#include "io/output.h"

namespace flywheel::cli {

namespace {
const char* kHelp = R"(usage: flywheel import RAW.json --engine ENGINE.json --out POINT.json [options]
       flywheel import --trace OP.json --engine ENGINE.json --out POINT.json

The second form turns an operating point's digitised pressure trace (closure and
scaling as the operating point states) into an angle-domain pressure set.

Turns a raw record (S6 bore time differences, Rotec pulse and trigger time stamps,
pressure samples; DIAdem DAT or CSV channels named in RAW.json) into angle-domain data:
interval-mean speed per instrument at mid-angle with its per-sample uncertainty (std of
the cycle mean, floored at the time-stamp resolution), the lag-1 correlation of
neighbouring samples, and the measured cylinder's pressure (pegged to the exhaust
pressure) on a uniform grid. The engine config gives the cylinders' phases.

options:
  --spacing FILE     spacing corrections per instrument (from `flywheel spacing`)
  --step-deg X       pressure grid step (default 0.5; in [0.01, 10], dividing 720)
  --json             print the dataset on stdout as well
  --force            replace an existing POINT.json (never an input)

Each instrument's mean speed must agree with the record's mean_values.speed_rpm, and the
instruments with each other, within 1 % (a wrong bore or pulse count shows there).
)";
}  // namespace

int RunImport(int argc, char** argv) {
  Args a = ParseArgs(argc, argv, {"engine", "out", "spacing", "step-deg", "trace"}, {"help", "json", "force"});
  if (a.Has("help")) {
    std::cout << kHelp;
    return kOk;
  }
  const double step_deg = a.GetDouble("step-deg", 0.5);
  {
    const double n = 720.0 / step_deg;
    if (!(step_deg >= kMinStepDeg && step_deg <= kMaxPressureStepDeg) || std::abs(n - std::round(n)) > 1e-6 * n)
      throw UsageError("--step-deg must be in [" + std::to_string(kMinStepDeg) + ", " +
                       std::to_string(kMaxPressureStepDeg) + "] deg and divide 720 into whole samples");
  }
  if (a.Has("trace")) {
    if (!a.positional.empty()) throw UsageError("--trace takes no raw record");
    if (!a.Has("engine") || !a.Has("out")) throw UsageError("--engine and --out are required");
    const EngineConfig eng = LoadEngineConfig(a.Get("engine"));
    const int nc = static_cast<int>(eng.model.cylinders.size());
    if (nc == 0)
      throw InputError(a.Get("engine"), "cylinders", "an engine with cylinders (their pressure is imported)", "none");
    const std::string opf = a.Get("trace");
    const OperatingPoint op = LoadOperatingPoint(opf, nc);
    const nlohmann::json oj = ReadJsonFile(opf);
    OutputPlan plan = Outputs(a);
    plan.AddFile("--out", a.Get("out"));
    plan.Check();
    PointDataset d;
    d.name = op.name;
    d.engine = eng.model.name;
    d.speed_rpm = op.mean_speed * 30.0 / M_PI;
    d.load_torque = op.load_torque;
    d.exhaust_pressure = 0.0;
    d.provenance = {{"source", op.pressure.source},
                    {"from_operating_point", opf},
                    {"note", "digitised trace, closed and scaled as the operating point states; no speed signal"}};
    PressureSignal ps;
    const auto& pj = oj.at("pressure");
    ps.cylinder = pj.contains("measured_cylinder") && pj["measured_cylinder"].is_number_integer()
                      ? pj["measured_cylinder"].get<int>()
                      : 1;
    if (pj.contains("dataset"))
      throw InputError(opf, "pressure.dataset", "a digitised trace (pressure.file) to import", "a dataset");
    ps.step = step_deg * M_PI / 180.0;
    const int ng = static_cast<int>(std::llround(4 * M_PI / ps.step));
    for (int g = 0; g < ng; ++g) {
      ps.pressure.push_back(op.pressure.traces[0](g * ps.step));
      ps.sigma.push_back(0.0);
    }
    d.pressure.push_back(ps);
    WriteFileAtomic(a.Get("out"), PointToJson(d).dump(1) + "\n");
    std::cout << "import: " << d.name << ": pressure of cylinder " << ps.cylinder << " on " << ng << " samples\n";
    return kOk;
  }
  if (a.positional.size() != 1) throw UsageError("expected one raw record (RAW.json)");
  if (!a.Has("engine")) throw UsageError("--engine ENGINE.json is required (cylinder phases)");
  if (!a.Has("out") && !a.Has("json")) throw UsageError("--out POINT.json or --json is required");
  const EngineConfig eng = LoadEngineConfig(a.Get("engine"));
  ImportOptions opt;
  opt.pressure_step_deg = step_deg;
  if (a.Has("spacing")) {
    const std::string f = a.Get("spacing");
    opt.spacing_file = f;
    for (const auto& [inst, v] : ReadSpacing(f)) opt.spacing[inst] = v;
  }
  const RawRecord raw = ReadRawRecord(a.positional[0]);
  for (const auto& [inst, v] : opt.spacing)
    if ((inst == "s6" && !raw.has_s6) || (inst == "rotec" && !raw.has_rotec))
      throw InputError(opt.spacing_file, inst, "corrections only for instruments the record " + raw.file + " has",
                       "corrections for " + inst + ", which it lacks");
  OutputPlan plan = Outputs(a);
  if (a.Has("out")) plan.AddFile("--out", a.Get("out"));
  plan.Check();
  PointDataset d = ImportRecord(raw, eng.model, opt);
  if (a.Has("spacing")) d.provenance["spacing_compensation"] = a.Get("spacing");
  const std::string text = PointToJson(d).dump(1) + "\n";
  if (a.Has("out")) WriteFileAtomic(a.Get("out"), text);
  if (a.Has("json"))
    std::cout << text;
  else {
    std::cout << "import: " << d.name << ":";
    for (const auto& s : d.speed)
      std::cout << " " << s.instrument << " " << s.angle.size() << " samples over " << s.cycles << " cycles;";
    for (const auto& p : d.pressure)
      std::cout << " pressure of cylinder " << p.cylinder << " over " << p.cycles << " cycles";
    std::cout << "\n";
  }
  return kOk;
}

}  // namespace flywheel::cli
