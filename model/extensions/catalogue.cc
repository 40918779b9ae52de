#include "model/extensions/catalogue.h"

namespace flywheel {

const std::vector<FamilyInfo>& Catalogue() {
  static const std::vector<FamilyInfo> list = [] {
    std::vector<FamilyInfo> v;
    ForEachFamily(Families{}, [&]<typename F>() { v.push_back(F::Info()); });
    return v;
  }();
  return list;
}

const FamilyInfo* FindFamily(const std::string& name) {
  for (const FamilyInfo& f : Catalogue())
    if (f.name == name) return &f;
  return nullptr;
}

}  // namespace flywheel
