#include "io/json_reader.h"

#include <climits>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>

#include "io/limits.h"
#include "io/paths.h"

namespace flywheel {

namespace {

// Line and column (1-based) of a byte offset.
std::string Position(const std::string& text, size_t byte) {
  size_t line = 1, col = 1;
  for (size_t i = 0; i < byte && i < text.size(); ++i) {
    if (text[i] == '\n') {
      ++line;
      col = 1;
    } else {
      ++col;
    }
  }
  return "line " + std::to_string(line) + ", column " + std::to_string(col);
}

// A short printable excerpt of the text at a byte offset, for messages.
std::string Excerpt(const std::string& text, size_t byte) {
  std::string s;
  for (size_t i = byte; i < text.size() && s.size() < 24; ++i) {
    const unsigned char c = static_cast<unsigned char>(text[i]);
    if (c == '\n' || c == '\r') break;
    s += (c >= 0x20 && c < 0x7f) ? static_cast<char>(c) : '?';
  }
  return s.empty() ? "the end of the file" : "\"" + s + "\"";
}

// One pass over the text before nlohmann parses it, iterative (no recursion):
// - nesting deeper than kMaxJsonDepth is refused (a parser or a destructor that
//   recurses would overflow the stack);
// - a key repeated within one object is refused, naming both positions (JSON leaves
//   it undefined; nlohmann keeps the last one silently);
// - a number outside the double range (1e400) is refused with its key path.
// The key path is tracked as it goes so that every message names it. The pass only
// has to be right on valid JSON; on invalid JSON it may stop early, and the parser
// then reports the syntax error.
void Prescan(const std::string& text, const std::string& file) {
  struct Frame {
    bool object;
    size_t index = 0;  // array element index
    std::string key;   // the current key (object)
    bool expect_key = false;
    std::map<std::string, size_t> keys;  // key -> byte offset of its first use
  };
  std::vector<Frame> st;
  auto path = [&]() {
    std::string p;
    for (const Frame& f : st) {
      if (f.object) {
        if (f.key.empty() && f.expect_key) continue;
        p += (p.empty() ? "" : ".") + f.key;
      } else {
        p += "[" + std::to_string(f.index) + "]";
      }
    }
    return p;
  };
  const size_t n = text.size();
  size_t i = 0;
  while (i < n) {
    const char c = text[i];
    if (c == '{' || c == '[') {
      if (st.size() >= static_cast<size_t>(kMaxJsonDepth))
        throw InputError(file, path(), "objects and arrays nested at most " + std::to_string(kMaxJsonDepth) + " deep",
                         "deeper nesting at " + Position(text, i));
      Frame f;
      f.object = c == '{';
      f.expect_key = f.object;
      st.push_back(std::move(f));
      ++i;
    } else if (c == '}' || c == ']') {
      if (st.empty()) return;  // a syntax error: the parser reports it
      st.pop_back();
      ++i;
    } else if (c == ',') {
      if (!st.empty()) {
        if (st.back().object)
          st.back().expect_key = true;
        else
          ++st.back().index;
      }
      ++i;
    } else if (c == '"') {
      const size_t start = i++;
      bool escaped = false;
      while (i < n && text[i] != '"') {
        if (text[i] == '\\') {
          escaped = true;
          ++i;
        }
        ++i;
      }
      if (i >= n) return;  // unterminated: the parser reports it
      ++i;
      if (!st.empty() && st.back().object && st.back().expect_key) {
        std::string key = text.substr(start + 1, i - start - 2);
        if (escaped) {
          try {
            key = nlohmann::json::parse(text.substr(start, i - start)).get<std::string>();
          } catch (const nlohmann::json::exception&) {
            return;  // a bad escape: the parser reports it
          }
        }
        Frame& f = st.back();
        f.expect_key = false;
        f.key = key;
        auto [it, fresh] = f.keys.emplace(key, start);
        if (!fresh)
          throw InputError(
              file, path(), "each key once per object",
              "\"" + key + "\" twice: at " + Position(text, it->second) + " and at " + Position(text, start));
      }
    } else if (c == '-' || (c >= '0' && c <= '9')) {
      const size_t start = i;
      while (i < n && (text[i] == '-' || text[i] == '+' || text[i] == '.' || text[i] == 'e' || text[i] == 'E' ||
                       (text[i] >= '0' && text[i] <= '9')))
        ++i;
      const std::string num = text.substr(start, i - start);
      const double v = std::strtod(num.c_str(), nullptr);
      if (!std::isfinite(v))
        throw InputError(file, path(), "a number within the range of a double (about +-1.8e308)",
                         num + " at " + Position(text, start));
    } else {
      ++i;
    }
  }
}

}  // namespace

nlohmann::json ParseJsonText(const std::string& text, const std::string& file) {
  if (text.size() > kMaxJsonFileBytes)
    throw InputError(file, "", "a JSON file of at most " + std::to_string(kMaxJsonFileBytes >> 20) + " MiB",
                     std::to_string(text.size()) + " bytes");
  Prescan(text, file);
  try {
    return nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    const size_t at = e.byte > 0 ? e.byte - 1 : 0;
    throw InputError(file, "", "valid JSON", "a syntax error at " + Position(text, at) + ", near " + Excerpt(text, at));
  } catch (const nlohmann::json::exception&) {
    throw InputError(file, "", "valid JSON", "a value the JSON reader cannot represent");
  }
}

nlohmann::json ReadJsonFile(const std::string& path) {
  const std::string text = ReadInputFile(path, "a readable JSON file", kMaxJsonFileBytes);
  return ParseJsonText(text, path);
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

void JsonNode::Fail(const std::string& key, const std::string& expected, const std::string& found) const {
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

bool JsonNode::Has(const std::string& key) const {
  return j_->is_object() && j_->contains(key);
}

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
  const bool fits = v.is_number_unsigned() ? v.get<unsigned long long>() <= static_cast<unsigned long long>(INT_MAX)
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

namespace flywheel {

void ValidateName(const JsonNode& node, const std::string& key, const std::string& name) {
  const std::string expected = "a non-empty name of 1 to " + std::to_string(kMaxNameLength) +
                               " letters, digits, '_' or '-' (it goes into CSV headers, registry and file names)";
  if (name.empty()) node.Fail(key, expected, "an empty string");
  if (name.size() > kMaxNameLength) node.Fail(key, expected, std::to_string(name.size()) + " characters");
  for (char c : name) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' || c == '-';
    if (!ok) node.Fail(key, expected, nlohmann::json(name).dump(-1, ' ', true));
  }
  if (name[0] == '-') node.Fail(key, expected, "\"" + name + "\" (starts with '-')");
}

}  // namespace flywheel
