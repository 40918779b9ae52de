#include "io/json_reader.h"

#include <climits>
#include <cmath>
#include <fstream>
#include <sstream>

namespace flywheel {

nlohmann::json ReadJsonFile(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw InputError(path, "", "a readable JSON file", "no such file or not readable");
  std::stringstream ss;
  ss << f.rdbuf();
  try {
    return nlohmann::json::parse(ss.str());
  } catch (const nlohmann::json::parse_error& e) {
    throw InputError(path, "", "valid JSON", std::string("a syntax error: ") + e.what());
  }
}

std::string Describe(const nlohmann::json& j) {
  if (j.is_null()) return "null";
  if (j.is_boolean()) return std::string("the boolean ") + (j.get<bool>() ? "true" : "false");
  if (j.is_number()) return "the number " + j.dump();
  if (j.is_string()) return "the string " + j.dump();
  if (j.is_array()) return "an array of " + std::to_string(j.size());
  if (j.is_object()) return "an object";
  return "a value";
}

std::string JsonNode::KeyPath(const std::string& key) const {
  if (path_.empty()) return key;
  if (!key.empty() && key[0] == '[') return path_ + key;
  return key.empty() ? path_ : path_ + "." + key;
}

void JsonNode::Fail(const std::string& key, const std::string& expected,
                    const std::string& found) const {
  throw InputError(file_, KeyPath(key), expected, found);
}

void JsonNode::ExpectObject(std::initializer_list<const char*> allowed) const {
  if (!j_->is_object()) Fail("", "an object", Describe(*j_));
  for (auto it = j_->begin(); it != j_->end(); ++it) {
    bool ok = false;
    for (const char* a : allowed)
      if (it.key() == a) ok = true;
    if (!ok) {
      std::string list;
      for (const char* a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      Fail(it.key(), "a known key (one of: " + list + ")", "an unknown key");
    }
  }
}

bool JsonNode::Has(const std::string& key) const { return j_->is_object() && j_->contains(key); }

JsonNode JsonNode::Child(const std::string& key) const {
  if (!Has(key)) Fail(key, "a required key", "nothing");
  return JsonNode((*j_)[key], file_, KeyPath(key));
}

size_t JsonNode::ArraySize() const {
  if (!j_->is_array()) Fail("", "an array", Describe(*j_));
  return j_->size();
}

JsonNode JsonNode::At(size_t i) const {
  ArraySize();
  return JsonNode((*j_)[i], file_, KeyPath("[" + std::to_string(i) + "]"));
}

double JsonNode::Number(const std::string& key) const {
  if (!Has(key)) Fail(key, "a required number", "nothing");
  const auto& v = (*j_)[key];
  if (!v.is_number()) Fail(key, "a number", Describe(v));
  const double d = v.get<double>();
  if (!std::isfinite(d)) Fail(key, "a finite number", Describe(v));
  return d;
}
double JsonNode::Number(const std::string& key, double fallback) const {
  return Has(key) ? Number(key) : fallback;
}
double JsonNode::Positive(const std::string& key) const {
  const double d = Number(key);
  if (!(d > 0.0)) Fail(key, "a positive number", Describe((*j_)[key]));
  return d;
}
double JsonNode::NonNegative(const std::string& key, double fallback) const {
  if (!Has(key)) return fallback;
  const double d = Number(key);
  if (d < 0.0) Fail(key, "a number >= 0", Describe((*j_)[key]));
  return d;
}
int JsonNode::Integer(const std::string& key) const {
  if (!Has(key)) Fail(key, "a required integer", "nothing");
  const auto& v = (*j_)[key];
  if (!v.is_number_integer()) Fail(key, "an integer", Describe(v));
  const bool fits = v.is_number_unsigned()
                        ? v.get<unsigned long long>() <= static_cast<unsigned long long>(INT_MAX)
                        : (v.get<long long>() >= INT_MIN && v.get<long long>() <= INT_MAX);
  if (!fits) Fail(key, "an integer within +-" + std::to_string(INT_MAX), Describe(v));
  return v.get<int>();
}
int JsonNode::Integer(const std::string& key, int fallback) const {
  return Has(key) ? Integer(key) : fallback;
}
std::string JsonNode::String(const std::string& key) const {
  if (!Has(key)) Fail(key, "a required string", "nothing");
  const auto& v = (*j_)[key];
  if (!v.is_string()) Fail(key, "a string", Describe(v));
  return v.get<std::string>();
}
std::string JsonNode::String(const std::string& key, const std::string& fallback) const {
  return Has(key) ? String(key) : fallback;
}
bool JsonNode::Bool(const std::string& key, bool fallback) const {
  if (!Has(key)) return fallback;
  const auto& v = (*j_)[key];
  if (!v.is_boolean()) Fail(key, "true or false", Describe(v));
  return v.get<bool>();
}

}  // namespace flywheel
