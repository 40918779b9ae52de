// Modal analysis of the model linearised with mean inertias (model stage).
//
// Undamped: K φ = ω² J̄ φ (K symmetric, J̄ diagonal with the cycle-mean crank-slider
// inertia added). Damped: eigenvalues λ of the first-order system
// [0 I; −J̄⁻¹K −J̄⁻¹C], frequency |Im λ|/2π, damping ratio −Re λ/|λ|.
// Rigid-body modes (K φ = 0) are reported with frequency 0.
#pragma once

#include <Eigen/Dense>
#include <vector>

#include "model/engine.h"

namespace flywheel {

struct Mode {
  double frequency_hz = 0.0;  // undamped natural frequency
  Eigen::VectorXd shape;      // per mass, normalised to max |φ_i| = 1, largest positive
};

struct DampedMode {
  double frequency_hz = 0.0;   // damped frequency |Im λ| / 2π
  double damping_ratio = 0.0;  // −Re λ / |λ|
  double natural_hz = 0.0;     // |λ| / 2π
};

struct ModalResult {
  std::vector<Mode> modes;               // ascending frequency
  std::vector<DampedMode> damped_modes;  // oscillatory ones, ascending |Im λ|
  Eigen::VectorXd mean_inertia;
};

// friction_scale multiplies the absolute dampings (as the periodic solver found it).
ModalResult ComputeModes(const EngineModel& model, const std::vector<double>& params, double friction_scale = 1.0);

}  // namespace flywheel
