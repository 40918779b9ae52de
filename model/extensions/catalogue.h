// The catalogue of effect families (model stage): the one list of model/extensions/.
//
// `Families` is the order in which the right-hand side, the linear model and the
// energy bookkeeping call the families' hooks (static dispatch, see family.h).
// Catalogue() lists every family's FamilyInfo in the same order. Adding a family: its
// file in model/extensions/ and one line here (README, "Layout").
#pragma once

#include <vector>

#include "model/extensions/aux_torque.h"
#include "model/extensions/conrod.h"
#include "model/extensions/cylinder_deviation.h"
#include "model/extensions/damper_law.h"
#include "model/extensions/family.h"
#include "model/extensions/friction.h"
#include "model/extensions/parallel_spring.h"
#include "model/extensions/sensor_offset.h"
#include "model/extensions/structural.h"
#include "model/extensions/turbo_compound.h"

namespace flywheel {

using Families =
    FamilyList<StructuralFamily, NonlinearDamperFamily, StagedLawFamily, ParallelSpringFamily, ConrodFamily,
               SensorOffsetFamily, AuxTorqueFamily, TurboCompoundFamily, CylinderDeviationFamily, FrictionFamily>;

// Every family, in the order of `Families`.
const std::vector<FamilyInfo>& Catalogue();
// The entry called `name`, or nullptr.
const FamilyInfo* FindFamily(const std::string& name);

template <typename F, typename M>
const typename F::Data& FamilyData(const M& m) {
  return std::get<FamilyIndex<F, Families>::value>(m.ext_data);
}
template <typename F, typename M>
typename F::Data& MutableFamilyData(M* m) {
  return std::get<FamilyIndex<F, Families>::value>(m->ext_data);
}
template <typename F, typename T>
const typename F::template Values<T>& FamilyValues(const typename Families::template ValuesTuple<T>& v) {
  return std::get<FamilyIndex<F, Families>::value>(v);
}

}  // namespace flywheel
