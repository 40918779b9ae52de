// The dynamically equivalent connecting rod (model/engine.h, ConrodParams):
//   I(φ) = m_A s'² + m_B r² + ΔJ β'²,  ΔJ = J_rod − m a (1 − a) l²,
//   m_A = m_piston + a m,  m_B = (1 − a) m,
// and its torque −½ I'(φ) ω². (a) Energy is conserved with ΔJ ≠ 0; (b) the formula
// is derived again here from the rod's kinetic energy by finite differences of the
// mechanism's positions, independently of model/kinematics.h and of the model; (c) the
// thesis's printed derivative of tan β (appendix A.1) is wrong, the closed form used
// here is right.
//
// A one-throw engine with D12 geometry makes the rod term visible: with six throws at
// 120° the throws' β'² sum is nearly constant (the order-2 parts cancel).
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/engine.h"
#include "model/kinematics.h"
#include "model/modal.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kR = 0.077, kL = 0.255;             // crank radius (stroke/2), rod length [m]
constexpr double kRodMass = 4.05, kCog = 1.0 / 3.0;  // m_B = (1 − a) m = 2.7 kg (d12)
constexpr double kMa = 4.5, kMb = 2.7;               // d12 statically equivalent masses [kg]
constexpr double kDJ = -0.03;                        // ΔJ [kg m²] used below
constexpr double kJThrow = 0.0971, kJFly = 2.8, kShaftK = 3.498e6;

// J_rod for a given ΔJ: ΔJ + m a (1 − a) l².
double RodInertia(double dj) {
  return dj + kRodMass * kCog * (1.0 - kCog) * kL * kL;
}

EngineConfig OneThrow(bool rod, double dj = kDJ) {
  nlohmann::json j = {
      {"name", "one_throw"},
      {"geometry",
       {{"bore", 0.127},
        {"stroke", 2 * kR},
        {"conrod_length", kL},
        {"reciprocating_mass", kMa},
        {"rotating_mass", kMb}}},
      {"masses", {{{"name", "throw"}, {"inertia", kJThrow}}, {{"name", "flywheel"}, {"inertia", kJFly}}}},
      {"elements", {{{"name", "shaft"}, {"from", "throw"}, {"to", "flywheel"}, {"stiffness", kShaftK}}}},
      {"cylinders", {{{"name", "cyl1"}, {"mass", "throw"}}}},
      {"firing_order", {1}},
      {"load_mass", "flywheel"},
      {"encoder_mass", "flywheel"}};
  if (rod)
    j["extensions"] = {
        {{"type", "conrod_dynamic"}, {"rod_mass", kRodMass}, {"cog_fraction", kCog}, {"rod_inertia", RodInertia(dj)}}};
  return ParseEngineConfig(j, std::string(FLYWHEEL_SOURCE_DIR) + "/tests/one_throw.json");
}

// Gas off exactly: an absolute pressure equal to the crankcase pressure everywhere.
PressureSet NoGas() {
  PressureSet ps;
  ps.traces.push_back(PeriodicHermite({0.0, 1.0, 2.0, 3.0}, {1e5, 1e5, 1e5, 1e5}, 4.0 * M_PI));
  ps.trace_of_cylinder = {0};
  ps.crankcase_pressure = 1e5;
  return ps;
}

// ---- (a) energy conservation ---------------------------------------------------------

double Energy(const EngineModel& m, const std::vector<double>& p, double th_e, const Eigen::VectorXd& y) {
  std::vector<double> th(m.num_masses()), om(m.num_masses());
  Unpack(m, th_e, y.data(), th.data(), om.data());
  return KineticEnergy(m, p, th.data(), om.data()) + PotentialEnergy(m, p, th.data());
}

