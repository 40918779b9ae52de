// Shared by the libFuzzer harnesses: a private scratch folder and file helpers. Every
// harness lets only flywheel::InputError through its loader; any other exception, a
// crash or a sanitizer report is a finding (libFuzzer stops and saves the input).
#pragma once

#include <unistd.h>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>

namespace fuzz {

inline const std::string& Scratch() {
  static const std::string dir = [] {
    const char* base = std::filesystem::exists("/dev/shm") ? "/dev/shm" : "/tmp";
    std::string d = std::string(base) + "/flywheel_fuzz_" + std::to_string(::getpid());
    std::filesystem::remove_all(d);
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}

inline void Write(const std::string& path, const std::string& data) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(data.data(), static_cast<std::streamsize>(data.size()));
}

inline std::string Src(const std::string& rel) {
  return std::string(FLYWHEEL_SOURCE_DIR) + "/" + rel;
}

}  // namespace fuzz
