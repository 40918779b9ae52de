// The limits every loader checks up front (README "Limits"), so that a hostile or
// mistaken input is refused with a message instead of exhausting memory or time.
#pragma once

#include <cstddef>

namespace flywheel {

inline constexpr int kMaxJsonDepth = 64;                         // nesting of objects/arrays
inline constexpr std::size_t kMaxJsonFileBytes = 256u << 20;     // one JSON file
inline constexpr std::size_t kMaxTextFileBytes = 256u << 20;     // one CSV file
inline constexpr std::size_t kMaxBinaryFileBytes = 1024u << 20;  // one DIAdem binary channel file
inline constexpr long long kMaxSamplesPerChannel = 100000000;    // values in one raw channel
inline constexpr int kMaxMasses = 100;                           // masses of an engine model
inline constexpr int kMaxElements = 200;                         // elements of an engine model
inline constexpr int kMaxCylinders = 32;
inline constexpr double kMinStepDeg = 0.01;                 // finest output / pressure grid
inline constexpr double kMaxPressureStepDeg = 10.0;         // coarsest pressure grid
inline constexpr long long kMaxSamplesPerSignal = 1000000;  // one angle-domain signal
inline constexpr std::size_t kMaxNameLength = 64;           // mass, element, cylinder, point names
// Imported mean speed against the record's own mean_values.speed_rpm and between
// instruments: a relative tolerance (a bore or tooth count that is wrong by even one
// in 60 is 1.7 % off).
inline constexpr double kMeanSpeedTolerance = 0.01;

}  // namespace flywheel