// No gas, no damping, no load: E = Σ ½ J_i(θ) ω_i² + ½ k Δ² is a constant of motion.
// What remains is the integrator's error: BDF damps the 2.8 kHz shaft oscillation a
// little (≈ 1e-6 of E over 4 cycles at the default rtol 1e-8, measured), and that
// error falls with the tolerance. So: at rtol 1e-10 the relative drift over 4 cycles
// is < 1e-6 (the bound), and it is at least 10× smaller than at rtol 1e-8 (the drift
// is numerical and converges to zero: the model conserves energy exactly).
// The check can fail: the rod's own part of the kinetic energy, ½ ΔJ β'² ω², varies by
// ~1e-3 of E, so a missing or wrong rod term in J(θ), in its torque −ΔJ β' β'' ω², or
// in KineticEnergy breaks the bound by orders of magnitude — shown by the same
// trajectory's energy without the rod term.
double MaxDrift(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in, double rtol,
                double* drift_norod) {
  Eigen::VectorXd y0 = RigidState(m, 1500.0 * M_PI / 30.0);
  y0[m.q_index(0)] = 2e-3;  // twist the shaft: 7 J of strain energy, a 2.8 kHz oscillation
  SolverOptions opt;
  opt.rtol = rtol;
  opt.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  opt.atol_angle *= rtol / 1e-8;
  opt.atol_speed *= rtol / 1e-8;
  opt.atol_time *= rtol / 1e-8;
  CycleIntegrator integ(m, opt);
  const int cycles = 4;
  std::vector<double> grid;
  for (int k = 0; k <= cycles * 720; ++k) grid.push_back(k * M_PI / 180.0);
  Eigen::MatrixXd out;
  Eigen::VectorXd yend;
  const SimStatus st = integ.Integrate(p, in, y0, 0.0, grid.back(), &grid, &out, &yend);
  EXPECT_TRUE(st.ok) << st.message;
  if (!st.ok) return 1.0;
  const int idj = m.registry.Index("conrod.inertia_excess");
  std::vector<double> p_norod = p;
  p_norod[idj] = 0.0;
  const double e0 = Energy(m, p, 0.0, y0), e0n = Energy(m, p_norod, 0.0, y0);
  const double lam = kR / kL;
  double drift = 0.0;
  *drift_norod = 0.0;
  for (size_t k = 0; k < grid.size(); ++k) {
    const Eigen::VectorXd y = out.row(k).transpose();
    const double e = Energy(m, p, grid[k], y), en = Energy(m, p_norod, grid[k], y);
    drift = std::max(drift, std::abs(e - e0) / e0);
    *drift_norod = std::max(*drift_norod, std::abs(en - e0n) / e0n);
    // KineticEnergy's rod part is ½ ΔJ β'(φ)² ω_throw² (φ = θ_throw; cylinder 1 at phase 0).
    std::vector<double> th(2), om(2);
    Unpack(m, grid[k], y.data(), th.data(), om.data());
    const double sn = std::sin(th[0]), b1 = lam * std::cos(th[0]) / std::sqrt(1 - lam * lam * sn * sn);
    EXPECT_NEAR(e - en, 0.5 * p[idj] * b1 * b1 * om[0] * om[0], 1e-10 * e0) << "rod KE at sample " << k;
  }
  return drift;
}

TEST(Conrod, EnergyConservedWithInertiaExcess) {
  const EngineConfig cfg = OneThrow(true);
  const EngineModel& m = cfg.model;
  std::vector<double> p = cfg.params;
  ASSERT_NEAR(p[m.registry.Index("conrod.inertia_excess")], kDJ, 1e-15);
  for (const Mass& ms : m.masses) p[ms.absolute_damping] = 0.0;
  for (const Element& el : m.elements) p[el.damping] = 0.0;
  const PressureSet gas = NoGas();
  OperatingInputs in;
  in.pressure = &gas;
  in.load_torque = 0.0;
  in.friction_scale = 0.0;
  double norod8 = 0.0, norod10 = 0.0;
  const double d8 = MaxDrift(m, p, in, 1e-8, &norod8);
  const double d10 = MaxDrift(m, p, in, 1e-10, &norod10);
  std::cout << "[conrod] max relative energy drift over 4 cycles: rtol 1e-8 " << d8 << ", rtol 1e-10 " << d10
            << "; without the rod's KE term " << norod10 << "\n";
  EXPECT_LT(d10, 1e-6);
  EXPECT_LT(d10, 0.1 * d8);
  EXPECT_GT(norod10, 100.0 * 1e-6);
}

// ---- (b) the formula from the rod's kinetic energy ------------------------------------

