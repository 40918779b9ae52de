// Modal analysis (model/modal.h) against published and closed-form values.
//
// Published cases: Friswell, Penny, Garvey & Lees, Dynamics of Rotating Machines
// (Cambridge 2010), torsional examples, as also used by openTorsion's unit tests:
//   two inertias 211.4 and 8.3 kg m² on a 9.775e6 N m/rad shaft: 0 and 176.1 Hz;
//   five inertias 3.5e-3, 3.5e-3, 3.5e-3, 0.15, 0.05 kg m² on 12e3, 12e3, 14e3,
//   10e3 N m/rad: 0, 81.21, 141.21, 378.95, 536.36 Hz.
// "To the printed digits": |f − printed| ≤ half a unit of the last printed digit
// (the symmetric eigensolver's own error, ~ε‖K‖/J, is ~1e-10 Hz here).
#include "model/modal.h"

#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

std::string Data(const std::string& f) {
  return std::string(FLYWHEEL_SOURCE_DIR) + "/tests/data/" + f;
}

TEST(Modal, FriswellTwoMass) {
  const EngineConfig cfg = LoadEngineConfig(Data("friswell_two_mass.json"));
  const ModalResult R = ComputeModes(cfg.model, cfg.params);
  ASSERT_EQ(R.modes.size(), 2u);
  EXPECT_EQ(R.modes[0].frequency_hz, 0.0);
  EXPECT_NEAR(R.modes[1].frequency_hz, 176.1, 0.05);
  // Closed form: ω² = k (1/J1 + 1/J2).
  const double f = std::sqrt(9.775e6 * (1 / 211.4 + 1 / 8.3)) / (2 * M_PI);
  EXPECT_NEAR(R.modes[1].frequency_hz, f, 1e-9 * f);
  // Shapes: rigid (1, 1); elastic ⟂_J rigid: J1 φ1 + J2 φ2 = 0, normalised to max 1.
  EXPECT_NEAR(R.modes[0].shape[0], 1.0, 1e-12);
  EXPECT_NEAR(R.modes[0].shape[1], 1.0, 1e-12);
  EXPECT_NEAR(R.modes[1].shape[1], 1.0, 1e-12);
  EXPECT_NEAR(R.modes[1].shape[0], -8.3 / 211.4, 1e-12);
}

TEST(Modal, FriswellFiveMass) {
  const EngineConfig cfg = LoadEngineConfig(Data("friswell_five_mass.json"));
  const ModalResult R = ComputeModes(cfg.model, cfg.params);
  const double printed[] = {0.0, 81.21, 141.21, 378.95, 536.36};
  ASSERT_EQ(R.modes.size(), 5u);
  EXPECT_EQ(R.modes[0].frequency_hz, 0.0);
  for (int k = 1; k < 5; ++k) EXPECT_NEAR(R.modes[k].frequency_hz, printed[k], 0.005) << "mode " << k;
  // Each mode satisfies K φ = ω² J φ and the modes are J-orthogonal (residual relative
  // to ‖K‖‖φ‖ at the eigensolver's accuracy, a few hundred ε).
  const LinearModel L = Linearise(cfg.model, cfg.params, 1.0);
  const double knorm = L.K.norm();
  for (int k = 0; k < 5; ++k) {
    const Eigen::VectorXd& phi = R.modes[k].shape;
    const double w = 2 * M_PI * R.modes[k].frequency_hz;
    const Eigen::VectorXd res = L.K * phi - w * w * (L.J.asDiagonal() * phi);
    EXPECT_LT(res.norm(), 1e-12 * knorm * phi.norm()) << "mode " << k;
    EXPECT_NEAR(phi.cwiseAbs().maxCoeff(), 1.0, 1e-15);
    for (int l = 0; l < k; ++l) {
      const Eigen::VectorXd& psi = R.modes[l].shape;
      const double mkl = phi.dot(L.J.asDiagonal() * psi);
      const double scale = std::sqrt(phi.dot(L.J.asDiagonal() * phi) * psi.dot(L.J.asDiagonal() * psi));
      EXPECT_LT(std::abs(mkl), 1e-12 * scale) << "modes " << k << ", " << l;
    }
  }
}

