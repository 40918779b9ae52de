// DIAdem DAT data sets (io stage): a text header NAME.DAT plus binary channel files
// next to it. The facts followed are those in shared/reference/DIADEM.md; anything
// else is rejected with an InputError (file, position, expected, found).
//
// Conventions accepted by ReadDat (the common case of public writers):
//  - key 221: 1-based value index. CHANNEL storage: index of the channel's first value
//    in its file, counted in values of the channel's own type. BLOCK storage: the
//    channel's 1-based position within each record.
//  - key 222: CHANNEL storage: absent, 0 or 1 (values contiguous); anything else is
//    rejected. BLOCK storage: the record width in values (absent: the number of
//    channels that name the file).
//  - all channels sharing a binary file have the same storage and data type.
//  - the file size must equal what the header describes, exactly; a mismatch is
//    reported (with a hint when the other storage reading would fit).
// 0-based or byte-offset conventions for 221/222 are rejected, not guessed.
#pragma once

#include <map>
#include <string>
#include <vector>

namespace flywheel {

enum class DatType { kReal32, kReal64, kInt16, kInt32 };
enum class ByteOrder { kLittle /* "Low -> High" */, kBig /* "High -> Low" */ };

// "REAL32", "REAL64", "INT16", "INT32"; bytes per value 4, 8, 2, 4.
const char* DatTypeName(DatType t);
int DatTypeSize(DatType t);

struct DatChannel {
  std::string name, comment, unit;  // keys 200, 201, 202
  bool implicit = false;            // key 210
  DatType type = DatType::kReal64;  // key 214 (implicit channels: REAL64 if absent)
  std::string file;                 // key 211: binary file name as in the header
  long long count = 0;              // key 220
  double start = 0.0, step = 0.0;   // keys 240, 241 (implicit channels)
  std::vector<double> values;       // always filled: explicit from file, implicit generated
  bool has_invalid = false;         // key 252 YES, or a value equals the invalid marker
  std::string storage;              // key 213 as found ("CHANNEL" or "BLOCK"); may be
                                    // empty for implicit channels
};

struct DatFile {
  std::string path;                      // the .DAT header as given to ReadDat
  std::map<int, std::string> global;     // raw global header keys (values trimmed)
  ByteOrder order = ByteOrder::kLittle;  // key 112 (kLittle when absent and no binary data)
  double invalid_value = 0.0;            // key 111; NaN when the header has none
  std::vector<DatChannel> channels;      // in header order

  // Throws InputError naming the channel (not found, or the name is not unique).
  const DatChannel& Channel(const std::string& name) const;
};

// Reads the header and every explicit channel's binary file. Throws InputError.
DatFile ReadDat(const std::string& path);

// Writes dat_path plus the binary files the explicit channels name (next to dat_path;
// file must be a plain file name). storage: "CHANNEL" or "BLOCK". Channels naming the
// same file share it (same type required; with BLOCK storage also equal counts, the
// values interleaved record-wise). Explicit channels: values are converted to the
// channel's type (REAL32 rounds to float; INT16/INT32 must be integral and in range),
// count must be 0 or values.size(). Implicit channels: count, start, step are written,
// values ignored. extra_global adds or overrides global keys (1..199, not 112).
// Everything is validated before anything is written; all files are staged as
// temporaries and renamed into place only when all are complete, so a failure leaves
// nothing half-written. Throws std::invalid_argument for unusable channels and
// std::runtime_error (naming the path) when a file cannot be written.
void WriteDat(const std::string& dat_path, const std::vector<DatChannel>& channels, ByteOrder order,
              const std::string& storage, const std::map<int, std::string>& extra_global = {});

}  // namespace flywheel