struct Point {
  double x, y;
};
// Mechanism at crank angle θ from TDC: big end B = (r sin θ, r cos θ), piston pin A on
// the cylinder axis at |AB| = l, rod CG G = (1 − a) B + a A, rod angle β from the axis.
struct Mechanism {
  Point B, A, G;
  double beta;
};
Mechanism At(double th, double a) {
  Mechanism q;
  q.B = {kR * std::sin(th), kR * std::cos(th)};
  q.A = {0.0, kR * std::cos(th) + std::sqrt(kL * kL - q.B.x * q.B.x)};
  q.G = {(1 - a) * q.B.x + a * q.A.x, (1 - a) * q.B.y + a * q.A.y};
  q.beta = std::asin(q.B.x / kL);
  return q;
}

// I(θ) = 2 KE / θ̇² with KE = ½ m |v_G|² + ½ J_rod β̇² + ½ m_piston v_A² + ½ m_crankpin…
// (only the rod and piston here; velocities = d/dθ by central differences, θ̇ = 1).
// Step h = 1e-5: truncation h²/6·|X'''| ~ 1e-12 m, rounding ε·0.33 m/h ~ 7e-12 m/rad.
double RodAndPistonInertia(double th, double m_rod, double a, double j_rod, double m_piston) {
  const double h = 1e-5;
  const Mechanism p = At(th + h, a), q = At(th - h, a);
  const double vgx = (p.G.x - q.G.x) / (2 * h), vgy = (p.G.y - q.G.y) / (2 * h);
  const double va = (p.A.y - q.A.y) / (2 * h), wb = (p.beta - q.beta) / (2 * h);
  return m_rod * (vgx * vgx + vgy * vgy) + j_rod * wb * wb + m_piston * va * va;
}

// The equivalence m|v_G|² + J β̇² + m_p v_A² = m_B r² + m_A s'² + ΔJ β'² is exact (from
// v_B − v_A = l β̇ ⊥ AB), so the two sides differ by the FD error alone, ~1e-10
// relative: tolerance 1e-8 of I. Checked against (i) the closed forms, with ΔJ both
// ≠ 0 and 0 (the statically equivalent rod), and (ii) the model's own J(θ) of the
// throw carrying the cylinder, minus the throw's inertia; then the model's torque
// against −½ I'(θ) ω², with I' by a central difference of (i)'s direct inertia
// (step 1e-3: truncation ~2e-7 I, nested rounding ~1e-11·I/1e-3), tolerance 1e-5 of
// the largest torque.
TEST(Conrod, InertiaMatchesRodKineticEnergy) {
  const double lam = kR / kL;
  const double m_piston = kMa - kCog * kRodMass;  // 3.15 kg
  ASSERT_NEAR((1 - kCog) * kRodMass, kMb, 1e-12);
  const EngineConfig cfg = OneThrow(true);
  const EngineModel& m = cfg.model;
  const PressureSet gas = NoGas();
  OperatingInputs in;
  in.pressure = &gas;
  in.friction_scale = 0.0;
  std::vector<double> p = cfg.params;
  for (const Mass& ms : m.masses) p[ms.absolute_damping] = 0.0;
  for (const Element& el : m.elements) p[el.damping] = 0.0;
  const Resolved<double> P = Resolve(m, p.data(), in);
  const double w = 150.0;
  double max_static_gap = 0.0, max_tau = 0.0;
  for (int k = 0; k < 72; ++k) {
    const double th = (k + 0.37) * 2.0 * M_PI / 72.0;
    const double cb = std::sqrt(1.0 - lam * lam * std::sin(th) * std::sin(th));
    const double b1 = lam * std::cos(th) / cb;  // β'
    const auto kin = SliderKinematics::Eval(th, kR, kL);
    for (double dj : {kDJ, 0.0}) {
      const double direct = RodAndPistonInertia(th, kRodMass, kCog, RodInertia(dj), m_piston);
      const double formula = kMa * kin.ds * kin.ds + kMb * kR * kR + dj * b1 * b1;
      EXPECT_NEAR(direct, formula, 1e-8 * formula) << "theta " << th << ", dJ " << dj;
    }
    // The statically equivalent rod (ΔJ = 0) is not the rod: the gap is ΔJ β'².
    max_static_gap =
        std::max(max_static_gap, std::abs(RodAndPistonInertia(th, kRodMass, kCog, RodInertia(kDJ), m_piston) -
                                          (kMa * kin.ds * kin.ds + kMb * kR * kR)));
    // (ii) the model: throw and flywheel at the same angle (no twist), speed w.
    double theta[2] = {th, th}, omega[2] = {w, w}, tau[2], jd[2];
    Torques(m, P, in, theta, omega, tau, jd);
    const double direct = RodAndPistonInertia(th, kRodMass, kCog, RodInertia(kDJ), m_piston);
    EXPECT_NEAR(jd[0] - kJThrow, direct, 1e-8 * direct) << "model J(theta) at " << th;
    EXPECT_DOUBLE_EQ(jd[1], kJFly);
    const double hh = 1e-3;
    const double dI = (RodAndPistonInertia(th + hh, kRodMass, kCog, RodInertia(kDJ), m_piston) -
                       RodAndPistonInertia(th - hh, kRodMass, kCog, RodInertia(kDJ), m_piston)) /
                      (2 * hh);
    const double expect = -0.5 * dI * w * w;
    max_tau = std::max(max_tau, std::abs(expect));
    EXPECT_NEAR(tau[0], expect, 1e-5 * 0.5 * (kMa * kR * kR) * w * w) << "model torque at " << th;
    EXPECT_NEAR(tau[1], 0.0, 1e-9);
  }
  // ΔJ β'² peaks at |ΔJ| λ² (β' = λ at TDC): 0.03·0.0912 = 2.7e-3 kg m², sampled
  // 2.5° from TDC at worst (cos² ≥ 0.998).
  EXPECT_NEAR(max_static_gap, std::abs(kDJ) * lam * lam, 3e-3 * std::abs(kDJ) * lam * lam);
  std::cout << "[conrod] max |dJ beta'^2| = " << max_static_gap << " kg m^2, max inertia torque " << max_tau
            << " N m at " << w << " rad/s\n";
}