TEST(Modal, UndampedFreeSystemsHaveOnlyTheirElasticDampedModes) {
  // Without any damping the first-order system's eigenvalues are ±iω_k for the
  // elastic modes and a double 0 (a 2×2 Jordan block) for the rigid mode. Rounding
  // splits that block into ±√(ε‖A‖) ≈ ±1e-5 i, which is not an oscillatory mode:
  // damped_modes must list exactly the N − 1 elastic ones, at the undamped frequencies
  // with ζ = 0.
  for (const char* file : {"friswell_two_mass.json", "friswell_five_mass.json"}) {
    const EngineConfig cfg = LoadEngineConfig(Data(file));
    const ModalResult R = ComputeModes(cfg.model, cfg.params);
    const size_t n = R.modes.size();
    ASSERT_EQ(R.damped_modes.size(), n - 1) << file
                                            << ": a spurious damped mode (the rigid "
                                               "mode's split Jordan block) is reported";
    for (size_t k = 0; k + 1 < n; ++k) {
      EXPECT_NEAR(R.damped_modes[k].frequency_hz, R.modes[k + 1].frequency_hz, 1e-8 * R.modes[k + 1].frequency_hz)
          << file;
      EXPECT_NEAR(R.damped_modes[k].damping_ratio, 0.0, 1e-9) << file;
    }
  }
}

TEST(Modal, DampedTwoMassClosedForm) {
  // J1, J2 on k, c (relative damping only): reduced inertia J_r = J1 J2/(J1 + J2),
  // ω_n = √(k/J_r), ζ = c / (2 √(k J_r)), damped ω_d = ω_n √(1 − ζ²). The first-order
  // system's eigenvalue error is ≲ κ ε ‖A‖ ≈ 1e2·ε·k/J2 ≈ 4e-9 rad/s against ω_n = 500:
  // relative 1e-11; 1e-9 relative is used.
  const double J1 = 2.0, J2 = 0.5, k = 1e5, c = 20.0;
  const nlohmann::json j = {
      {"name", "damped_two_mass"},
      {"masses", {{{"name", "a"}, {"inertia", J1}}, {{"name", "b"}, {"inertia", J2}}}},
      {"elements", {{{"name", "s"}, {"from", "a"}, {"to", "b"}, {"stiffness", k}, {"damping", c}}}},
      {"load_mass", "b"},
      {"encoder_mass", "a"}};
  const EngineConfig cfg = ParseEngineConfig(j, "damped_two_mass (in memory)");
  const ModalResult R = ComputeModes(cfg.model, cfg.params);
  const double Jr = J1 * J2 / (J1 + J2);
  const double wn = std::sqrt(k / Jr), zeta = c / (2 * std::sqrt(k * Jr));
  ASSERT_NEAR(zeta, 0.05, 1e-15);
  ASSERT_EQ(R.modes.size(), 2u);
  EXPECT_NEAR(R.modes[1].frequency_hz, wn / (2 * M_PI), 1e-9 * wn);
  ASSERT_EQ(R.damped_modes.size(), 1u);
  const DampedMode& d = R.damped_modes[0];
  EXPECT_NEAR(d.damping_ratio, zeta, 1e-9);
  EXPECT_NEAR(d.natural_hz, wn / (2 * M_PI), 1e-9 * wn);
  EXPECT_NEAR(d.frequency_hz, wn * std::sqrt(1 - zeta * zeta) / (2 * M_PI), 1e-9 * wn);
}

