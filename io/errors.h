// One error type for bad input (io stage): the file, the key path, what was expected
// and what was found. The CLI turns it into a message and exit code 2.
#pragma once

#include <stdexcept>
#include <string>

namespace flywheel {

class InputError : public std::runtime_error {
 public:
  InputError(std::string file, std::string path, std::string expected, std::string found);
  const std::string& file() const { return file_; }
  const std::string& path() const { return path_; }
  const std::string& expected() const { return expected_; }
  const std::string& found() const { return found_; }

 private:
  std::string file_, path_, expected_, found_;
};

}  // namespace flywheel
