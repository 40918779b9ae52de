// Strict JSON access with key paths (io stage). Every read names the file and the
// key path in its error; unknown keys are errors (no silent typos).
#pragma once

#include <initializer_list>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "io/errors.h"

namespace flywheel {

// Parses a JSON file; InputError on a missing file or a syntax error (with line/column).
// Nesting deeper than kMaxJsonDepth, a key repeated in one object (both positions
// named) and a number beyond the double range are refused; no message is the JSON
// library's own.
nlohmann::json ReadJsonFile(const std::string& path);
// The same for text already in memory (file: for messages).
nlohmann::json ParseJsonText(const std::string& text, const std::string& file);

class JsonNode {
 public:
  JsonNode(const nlohmann::json& j, std::string file, std::string path)
      : j_(&j), file_(std::move(file)), path_(std::move(path)) {}

  const nlohmann::json& json() const { return *j_; }
  const std::string& file() const { return file_; }
  const std::string& path() const { return path_; }

  // Requires an object whose keys are all in `allowed`.
  void ExpectObject(std::initializer_list<const char*> allowed) const;
  bool Has(const std::string& key) const;

  JsonNode Child(const std::string& key) const;  // required
  JsonNode At(size_t i) const;                   // array element
  size_t ArraySize() const;                      // requires an array

  double Number(const std::string& key) const;
  double Number(const std::string& key, double fallback) const;
  double Positive(const std::string& key) const;  // > 0
  double NonNegative(const std::string& key, double fallback) const;
  int Integer(const std::string& key) const;
  int Integer(const std::string& key, int fallback) const;
  std::string String(const std::string& key) const;
  std::string String(const std::string& key, const std::string& fallback) const;
  bool Bool(const std::string& key, bool fallback) const;

  [[noreturn]] void Fail(const std::string& key, const std::string& expected, const std::string& found) const;
  std::string KeyPath(const std::string& key) const;

 private:
  const nlohmann::json* j_;
  std::string file_, path_;
};

std::string Describe(const nlohmann::json& j);

// Names that end up in CSV headers, registry names and file names (masses, elements,
// cylinders, engines, points): 1..kMaxNameLength characters of letters, digits, '_'
// and '-', not starting with '-'. Fails naming node.key otherwise.
void ValidateName(const JsonNode& node, const std::string& key,
                  const std::string& name);  // "a string \"x\"", "the number 3", …

}  // namespace flywheel
