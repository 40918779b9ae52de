// The measured pressure's angle: from the timebase body's angle to the measured throw's.
//
// A pressure record is sampled in time and put on crank angle with the tooth times of an
// encoder (the Rotec disc, on the flywheel). The cylinder's pressure, though, follows its
// own throw, which twists against that body through the cycle: the sample taken when the
// timebase body stood at θ_e is p(θ_e + w(θ_e)), w = θ_throw − θ_e (the static twist of the
// mean torque plus the dynamic one, about 0.05–0.15° on a D12-like shaft). Near TDC, where
// the pressure rises 5–10 bar/°, that is 0.5–1.5 bar, and no constant phase absorbs it.
//
// The model takes the pressure over the throw's own angle (model/engine_impl.h). So the
// table T(x), x = θ_e − ψ_c, is remapped: P(φ) = T(y) with y + w(y + ψ_c) = φ, solved by
// fixed-point iteration (|w'| ≪ 1), w from the periodic solution at the given parameters
// forced by the mapped pressure itself (solved again with each pass's result as the forcing
// until it stands still: w is the response to the pressure over the throw's angle, not to
// the table as measured).
// One solve per point; the mapping is held fixed through a fit (its dependence on the
// parameters is second order: a 5 % change of a stiffness moves w by 5 % of ~0.1°).
#pragma once

#include <string>
#include <vector>

#include "model/engine.h"
#include "model/simulator.h"

namespace flywheel {

struct PressureMapping {
  std::string point;
  int cylinder = 0;  // 1-based, the measured cylinder
  std::string throw_mass, timebase_mass;
  double twist_mean = 0.0, twist_min = 0.0, twist_max = 0.0;  // w over the cycle [rad]
  double max_change = 0.0, rms_change = 0.0;                  // |P − T| on the table grid [Pa]
  int passes = 0;                 // periodic solves, each with the previous pass's mapped forcing
  double last_pass_change = 0.0;  // max |ΔP| of the last pass [Pa]
  bool mapped = false;
  std::string note;  // why not, where not mapped
};

// Remaps trace `trace` of op.pressure (own angle of `cylinder`, 0-based) from the angle of
// mass `timebase` to the angle of the cylinder's throw, along the periodic solution of
// `model` at `params` and `op`. On a failed solve returns false with *error set and leaves
// op untouched.
bool MapPressureToThrow(const EngineModel& model, const std::vector<double>& params, OperatingPoint* op, int trace,
                        int cylinder, int timebase, const SolverOptions& opt, PressureMapping* info,
                        std::string* error);

}  // namespace flywheel
