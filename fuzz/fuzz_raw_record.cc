// libFuzzer: the raw-record importer. The input is a raw record's JSON, placed beside a
// copy of the simple-truth campaign's raw DAT records, read (ReadRawRecord) and imported
// to the angle domain (ImportRecord) for d12_simple.
#include <cstdint>
#include <filesystem>
#include <string>

#include "fuzz/fuzz_util.h"
#include "io/config.h"
#include "io/dataset.h"
#include "io/errors.h"

namespace {
const flywheel::EngineConfig& Engine() {
  static const flywheel::EngineConfig e = flywheel::LoadEngineConfig(fuzz::Src("configs/d12_simple.json"));
  return e;
}
const std::string& RawDir() {
  static const std::string d = [] {
    const std::string r = fuzz::Scratch() + "/raw";
    std::filesystem::copy(fuzz::Src("datasets/d12_simple_truth/raw"), r, std::filesystem::copy_options::recursive);
    return r;
  }();
  return d;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size > (1 << 20)) return 0;
  const std::string f = RawDir() + "/fuzz.json";
  fuzz::Write(f, std::string(reinterpret_cast<const char*>(data), size));
  try {
    const flywheel::RawRecord raw = flywheel::ReadRawRecord(f);
    flywheel::ImportRecord(raw, Engine().model, flywheel::ImportOptions());
  } catch (const flywheel::InputError&) {
  }
  return 0;
}
