// DIAdem DAT reader/writer (io/diadem.h): round trips with numbers checked, raw bytes
// of the binary files checked against the byte order and layout the header claims, a
// hand-written German header, every bad-input case as an InputError naming file,
// position and expectation, and no leftovers after a failed write.
#include "io/diadem.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

#include "io/errors.h"

namespace {

namespace fs = std::filesystem;
using flywheel::ByteOrder;
using flywheel::DatChannel;
using flywheel::DatFile;
using flywheel::DatType;
using flywheel::ReadDat;
using flywheel::WriteDat;

class DiademTest : public ::testing::Test {
 protected:
  void SetUp() override {
    static std::atomic<int> n{0};
    dir_ = fs::path("/tmp") / ("flywheel_diadem_test_" + std::to_string(::getpid()) + "_" + std::to_string(n++));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  std::string P(const std::string& name) const { return (dir_ / name).string(); }
  std::set<std::string> Listing() const {
    std::set<std::string> s;
    for (const auto& e : fs::directory_iterator(dir_)) s.insert(e.path().filename().string());
    return s;
  }
  fs::path dir_;
};

std::string ReadBytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

void WriteBytes(const std::string& path, const std::string& bytes) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f << bytes;
}

std::string Hex(const std::string& bytes, size_t off, size_t n) {
  static const char* d = "0123456789ABCDEF";
  std::string s;
  for (size_t i = off; i < off + n && i < bytes.size(); ++i) {
    const auto b = static_cast<unsigned char>(bytes[i]);
    if (!s.empty()) s += ' ';
    s += d[b >> 4];
    s += d[b & 15];
  }
  return s;
}

// Little-endian double as bytes, for hand-made channel files.
std::string LeDouble(double v) {
  uint64_t u = std::bit_cast<uint64_t>(v);
  std::string s;
  for (int i = 0; i < 8; ++i) s += static_cast<char>((u >> (8 * i)) & 0xFF);
  return s;
}

DatChannel Explicit(const std::string& name, DatType type, const std::string& file, std::vector<double> values,
                    const std::string& unit = "") {
  DatChannel c;
  c.name = name;
  c.unit = unit;
  c.comment = "comment of " + name;
  c.type = type;
  c.file = file;
  c.values = std::move(values);
  return c;
}

bool Contains(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}

// Runs f; requires an InputError whose file(), path() and expected() contain the
// given parts, and whose message names file and position. Returns what().
std::string CheckInputError(const std::function<void()>& f, const std::string& file_part,
                            const std::vector<std::string>& path_parts, const std::string& expected_part) {
  try {
    f();
  } catch (const flywheel::InputError& e) {
    EXPECT_TRUE(Contains(e.file(), file_part)) << "file() = " << e.file() << "; " << e.what();
    for (const std::string& p : path_parts)
      EXPECT_TRUE(Contains(e.path(), p)) << "path() = \"" << e.path() << "\" lacks \"" << p << "\"; " << e.what();
    EXPECT_TRUE(Contains(e.expected(), expected_part))
        << "expected() = \"" << e.expected() << "\" lacks \"" << expected_part << "\"; " << e.what();
    const std::string what = e.what();
    EXPECT_TRUE(Contains(what, e.file()) && Contains(what, e.path())) << what;
    return what;
  } catch (const std::exception& e) {
    ADD_FAILURE() << "expected flywheel::InputError, got: " << e.what();
    return "";
  }
  ADD_FAILURE() << "expected flywheel::InputError (" << expected_part << "), but it read";
  return "";
}

// ---------------------------------------------------------------------------
// Round trips

TEST_F(DiademTest, Real64RoundTripIsBitExact) {
  const std::vector<double> a = {0.1, 1.0 / 3.0, -1e-300, 1e300, M_PI, -0.0, 5e-324};
  const std::vector<double> b = {2.5, -7.25, 1e-10};
  WriteDat(P("r64.DAT"),
           {Explicit("a", DatType::kReal64, "r64.R64", a, "Nm"), Explicit("b", DatType::kReal64, "r64.R64", b)},
           ByteOrder::kLittle, "CHANNEL", {{101, "round trip"}});

  EXPECT_EQ(fs::file_size(P("r64.R64")), (a.size() + b.size()) * 8);
  const std::string header = ReadBytes(P("r64.DAT"));
  EXPECT_EQ(header.rfind("DIAEXTENDED  {@:ENGLISH\n", 0), 0u);
  EXPECT_TRUE(Contains(header, "\n221,8\n")) << header;  // b starts at value 8 (1-based)
  EXPECT_TRUE(Contains(header, "\n213,CHANNEL\n"));
  EXPECT_TRUE(Contains(header, "\n112,Low -> High\n"));
  EXPECT_TRUE(Contains(header, "\n101,round trip\n"));

  const DatFile f = ReadDat(P("r64.DAT"));
  EXPECT_EQ(f.order, ByteOrder::kLittle);
  EXPECT_EQ(f.invalid_value, 9.9e34);
  EXPECT_EQ(f.global.at(101), "round trip");
  EXPECT_EQ(f.global.at(1), "flywheel");
  for (int k : {2, 104, 105, 111, 112}) EXPECT_EQ(f.global.count(k), 1u) << k;
  ASSERT_EQ(f.channels.size(), 2u);
  const DatChannel& ra = f.Channel("a");
  EXPECT_EQ(ra.unit, "Nm");
  EXPECT_EQ(ra.comment, "comment of a");
  EXPECT_FALSE(ra.implicit);
  EXPECT_EQ(ra.type, DatType::kReal64);
  EXPECT_EQ(ra.file, "r64.R64");
  EXPECT_EQ(ra.storage, "CHANNEL");
  EXPECT_EQ(ra.count, 7);
  EXPECT_FALSE(ra.has_invalid);
  ASSERT_EQ(ra.values.size(), a.size());
  for (size_t i = 0; i < a.size(); ++i)
    EXPECT_EQ(std::bit_cast<uint64_t>(ra.values[i]), std::bit_cast<uint64_t>(a[i])) << i;
  EXPECT_EQ(f.Channel("b").values, b);
}

TEST_F(DiademTest, Real32RoundsToFloatAndResolvesAbout7p6MicrosecondsAt100s) {
  const std::vector<double> v = {0.1, 1.0 / 3.0, -12345.678, 100.000001, 3.0e38};
  WriteDat(P("r32.DAT"), {Explicit("v", DatType::kReal32, "r32.R32", v)}, ByteOrder::kLittle, "CHANNEL");
  EXPECT_EQ(fs::file_size(P("r32.R32")), v.size() * 4);
  const DatChannel c = ReadDat(P("r32.DAT")).Channel("v");
  EXPECT_EQ(c.type, DatType::kReal32);
  ASSERT_EQ(c.values.size(), v.size());
  for (size_t i = 0; i < v.size(); ++i) EXPECT_EQ(c.values[i], static_cast<double>(static_cast<float>(v[i]))) << i;
  EXPECT_NE(c.values[0], 0.1);
  EXPECT_NEAR(c.values[0], 0.1, 1.5e-9);  // 0.100000001490116...

  // Tooth time stamps 1 us apart near 100 s: REAL64 keeps them, REAL32 cannot.
  std::vector<double> t;
  for (int i = 0; i <= 40; ++i) t.push_back(100.0 + i * 1e-6);
  WriteDat(P("ts.DAT"),
           {Explicit("t32", DatType::kReal32, "ts.R32", t, "s"), Explicit("t64", DatType::kReal64, "ts.R64", t, "s")},
           ByteOrder::kLittle, "CHANNEL");
  const DatFile f = ReadDat(P("ts.DAT"));
  EXPECT_EQ(f.Channel("t64").values, t);
  const std::vector<double>& r = f.Channel("t32").values;
  std::set<double> distinct(r.begin(), r.end());
  ASSERT_GE(distinct.size(), 2u);
  // The float grid at 100 s: 2^-17 s = 7.62939453125e-6 s (DIADEM.md: "about 8 us").
  const double ulp = static_cast<double>(std::nextafter(100.0f, 200.0f)) - 100.0;
  EXPECT_EQ(ulp, 7.62939453125e-6);
  EXPECT_NEAR(ulp, 7.6e-6, 0.05e-6);
  for (auto it = std::next(distinct.begin()); it != distinct.end(); ++it) EXPECT_EQ(*it - *std::prev(it), ulp);
  EXPECT_LE(distinct.size(), 7u);  // 41 stamps over 40 us collapse onto ~6 grid points
  double worst = 0;
  int zero_diffs = 0;
  for (size_t i = 0; i < t.size(); ++i) {
    worst = std::max(worst, std::fabs(r[i] - t[i]));
    if (i > 0 && r[i] == r[i - 1]) ++zero_diffs;
  }
  EXPECT_LE(worst, ulp / 2);
  EXPECT_GT(worst, 3.0e-6);
  EXPECT_GT(zero_diffs, 30);  // differencing REAL32 stamps gives 0 for most 1 us intervals
  // Near 1 s the same type resolves 1.19e-7 s: the loss grows with the record length.
  EXPECT_EQ(static_cast<double>(std::nextafter(1.0f, 2.0f)) - 1.0, 1.1920928955078125e-7);
}

TEST_F(DiademTest, IntegerRoundTripAndRangeChecks) {
  const std::vector<double> i16 = {-32768, -1, 0, 1, 258, 32767};
  const std::vector<double> i32 = {-2147483648.0, -1, 0, 16909060, 2147483647.0};
  WriteDat(P("int.DAT"),
           {Explicit("i16", DatType::kInt16, "int.I16", i16), Explicit("i32", DatType::kInt32, "int.I32", i32)},
           ByteOrder::kBig, "CHANNEL");
  EXPECT_EQ(fs::file_size(P("int.I16")), i16.size() * 2);
  EXPECT_EQ(fs::file_size(P("int.I32")), i32.size() * 4);
  const DatFile f = ReadDat(P("int.DAT"));
  EXPECT_EQ(f.Channel("i16").type, DatType::kInt16);
  EXPECT_EQ(f.Channel("i16").values, i16);
  EXPECT_EQ(f.Channel("i32").type, DatType::kInt32);
  EXPECT_EQ(f.Channel("i32").values, i32);

  const auto before = Listing();
  for (const auto& [type, v] : std::vector<std::pair<DatType, double>>{{DatType::kInt16, 1.5},
                                                                       {DatType::kInt16, 40000},
                                                                       {DatType::kInt16, -32769},
                                                                       {DatType::kInt32, 3e9},
                                                                       {DatType::kInt32, NAN},
                                                                       {DatType::kReal32, 1e39}}) {
    EXPECT_THROW(WriteDat(P("bad.DAT"), {Explicit("x", type, "bad.BIN", {0, v})}, ByteOrder::kLittle, "CHANNEL"),
                 std::invalid_argument)
        << v;
  }
  EXPECT_EQ(Listing(), before);
}

TEST_F(DiademTest, ImplicitChannelsAreGenerated) {
  DatChannel time;
  time.name = "Zeit";
  time.unit = "s";
  time.implicit = true;
  time.count = 1000;
  time.start = 0.5;
  time.step = 0.001;
  std::vector<double> y(1000);
  for (int i = 0; i < 1000; ++i) y[i] = std::sin(i * 0.01);
  WriteDat(P("imp.DAT"), {time, Explicit("y", DatType::kReal64, "imp.R64", y)}, ByteOrder::kLittle, "CHANNEL");
  const std::string header = ReadBytes(P("imp.DAT"));
  for (const char* line :
       {"\n210,IMPLICIT\n", "\n220,1000\n", "\n240,0.5\n", "\n241,0.001\n", "\n250,0.5\n", "\n253,increasing\n"})
    EXPECT_TRUE(Contains(header, line)) << line << "\n" << header;
  EXPECT_EQ(Listing(), (std::set<std::string>{"imp.DAT", "imp.R64"}));  // no file for the implicit one

  const DatFile f = ReadDat(P("imp.DAT"));
  const DatChannel& t = f.Channel("Zeit");
  EXPECT_TRUE(t.implicit);
  EXPECT_EQ(t.count, 1000);
  EXPECT_EQ(t.start, 0.5);
  EXPECT_EQ(t.step, 0.001);
  ASSERT_EQ(t.values.size(), 1000u);
  for (int i = 0; i < 1000; ++i) EXPECT_EQ(t.values[i], 0.5 + i * 0.001) << i;
  EXPECT_DOUBLE_EQ(t.values.back(), 1.499);
  EXPECT_EQ(f.Channel("y").values, y);
}

TEST_F(DiademTest, BlockStorageIsRecordWise) {
  const std::vector<double> a = {1, 2, 3, 4}, b = {10, 20, 30, 40}, c = {-0.5, -1.5, -2.5, -3.5};
  const std::vector<double> p = {100, 200, 300, 400}, q = {-1, -2, -3, -4};
  WriteDat(P("blk.DAT"),
           {Explicit("a", DatType::kReal64, "blk.R64", a), Explicit("p", DatType::kInt16, "blk.I16", p),
            Explicit("b", DatType::kReal64, "blk.R64", b), Explicit("c", DatType::kReal64, "blk.R64", c),
            Explicit("q", DatType::kInt16, "blk.I16", q)},
           ByteOrder::kLittle, "BLOCK");
  const std::string r64 = ReadBytes(P("blk.R64"));
  ASSERT_EQ(r64.size(), 4u * 3u * 8u);
  // Record r holds a[r], b[r], c[r], channel after channel.
  for (int r = 0; r < 4; ++r) {
    EXPECT_EQ(r64.substr((r * 3 + 0) * 8, 8), LeDouble(a[r])) << r;
    EXPECT_EQ(r64.substr((r * 3 + 1) * 8, 8), LeDouble(b[r])) << r;
    EXPECT_EQ(r64.substr((r * 3 + 2) * 8, 8), LeDouble(c[r])) << r;
  }
  const std::string i16 = ReadBytes(P("blk.I16"));
  ASSERT_EQ(i16.size(), 4u * 2u * 2u);
  EXPECT_EQ(Hex(i16, 0, 8), "64 00 FF FF C8 00 FE FF");  // 100, -1, 200, -2
  const std::string header = ReadBytes(P("blk.DAT"));
  EXPECT_TRUE(Contains(header,
                       "200,c\n201,comment of c\n202,\n210,EXPLICIT\n211,blk.R64\n213,BLOCK\n214,REAL64\n"
                       "220,4\n221,3\n222,3\n"))
      << header;

  const DatFile f = ReadDat(P("blk.DAT"));
  EXPECT_EQ(f.Channel("a").values, a);
  EXPECT_EQ(f.Channel("b").values, b);
  EXPECT_EQ(f.Channel("c").values, c);
  EXPECT_EQ(f.Channel("p").values, p);
  EXPECT_EQ(f.Channel("q").values, q);
  EXPECT_EQ(f.Channel("b").storage, "BLOCK");

  // Channels sharing a BLOCK file need equal counts; nothing is written otherwise.
  const auto before = Listing();
  EXPECT_THROW(
      WriteDat(P("uneq.DAT"),
               {Explicit("a", DatType::kReal64, "uneq.R64", {1, 2}), Explicit("b", DatType::kReal64, "uneq.R64", {1})},
               ByteOrder::kLittle, "BLOCK"),
      std::invalid_argument);
  EXPECT_EQ(Listing(), before);
}

TEST_F(DiademTest, ByteOrderInTheFileIsTheOneTheHeaderStates) {
  for (ByteOrder order : {ByteOrder::kBig, ByteOrder::kLittle}) {
    SCOPED_TRACE(order == ByteOrder::kBig ? "big" : "little");
    const bool big = order == ByteOrder::kBig;
    for (const char* storage : {"CHANNEL", "BLOCK"}) {
      SCOPED_TRACE(storage);
      fs::remove_all(dir_);
      fs::create_directories(dir_);
      WriteDat(
          P("bo.DAT"),
          {Explicit("d", DatType::kReal64, "bo.R64", {1.0, -2.0}),
           Explicit("f", DatType::kReal32, "bo.R32", {1.0, 0.5}), Explicit("s", DatType::kInt16, "bo.I16", {258, -2}),
           Explicit("l", DatType::kInt32, "bo.I32", {16909060, -2})},
          order, storage);
      const std::string header = ReadBytes(P("bo.DAT"));
      EXPECT_TRUE(Contains(header, big ? "\n112,High -> Low\n" : "\n112,Low -> High\n")) << header;
      EXPECT_EQ(Hex(ReadBytes(P("bo.R64")), 0, 8), big ? "3F F0 00 00 00 00 00 00" : "00 00 00 00 00 00 F0 3F");
      EXPECT_EQ(Hex(ReadBytes(P("bo.R32")), 0, 4), big ? "3F 80 00 00" : "00 00 80 3F");
      EXPECT_EQ(Hex(ReadBytes(P("bo.I16")), 0, 2), big ? "01 02" : "02 01");  // 258 = 0x0102
      EXPECT_EQ(Hex(ReadBytes(P("bo.I32")), 0, 4), big ? "01 02 03 04" : "04 03 02 01");
      const DatFile f = ReadDat(P("bo.DAT"));
      EXPECT_EQ(f.order, order);
      EXPECT_EQ(f.Channel("d").values, (std::vector<double>{1.0, -2.0}));
      EXPECT_EQ(f.Channel("f").values, (std::vector<double>{1.0, 0.5}));
      EXPECT_EQ(f.Channel("s").values, (std::vector<double>{258, -2}));
      EXPECT_EQ(f.Channel("l").values, (std::vector<double>{16909060, -2}));
    }
  }
  // The reader follows key 112: the same bytes under the other order read differently.
  std::string header = ReadBytes(P("bo.DAT"));  // last written: little endian
  header.replace(header.find("112,Low -> High"), 15, "112,High -> Low");
  WriteBytes(P("bo.DAT"), header);
  const DatFile swapped = ReadDat(P("bo.DAT"));
  EXPECT_EQ(swapped.order, ByteOrder::kBig);
  EXPECT_EQ(swapped.Channel("s").values[0], 513.0);       // 0x0201
  EXPECT_EQ(swapped.Channel("l").values[0], 67305985.0);  // 0x04030201
}

TEST_F(DiademTest, HandWrittenGermanHeaderParses) {
  // As an older German DIAdem export: DIAEXTENDED line, CRLF, blank lines, keys with
  // leading blanks, German keywords, upper-case file names, big-endian INT16 records.
  const std::string header =
      "DIAEXTENDED  {@:ENGLISH\r\n"
      "\r\n"
      "#BEGINGLOBALHEADER\r\n"
      "  1,WINDOWS 32Bit\r\n"
      "  2,DIAdem 8.1\r\n"
      "101,Pruefstand Drehzahl\r\n"
      "103,Messwarte\r\n"
      "104,12-24-2003\r\n"
      "105,10:15:00\r\n"
      "111,9.9E34\r\n"
      "112,High -> Low\r\n"
      "#ENDGLOBALHEADER\r\n"
      "\r\n"
      "#BEGINCHANNELHEADER\r\n"
      "200,Zeit\r\n"
      "201,Zeitachse\r\n"
      "202,s\r\n"
      "210,IMPLIZIT\r\n"
      "213,BLOCK\r\n"
      "214,REAL64\r\n"
      "220,3\r\n"
      "240,0.0\r\n"
      "241,0.25\r\n"
      "252,NO\r\n"
      "253,increasing\r\n"
      "260,Time\r\n"
      "#ENDCHANNELHEADER\r\n"
      "\r\n"
      "#BEGINCHANNELHEADER\r\n"
      "200,Drehzahl\r\n"
      "201,Kurbelwelle\r\n"
      "202,1/min\r\n"
      "210,EXPLIZIT\r\n"
      "211,MESSUNG.I16\r\n"
      "213,BLOCK\r\n"
      "214,INT16\r\n"
      "220,3\r\n"
      "221,1\r\n"
      "222,2\r\n"
      "240,0\r\n"
      "241,1\r\n"
      "252,NO\r\n"
      "#ENDCHANNELHEADER\r\n"
      "#BEGINCHANNELHEADER\r\n"
      "200,Moment\r\n"
      "202,Nm\r\n"
      "210,EXPLIZIT\r\n"
      "211,MESSUNG.I16\r\n"
      "213,BLOCK\r\n"
      "214,INT16\r\n"
      "220,3\r\n"
      "221,2\r\n"
      "222,2\r\n"
      "252,YES\r\n"
      "#ENDCHANNELHEADER\r\n"
      "\r\n"
      "#BEGINCHANNELHEADER\r\n"
      "200,Stempel\r\n"
      "210,EXPLIZIT\r\n"
      "211,MESSUNG.R32\r\n"
      "213,CHANNEL\r\n"
      "214,REAL32\r\n"
      "220,2\r\n"
      "221,1\r\n"
      "#ENDCHANNELHEADER\r\n";
  WriteBytes(P("MESSUNG.DAT"), header);
  // Records (Drehzahl, Moment), big endian: (800, -5), (1200, 0), (1600, 7).
  WriteBytes(P("messung.i16"), std::string("\x03\x20\xFF\xFB\x04\xB0\x00\x00\x06\x40\x00\x07", 12));
  // 100.0f and 9.9e34f (the invalid marker), big endian.
  WriteBytes(P("messung.r32"), std::string("\x42\xC8\x00\x00\x79\x98\x88\x9D", 8));

  const DatFile f = ReadDat(P("MESSUNG.DAT"));
  EXPECT_EQ(f.order, ByteOrder::kBig);
  EXPECT_EQ(f.invalid_value, 9.9e34);
  EXPECT_EQ(f.global.at(1), "WINDOWS 32Bit");
  EXPECT_EQ(f.global.at(2), "DIAdem 8.1");
  EXPECT_EQ(f.global.at(104), "12-24-2003");
  EXPECT_EQ(f.global.at(112), "High -> Low");
  ASSERT_EQ(f.channels.size(), 4u);
  EXPECT_EQ(f.channels[0].name, "Zeit");
  EXPECT_TRUE(f.channels[0].implicit);
  EXPECT_EQ(f.channels[0].values, (std::vector<double>{0.0, 0.25, 0.5}));
  const DatChannel& n = f.Channel("Drehzahl");
  EXPECT_FALSE(n.implicit);
  EXPECT_EQ(n.unit, "1/min");
  EXPECT_EQ(n.comment, "Kurbelwelle");
  EXPECT_EQ(n.file, "MESSUNG.I16");
  EXPECT_EQ(n.storage, "BLOCK");
  EXPECT_EQ(n.type, DatType::kInt16);
  EXPECT_EQ(n.values, (std::vector<double>{800, 1200, 1600}));
  EXPECT_FALSE(n.has_invalid);
  EXPECT_EQ(f.Channel("Moment").values, (std::vector<double>{-5, 0, 7}));
  EXPECT_TRUE(f.Channel("Moment").has_invalid);  // 252,YES
  const DatChannel& s = f.Channel("Stempel");
  ASSERT_EQ(s.values.size(), 2u);
  EXPECT_EQ(s.values[0], 100.0);
  EXPECT_EQ(s.values[1], static_cast<double>(9.9e34f));
  EXPECT_TRUE(s.has_invalid);  // a value equals the marker 111 (as REAL32)
}

// ---------------------------------------------------------------------------
// Bad input

// A small valid set; tests replace lines (1-based) to make it bad.
class DiademBadInput : public DiademTest {
 protected:
  void SetUp() override {
    DiademTest::SetUp();
    lines_ = {
        "DIAEXTENDED  {@:ENGLISH",  // 1
        "",                         // 2
        "#BEGINGLOBALHEADER",       // 3
        "1,test",                   // 4
        "111,9.9e34",               // 5
        "112,Low -> High",          // 6
        "#ENDGLOBALHEADER",         // 7
        "",                         // 8
        "#BEGINCHANNELHEADER",      // 9
        "200,x",                    // 10
        "202,s",                    // 11
        "210,EXPLICIT",             // 12
        "211,x.R64",                // 13
        "213,CHANNEL",              // 14
        "214,REAL64",               // 15
        "220,4",                    // 16
        "221,1",                    // 17
        "#ENDCHANNELHEADER",        // 18
    };
    WriteBytes(P("x.R64"), LeDouble(1) + LeDouble(2) + LeDouble(3) + LeDouble(4));
  }
  std::string Header() {
    std::string s;
    for (const std::string& l : lines_) s += l + "\n";
    WriteBytes(P("x.DAT"), s);
    return P("x.DAT");
  }
  std::string Set(int line, const std::string& text) {
    lines_[line - 1] = text;
    return Header();
  }
  std::vector<std::string> lines_;
};

TEST_F(DiademBadInput, BaselineReads) {
  const DatFile f = ReadDat(Header());
  EXPECT_EQ(f.Channel("x").values, (std::vector<double>{1, 2, 3, 4}));
}

TEST_F(DiademBadInput, MissingChannelFile) {
  const std::string dat = Set(13, "211,gone.R64");
  const std::string what =
      CheckInputError([&] { ReadDat(dat); }, dat, {"line 13", "key 211", "channel 'x'"}, "gone.R64");
  EXPECT_TRUE(Contains(what, "no such file")) << what;
}

TEST_F(DiademBadInput, ChannelFileShorterThanHeaderSays) {
  const std::string dat = Header();
  WriteBytes(P("x.R64"), LeDouble(1) + LeDouble(2) + "\x01\x02\x03\x04");  // 20 bytes, 4 values said
  const std::string what =
      CheckInputError([&] { ReadDat(dat); }, P("x.R64"), {"channel 'x'", "byte offset 16"}, "4 values of REAL64");
  EXPECT_TRUE(Contains(what, "32 bytes")) << what;
  EXPECT_TRUE(Contains(what, "ends at 20 bytes")) << what;
}

TEST_F(DiademBadInput, BlockFileShorterNamesTheFirstMissingValue) {
  // Two channels in records of 2 values; the file stops inside record 2 (0-based),
  // after its first value: channel 'y' (position 2) is the first to run short.
  lines_.insert(lines_.end(), {"#BEGINCHANNELHEADER", "200,y", "210,EXPLICIT", "211,x.R64", "213,BLOCK", "214,REAL64",
                               "220,3", "221,2", "#ENDCHANNELHEADER"});
  lines_[13] = "213,BLOCK";  // line 14
  lines_[15] = "220,3";      // line 16
  const std::string dat = Header();
  WriteBytes(P("x.R64"), LeDouble(1) + LeDouble(10) + LeDouble(2) + LeDouble(20) + LeDouble(3));  // 40 bytes
  CheckInputError([&] { ReadDat(dat); }, P("x.R64"), {"channel 'y'", "byte offset 40"}, "3 values of REAL64");
  // Complete, it reads record-wise.
  WriteBytes(P("x.R64"), LeDouble(1) + LeDouble(10) + LeDouble(2) + LeDouble(20) + LeDouble(3) + LeDouble(30));
  const DatFile f = ReadDat(dat);
  EXPECT_EQ(f.Channel("x").values, (std::vector<double>{1, 2, 3}));
  EXPECT_EQ(f.Channel("y").values, (std::vector<double>{10, 20, 30}));
}

TEST_F(DiademBadInput, MissingEndChannelHeader) {
  lines_.pop_back();  // no #ENDCHANNELHEADER at all
  const std::string dat = Header();
  const std::string what = CheckInputError([&] { ReadDat(dat); }, dat, {"line 17"}, "#ENDCHANNELHEADER");
  EXPECT_TRUE(Contains(what, "opened at line 9")) << what;
  EXPECT_TRUE(Contains(what, "channel 'x'")) << what;
  EXPECT_TRUE(Contains(what, "end of file")) << what;

  // ... or a second block starts before the first is closed.
  lines_.insert(lines_.end(), {"#BEGINCHANNELHEADER", "200,y", "#ENDCHANNELHEADER"});
  const std::string dat2 = Header();
  const std::string what2 = CheckInputError([&] { ReadDat(dat2); }, dat2, {"line 18"}, "#ENDCHANNELHEADER");
  EXPECT_TRUE(Contains(what2, "opened at line 9")) << what2;
}

TEST_F(DiademBadInput, NonNumericCount) {
  for (const char* bad : {"220,four", "220,12abc", "220,", "220,-3", "220,4.0"}) {
    SCOPED_TRACE(bad);
    const std::string dat = Set(16, bad);
    CheckInputError([&] { ReadDat(dat); }, dat, {"line 16", "key 220", "channel 'x'"}, "non-negative integer");
  }
}

TEST_F(DiademBadInput, UnknownDataType) {
  for (const char* bad : {"214,REAL128", "214,WORD8", "214,"}) {
    SCOPED_TRACE(bad);
    const std::string dat = Set(15, bad);
    const std::string what = CheckInputError([&] { ReadDat(dat); }, dat, {"line 15", "key 214", "channel 'x'"},
                                             "REAL32, REAL64, INT16 or INT32");
    EXPECT_TRUE(Contains(what, std::string(bad).substr(4))) << what;
  }
  lines_.erase(lines_.begin() + 14);  // no 214 at all
  const std::string dat = Header();
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 9", "channel 'x'"}, "key 214");
}

TEST_F(DiademBadInput, UnknownStorageChannelTypeAndByteOrder) {
  std::string dat = Set(14, "213,ROWWISE");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 14", "key 213"}, "CHANNEL or BLOCK");
  Set(14, "213,CHANNEL");
  dat = Set(12, "210,NUMERISCH");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 12", "key 210"}, "EXPLIZIT/EXPLICIT or IMPLIZIT/IMPLICIT");
  Set(12, "210,EXPLIZIT");
  dat = Set(6, "112,Middle -> Out");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 6", "key 112"}, "'High -> Low' or 'Low -> High'");
  lines_.erase(lines_.begin() + 5);  // no 112 at all, but binary data to read
  dat = Header();
  CheckInputError([&] { ReadDat(dat); }, dat, {"global header"}, "key 112");
  dat = Set(5, "111,lots");  // was line 5 = 111 (after the erase still line 5)
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 5", "key 111"}, "a number");
}

TEST_F(DiademBadInput, StartIndexConventionsThatCannotBeInterpreted) {
  // 0-based / byte offsets are rejected, not guessed.
  std::string dat = Set(17, "221,0");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 17", "key 221"}, "1-based value index");
  // 221 as a 1-based byte offset (e.g. 9 = second REAL64) runs past the end.
  dat = Set(17, "221,9");
  CheckInputError([&] { ReadDat(dat); }, P("x.R64"), {"channel 'x'", "byte offset 64"}, "221,9");
  Set(17, "221,1");
  dat = Set(16, "220,3");  // the file holds 4 values: 8 bytes not accounted for
  const std::string what = CheckInputError([&] { ReadDat(dat); }, P("x.R64"), {"byte offset 24"}, "exactly 24 bytes");
  EXPECT_TRUE(Contains(what, "32 bytes")) << what;
  Set(16, "220,4");
  dat = Set(14, "213,CHANNEL\n222,7");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 15", "key 222"}, "0 or 1");
}

TEST_F(DiademBadInput, StorageReadingsCheckedAgainstEachOther) {
  // Record-wise data labelled CHANNEL: 221 values 1 and 2 make the channels overlap.
  lines_.insert(lines_.end(), {"#BEGINCHANNELHEADER", "200,y", "210,EXPLICIT", "211,x.R64", "213,CHANNEL", "214,REAL64",
                               "220,2", "221,2", "#ENDCHANNELHEADER"});
  Set(16, "220,2");
  std::string dat = Header();
  std::string what = CheckInputError([&] { ReadDat(dat); }, P("x.R64"), {"channel 'y'", "byte offset 8"}, "overlap");
  EXPECT_TRUE(Contains(what, "BLOCK")) << what;
  // Channel-wise data labelled BLOCK: 221 = 3 is outside a record of 2 values.
  lines_[13] = "213,BLOCK";
  lines_[22] = "213,BLOCK";
  lines_[25] = "221,3";
  dat = Header();
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 26", "key 221", "channel 'y'"}, "position within a record of 2");
  // Channels sharing a BLOCK file need equal counts.
  lines_[25] = "221,2";
  lines_[15] = "220,4";
  dat = Header();
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 25", "key 220", "channel 'y'"},
                  "the number of values of channel 'x'");
  // A BLOCK file whose size fits the CHANNEL reading instead gets a hint: records of
  // 3 values (222,3) would need 48 bytes, two channels of 2 values fill the 32.
  lines_[15] = "220,2";
  lines_[16] = "221,1\n222,3";
  dat = Header();
  what = CheckInputError([&] { ReadDat(dat); }, P("x.R64"), {"channel 'y'", "byte offset 32"}, "a file of 48 bytes");
  EXPECT_TRUE(Contains(what, "fits CHANNEL storage")) << what;
}