// ---- mean inertia ----------------------------------------------------------------------------

// MeanInertias (used by modal analysis, the periodic solver's chord matrix and its
// harmonic start) is documented as "J_i plus the cycle-mean of the crank-slider terms";
// the crank-slider's inertia with the dynamic rod is m_A s'² + m_B r² + ΔJ β'², so
// the mean must be the cycle mean of the model's own J(θ). Cycle mean by the
// trapezoidal rule on 720 points of rigid rotation (spectrally accurate for this
// smooth periodic integrand; MeanInertias uses 360): tolerance 1e-12 of J. With
// ΔJ = 0 this holds for the statically equivalent rod; with ΔJ = −0.03 kg m² the
// rod's mean ΔJ ⟨β'²⟩ ≈ ΔJ λ²/2 ≈ −1.4e-3 kg m² (1 % of a throw) must be in it too.
// The modes of the rod model must then equal those of the static model with each
// throw's inertia raised by ΔJ ⟨β'²⟩ (1e-9 relative: the same matrices).
TEST(Conrod, MeanInertiaIsCycleMeanOfModelInertia) {
  for (double dj : {0.0, kDJ}) {
    nlohmann::json j =
        nlohmann::json::parse(std::ifstream(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json"));
    j["extensions"] = {
        {{"type", "conrod_dynamic"}, {"rod_mass", kRodMass}, {"cog_fraction", kCog}, {"rod_inertia", RodInertia(dj)}}};
    const EngineConfig cfg = ParseEngineConfig(j, std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
    const EngineModel& m = cfg.model;
    const int n = m.num_masses();
    const PressureSet gas = [&] {
      PressureSet ps = NoGas();
      ps.trace_of_cylinder.assign(m.cylinders.size(), 0);
      return ps;
    }();
    OperatingInputs in;
    in.pressure = &gas;
    const Resolved<double> P = Resolve(m, cfg.params.data(), in);
    const int N = 720;
    std::vector<double> mean(n, 0.0), th(n), om(n, 100.0), tau(n), jd(n);
    for (int k = 0; k < N; ++k) {
      for (int i = 0; i < n; ++i) th[i] = 4.0 * M_PI * k / N;
      Torques(m, P, in, th.data(), om.data(), tau.data(), jd.data());
      for (int i = 0; i < n; ++i) mean[i] += jd[i] / N;
    }
    const std::vector<double> Jm = MeanInertias(m, cfg.params);
    for (int i = 0; i < n; ++i)
      EXPECT_NEAR(Jm[i], mean[i], 1e-12 * mean[i])
          << "dJ = " << dj << ", mass " << m.masses[i].name << ": MeanInertias " << Jm[i] << ", cycle mean of J(theta) "
          << mean[i] << " (difference " << Jm[i] - mean[i] << " kg m^2)";
    // Modes against the static rod with the mean rod term added to each throw.
    const double lam = kR / kL;
    double mb2 = 0.0;
    for (int k = 0; k < N; ++k) {
      const double ph = 2.0 * M_PI * k / N, sn = std::sin(ph);
      mb2 += lam * lam * std::cos(ph) * std::cos(ph) / (1.0 - lam * lam * sn * sn) / N;
    }
    nlohmann::json js =
        nlohmann::json::parse(std::ifstream(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json"));
    for (auto& ms : js["masses"])
      if (ms["name"].get<std::string>().rfind("throw", 0) == 0) ms["inertia"] = ms["inertia"].get<double>() + dj * mb2;
    const EngineConfig st = ParseEngineConfig(js, std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
    const ModalResult a = ComputeModes(m, cfg.params), b = ComputeModes(st.model, st.params);
    ASSERT_EQ(a.modes.size(), b.modes.size());
    for (size_t k = 1; k < a.modes.size(); ++k)
      EXPECT_NEAR(a.modes[k].frequency_hz, b.modes[k].frequency_hz, 1e-9 * b.modes[k].frequency_hz)
          << "dJ = " << dj << ", mode " << k;
    std::cout << "[conrod] dJ = " << dj << ": <beta'^2> = " << mb2 << ", first crankshaft mode "
              << a.modes[2].frequency_hz << " Hz (rod model) vs " << b.modes[2].frequency_hz
              << " Hz (static rod + dJ<beta'^2>)\n";
  }
}

// ---- (c) the thesis's printed f' -------------------------------------------------------

// Appendix A.1 writes f(θ) = r sin θ / (r + l − (s + r cos θ)), which is tan β (the
// denominator is l cos β), and prints
//   f' = (r + l − s r cos θ + s' r sin θ) / (r + l − (s + r cos θ))²,
// which at θ = 0.3 rad, r = 0.077 m, l = 0.255 m is 5.15, while the slope of f is
// 0.292. The correct derivative is f' = β'/cos² β = λ cos θ / cos³ β. Here s and s' are
// the project's (SliderKinematics), so f = tan β holds only if its s(θ) is right, and the
// printed formula is evaluated with its s and s'; f = tan β and f' = λ cos θ/cos³ β are
// checked over the whole revolution, not at one angle.
TEST(Conrod, ThesisPrintedDerivativeIsWrong) {
  const double th = 0.3, r = kR, l = kL, lam = r / l;
  auto s = [&](double t) { return SliderKinematics::Eval(t, r, l).s; };
  auto f = [&](double t) { return r * std::sin(t) / (r + l - (s(t) + r * std::cos(t))); };
  const double sp = SliderKinematics::Eval(th, r, l).ds;
  const double den = r + l - (s(th) + r * std::cos(th));
  const double printed = (r + l - s(th) * r * std::cos(th) + sp * r * std::sin(th)) / (den * den);
  // Central difference, h = 1e-5: truncation h² f'''/6 ~ 1e-11, rounding ε/h ~ 2e-11.
  const double h = 1e-5;
  const double fd = (f(th + h) - f(th - h)) / (2 * h);
  const double cb = std::sqrt(1 - lam * lam * std::sin(th) * std::sin(th));
  const double beta1 = lam * std::cos(th) / cb;
  const double correct = beta1 / (cb * cb);
  std::cout << "[conrod] thesis f' = " << printed << ", FD of f = " << fd << ", beta'/cos^2 beta = " << correct << "\n";
  EXPECT_NEAR(printed, 5.15, 0.005);  // to the digits given
  EXPECT_NEAR(fd, 0.292, 0.0005);
  EXPECT_NEAR(correct, fd, 1e-9);
  EXPECT_NEAR(f(th), std::tan(std::asin(lam * std::sin(th))), 1e-15);  // f = tan β
  for (double t = -M_PI + 0.05; t < M_PI; t += 0.1) {
    const double b = std::asin(lam * std::sin(t)), c = std::cos(b);
    EXPECT_NEAR(f(t), std::tan(b), 1e-14) << t;
    EXPECT_NEAR((f(t + h) - f(t - h)) / (2 * h), lam * std::cos(t) / (c * c * c), 1e-8) << t;
  }
}

}  // namespace
}  // namespace flywheel
