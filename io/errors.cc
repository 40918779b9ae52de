#include "io/errors.h"

namespace flywheel {

namespace {
std::string Compose(const std::string& file, const std::string& path, const std::string& expected,
                    const std::string& found) {
  std::string s = file.empty() ? std::string("<input>") : file;
  if (!path.empty()) s += ": " + path;
  s += ": expected " + expected;
  if (!found.empty()) s += ", found " + found;
  return s;
}
}  // namespace

InputError::InputError(std::string file, std::string path, std::string expected, std::string found)
    : std::runtime_error(Compose(file, path, expected, found)),
      file_(std::move(file)),
      path_(std::move(path)),
      expected_(std::move(expected)),
      found_(std::move(found)) {}

}  // namespace flywheel