TEST_F(DiademBadInput, StructureErrors) {
  std::string dat = Set(2, "4,outside");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 2"}, "#BEGINGLOBALHEADER or #BEGINCHANNELHEADER");
  Set(2, "");
  dat = Set(11, "unit s");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 11"}, "KEY,VALUE");
  dat = Set(11, "2x2,s");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 11"}, "numeric key");
  dat = Set(11, "200,again");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 11", "key 200"}, "each key once");
  dat = Set(11, "#ENDGLOBALHEADER");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 11"}, "#ENDCHANNELHEADER");
  dat = Set(11, "DIAEXTENDED  {@:ENGLISH");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 11"}, "first line");
  dat = Set(11, "240,0.5");
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 11", "key 240"},
                  "offset applied to stored values is not interpreted");
  dat = Set(11, "202,s");
  CheckInputError([&] { ReadDat(P("nope.DAT")); }, P("nope.DAT"), {}, "readable DIAdem DAT header");
  const DatFile f = ReadDat(dat);
  CheckInputError([&] { f.Channel("speed"); }, dat, {"channel 'speed'"}, "a channel named 'speed'");
}

TEST_F(DiademBadInput, ImplicitChannelNeedsStartAndStep) {
  lines_ = {"#BEGINGLOBALHEADER", "#ENDGLOBALHEADER", "#BEGINCHANNELHEADER", "200,t", "210,IMPLIZIT", "220,5", "240,0",
            "241,zwei",           "#ENDCHANNELHEADER"};
  std::string dat = Header();
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 8", "key 241", "channel 't'"}, "finite number");
  lines_.erase(lines_.begin() + 7);
  dat = Header();
  CheckInputError([&] { ReadDat(dat); }, dat, {"line 3", "channel 't'"}, "key 241");
  lines_.insert(lines_.begin() + 7, "241,2");
  const DatFile f = ReadDat(Header());  // no 112 needed without binary data
  EXPECT_EQ(f.Channel("t").values, (std::vector<double>{0, 2, 4, 6, 8}));
  EXPECT_TRUE(std::isnan(f.invalid_value));
}

