#include "io/diadem.h"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cctype>
#include <cfloat>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <optional>
#include <set>
#include <sstream>
#include <stdexcept>
#include <utility>

#include "io/errors.h"
#include "io/limits.h"
#include "io/paths.h"

namespace flywheel {

namespace fs = std::filesystem;

const char* DatTypeName(DatType t) {
  switch (t) {
    case DatType::kReal32:
      return "REAL32";
    case DatType::kReal64:
      return "REAL64";
    case DatType::kInt16:
      return "INT16";
    case DatType::kInt32:
      return "INT32";
  }
  return "?";
}

int DatTypeSize(DatType t) {
  switch (t) {
    case DatType::kReal32:
      return 4;
    case DatType::kReal64:
      return 8;
    case DatType::kInt16:
      return 2;
    case DatType::kInt32:
      return 4;
  }
  return 0;
}

namespace {

constexpr double kDefaultInvalid = 9.9e34;                      // what public writers put in key 111
constexpr long long kMaxImplicitCount = kMaxSamplesPerChannel;  // values generated in memory

std::string Trim(std::string_view s) {
  size_t b = 0, e = s.size();
  while (b < e && std::isspace(static_cast<unsigned char>(s[b]))) ++b;
  while (e > b && std::isspace(static_cast<unsigned char>(s[e - 1]))) --e;
  return std::string(s.substr(b, e - b));
}

std::string Upper(std::string s) {
  for (char& c : s) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return s;
}

std::string Lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

std::string Quote(const std::string& s) {
  constexpr size_t kMax = 80;
  if (s.size() <= kMax) return "'" + s + "'";
  return "'" + s.substr(0, kMax) + "...'";
}

std::string Line(int line) {
  return "line " + std::to_string(line);
}

bool ParseInt(const std::string& s, long long& out) {
  const char* b = s.data();
  const char* e = s.data() + s.size();
  if (b != e && *b == '+') ++b;
  if (b == e) return false;
  auto [p, ec] = std::from_chars(b, e, out);
  return ec == std::errc() && p == e;
}

bool ParseReal(const std::string& s, double& out) {
  if (s.empty()) return false;
  const char* b = s.data();
  const char* e = s.data() + s.size();
  if (*b == '+') ++b;
  auto [p, ec] = std::from_chars(b, e, out, std::chars_format::general);
  return ec == std::errc() && p == e && std::isfinite(out);
}

std::string Num(double v) {
  char buf[64];
  auto [p, ec] = std::to_chars(buf, buf + sizeof buf, v);
  if (ec != std::errc()) return "nan";
  return std::string(buf, p);
}

std::optional<DatType> TypeFromName(const std::string& s) {
  const std::string u = Upper(s);
  if (u == "REAL32") return DatType::kReal32;
  if (u == "REAL64") return DatType::kReal64;
  if (u == "INT16") return DatType::kInt16;
  if (u == "INT32") return DatType::kInt32;
  return std::nullopt;
}

// "High -> Low" / "Low -> High", spaces and case ignored.
std::optional<ByteOrder> OrderFromName(const std::string& s) {
  std::string n;
  for (char c : s)
    if (!std::isspace(static_cast<unsigned char>(c)))
      n += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  if (n == "high->low") return ByteOrder::kBig;
  if (n == "low->high") return ByteOrder::kLittle;
  return std::nullopt;
}

ByteOrder HostOrder() {
  return std::endian::native == std::endian::big ? ByteOrder::kBig : ByteOrder::kLittle;
}

// ---------------------------------------------------------------------------
// Header text

struct Entry {
  std::string value;
  int line = 0;
};

struct RawBlock {
  int begin_line = 0;
  std::map<int, Entry> keys;
  const Entry* Get(int key) const {
    auto it = keys.find(key);
    return it == keys.end() ? nullptr : &it->second;
  }
};

struct RawHeader {
  bool has_global = false;
  RawBlock global;
  std::vector<RawBlock> channels;
};

std::string ReadWhole(const std::string& path, bool& ok) {
  std::error_code ec;
  ok = fs::is_regular_file(path, ec) && fs::file_size(path, ec) <= kMaxBinaryFileBytes;
  if (!ok) return {};
  std::ifstream f(path, std::ios::binary);
  ok = static_cast<bool>(f);
  if (!ok) return {};
  NoteInput(path);
  std::string s;
  f.seekg(0, std::ios::end);
  const std::streamoff n = f.tellg();
  if (n > 0) {
    s.resize(static_cast<size_t>(n));
    f.seekg(0, std::ios::beg);
    f.read(s.data(), n);
    ok = f.gcount() == n;
  } else {  // unknown size (not a regular file): read as a stream
    f.clear();
    f.seekg(0, std::ios::beg);
    s.assign(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
    ok = !f.bad();
  }
  return s;
}

RawHeader ParseHeaderText(const std::string& path, const std::string& text) {
  enum class State { kOutside, kGlobal, kChannel };
  RawHeader h;
  State state = State::kOutside;
  RawBlock* cur = nullptr;
  int block_line = 0;
  int global_line = 0;
  bool seen_content = false;
  size_t pos = 0;
  int lineno = 0;

  auto block_desc = [&]() {
    std::string d = (state == State::kGlobal ? "the global header block opened at " : "the channel block opened at ") +
                    Line(block_line);
    if (state == State::kChannel && cur) {
      if (const Entry* n = cur->Get(200)) d += " (channel " + Quote(n->value) + ")";
    }
    return d;
  };
  // Called at the line that shows the block unclosed (0: the end of the file).
  auto missing_end = [&](int line, const std::string& found) {
    const std::string end = state == State::kGlobal ? "#ENDGLOBALHEADER" : "#ENDCHANNELHEADER";
    if (line == 0)
      throw InputError(path, Line(lineno) + " (end of file)", end + " to close " + block_desc(),
                       "the end of the file after " + Line(lineno));
    throw InputError(path, Line(line), end + " before this line, to close " + block_desc(), found);
  };

  while (pos < text.size()) {
    size_t nl = text.find('\n', pos);
    if (nl == std::string::npos) nl = text.size();
    std::string raw = text.substr(pos, nl - pos);
    pos = nl + 1;
    ++lineno;
    if (lineno == 1 && raw.rfind("\xEF\xBB\xBF", 0) == 0) raw.erase(0, 3);  // UTF-8 BOM
    const std::string t = Trim(raw);
    if (t.empty()) continue;

    if (Upper(t).rfind("DIAEXTENDED", 0) == 0) {
      if (seen_content)
        throw InputError(path, Line(lineno), "DIAEXTENDED only as the first line of the header", Quote(t));
      seen_content = true;
      continue;
    }
    seen_content = true;

    if (t[0] == '#') {
      const std::string m = Upper(t);
      if (m == "#BEGINGLOBALHEADER") {
        if (state != State::kOutside) missing_end(lineno, "#BEGINGLOBALHEADER");
        if (h.has_global)
          throw InputError(path, Line(lineno), "a single global header block",
                           "a second #BEGINGLOBALHEADER (the first at " + Line(global_line) + ")");
        h.has_global = true;
        global_line = block_line = lineno;
        h.global.begin_line = lineno;
        cur = &h.global;
        state = State::kGlobal;
      } else if (m == "#ENDGLOBALHEADER") {
        if (state == State::kChannel) missing_end(lineno, "#ENDGLOBALHEADER");
        if (state != State::kGlobal)
          throw InputError(path, Line(lineno), "#ENDGLOBALHEADER only after #BEGINGLOBALHEADER", Quote(t));
        state = State::kOutside;
        cur = nullptr;
      } else if (m == "#BEGINCHANNELHEADER") {
        if (state != State::kOutside) missing_end(lineno, "#BEGINCHANNELHEADER");
        h.channels.emplace_back();
        cur = &h.channels.back();
        cur->begin_line = block_line = lineno;
        state = State::kChannel;
      } else if (m == "#ENDCHANNELHEADER") {
        if (state == State::kGlobal) missing_end(lineno, "#ENDCHANNELHEADER");
        if (state != State::kChannel)
          throw InputError(path, Line(lineno), "#ENDCHANNELHEADER only after #BEGINCHANNELHEADER", Quote(t));
        state = State::kOutside;
        cur = nullptr;
      } else {
        throw InputError(path, Line(lineno),
                         "a block marker (#BEGINGLOBALHEADER, #ENDGLOBALHEADER, #BEGINCHANNELHEADER, "
                         "#ENDCHANNELHEADER)",
                         Quote(t));
      }
      continue;
    }

    if (state == State::kOutside)
      throw InputError(path, Line(lineno),
                       "#BEGINGLOBALHEADER or #BEGINCHANNELHEADER (KEY,VALUE lines belong inside a block)", Quote(t));
    const size_t comma = t.find(',');
    const std::string key_text = Trim(t.substr(0, comma == std::string::npos ? t.size() : comma));
    const bool digits = !key_text.empty() && key_text.size() <= 9 &&
                        std::all_of(key_text.begin(), key_text.end(),
                                    [](char c) { return std::isdigit(static_cast<unsigned char>(c)); });
    if (comma == std::string::npos || !digits)
      throw InputError(path, Line(lineno), "a KEY,VALUE line with a numeric key", Quote(t));
    const int key = std::stoi(key_text);
    Entry e{Trim(std::string_view(t).substr(comma + 1)), lineno};
    auto [it, inserted] = cur->keys.emplace(key, e);
    if (!inserted)
      throw InputError(path, Line(lineno) + " (key " + std::to_string(key) + ")",
                       "each key once per block (" + block_desc() + ")",
                       "key " + std::to_string(key) + " again; first at " + Line(it->second.line));
  }
  if (state != State::kOutside) missing_end(0, "");
  return h;
}

// ---------------------------------------------------------------------------
// Channels from header blocks

struct Pending {
  DatChannel ch;
  const RawBlock* block = nullptr;
  long long first = 1;  // key 221
  bool has_first = false;
  fs::path bin;  // resolved binary file
};

std::string KeyPos(const Entry& e, int key, const std::string& name) {
  std::string s = Line(e.line) + " (key " + std::to_string(key);
  if (!name.empty()) s += ", channel " + Quote(name);
  return s + ")";
}

// The channel file named in key 211, next to the header: exact name first, then a
// unique case-insensitive match (headers written on Windows often differ in case).
std::optional<fs::path> ResolveChannelFile(const fs::path& dir, const std::string& name, std::string& why) {
  std::string base = name;
  const size_t slash = base.find_last_of("/\\");
  if (slash != std::string::npos) base = base.substr(slash + 1);
  const fs::path exact = dir / base;
  std::error_code ec;
  if (fs::is_regular_file(exact, ec)) return exact;
  if (fs::exists(exact, ec)) {
    why = "not a regular file";
    return std::nullopt;
  }
  std::vector<fs::path> hits;
  for (const auto& de : fs::directory_iterator(dir, ec)) {
    if (Lower(de.path().filename().string()) == Lower(base) && de.is_regular_file(ec)) hits.push_back(de.path());
  }
  if (hits.size() == 1) return hits[0];
  why = hits.empty() ? "no such file" : "several files match it when case is ignored";
  return std::nullopt;
}

struct Decoder {
  DatType type;
  bool swap;
  double operator()(const unsigned char* p) const {
    unsigned char b[8];
    const int n = DatTypeSize(type);
    std::memcpy(b, p, n);
    if (swap) std::reverse(b, b + n);
    switch (type) {
      case DatType::kReal32: {
        float f;
        std::memcpy(&f, b, 4);
        return f;
      }
      case DatType::kReal64: {
        double d;
        std::memcpy(&d, b, 8);
        return d;
      }
      case DatType::kInt16: {
        int16_t v;
        std::memcpy(&v, b, 2);
        return v;
      }
      case DatType::kInt32: {
        int32_t v;
        std::memcpy(&v, b, 4);
        return v;
      }
    }
    return 0.0;
  }
};

// The invalid marker as it looks after rounding to the channel's type (nullopt: the
// type cannot hold it).
std::optional<double> MarkerIn(DatType t, double marker) {
  if (std::isnan(marker)) return std::nullopt;
  switch (t) {
    case DatType::kReal32:
      if (std::fabs(marker) > FLT_MAX) return std::nullopt;
      return static_cast<double>(static_cast<float>(marker));
    case DatType::kReal64:
      return marker;
    case DatType::kInt16:
      if (marker != std::trunc(marker) || marker < INT16_MIN || marker > INT16_MAX) return std::nullopt;
      return marker;
    case DatType::kInt32:
      if (marker != std::trunc(marker) || marker < INT32_MIN || marker > INT32_MAX) return std::nullopt;
      return marker;
  }
  return std::nullopt;
}

// One binary file and the explicit channels that name it.
struct Group {
  std::string header_name;  // key 211 of its first channel
  fs::path bin;
  std::vector<Pending*> members;
};

void ReadGroup(const std::string& dat, Group& g, ByteOrder order, double marker) {
  const std::string bin = g.bin.string();
  Pending& first = *g.members.front();
  const std::string storage = Upper(first.ch.storage);
  const DatType type = first.ch.type;
  const long long size = DatTypeSize(type);
  const std::string& name0 = first.ch.name;

  // Same storage and type for every channel of the file.
  for (Pending* p : g.members) {
    if (Upper(p->ch.storage) != storage)
      throw InputError(dat, KeyPos(*p->block->Get(213), 213, p->ch.name),
                       "the storage of channel " + Quote(name0) + " (" + first.ch.storage +
                           "), which shares the channel file " + g.header_name,
                       p->ch.storage);
    if (p->ch.type != type)
      throw InputError(dat, KeyPos(*p->block->Get(214), 214, p->ch.name),
                       "the data type of channel " + Quote(name0) + " (" + DatTypeName(type) +
                           "), which shares the channel file " + g.header_name +
                           " (mixed types in one file are not supported)",
                       DatTypeName(p->ch.type));
    if (!p->has_first && g.members.size() > 1)
      throw InputError(dat, Line(p->block->begin_line) + " (channel " + Quote(p->ch.name) + ")",
                       "key 221 (where the values start): the channel file " + g.header_name + " is shared by " +
                           std::to_string(g.members.size()) + " channels",
                       "none");
  }

  bool ok = false;
  const std::string bytes = ReadWhole(bin, ok);
  if (!ok) throw InputError(bin, "channel " + Quote(name0), "a readable channel file", "cannot read it");
  const long long fsize = static_cast<long long>(bytes.size());

  // Offset in bytes of value i of each member, as offset = base + i * stride.
  struct Layout {
    Pending* p;
    __int128 base, stride;
  };
  std::vector<Layout> lay;
  __int128 need = 0;  // the file size the header describes
  std::string reading;
  // The size the other storage reading would give (for a hint), -1 if none.
  __int128 other = -1;
  long long total_count = 0;
  bool equal_counts = true;
  for (Pending* p : g.members) {
    total_count += p->ch.count;
    equal_counts = equal_counts && p->ch.count == first.ch.count;
  }

  if (storage == "CHANNEL") {
    for (Pending* p : g.members) {
      if (const Entry* e = p->block->Get(222)) {
        long long v = 0;
        if (!ParseInt(e->value, v) || (v != 0 && v != 1))
          throw InputError(dat, KeyPos(*e, 222, p->ch.name),
                           "0 or 1 (values stored contiguously) with CHANNEL storage; other meanings of key 222 "
                           "are not interpreted",
                           Quote(e->value));
      }
      const __int128 base = static_cast<__int128>(p->first - 1) * size;
      lay.push_back({p, base, size});
      if (p->ch.count > 0) need = std::max(need, base + static_cast<__int128>(p->ch.count) * size);
    }
    std::vector<Layout> sorted = lay;
    std::sort(sorted.begin(), sorted.end(), [](const Layout& a, const Layout& b) { return a.base < b.base; });
    for (size_t i = 1; i < sorted.size(); ++i) {
      const Layout& a = sorted[i - 1];
      const Layout& b = sorted[i];
      const __int128 a_end = a.base + static_cast<__int128>(a.p->ch.count) * size;
      if (b.p->ch.count > 0 && a.p->ch.count > 0 && b.base < a_end)
        throw InputError(bin, "channel " + Quote(b.p->ch.name) + ", byte offset " + std::to_string((long long)b.base),
                         "values that do not overlap those of channel " + Quote(a.p->ch.name) + " (bytes " +
                             std::to_string((long long)a.base) + " to " + std::to_string((long long)a_end) +
                             ") with CHANNEL storage (key 221 = 1-based value index)",
                         "221," + std::to_string(b.p->first) + " inside them" +
                             (equal_counts ? "; the 221 values look like BLOCK record positions" : ""));
    }
    reading = "CHANNEL storage";
    if (equal_counts) other = static_cast<__int128>(first.ch.count) * size * static_cast<long long>(g.members.size());
  } else if (storage == "BLOCK") {
    long long width = static_cast<long long>(g.members.size());
    const Entry* width_entry = nullptr;
    for (Pending* p : g.members) {
      if (p->ch.count != first.ch.count)
        throw InputError(dat, KeyPos(*p->block->Get(220), 220, p->ch.name),
                         "the number of values of channel " + Quote(name0) + " (" + std::to_string(first.ch.count) +
                             "): channels sharing a BLOCK (record-wise) file have one value per record",
                         std::to_string(p->ch.count));
      if (const Entry* e = p->block->Get(222)) {
        long long v = 0;
        if (!ParseInt(e->value, v) || v < static_cast<long long>(g.members.size()))
          throw InputError(dat, KeyPos(*e, 222, p->ch.name),
                           "the record width in values with BLOCK storage, at least the " +
                               std::to_string(g.members.size()) + " channels that share " + g.header_name,
                           Quote(e->value));
        if (width_entry && v != width)
          throw InputError(dat, KeyPos(*e, 222, p->ch.name),
                           "the record width given for channel " + Quote(name0) + " (" + std::to_string(width) + ")",
                           std::to_string(v));
        width = v;
        width_entry = e;
      }
    }
    std::map<long long, Pending*> at;
    for (Pending* p : g.members) {
      const Entry* e = p->block->Get(221);
      if (p->first > width)
        throw InputError(dat, e ? KeyPos(*e, 221, p->ch.name) : Line(p->block->begin_line),
                         "a 1-based position within a record of " + std::to_string(width) + " values (1.." +
                             std::to_string(width) + ") with BLOCK storage; byte offsets are not interpreted",
                         std::to_string(p->first));
      auto [it, inserted] = at.emplace(p->first, p);
      if (!inserted)
        throw InputError(dat, e ? KeyPos(*e, 221, p->ch.name) : Line(p->block->begin_line),
                         "a record position not used by another channel",
                         std::to_string(p->first) + ", also channel " + Quote(it->second->ch.name));
      lay.push_back({p, static_cast<__int128>(p->first - 1) * size, static_cast<__int128>(width) * size});
    }
    need = static_cast<__int128>(first.ch.count) * width * size;
    reading = "BLOCK storage, records of " + std::to_string(width) + " values";
    other = static_cast<__int128>(total_count) * size;
  } else {
    throw InputError(dat, KeyPos(*first.block->Get(213), 213, name0), "storage CHANNEL or BLOCK",
                     Quote(first.ch.storage));
  }

  auto describe = [&](const Layout& l) {
    return std::to_string(l.p->ch.count) + " values of " + DatTypeName(type) + " (220," +
           std::to_string(l.p->ch.count) + "; 221," + std::to_string(l.p->first) + "; " + reading + ")";
  };
  const std::string hint =
      (other >= 0 && other == fsize && other != need)
          ? std::string("; that size fits ") + (storage == "CHANNEL" ? "BLOCK" : "CHANNEL") + " storage instead"
          : "";

  if (need > fsize) {
    // The first value that is not in the file, over all channels.
    const Layout* worst = nullptr;
    __int128 worst_off = 0;
    for (const Layout& l : lay) {
      const long long n = l.p->ch.count;
      if (n == 0) continue;
      long long i;  // first missing value index
      if (fsize < l.base + size) {
        i = 0;
      } else {
        i = static_cast<long long>((fsize - l.base - size) / l.stride) + 1;
      }
      if (i >= n) continue;
      const __int128 off = l.base + static_cast<__int128>(i) * l.stride;
      if (!worst || off < worst_off) {
        worst = &l;
        worst_off = off;
      }
    }
    if (!worst) {  // only undescribed record positions are missing
      worst = &lay.back();
      worst_off = fsize;
    }
    throw InputError(bin,
                     "channel " + Quote(worst->p->ch.name) + ", byte offset " + std::to_string((long long)worst_off),
                     describe(*worst) + ", a file of " + std::to_string((long long)need) + " bytes",
                     "the file ends at " + std::to_string(fsize) + " bytes" + hint);
  }
  if (need < fsize) {
    std::string names;
    for (Pending* p : g.members) names += (names.empty() ? "" : ", ") + Quote(p->ch.name);
    throw InputError(
        bin, "byte offset " + std::to_string((long long)need) + " (after channels " + names + ")",
        "a file of exactly " + std::to_string((long long)need) + " bytes as the header describes (" + reading + ")",
        std::to_string(fsize) + " bytes, " + std::to_string((long long)(fsize - need)) + " not accounted for" + hint);
  }

  const Decoder dec{type, order != HostOrder()};
  const std::optional<double> mk = MarkerIn(type, marker);
  const auto* data = reinterpret_cast<const unsigned char*>(bytes.data());
  for (const Layout& l : lay) {
    DatChannel& ch = l.p->ch;
    ch.values.resize(static_cast<size_t>(ch.count));
    for (long long i = 0; i < ch.count; ++i) {
      ch.values[static_cast<size_t>(i)] = dec(data + static_cast<long long>(l.base + i * l.stride));
    }
    if (mk) ch.has_invalid = ch.has_invalid || std::find(ch.values.begin(), ch.values.end(), *mk) != ch.values.end();
  }
}

}  // namespace

// ---------------------------------------------------------------------------

const DatChannel& DatFile::Channel(const std::string& name) const {
  const DatChannel* hit = nullptr;
  for (const DatChannel& c : channels) {
    if (c.name != name) continue;
    if (hit) throw InputError(path, "channel " + Quote(name), "a unique channel name", "several channels of that name");
    hit = &c;
  }
  if (hit) return *hit;
  std::string names;
  for (const DatChannel& c : channels) names += (names.empty() ? "" : ", ") + Quote(c.name);
  throw InputError(path, "channel " + Quote(name), "a channel named " + Quote(name),
                   names.empty() ? "no channels" : "channels " + names);
}

DatFile ReadDat(const std::string& path) {
  bool ok = false;
  const std::string text = ReadWhole(path, ok);
  if (!ok) throw InputError(path, "", "a readable DIAdem DAT header file", "cannot open it");
  const RawHeader h = ParseHeaderText(path, text);

  DatFile out;
  out.path = path;
  for (const auto& [k, e] : h.global.keys) out.global[k] = e.value;

  out.invalid_value = std::numeric_limits<double>::quiet_NaN();
  if (const Entry* e = h.global.Get(111)) {
    double v = 0;
    if (!ParseReal(e->value, v))
      throw InputError(path, KeyPos(*e, 111, ""), "a number (the value that marks an invalid sample)", Quote(e->value));
    out.invalid_value = v;
  }
  std::optional<ByteOrder> order;
  if (const Entry* e = h.global.Get(112)) {
    order = OrderFromName(e->value);
    if (!order)
      throw InputError(path, KeyPos(*e, 112, ""), "byte order 'High -> Low' or 'Low -> High'", Quote(e->value));
  }
  out.order = order.value_or(ByteOrder::kLittle);

  std::vector<Pending> pend(h.channels.size());
  for (size_t ci = 0; ci < h.channels.size(); ++ci) {
    const RawBlock& b = h.channels[ci];
    Pending& p = pend[ci];
    p.block = &b;
    DatChannel& ch = p.ch;
    const std::string block_pos = Line(b.begin_line);

    const Entry* name = b.Get(200);
    if (!name || name->value.empty())
      throw InputError(path, block_pos + " (channel block)", "key 200 (channel name)", name ? "an empty name" : "none");
    ch.name = name->value;
    if (const Entry* e = b.Get(201)) ch.comment = e->value;
    if (const Entry* e = b.Get(202)) ch.unit = e->value;
    const std::string chpos = block_pos + " (channel " + Quote(ch.name) + ")";
    auto require = [&](int key, const char* what) -> const Entry& {
      const Entry* e = b.Get(key);
      if (!e) throw InputError(path, chpos, "key " + std::to_string(key) + " (" + what + ")", "none");
      return *e;
    };

    const Entry& kind = require(210, "channel type");
    const std::string k = Upper(kind.value);
    if (k == "EXPLIZIT" || k == "EXPLICIT") {
      ch.implicit = false;
    } else if (k == "IMPLIZIT" || k == "IMPLICIT") {
      ch.implicit = true;
    } else {
      throw InputError(path, KeyPos(kind, 210, ch.name), "channel type EXPLIZIT/EXPLICIT or IMPLIZIT/IMPLICIT",
                       Quote(kind.value));
    }

    const Entry& count = require(220, "number of values");
    if (!ParseInt(count.value, ch.count) || ch.count < 0)
      throw InputError(path, KeyPos(count, 220, ch.name), "a non-negative integer number of values",
                       Quote(count.value));

    if (const Entry* e = b.Get(214)) {
      const auto t = TypeFromName(e->value);
      if (!t)
        throw InputError(path, KeyPos(*e, 214, ch.name), "data type REAL32, REAL64, INT16 or INT32", Quote(e->value));
      ch.type = *t;
    } else if (!ch.implicit) {
      require(214, "data type");
    }
    if (const Entry* e = b.Get(213)) {
      const std::string s = Upper(e->value);
      if (s != "CHANNEL" && s != "BLOCK")
        throw InputError(path, KeyPos(*e, 213, ch.name), "storage CHANNEL or BLOCK", Quote(e->value));
      ch.storage = e->value;
    } else if (!ch.implicit) {
      require(213, "storage method");
    }
    if (const Entry* e = b.Get(252)) {
      const std::string s = Upper(e->value);
      if (s == "YES" || s == "JA") {
        ch.has_invalid = true;
      } else if (s != "NO" && s != "NEIN" && !s.empty()) {
        throw InputError(path, KeyPos(*e, 252, ch.name), "YES or NO (whether invalid values occur)", Quote(e->value));
      }
    }

    if (ch.implicit) {
      const Entry& s = require(240, "start value");
      const Entry& w = require(241, "step width");
      if (!ParseReal(s.value, ch.start))
        throw InputError(path, KeyPos(s, 240, ch.name), "a finite number (start value)", Quote(s.value));
      if (!ParseReal(w.value, ch.step))
        throw InputError(path, KeyPos(w, 241, ch.name), "a finite number (step width)", Quote(w.value));
      if (ch.count > kMaxImplicitCount)
        throw InputError(path, KeyPos(count, 220, ch.name),
                         "at most " + std::to_string(kMaxImplicitCount) + " values for an implicit channel",
                         count.value);
      if (const Entry* e = b.Get(211)) ch.file = e->value;
      ch.values.resize(static_cast<size_t>(ch.count));
      for (long long i = 0; i < ch.count; ++i)
        ch.values[static_cast<size_t>(i)] = ch.start + static_cast<double>(i) * ch.step;
      continue;
    }

    // Explicit: values in a binary file.
    const Entry& file = require(211, "name of the channel file");
    if (file.value.empty())
      throw InputError(path, KeyPos(file, 211, ch.name), "the name of the channel file", "an empty value");
    ch.file = file.value;
    if (const Entry* e = b.Get(221)) {
      if (!ParseInt(e->value, p.first) || p.first < 1)
        throw InputError(path, KeyPos(*e, 221, ch.name),
                         "a 1-based value index (an integer >= 1); 0-based or byte-offset conventions are not "
                         "interpreted",
                         Quote(e->value));
      p.has_first = true;
    }
    // 240/241 on explicit channels would be a linear scaling, which DIADEM.md does not
    // describe: accept only values that leave the stored numbers unchanged.
    if (const Entry* e = b.Get(240)) {
      double v = 0;
      if (!ParseReal(e->value, v) || v != 0.0)
        throw InputError(path, KeyPos(*e, 240, ch.name),
                         "0 for an explicit channel (an offset applied to stored values is not interpreted)",
                         Quote(e->value));
    }
    if (const Entry* e = b.Get(241)) {
      double v = 0;
      if (!ParseReal(e->value, v) || (v != 0.0 && v != 1.0))
        throw InputError(path, KeyPos(*e, 241, ch.name),
                         "1 (or 0, unused) for an explicit channel (a factor applied to stored values is not "
                         "interpreted)",
                         Quote(e->value));
    }
    if (!order)
      throw InputError(path, h.has_global ? Line(h.global.begin_line) + " (global header)" : "global header",
                       "key 112 (byte order 'High -> Low' or 'Low -> High'), needed for the channel file of channel " +
                           Quote(ch.name),
                       "none");
    const fs::path dir = fs::path(path).has_parent_path() ? fs::path(path).parent_path() : fs::path(".");
    std::string why;
    const auto bin = ResolveChannelFile(dir, ch.file, why);
    if (!bin)
      throw InputError(path, KeyPos(file, 211, ch.name),
                       "the channel file " + (dir / fs::path(ch.file).filename()).string() + " next to the header",
                       why);
    p.bin = *bin;
  }

  // Explicit channels grouped by their binary file, in header order.
  std::vector<Group> groups;
  for (Pending& p : pend) {
    if (p.ch.implicit) continue;
    auto it = std::find_if(groups.begin(), groups.end(), [&](const Group& g) {
      std::error_code ec;
      return g.bin == p.bin || fs::equivalent(g.bin, p.bin, ec);
    });
    if (it == groups.end()) {
      groups.push_back({p.ch.file, p.bin, {}});
      it = groups.end() - 1;
    }
    it->members.push_back(&p);
  }
  for (Group& g : groups) ReadGroup(path, g, out.order, out.invalid_value);

  out.channels.reserve(pend.size());
  for (Pending& p : pend) out.channels.push_back(std::move(p.ch));
  return out;
}

// ---------------------------------------------------------------------------
// Writer

namespace {

void PutValue(std::string& out, double v, DatType t, bool swap) {
  unsigned char b[8];
  const int n = DatTypeSize(t);
  switch (t) {
    case DatType::kReal32: {
      const float f = static_cast<float>(v);
      std::memcpy(b, &f, 4);
      break;
    }
    case DatType::kReal64:
      std::memcpy(b, &v, 8);
      break;
    case DatType::kInt16: {
      const int16_t x = static_cast<int16_t>(v);
      std::memcpy(b, &x, 2);
      break;
    }
    case DatType::kInt32: {
      const int32_t x = static_cast<int32_t>(v);
      std::memcpy(b, &x, 4);
      break;
    }
  }
  if (swap) std::reverse(b, b + n);
  out.append(reinterpret_cast<const char*>(b), n);
}

// The value as the channel's type stores it, or nullopt if it cannot.
std::optional<double> Convert(double v, DatType t) {
  switch (t) {
    case DatType::kReal64:
      return v;
    case DatType::kReal32:
      if (std::isfinite(v) && std::fabs(v) > FLT_MAX) return std::nullopt;
      return static_cast<double>(static_cast<float>(v));
    case DatType::kInt16:
      if (!std::isfinite(v) || v != std::trunc(v) || v < INT16_MIN || v > INT16_MAX) return std::nullopt;
      return v;
    case DatType::kInt32:
      if (!std::isfinite(v) || v != std::trunc(v) || v < INT32_MIN || v > INT32_MAX) return std::nullopt;
      return v;
  }
  return std::nullopt;
}

bool HasLineBreak(const std::string& s) {
  return s.find_first_of("\r\n") != std::string::npos;
}

struct Staged {
  fs::path tmp, target;
};

// Stages every file as a temporary next to its target, then renames them all into
// place; any failure while staging removes the temporaries and leaves the targets as
// they were.
void WriteAllAtomic(const std::vector<std::pair<fs::path, std::string>>& files) {
  std::vector<Staged> staged;
  auto cleanup = [&](size_t from) {
    for (size_t i = from; i < staged.size(); ++i) {
      std::error_code ec;
      fs::remove(staged[i].tmp, ec);
    }
  };
  for (const auto& [target, content] : files) {
    std::error_code ec;
    if (fs::exists(target, ec) && !fs::is_regular_file(target, ec)) {
      cleanup(0);
      throw std::runtime_error("cannot write " + target.string() + " (it exists and is not a regular file)");
    }
  }
  static std::atomic<unsigned> serial{0};
  for (const auto& [target, content] : files) {
    const fs::path dir = target.has_parent_path() ? target.parent_path() : fs::path(".");
    const fs::path tmp =
        dir / ("." + target.filename().string() + ".tmp" + std::to_string(::getpid()) + "_" + std::to_string(serial++));
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    if (!f) {
      cleanup(0);
      throw std::runtime_error("cannot write " + target.string() + " (cannot create a file in " + dir.string() + ")");
    }
    staged.push_back({tmp, target});
    f.write(content.data(), static_cast<std::streamsize>(content.size()));
    f.flush();
    f.close();
    if (!f) {
      cleanup(0);
      throw std::runtime_error("cannot write " + target.string());
    }
  }
  for (size_t i = 0; i < staged.size(); ++i) {
    std::error_code ec;
    fs::rename(staged[i].tmp, staged[i].target, ec);
    if (ec) {
      cleanup(i);
      throw std::runtime_error("cannot write " + staged[i].target.string() + ": " + ec.message());
    }
  }
}

std::string DateKey(bool date) {
  const std::time_t now = std::time(nullptr);
  std::tm tm{};
  localtime_r(&now, &tm);
  char buf[32];
  std::strftime(buf, sizeof buf, date ? "%m-%d-%Y" : "%H:%M:%S", &tm);
  return buf;
}

}  // namespace

void WriteDat(const std::string& dat_path, const std::vector<DatChannel>& channels, ByteOrder order,
              const std::string& storage, const std::map<int, std::string>& extra_global) {
  auto bad = [&](const std::string& what) -> void {
    throw std::invalid_argument("WriteDat " + dat_path + ": " + what);
  };
  const std::string st = Upper(storage);
  if (st != "CHANNEL" && st != "BLOCK") bad("storage must be CHANNEL or BLOCK, not " + Quote(storage));
  const fs::path dat(dat_path);
  if (dat.filename().empty()) bad("no file name");
  const fs::path dir = dat.has_parent_path() ? dat.parent_path() : fs::path(".");

  double marker = kDefaultInvalid;
  for (const auto& [k, v] : extra_global) {
    if (k < 1 || k > 199) bad("global key " + std::to_string(k) + " is outside 1..199");
    if (k == 112) bad("global key 112 (byte order) is set by the order argument");
    if (HasLineBreak(v)) bad("global key " + std::to_string(k) + " contains a line break");
    if (k == 111 && !ParseReal(Trim(v), marker)) bad("global key 111 (invalid value) must be a finite number");
  }

  // Validate and convert everything before writing anything.
  std::vector<std::vector<double>> conv(channels.size());
  for (size_t i = 0; i < channels.size(); ++i) {
    const DatChannel& c = channels[i];
    const std::string who = "channel " + std::to_string(i + 1) + " " + Quote(c.name);
    if (c.name.empty()) bad("channel " + std::to_string(i + 1) + " has no name");
    if (HasLineBreak(c.name) || HasLineBreak(c.comment) || HasLineBreak(c.unit) || HasLineBreak(c.file))
      bad(who + ": name, comment, unit and file must be single lines");
    if (c.implicit) {
      if (c.count < 0) bad(who + ": negative count");
      if (!std::isfinite(c.start) || !std::isfinite(c.step)) bad(who + ": start and step must be finite");
      continue;
    }
    if (c.file.empty()) bad(who + ": an explicit channel needs a binary file name");
    if (c.file.find_first_of("/\\") != std::string::npos || c.file == "." || c.file == "..")
      bad(who + ": file must be a plain file name next to the header, not " + Quote(c.file));
    if (Lower(c.file) == Lower(dat.filename().string())) bad(who + ": file is the header itself");
    if (c.count != 0 && c.count != static_cast<long long>(c.values.size()))
      bad(who + ": count " + std::to_string(c.count) + " differs from the " + std::to_string(c.values.size()) +
          " values");
    std::vector<double>& out = conv[i];
    out.reserve(c.values.size());
    for (size_t j = 0; j < c.values.size(); ++j) {
      const auto v = Convert(c.values[j], c.type);
      if (!v)
        bad(who + ": value " + std::to_string(j) + " (" + Num(c.values[j]) + ") does not fit " + DatTypeName(c.type));
      out.push_back(*v);
    }
  }

  // Binary files, in order of first mention.
  struct Out {
    std::string name;
    std::vector<size_t> members;
  };
  std::vector<Out> outs;
  for (size_t i = 0; i < channels.size(); ++i) {
    const DatChannel& c = channels[i];
    if (c.implicit) continue;
    auto it = std::find_if(outs.begin(), outs.end(), [&](const Out& o) { return Lower(o.name) == Lower(c.file); });
    if (it != outs.end() && it->name != c.file)
      bad("channel files " + Quote(it->name) + " and " + Quote(c.file) + " differ only in case");
    if (it == outs.end()) {
      outs.push_back({c.file, {}});
      it = outs.end() - 1;
    }
    const DatChannel& f = channels[it->members.empty() ? i : it->members.front()];
    if (f.type != c.type)
      bad("channels " + Quote(f.name) + " and " + Quote(c.name) + " share " + Quote(c.file) +
          " but have different types");
    if (st == "BLOCK" && f.values.size() != c.values.size())
      bad("channels " + Quote(f.name) + " and " + Quote(c.name) + " share the BLOCK file " + Quote(c.file) +
          " but have different counts (" + std::to_string(f.values.size()) + ", " + std::to_string(c.values.size()) +
          ")");
    it->members.push_back(i);
  }

  const bool swap = order != HostOrder();
  std::vector<long long> first(channels.size(), 1), width(channels.size(), 0);
  std::vector<std::pair<fs::path, std::string>> files;
  for (const Out& o : outs) {
    std::string data;
    if (st == "CHANNEL") {
      size_t total = 0;
      for (size_t i : o.members) total += conv[i].size() * DatTypeSize(channels[i].type);
      data.reserve(total);
      long long at = 1;
      for (size_t i : o.members) {
        first[i] = at;
        for (double v : conv[i]) PutValue(data, v, channels[i].type, swap);
        at += static_cast<long long>(conv[i].size());
      }
    } else {
      const size_t n = conv[o.members.front()].size();
      for (size_t k = 0; k < o.members.size(); ++k) {
        first[o.members[k]] = static_cast<long long>(k) + 1;
        width[o.members[k]] = static_cast<long long>(o.members.size());
      }
      data.reserve(n * o.members.size() * DatTypeSize(channels[o.members.front()].type));
      for (size_t r = 0; r < n; ++r)
        for (size_t i : o.members) PutValue(data, conv[i][r], channels[i].type, swap);
    }
    files.emplace_back(dir / o.name, std::move(data));
  }

  // Header.
  std::map<int, std::string> global = {
      {1, "flywheel"},
      {2, "DIAdem DAT header (flywheel io/diadem)"},
      {101, dat.stem().string()},
      {104, DateKey(true)},
      {105, DateKey(false)},
      {111, Num(kDefaultInvalid)},
  };
  for (const auto& [k, v] : extra_global) global[k] = Trim(v);
  global[112] = order == ByteOrder::kBig ? "High -> Low" : "Low -> High";

  std::ostringstream h;
  h << "DIAEXTENDED  {@:ENGLISH\n\n#BEGINGLOBALHEADER\n";
  for (const auto& [k, v] : global) h << k << ',' << v << '\n';
  h << "#ENDGLOBALHEADER\n\n";
  for (size_t i = 0; i < channels.size(); ++i) {
    const DatChannel& c = channels[i];
    h << "#BEGINCHANNELHEADER\n";
    h << "200," << c.name << '\n' << "201," << c.comment << '\n' << "202," << c.unit << '\n';
    const std::optional<double> mk = MarkerIn(c.type, marker);
    if (c.implicit) {
      h << "210,IMPLICIT\n"
        << "214," << DatTypeName(c.type) << '\n'
        << "220," << c.count << '\n';
      h << "240," << Num(c.start) << '\n' << "241," << Num(c.step) << '\n';
      if (c.count > 0) {
        const double last = c.start + static_cast<double>(c.count - 1) * c.step;
        h << "250," << Num(std::min(c.start, last)) << '\n' << "251," << Num(std::max(c.start, last)) << '\n';
      }
      h << "252," << (c.has_invalid ? "YES" : "NO") << '\n';
      if (c.count > 1 && c.step > 0) h << "253,increasing\n";
      if (c.count > 1 && c.step < 0) h << "253,decreasing\n";
    } else {
      const std::vector<double>& v = conv[i];
      h << "210,EXPLICIT\n"
        << "211," << c.file << '\n'
        << "213," << st << '\n';
      h << "214," << DatTypeName(c.type) << '\n' << "220," << v.size() << '\n' << "221," << first[i] << '\n';
      if (st == "BLOCK") h << "222," << width[i] << '\n';
      bool invalid = c.has_invalid, any = false, inc = v.size() > 1, dec = v.size() > 1;
      double lo = 0, hi = 0;
      for (size_t j = 0; j < v.size(); ++j) {
        if (mk && v[j] == *mk) invalid = true;
        if (j > 0) {
          inc = inc && v[j] > v[j - 1];
          dec = dec && v[j] < v[j - 1];
        }
        if (std::isnan(v[j]) || (mk && v[j] == *mk)) continue;
        lo = any ? std::min(lo, v[j]) : v[j];
        hi = any ? std::max(hi, v[j]) : v[j];
        any = true;
      }
      if (any) h << "250," << Num(lo) << '\n' << "251," << Num(hi) << '\n';
      h << "252," << (invalid ? "YES" : "NO") << '\n';
      if (inc) h << "253,increasing\n";
      if (dec) h << "253,decreasing\n";
    }
    h << "#ENDCHANNELHEADER\n\n";
  }
  files.emplace_back(dat, h.str());  // the header last: it appears only after its data
  WriteAllAtomic(files);
}

}  // namespace flywheel
