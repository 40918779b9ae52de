// Energy conservation and the dissipation balance of the d12_simple model.
//
// With every damping zero, the gas torque zero (a constant pressure trace equal to the
// crankcase pressure, so p_g ≡ 0) and no load, the equations J(θ)θ̈ = −Kθ
// − m_A s' s'' ω² (per cylinder) are Lagrange's equations of
//   L = ½ Σ J_i(θ_i) ω_i² − ½ Σ k_e Δ_e²,  J_i(θ) = J_i + Σ_c (m_B r² + m_A s'(θ − ψ_c)²),
// so E = KineticEnergy + PotentialEnergy is an exact invariant: ½ J'(θ)ω² from the
// varying inertia balances the mass torque −m_A s' s'' ω² only if both are right.
//
// Tolerance: the integrator's local error is controlled to rtol·|y| + atol per step.
// The rigid rotation is integrated essentially exactly (its energy changes only by
// exchange with the vibration), so the energy error is that of the vibration part,
// E_vib ≈ 1.5e-4 E here (twist 1e-3 rad, speed differences 10 rad/s): growing at most
// linearly over N ≈ 1.4e5 steps, drift ≲ N·rtol·(E_vib/E)·C ≈ 2e-9·C with C of order 1–10
// at rtol 1e-10 (measured 5e-8), so the brief's 1e-6 leaves a factor ≥ 20.
// (Absolute tolerances scale with rtol: the default atol_angle 1e-10 would be 1e-7 of
// the twist and alone gives ≈ 3e-6 drift at rtol 1e-8.) A wrong element or mass torque
// makes an error of order E_vib or of the crank-slider energy exchange (≈ 1e-2 E),
// i.e. ≥ 100× the bound.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/engine.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kCycle = 4.0 * M_PI;

struct EnergySetup {
  EnergySetup();
  EnergySetup(const EnergySetup&) = delete;  // `in` points into `flat`
  EngineConfig cfg;
  std::vector<double> p;
  PressureSet flat;
  OperatingInputs in;
};

EnergySetup::EnergySetup() {
  EnergySetup& s = *this;
  s.cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
  const EngineModel& m = s.cfg.model;
  s.p = s.cfg.params;
  for (const Element& e : m.elements) s.p[e.damping] = 0.0;
  for (const Mass& ms : m.masses) s.p[ms.absolute_damping] = 0.0;
  // Named registry entries, as the brief asks (and to catch a renamed key).
  EXPECT_EQ(s.p[m.registry.Index("element.damper.damping")], 0.0);
  EXPECT_EQ(s.p[m.registry.Index("mass.throw1.absolute_damping")], 0.0);
  s.flat.crankcase_pressure = 1.0e5;
  s.flat.traces.push_back(PeriodicHermite({0.0, 1.0, 2.5, 7.0}, {1.0e5, 1.0e5, 1.0e5, 1.0e5}, kCycle));
  s.flat.trace_of_cylinder.assign(m.cylinders.size(), 0);
  s.in.pressure = &s.flat;
  s.in.load_torque = 0.0;
  s.in.friction_scale = 0.0;
}

Eigen::VectorXd TwistedState(const EngineModel& m, double w, double twist, double dw) {
  Eigen::VectorXd y = RigidState(m, w);
  for (int i = 0; i < m.num_masses(); ++i) {
    if (m.q_index(i) >= 0) y[m.q_index(i)] = twist * std::sin(1.0 + 1.3 * i);
    y[m.omega_index(i)] += dw * std::cos(1.0 + 0.7 * i);
  }
  return y;
}

double TotalEnergy(const EngineModel& m, const std::vector<double>& p, double th_e, const Eigen::VectorXd& y) {
  std::vector<double> th(m.num_masses()), om(m.num_masses());
  Unpack(m, th_e, y.data(), th.data(), om.data());
  return KineticEnergy(m, p, th.data(), om.data()) + PotentialEnergy(m, p, th.data());
}