// ---------------------------------------------------------------------------
// Failed writes leave nothing behind

TEST_F(DiademTest, FailedWriteLeavesNothingBehind) {
  // Into a directory that does not exist.
  const fs::path missing = dir_ / "no" / "such" / "dir";
  EXPECT_THROW(WriteDat((missing / "a.DAT").string(), {Explicit("x", DatType::kReal64, "a.R64", {1, 2})},
                        ByteOrder::kLittle, "CHANNEL"),
               std::runtime_error);
  EXPECT_FALSE(fs::exists(dir_ / "no"));

  // Over an existing set, failing while staging the second channel file (its
  // temporary name is too long for the file system): the first staged file is
  // removed again and the old set is untouched.
  WriteDat(P("set.DAT"), {Explicit("x", DatType::kReal64, "set.R64", {1, 2})}, ByteOrder::kLittle, "CHANNEL");
  const auto before = Listing();
  const std::string old_header = ReadBytes(P("set.DAT"));
  const std::string old_data = ReadBytes(P("set.R64"));
  const std::string long_name = std::string(250, 'L') + ".R32";
  try {
    WriteDat(P("set.DAT"),
             {Explicit("x", DatType::kReal64, "set.R64", {7, 8, 9}), Explicit("y", DatType::kReal32, long_name, {1})},
             ByteOrder::kBig, "CHANNEL");
    ADD_FAILURE() << "the write should have failed";
  } catch (const std::runtime_error& e) {
    EXPECT_TRUE(Contains(e.what(), long_name)) << e.what();
  }
  EXPECT_EQ(Listing(), before);
  EXPECT_EQ(ReadBytes(P("set.DAT")), old_header);
  EXPECT_EQ(ReadBytes(P("set.R64")), old_data);
  EXPECT_EQ(ReadDat(P("set.DAT")).Channel("x").values, (std::vector<double>{1, 2}));

  // A target that is a directory: refused before anything is staged.
  fs::create_directories(dir_ / "blocked.R64");
  EXPECT_THROW(
      WriteDat(P("blocked.DAT"), {Explicit("x", DatType::kReal64, "blocked.R64", {1})}, ByteOrder::kLittle, "CHANNEL"),
      std::runtime_error);
  EXPECT_FALSE(fs::exists(P("blocked.DAT")));
  EXPECT_EQ(Listing().size(), before.size() + 1);

  // Unusable arguments: nothing written.
  EXPECT_THROW(WriteDat(P("z.DAT"), {Explicit("x", DatType::kReal64, "z.R64", {1})}, ByteOrder::kLittle, "ROWS"),
               std::invalid_argument);
  EXPECT_THROW(WriteDat(P("z.DAT"), {Explicit("x", DatType::kReal64, "../z.R64", {1})}, ByteOrder::kLittle, "CHANNEL"),
               std::invalid_argument);
  EXPECT_THROW(WriteDat(P("z.DAT"), {Explicit("x", DatType::kReal64, "z.R64", {1})}, ByteOrder::kLittle, "CHANNEL",
                        {{112, "High -> Low"}}),
               std::invalid_argument);
  EXPECT_FALSE(fs::exists(P("z.DAT")));
  EXPECT_FALSE(fs::exists(P("z.R64")));
}

TEST_F(DiademTest, InvalidMarkerIsFlagged) {
  WriteDat(P("inv.DAT"),
           {Explicit("a", DatType::kReal32, "inv.R32", {1.0, 9.9e34, 3.0}),
            Explicit("b", DatType::kReal64, "inv.R64", {1, 2})},
           ByteOrder::kLittle, "CHANNEL");
  const std::string header = ReadBytes(P("inv.DAT"));
  EXPECT_TRUE(Contains(header, "\n111,9.9e+34\n")) << header;
  EXPECT_TRUE(Contains(header, "\n250,1\n251,3\n252,YES\n")) << header;  // min/max skip the marker
  const DatFile f = ReadDat(P("inv.DAT"));
  EXPECT_TRUE(f.Channel("a").has_invalid);
  EXPECT_EQ(f.Channel("a").values[1], static_cast<double>(9.9e34f));
  EXPECT_FALSE(f.Channel("b").has_invalid);
}

}  // namespace
