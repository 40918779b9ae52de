// libFuzzer: the DIAdem DAT header and binary reader. Input: a 2-byte little-endian
// header length, the header text, then the bytes written as every binary file the header
// names (key 211, plain names only).
#include <cstdint>
#include <set>
#include <sstream>
#include <string>

#include "fuzz/fuzz_util.h"
#include "io/diadem.h"
#include "io/errors.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 2 || size > (1 << 20)) return 0;
  const size_t hl = std::min<size_t>(size - 2, data[0] | (data[1] << 8));
  const std::string header(reinterpret_cast<const char*>(data + 2), hl);
  const std::string blob(reinterpret_cast<const char*>(data + 2 + hl), size - 2 - hl);
  const std::string dir = fuzz::Scratch();
  std::set<std::string> names;
  std::istringstream in(header);
  for (std::string line; std::getline(in, line);) {
    if (line.rfind("211,", 0) != 0) continue;
    std::string n = line.substr(4);
    while (!n.empty() && (n.back() == '\r' || n.back() == ' ')) n.pop_back();
    bool plain = !n.empty() && n.size() < 64 && n[0] != '.';
    for (char c : n) plain = plain && (isalnum(static_cast<unsigned char>(c)) || c == '_' || c == '.' || c == '-');
    if (plain) names.insert(n);
  }
  for (const auto& n : names) fuzz::Write(dir + "/" + n, blob);
  fuzz::Write(dir + "/f.DAT", header);
  try {
    flywheel::ReadDat(dir + "/f.DAT");
  } catch (const flywheel::InputError&) {
  }
  for (const auto& n : names) std::remove((dir + "/" + n).c_str());
  return 0;
}
