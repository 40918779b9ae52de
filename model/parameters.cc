#include "model/parameters.h"

#include <stdexcept>

namespace flywheel {

int ParameterRegistry::Add(ParameterInfo info) {
  if (index_.count(info.name)) {
    throw std::invalid_argument("duplicate parameter name '" + info.name + "'");
  }
  if (!(info.default_value >= info.lower && info.default_value <= info.upper)) {
    throw std::invalid_argument("parameter '" + info.name + "': default " + std::to_string(info.default_value) +
                                " outside its bounds [" + std::to_string(info.lower) + ", " +
                                std::to_string(info.upper) + "]");
  }
  const int i = static_cast<int>(entries_.size());
  index_[info.name] = i;
  entries_.push_back(std::move(info));
  return i;
}

int ParameterRegistry::Find(const std::string& name) const {
  auto it = index_.find(name);
  return it == index_.end() ? -1 : it->second;
}

int ParameterRegistry::Index(const std::string& name) const {
  const int i = Find(name);
  if (i < 0) throw std::out_of_range("no parameter named '" + name + "'");
  return i;
}

std::vector<double> ParameterRegistry::Defaults() const {
  std::vector<double> v;
  v.reserve(entries_.size());
  for (const auto& e : entries_) v.push_back(e.default_value);
  return v;
}

}  // namespace flywheel
