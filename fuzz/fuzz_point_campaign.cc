// libFuzzer: the flywheel-point/1 loader (and the operating point made from it), and
// the campaign index with the points it names. First byte: 0 point, 1 campaign.
#include <cstdint>
#include <filesystem>
#include <string>

#include "fuzz/fuzz_util.h"
#include "io/dataset.h"
#include "io/json_reader.h"

namespace {
const std::string& CampaignDir() {
  static const std::string d = [] {
    const std::string c = fuzz::Scratch() + "/c";
    std::filesystem::create_directories(c);
    std::filesystem::copy(fuzz::Src("datasets/d12_simple_truth/points"), c + "/points",
                          std::filesystem::copy_options::recursive);
    return c;
  }();
  return d;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1 || size > (1 << 20)) return 0;
  const std::string text(reinterpret_cast<const char*>(data + 1), size - 1);
  try {
    if (data[0] % 2 == 0) {
      const flywheel::PointDataset d =
          flywheel::PointFromJson(flywheel::ParseJsonText(text, "point.json"), "point.json");
      flywheel::OperatingPointFromDataset(d, 6);
    } else {
      const std::string f = CampaignDir() + "/campaign.json";
      fuzz::Write(f, text);
      int n = 0;
      for (const auto& e : flywheel::ReadCampaignIndex(f))
        if (n++ < 4) flywheel::ReadPoint(e.file);
    }
  } catch (const flywheel::InputError&) {
  }
  return 0;
}
