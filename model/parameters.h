// Parameter registry (model stage).
//
// Every number a fit, a sensitivity or a diagnosis may move is a registry entry:
// a name ("mass.flywheel.inertia"), an SI unit, a default, bounds, a scale and how
// it is parametrised for estimation. The model reads its numbers from a
// ParameterVector (plain values, SI) through indices resolved once at build time,
// so moving a parameter never rebuilds the model.
#pragma once

#include <string>
#include <unordered_map>
#include <vector>

namespace flywheel {

// How an estimator should move a parameter.
//  kLog:    positive quantity with no zero null (inertias, stiffnesses, lengths):
//           estimated as log(value); not differentiable at zero.
//  kLinear: quantity whose null is zero or which may change sign (damping that may
//           vanish, offsets, angle shifts, amplitudes): estimated as value/scale;
//           differentiable at its null.
enum class Parametrisation { kLog, kLinear };

struct ParameterInfo {
  std::string name;
  std::string unit;
  double default_value = 0.0;
  double lower = 0.0;
  double upper = 0.0;
  double scale = 1.0;  // typical magnitude, for normalised sensitivities
  Parametrisation param = Parametrisation::kLog;
  double null_value = 0.0;  // value at which the effect is absent (if any)
  bool has_null = false;    // true when null_value switches the effect off
  // For structural extensions whose null is a limit (a rigid coupling, k → ∞) rather
  // than a value: the reference model that limit reaches. Empty otherwise.
  std::string null_limit;
  std::string doc;  // one line: what it is, where its default came from
};

class ParameterRegistry {
 public:
  // Adds an entry and returns its index. Throws std::invalid_argument on a duplicate
  // name or on default outside [lower, upper].
  int Add(ParameterInfo info);

  int size() const { return static_cast<int>(entries_.size()); }
  const ParameterInfo& info(int i) const { return entries_.at(i); }
  // For loaders that refine an entry after adding it (presets, structural nulls).
  ParameterInfo& mutable_info(int i) { return entries_.at(i); }
  const std::vector<ParameterInfo>& entries() const { return entries_; }

  // Index of a name, or -1.
  int Find(const std::string& name) const;
  // Index of a name; throws std::out_of_range with the name when absent.
  int Index(const std::string& name) const;

  // The defaults as a value vector.
  std::vector<double> Defaults() const;

 private:
  std::vector<ParameterInfo> entries_;
  std::unordered_map<std::string, int> index_;
};

}  // namespace flywheel