TEST(Modal, AbsoluteDampingOnOneInertia) {
  // A mass J with absolute damping c_abs on a spring k to a much larger inertia J_g is
  // a grounded oscillator as J_g → ∞: ω_n² = k/J, ζ = c_abs/(2√(kJ)). With
  // J_g = 1e4·J the corrections are O(J/J_g) = 1e-4; 1e-3 relative is allowed. (J_g is
  // not larger so that the rigid pair 0, −c_abs/(J + J_g) stays well separated
  // against rounding, see the test above.)
  const double J = 0.1, Jg = 1e3, k = 4e4, ca = 4.0;
  const nlohmann::json j = {
      {"name", "grounded"},
      {"masses", {{{"name", "m"}, {"inertia", J}, {"absolute_damping", ca}}, {{"name", "ground"}, {"inertia", Jg}}}},
      {"elements", {{{"name", "s"}, {"from", "m"}, {"to", "ground"}, {"stiffness", k}}}},
      {"load_mass", "ground"},
      {"encoder_mass", "ground"}};
  const EngineConfig cfg = ParseEngineConfig(j, "grounded (in memory)");
  const ModalResult R = ComputeModes(cfg.model, cfg.params);
  const double wn = std::sqrt(k / J), zeta = ca / (2 * std::sqrt(k * J));
  ASSERT_EQ(R.damped_modes.size(), 1u);
  EXPECT_NEAR(R.damped_modes[0].damping_ratio, zeta, 1e-3 * zeta);
  EXPECT_NEAR(R.damped_modes[0].natural_hz, wn / (2 * M_PI), 1e-3 * wn / (2 * M_PI));
  // friction_scale multiplies the absolute damping.
  const ModalResult R2 = ComputeModes(cfg.model, cfg.params, 2.5);
  ASSERT_EQ(R2.damped_modes.size(), 1u);
  EXPECT_NEAR(R2.damped_modes[0].damping_ratio, 2.5 * zeta, 2.5e-3 * zeta);
}

TEST(Modal, D12SimpleModes) {
  const EngineConfig cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
  const ModalResult R = ComputeModes(cfg.model, cfg.params);
  ASSERT_EQ(R.modes.size(), 9u);
  EXPECT_EQ(R.modes[0].frequency_hz, 0.0);
  // Damper-ring mode: the ring (0.2 kg m²) on k = 1.3e4 against the rest of the engine
  // (J_rest = Σ J̄ − 0.2) moving rigidly: f ≈ √(k(1/J_ring + 1/J_rest))/2π = 41.7 Hz.
  // The rest is not rigid: its own first mode at f1 ≈ 190 Hz softens the pair by
  // O((f/f1)²) ≈ 5 %, so the band is −6 % / +1 % around the estimate.
  const Eigen::VectorXd jbar = R.mean_inertia;
  const double j_rest = jbar.sum() - jbar[0];
  const double f_ring = std::sqrt(1.3e4 * (1 / jbar[0] + 1 / j_rest)) / (2 * M_PI);
  EXPECT_GT(R.modes[1].frequency_hz, 0.94 * f_ring);
  EXPECT_LT(R.modes[1].frequency_hz, 1.01 * f_ring);
  EXPECT_GT(R.modes[1].shape[0], 0.99);  // the ring dominates that mode
  // The first crankshaft mode lies near 200 Hz.
  EXPECT_GT(R.modes[2].frequency_hz, 170.0);
  EXPECT_LT(R.modes[2].frequency_hz, 230.0);
  // Flywheel nearly a node of the first crankshaft mode (2.8 kg m² against ≈ 0.5).
  EXPECT_LT(std::abs(R.modes[2].shape[8]), 0.3);
  // Mean inertia: J_i plus, per throw, m_B r² + m_A ⟨s'²⟩ with
  // ⟨s'²⟩ = r²(1/2 + λ²/8 + O(λ⁴)) (from s' = r(sin θ + (λ/2) sin 2θ + O(λ³))); the
  // O(λ⁴) ≈ 0.008·r²/32 remainder is < 1e-3 of the throw's addition.
  const double r = 0.077, lam = r / 0.255;
  const double throw_add = 2.7 * r * r + 4.5 * r * r * (0.5 + lam * lam / 8);
  EXPECT_NEAR(jbar[2] - 0.0971, throw_add, 1e-3 * throw_add);
  EXPECT_DOUBLE_EQ(jbar[8], 2.8);
}

}  // namespace
}  // namespace flywheel