TEST(Energy, ConservedOverTenCyclesWithoutDampingGasOrLoad) {
  EnergySetup s;
  const EngineModel& m = s.cfg.model;
  const Eigen::VectorXd y0 = TwistedState(m, 157.0, 1e-3, 10.0);
  SolverOptions opt;
  opt.rtol = 1e-10;
  opt.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  opt.atol_angle = 1e-12;
  opt.atol_speed = 1e-10;
  opt.atol_time = 1e-13;
  CycleIntegrator integ(m, opt);
  std::vector<double> grid;
  for (int k = 0; k <= 3600; ++k) grid.push_back(10 * kCycle * k / 3600);  // every 2°
  Eigen::MatrixXd out;
  Eigen::VectorXd y_end;
  const SimStatus st = integ.Integrate(s.p, s.in, y0, 0.0, 10 * kCycle, &grid, &out, &y_end);
  ASSERT_TRUE(st.ok) << st.message;
  const double e0 = TotalEnergy(m, s.p, 0.0, y0);
  // The vibration part is a meaningful share of E (see header).
  std::vector<double> th(m.num_masses()), om(m.num_masses());
  Unpack(m, 0.0, y0.data(), th.data(), om.data());
  const double pe0 = PotentialEnergy(m, s.p, th.data());
  ASSERT_GT(pe0, 1e-4 * e0);
  double drift = 0.0, pe_min = 1e300, pe_max = 0.0;
  for (int k = 0; k < out.rows(); ++k) {
    const Eigen::VectorXd y = out.row(k).transpose();
    drift = std::max(drift, std::abs(TotalEnergy(m, s.p, grid[k], y) - e0) / e0);
    Unpack(m, grid[k], y.data(), th.data(), om.data());
    const double pe = PotentialEnergy(m, s.p, th.data());
    pe_min = std::min(pe_min, pe);
    pe_max = std::max(pe_max, pe);
  }
  EXPECT_LT(drift, 1e-6);
  // Energy really moves between the forms (the test is not trivially satisfied).
  EXPECT_GT(pe_max - pe_min, 100 * 1e-6 * e0);
  // Kinetic energy alone is not conserved: the varying inertia exchanges with it.
  double ke_min = 1e300, ke_max = 0.0;
  for (int k = 0; k < out.rows(); ++k) {
    const Eigen::VectorXd y = out.row(k).transpose();
    Unpack(m, grid[k], y.data(), th.data(), om.data());
    const double ke = KineticEnergy(m, s.p, th.data(), om.data());
    ke_min = std::min(ke_min, ke);
    ke_max = std::max(ke_max, ke);
  }
  EXPECT_GT((ke_max - ke_min) / e0, 100 * 1e-6);
}

// The same invariant with the energy built here from the mechanism itself, not from
// the model's J(θ): each mass's own inertia ½J_iω_i², each cylinder's crank pin (m_B at
// radius r: ½m_B(rω)²) and piston pin, whose position x(φ) = r cos φ + √(l² − r² sin² φ)
// (φ = θ − ψ the throw's angle from its TDC) is differentiated here by a central
// difference (h = 1e-6 rad: truncation h²x‴/6 ≈ 1e-14 m/rad, rounding 1e-16/h ≈ 1e-10
// against x' ≈ 0.08 m/rad), so v = x'(φ)·ω; and each shaft's ½kΔ². A wrong J(θ) or mass
// torque in the integrator shows here as in the test above, but through positions and
// velocities that the model's own energy functions never see.
TEST(Energy, ConservedFromMechanismPositionsAndVelocities) {
  EnergySetup s;
  const EngineModel& m = s.cfg.model;
  const Eigen::VectorXd y0 = TwistedState(m, 157.0, 1e-3, 10.0);
  SolverOptions opt;
  opt.rtol = 1e-10;
  opt.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  opt.atol_angle = 1e-12;
  opt.atol_speed = 1e-10;
  opt.atol_time = 1e-13;
  CycleIntegrator integ(m, opt);
  std::vector<double> grid;
  for (int k = 0; k <= 900; ++k) grid.push_back(5 * kCycle * k / 900);
  Eigen::MatrixXd out;
  Eigen::VectorXd y_end;
  const SimStatus st = integ.Integrate(s.p, s.in, y0, 0.0, 5 * kCycle, &grid, &out, &y_end);
  ASSERT_TRUE(st.ok) << st.message;
  const double r = 0.5 * s.p[m.geometry.stroke], l = s.p[m.geometry.conrod_length];
  const double mA = s.p[m.geometry.reciprocating_mass], mB = s.p[m.geometry.rotating_mass];
  auto pin = [&](double phi) { return r * std::cos(phi) + std::sqrt(l * l - r * r * std::sin(phi) * std::sin(phi)); };
  std::vector<double> th(m.num_masses()), om(m.num_masses());
  double pist = 0.0;
  auto energy = [&](double th_e, const Eigen::VectorXd& y) {
    Unpack(m, th_e, y.data(), th.data(), om.data());
    double e = 0.0;
    for (int i = 0; i < m.num_masses(); ++i) e += 0.5 * s.p[m.masses[i].inertia] * om[i] * om[i];
    pist = 0.0;
    for (const Cylinder& c : m.cylinders) {
      const double phi = th[c.mass] - c.phase, w = om[c.mass], h = 1e-6;
      const double v = (pin(phi + h) - pin(phi - h)) / (2 * h) * w;
      e += 0.5 * mB * r * r * w * w;
      pist += 0.5 * mA * v * v;
    }
    e += pist;
    for (const Element& el : m.elements) {
      EXPECT_EQ(el.ratio, 1.0);
      const double d = th[el.to] - th[el.from];
      e += 0.5 * s.p[el.stiffness] * d * d;
    }
    return e;
  };
  const double e0 = energy(0.0, y0);
  double drift = 0.0, ex_min = 1e300, ex_max = -1e300;
  for (int k = 0; k < out.rows(); ++k) {
    const Eigen::VectorXd y = out.row(k).transpose();
    drift = std::max(drift, std::abs(energy(grid[k], y) - e0) / e0);
    ex_min = std::min(ex_min, pist);  // the pistons' share moves: the test is not empty
    ex_max = std::max(ex_max, pist);
  }
  std::printf(
      "[energy] from mechanism positions and velocities: drift %.2e of E over 5 cycles; piston energy "
      "swings %.2e of E\n",
      drift, (ex_max - ex_min) / e0);
  EXPECT_LT(drift, 1e-6);
  EXPECT_GT((ex_max - ex_min) / e0, 100 * 1e-6);
}

TEST(Energy, MeanInertiaEnergyIsNotAnInvariant) {
  // Control for the invariant above: the mean-inertia energy ½ Σ J̄_i ω_i² + V is NOT
  // conserved (it ignores the crank-slider's varying inertia), and fails the 1e-6
  // bound by orders of magnitude, so the bound discriminates.
  EnergySetup s;
  const EngineModel& m = s.cfg.model;
  const Eigen::VectorXd y0 = TwistedState(m, 157.0, 1e-3, 10.0);
  CycleIntegrator integ(m, SolverOptions());
  std::vector<double> grid;
  for (int k = 0; k <= 720; ++k) grid.push_back(kCycle * k / 720);
  Eigen::MatrixXd out;
  Eigen::VectorXd y_end;
  ASSERT_TRUE(integ.Integrate(s.p, s.in, y0, 0.0, kCycle, &grid, &out, &y_end).ok);
  const std::vector<double> jbar = MeanInertias(m, s.p);
  std::vector<double> th(m.num_masses()), om(m.num_masses());
  auto e_mean = [&](int k) {
    const Eigen::VectorXd y = out.row(k).transpose();
    Unpack(m, grid[k], y.data(), th.data(), om.data());
    double e = PotentialEnergy(m, s.p, th.data());
    for (int i = 0; i < m.num_masses(); ++i) e += 0.5 * jbar[i] * om[i] * om[i];
    return e;
  };
  const double e0 = e_mean(0);
  double drift = 0.0;
  for (int k = 0; k < out.rows(); ++k) drift = std::max(drift, std::abs(e_mean(k) - e0) / e0);
  EXPECT_GT(drift, 1e-4);
}

TEST(Energy, DissipationBalanceWithDamping) {
  // With the config's relative and absolute dampings (friction scale 1), still no gas
  // and no load: E(0) − E(T) = ∫ [Σ c_abs ω_i² + Σ c_e Δ̇_e²] dt over one cycle.
  // The integral is a trapezoid in t over a 0.05° grid; its error is estimated by
  // Richardson against the 0.1° subgrid (error ∝ h²): |I_h − I| ≈ |I_2h − I_h|/3, and
  // the tolerance is |I_2h − I_h| + the energy error of the integration (as above,
  // < 1e-7·E).
  EnergySetup s;
  const EngineModel& m = s.cfg.model;
  s.p = s.cfg.params;  // restore the dampings
  s.in.friction_scale = 1.0;
  const Eigen::VectorXd y0 = TwistedState(m, 157.0, 1e-3, 10.0);
  SolverOptions opt;
  opt.rtol = 1e-10;
  opt.method = flywheel::SolverOptions::Method::kCvodes;  // the CVODES path at this rtol
  opt.atol_angle = 1e-12;
  opt.atol_speed = 1e-10;
  opt.atol_time = 1e-13;
  CycleIntegrator integ(m, opt);
  const int npts = 14400;
  std::vector<double> grid;
  for (int k = 0; k <= npts; ++k) grid.push_back(kCycle * k / npts);
  Eigen::MatrixXd out;
  Eigen::VectorXd y_end;
  ASSERT_TRUE(integ.Integrate(s.p, s.in, y0, 0.0, kCycle, &grid, &out, &y_end).ok);
  std::vector<double> th(m.num_masses()), om(m.num_masses());
  std::vector<double> power(npts + 1), time(npts + 1);
  for (int k = 0; k <= npts; ++k) {
    const Eigen::VectorXd y = out.row(k).transpose();
    Unpack(m, grid[k], y.data(), th.data(), om.data());
    double pw = 0.0;
    for (int i = 0; i < m.num_masses(); ++i) pw += s.p[m.masses[i].absolute_damping] * om[i] * om[i];
    for (const Element& e : m.elements) {
      const double dd = om[e.from] - e.ratio * om[e.to];
      pw += s.p[e.damping] * dd * dd;
    }
    power[k] = pw;
    time[k] = y[m.time_index()];
  }
  auto trapezoid = [&](int stride) {
    double acc = 0.0;
    for (int k = 0; k + stride <= npts; k += stride)
      acc += 0.5 * (power[k] + power[k + stride]) * (time[k + stride] - time[k]);
    return acc;
  };
  const double i1 = trapezoid(1), i2 = trapezoid(2);
  const double e0 = TotalEnergy(m, s.p, 0.0, y0);
  const double e1 = TotalEnergy(m, s.p, kCycle, y_end);
  ASSERT_GT(e0 - e1, 0.01 * e0);  // the dampers take a visible share in one cycle
  EXPECT_NEAR(e0 - e1, i1, std::abs(i2 - i1) + 1e-7 * e0);
  EXPECT_LT(std::abs(i2 - i1), 1e-4 * i1);  // the quadrature is resolved
}

}  // namespace
}  // namespace flywheel
