// Cylinder-pressure synthesis (model/combustion.h) against physics.
//
// Closed forms used:
//  * Motored closed part (m_f = 0, no valve flow between IVC and EVO): p V^{n_c} is constant,
//    so p(φ) = p_ivc (V_ivc / V(φ))^{n_c}, the peak is at TDC, p_ivc (V_ivc / V_c)^{n_c}, and
//    p(φ) = p(−φ) wherever both angles lie in [IVC, EVO] (|φ| ≤ 130° for the defaults).
//  * Fired closed part with a constant exponent n (n_e = n_c): the ODE is linear,
//    d(p V^n)/dφ = (n − 1) V^{n−1} dQ/dφ, and the work of the heat alone is
//      W_Q = ∫ dQ(ψ) [1 − (V(ψ)/V_evo)^{n−1}]         (heat released at V(ψ) expands to V_evo)
//    ≤ Q (1 − (V_c/V_evo)^{n−1}) < Q (1 − r^{1−n})    (the ideal Otto limit, heat at TDC).
//    W_Q is separated from the trace as W_closed(m_f) − W_closed(0)·p_ivc(m_f)/p_ivc(0)
//    (the homogeneous part scales with p_ivc).
//  * C¹ data: the jump between neighbouring secant slopes at a knot, |Δ_k − Δ_{k−1}|, is
//    ≈ h·|p''| for C² data and O(h^m) (m ≤ 1, m = 0.7 at the diffusion Wiebe onset, where
//    p'' is integrable but unbounded) for C¹ data, while a kink leaves an O(1) jump that does
//    not shrink with h. Halving the step must therefore shrink the largest jump (≤ 0.8×;
//    h^0.7 gives 0.62×, h gives 0.5×, a kink 1.0×). The detector is shown to fire on a kink.
#include "model/combustion.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/kinematics.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kDeg = M_PI / 180.0;
const EngineGeometryForCombustion kGeom{};  // bore 0.127, stroke 0.154, rod 0.255
// First draw of DrawCycles(seed 12345) at the default variation: SOC offset [deg] and
// relative fuel offset (recorded from this implementation; pins the stream).
constexpr double kGoldenSoc0 = -0.34875441177521904;
constexpr double kGoldenFuel0 = -0.0080246370682572898;

double Vol(const CombustionParams& P, double phi_deg) {
  return CylinderVolume(kGeom, P.compression_ratio, phi_deg * kDeg);
}

// ∫ p dV from a to b (degrees, a < b, multiples of the trace step so pieces align);
// 4-point Gauss per 0.1° panel.
double PartialWork(const PeriodicHermite& t, double a_deg, double b_deg) {
  static const double gx[4] = {-0.8611363115940526, -0.3399810435848563, 0.3399810435848563, 0.8611363115940526};
  static const double gw[4] = {0.3478548451374538, 0.6521451548625461, 0.6521451548625461, 0.3478548451374538};
  const int n = static_cast<int>(std::lround((b_deg - a_deg) / 0.1));
  const double A = PistonArea(kGeom), r = 0.5 * kGeom.stroke, l = kGeom.conrod;
  double w = 0.0;
  for (int k = 0; k < n; ++k) {
    const double x0 = (a_deg + 0.1 * k) * kDeg, hw = 0.05 * kDeg;
    for (int j = 0; j < 4; ++j) {
      const double phi = x0 + hw * (1.0 + gx[j]);
      w += hw * gw[j] * t(phi) * A * SliderKinematics::Eval(phi, r, l).ds;
    }
  }
  return w;
}

// Largest jump between neighbouring secant slopes [Pa/rad] over the knots whose angle
// (degrees, in [0, 720)) satisfies `in`; the seam knot 0 pairs the last and first secants.
template <typename Pred>
double MaxSecantJump(const std::vector<double>& y, double step_deg, Pred in) {
  const size_t n = y.size();
  const double h = step_deg * kDeg;
  double J = 0.0;
  for (size_t k = 0; k < n; ++k) {
    if (!in(k * step_deg)) continue;
    const double right = (y[(k + 1) % n] - y[k]) / h;
    const double left = (y[k] - y[(k + n - 1) % n]) / h;
    J = std::max(J, std::abs(right - left));
  }
  return J;
}
double MaxSecantJump(const std::vector<double>& y, double step_deg) {
  return MaxSecantJump(y, step_deg, [](double) { return true; });
}

TEST(Combustion, MotoredTraceIsPolytropicAndSymmetric) {
  const CombustionParams P;  // ivc −150°, evo +130°
  SynthesisReport rep;
  const PeriodicHermite t = SynthesizePressure(kGeom, P, 0.0, 0.1, &rep);
  ASSERT_EQ(t.x().size(), 7200u);
  // Closed form over the whole closed part, at every sample.
  const double c = rep.p_ivc * std::pow(rep.v_ivc, P.n_c);
  double worst = 0.0;
  for (int k = -1500; k <= 1300; ++k) {
    const double phi = 0.1 * k;
    const double expect = c / std::pow(Vol(P, phi), P.n_c);
    worst = std::max(worst, std::abs(t(phi * kDeg) / expect - 1.0));
  }
  EXPECT_LT(worst, 1e-9) << "RK4 at 0.1° on p' = −n p V'/V";
  // Peak: at TDC, equal to the closed form.
  const double peak = rep.p_ivc * std::pow(rep.v_ivc / rep.v_c, P.n_c);
  EXPECT_NEAR(PeakPressure(t), peak, 1e-9 * peak);
  EXPECT_DOUBLE_EQ(rep.peak_angle_deg, 0.0);
  EXPECT_NEAR(rep.v_c, SweptVolume(kGeom) / 16.5, 1e-15);
  // Symmetric about TDC within the closed part (|φ| ≤ min(−ivc, evo) = 130°).
  double asym = 0.0;
  for (int k = 1; k <= 1300; ++k) {
    const double a = t(0.1 * k * kDeg), b = t(-0.1 * k * kDeg);
    asym = std::max(asym, std::abs(a - b) / a);
  }
  EXPECT_LT(asym, 1e-9);
  // Outside it the gas exchange breaks the symmetry: at +140° the cylinder is blowing down
  // (below the compression pressure at −140°).
  EXPECT_LT(t(140 * kDeg), t(-140 * kDeg));
  // p(IVC) close to boost (the piston has risen 30° past BDC with a closing valve).
  EXPECT_GT(rep.p_ivc, P.p_boost);
  EXPECT_LT(rep.p_ivc, 1.08 * P.p_boost);
  // Gas exchange near the manifold pressures: exhaust stroke 200–340° within 0.35 bar of
  // p_exhaust, intake stroke 380–520° within 0.35 bar of p_boost.
  for (int d = 200; d <= 340; d += 10) EXPECT_NEAR(t(d * kDeg), P.p_exhaust, 0.35e5) << d;
  for (int d = 380; d <= 520; d += 10) EXPECT_NEAR(t(d * kDeg), P.p_boost, 0.35e5) << d;
  EXPECT_LT(rep.closure_residual, 1e-9 * PeakPressure(t));
}

TEST(Combustion, HeatWorkMatchesClosedFormAndOttoLimit) {
  CombustionParams P;
  P.n_c = P.n_e = 1.34;  // constant exponent: the closed part is an ideal-gas cycle
  const double fuel = 150e-6;
  SynthesisReport r0, rf;
  const PeriodicHermite t0 = SynthesizePressure(kGeom, P, 0.0, 0.1, &r0);
  const PeriodicHermite tf = SynthesizePressure(kGeom, P, fuel, 0.1, &rf);
  EXPECT_NEAR(rf.heat_released, fuel * P.lhv * P.eta_c, 1e-9);
  EXPECT_NEAR(rf.heat_to_gas, rf.heat_released * (1.0 - P.wall_heat_fraction), 1e-9);
  const double wq = PartialWork(tf, P.ivc_deg, P.evo_deg) - PartialWork(t0, P.ivc_deg, P.evo_deg) * rf.p_ivc / r0.p_ivc;
  // ∫ x'(ψ) [1 − (V(ψ)/V_evo)^{n−1}] dψ, 2-point Gauss on 0.01° panels.
  const double v_evo = Vol(P, P.evo_deg);
  double eta = 0.0;
  for (int k = 0; k < 28000; ++k) {
    const double a = P.ivc_deg + 0.01 * k;
    for (double g : {-0.5773502691896258, 0.5773502691896258}) {
      const double psi = a + 0.005 * (1.0 + g);
      double dx;
      BurnFraction(P, psi, &dx);
      eta += 0.005 * dx * (1.0 - std::pow(Vol(P, psi) / v_evo, P.n_c - 1.0));
    }
  }
  EXPECT_NEAR(BurnFraction(P, P.evo_deg), 1.0, 1e-9);
  EXPECT_NEAR(wq, rf.heat_to_gas * eta, 1e-5 * wq);  // 3e-6 seen
  const double bound_evo = 1.0 - std::pow(r0.v_c / v_evo, P.n_c - 1.0);
  const double otto = 1.0 - std::pow(P.compression_ratio, 1.0 - P.n_c);
  EXPECT_LT(eta, bound_evo);
  EXPECT_LT(bound_evo, otto);
  // Fuel-conversion efficiency of the whole cycle (pumping included) against m_f LHV η_c.
  const double eff = IndicatedWork(kGeom, tf) / rf.heat_released;
  EXPECT_GT(eff, 0.3);
  EXPECT_LT(eff, (1.0 - P.wall_heat_fraction) * otto);
  // With the D12 map's exponents (n_c 1.35 → n_e 1.28) at full load: realistic and below
  // the Otto limit of the larger exponent.
  const LoadPointSynthesis R = SynthesizeLoadPoint(kGeom, {1500, 1.0}, 6, 0.2);
  const double eff_map = IndicatedWork(kGeom, R.trace) / (R.fuel_per_cylinder_kg * R.params.lhv * R.params.eta_c);
  EXPECT_LT(eff_map, 1.0 - std::pow(R.params.compression_ratio, 1.0 - R.params.n_c));
  EXPECT_GT(eff_map, 0.42);  // [E] heavy-duty net indicated efficiency 0.45–0.50
  EXPECT_LT(eff_map, 0.52);
}

TEST(Combustion, TraceIsC1AtEveryJointAndTheSeam) {
  const CombustionParams full = CombustionParamsForLoadPoint({1500, 1.0});
  const CombustionParams light = CombustionParamsForLoadPoint({1000, 0.25});
  struct Case {
    const char* name;
    CombustionParams P;
    double fuel;
  };
  for (const Case& c :
       {Case{"motored", full, 0.0}, Case{"full load", full, 220e-6}, Case{"light load", light, 60e-6}}) {
    SCOPED_TRACE(c.name);
    SynthesisReport rep;
    const PeriodicHermite a = SynthesizePressure(kGeom, c.P, c.fuel, 0.1, &rep);
    const PeriodicHermite b = SynthesizePressure(kGeom, c.P, c.fuel, 0.05);
    const double peak = PeakPressure(a);
    EXPECT_LT(rep.closure_residual, 1e-9 * peak);
    // Whole cycle, then away from the combustion (gas exchange and compression).
    const double ja = MaxSecantJump(a.y(), 0.1), jb = MaxSecantJump(b.y(), 0.05);
    EXPECT_LT(jb, 0.8 * ja);
    auto ge = [](double d) { return d > 135.0 && d < 565.0; };
    const double ga = MaxSecantJump(a.y(), 0.1, ge), gb = MaxSecantJump(b.y(), 0.05, ge);
    EXPECT_LT(gb, 0.6 * ga);
    // Size: below 12 % of the steepest slope at 0.1° (the diffusion onset dominates), and in
    // the gas exchange below 0.05 bar/deg.
    double smax = 0.0;
    for (double d : a.slopes()) smax = std::max(smax, std::abs(d));
    EXPECT_LT(ja, 0.12 * smax);
    EXPECT_LT(ga, 0.05e5 / kDeg);
    // The seam (knot 0, 720° → 0°) is no different from its neighbours.
    auto at = [](double k) { return [k](double d) { return std::abs(d - k) < 1e-9; }; };
    const double seam = MaxSecantJump(a.y(), 0.1, at(0.0));
    const double next = std::max(MaxSecantJump(a.y(), 0.1, at(0.1)), MaxSecantJump(a.y(), 0.1, at(719.9)));
    EXPECT_LT(seam, 1.5 * next + 1e-6 * smax);
    // The interpolant's own slope is continuous across the seam.
    double v1, d1, v2, d2;
    a.Eval(4.0 * M_PI - 1e-9, &v1, &d1);
    a.Eval(1e-9, &v2, &d2);
    EXPECT_NEAR(v1, v2, 1e-6 * peak);
    EXPECT_NEAR(d1, d2, 1e-4 * smax);
  }
  // The detector fires on a kink: the motored trace plus 0.2 bar·|φ − 300°|/rad.
  const PeriodicHermite m1 = SynthesizePressure(kGeom, full, 0.0, 0.1);
  const PeriodicHermite m2 = SynthesizePressure(kGeom, full, 0.0, 0.05);
  auto kinked = [](const PeriodicHermite& t, double step) {
    std::vector<double> y = t.y();
    for (size_t k = 0; k < y.size(); ++k) y[k] += 0.2e5 * std::abs(k * step - 300.0) * kDeg;
    return y;
  };
  auto ge = [](double d) { return d > 135.0 && d < 565.0; };
  const double ka = MaxSecantJump(kinked(m1, 0.1), 0.1, ge);
  const double kb = MaxSecantJump(kinked(m2, 0.05), 0.05, ge);
  EXPECT_GT(kb, 0.9 * ka);
}

TEST(Combustion, FullLoadPeakPressureAndMapFigures) {
  for (double rpm : {1000.0, 1250.0, 1500.0, 1700.0, 1900.0}) {
    SCOPED_TRACE(rpm);
    const LoadPointSynthesis R = SynthesizeLoadPoint(kGeom, {rpm, 1.0});
    EXPECT_GE(R.peak_pressure, 150e5);
    EXPECT_LE(R.peak_pressure, 180e5);
    // Peak after TDC, before 20° ATDC; start of combustion 0–5° ATDC at full load.
    EXPECT_GT(R.report.peak_angle_deg, 2.0);
    EXPECT_LT(R.report.peak_angle_deg, 20.0);
    EXPECT_GE(R.params.soc_deg, 0.0);
    EXPECT_LE(R.params.soc_deg, 5.0);
    // Plausibility [E]: λ 1.4–2.5 at full load, BSFC 180–215 g/kWh, boost 2–3 bar.
    EXPECT_GT(R.lambda, 1.4);
    EXPECT_LT(R.lambda, 2.5);
    const double bsfc = 6.0 * R.fuel_per_cylinder_kg * rpm / 120.0 / (R.brake_torque * rpm * M_PI / 30.0) * 3.6e9;
    EXPECT_GT(bsfc, 180.0);
    EXPECT_LT(bsfc, 215.0);
    EXPECT_GE(R.params.p_boost, 2.0e5);
    EXPECT_LE(R.params.p_boost, 3.0e5);
  }
  const LoadPointSynthesis R = SynthesizeLoadPoint(kGeom, {1500, 1.0});
  EXPECT_DOUBLE_EQ(R.brake_torque, 1950.0);
  EXPECT_NEAR(R.bmep, 4.0 * M_PI * 1950.0 / (6.0 * SweptVolume(kGeom)), 1e-6);
  EXPECT_NEAR(SweptVolume(kGeom) * 6.0, 11.7e-3, 0.01e-3);
}

TEST(Combustion, FuelForIndicatedWorkInvertsIndicatedWork) {
  const CombustionParams P = CombustionParamsForLoadPoint({1500, 1.0});
  const double vd = SweptVolume(kGeom);
  for (double imep_bar : {1.0, 5.0, 12.0, 23.0}) {
    SCOPED_TRACE(imep_bar);
    const double target = imep_bar * 1e5 * vd;
    const double fuel = FuelForIndicatedWork(kGeom, P, target);
    const double w = IndicatedWork(kGeom, SynthesizePressure(kGeom, P, fuel));
    EXPECT_NEAR(w, target, 1e-6 * target);
  }
  for (double fuel : {20e-6, 100e-6, 230e-6}) {
    const double w = IndicatedWork(kGeom, SynthesizePressure(kGeom, P, fuel));
    EXPECT_NEAR(FuelForIndicatedWork(kGeom, P, w), fuel, 1e-6 * fuel);
  }
  // W(m_f) increasing and continuous at 0 (the exponent blend scales with Φ).
  const double w0 = IndicatedWork(kGeom, SynthesizePressure(kGeom, P, 0.0));
  const double w1 = IndicatedWork(kGeom, SynthesizePressure(kGeom, P, 1e-9));
  EXPECT_GT(w1, w0);
  EXPECT_LT(w1 - w0, 0.1);  // 1 µg of fuel: 42 mJ of heat at most
  double prev = w0;
  for (int k = 1; k <= 12; ++k) {
    const double w = IndicatedWork(kGeom, SynthesizePressure(kGeom, P, 20e-6 * k, 0.5));
    EXPECT_GT(w, prev);
    prev = w;
  }
  EXPECT_THROW(FuelForIndicatedWork(kGeom, P, w0 - 1.0), std::invalid_argument);
}

TEST(Combustion, FrictionPositiveAndTorqueBalanceClosesOverTheMap) {
  for (double rpm : {600.0, 800.0, 1000.0, 1250.0, 1500.0, 1700.0, 1900.0, 2100.0}) {
    for (double load : {0.0, 0.25, 0.5, 0.75, 1.0}) {
      SCOPED_TRACE(std::to_string(rpm) + " rpm, load " + std::to_string(load));
      const LoadPointSynthesis R = SynthesizeLoadPoint(kGeom, {rpm, load}, 6, 0.5);
      EXPECT_GT(R.fmep, 0.0);
      EXPECT_GT(R.friction_torque, 0.0);
      EXPECT_GT(R.fuel_per_cylinder_kg, 0.0);
      EXPECT_NEAR(R.brake_torque, load * FullLoadBrakeTorque(rpm), 1e-9);
      // Indicated (from ∮ p dV of the trace) = brake + friction.
      EXPECT_NEAR(R.indicated_torque, R.brake_torque + R.friction_torque, 2e-6 * R.indicated_torque);
      // FMEP written out here (Chen–Flynn with model/combustion.h's constants: 0.3 bar +
      // 0.005·p_max + 0.08 bar/(m/s)·c_m + 0.0006 bar/(m/s)²·c_m², c_m = 2·stroke·n/60) at the
      // peak of the trace read off its samples, and the friction torque FMEP·V_d·6/(4π).
      double pmax = 0.0;
      for (double phi = -360.0; phi < 360.0; phi += 0.05) pmax = std::max(pmax, R.trace(phi * kDeg));
      const double cm = 2 * 0.154 * rpm / 60.0;
      const double fmep = (0.3 + 0.005 * pmax / 1e5 + 0.08 * cm + 0.0006 * cm * cm) * 1e5;
      EXPECT_NEAR(R.fmep, fmep, 1e-4 * fmep);
      const double vd = M_PI / 4 * 0.127 * 0.127 * 0.154;
      EXPECT_NEAR(R.friction_torque, fmep * 6 * vd / (4 * M_PI), 1e-4 * R.friction_torque);
      EXPECT_LT(R.iterations, 10);
    }
  }
  // Chen–Flynn positive for any positive peak pressure and speed.
  for (double rpm = 600; rpm <= 2100; rpm += 100)
    for (double pmax = 20e5; pmax <= 220e5; pmax += 20e5)
      EXPECT_GT(FrictionMeanEffectivePressure(kGeom, rpm, pmax), 0.0);
  EXPECT_THROW(FullLoadBrakeTorque(500.0), std::invalid_argument);
  EXPECT_THROW(CombustionParamsForLoadPoint({1500, 1.2}), std::invalid_argument);
}

TEST(Combustion, CycleToCycleDrawsAreDeterministic) {
  const CombustionParams P = CombustionParamsForLoadPoint({1500, 1.0});
  const double fuel = 220e-6;
  const CycleVariation var;  // 0.3° SOC, 1 % fuel
  const auto a = DrawCycles(P, fuel, var, 12345, 2000);
  const auto b = DrawCycles(P, fuel, var, 12345, 2000);
  const auto c = DrawCycles(P, fuel, var, 12346, 2000);
  ASSERT_EQ(a.size(), 2000u);
  int differ = 0;
  for (size_t i = 0; i < a.size(); ++i) {
    EXPECT_EQ(a[i].params.soc_deg, b[i].params.soc_deg);
    EXPECT_EQ(a[i].fuel_kg, b[i].fuel_kg);
    differ += (a[i].fuel_kg != c[i].fuel_kg);
  }
  EXPECT_EQ(differ, 2000);
  // Same stream through DrawCycle with a caller-held generator.
  std::mt19937_64 rng(12345);
  for (int i = 0; i < 5; ++i) {
    const CycleDraw d = DrawCycle(P, fuel, var, rng);
    EXPECT_EQ(d.params.soc_deg, a[i].params.soc_deg);
    EXPECT_EQ(d.fuel_kg, a[i].fuel_kg);
  }
  // Golden first draw for seed 12345 (raw mt19937_64 bits → Box–Muller; libm may differ in
  // the last bits, hence the tolerance).
  EXPECT_NEAR(a[0].params.soc_deg - P.soc_deg, kGoldenSoc0, 1e-12);
  EXPECT_NEAR(a[0].fuel_kg / fuel - 1.0, kGoldenFuel0, 1e-14);
  // Statistics: rms within 10 % of nominal for 2000 draws (σ of the rms estimate ≈ 1.6 %),
  // means within 4 standard errors.
  double ms = 0, ss = 0, mf = 0, sf = 0;
  for (const CycleDraw& d : a) {
    const double ds = d.params.soc_deg - P.soc_deg, df = d.fuel_kg / fuel - 1.0;
    ms += ds;
    ss += ds * ds;
    mf += df;
    sf += df * df;
  }
  const double n = a.size();
  EXPECT_NEAR(std::sqrt(ss / n), 0.3, 0.03);
  EXPECT_NEAR(std::sqrt(sf / n), 0.01, 0.001);
  EXPECT_LT(std::abs(ms / n), 4 * 0.3 / std::sqrt(n));
  EXPECT_LT(std::abs(mf / n), 4 * 0.01 / std::sqrt(n));
  // Premixed fraction untouched by default.
  EXPECT_EQ(a[7].params.premixed_fraction, P.premixed_fraction);
  // Per-cycle traces: valid, periodic, and their peaks spread by a few bar.
  double lo = 1e300, hi = 0;
  for (int i = 0; i < 20; ++i) {
    SynthesisReport rep;
    const PeriodicHermite t = SynthesizePressure(kGeom, a[i].params, a[i].fuel_kg, 0.5, &rep);
    EXPECT_LT(rep.closure_residual, 1e-9 * PeakPressure(t));
    lo = std::min(lo, PeakPressure(t));
    hi = std::max(hi, PeakPressure(t));
  }
  EXPECT_GT(hi - lo, 0.5e5);
  EXPECT_LT(hi - lo, 15e5);
}

TEST(Combustion, RejectsBadInput) {
  const CombustionParams P;
  EXPECT_THROW(SynthesizePressure(kGeom, P, -1e-6), std::invalid_argument);
  EXPECT_THROW(SynthesizePressure(kGeom, P, 1e-4, 0.7), std::invalid_argument);  // 720/0.7
  CombustionParams q = P;
  q.soc_deg = 140.0;  // after EVO
  EXPECT_THROW(SynthesizePressure(kGeom, q, 1e-4), std::invalid_argument);
  q = P;
  q.ivo_deg = 100.0;  // before EVO
  EXPECT_THROW(SynthesizePressure(kGeom, q, 1e-4), std::invalid_argument);
  q = P;
  q.diffusion_m = 0.0;  // slope jump at the onset
  EXPECT_THROW(SynthesizePressure(kGeom, q, 1e-4), std::invalid_argument);
  q = P;
  q.compression_ratio = 1.0;
  EXPECT_THROW(SynthesizePressure(kGeom, q, 1e-4), std::invalid_argument);
  // Angles given in another 720° window are the same engine.
  q = P;
  q.ivc_deg = P.ivc_deg + 720.0;
  q.evo_deg = P.evo_deg - 720.0;
  q.soc_deg = P.soc_deg + 720.0;
  const PeriodicHermite t1 = SynthesizePressure(kGeom, P, 1e-4, 0.5);
  const PeriodicHermite t2 = SynthesizePressure(kGeom, q, 1e-4, 0.5);
  for (size_t k = 0; k < t1.y().size(); ++k) EXPECT_NEAR(t1.y()[k], t2.y()[k], 1e-6 * t1.y()[k]);
}

TEST(Combustion, SynthesisedTraceDrivesTheSimulator) {
  // The 1500 rpm full-load trace in the bundled D12 model: the periodic solve succeeds, its
  // gas work equals 6 × ∮ p dV of the trace, and CVODES needs no more steps and error-test
  // failures than with the bundled (Mendes-derived, 1500 rpm / 1700 N m) trace.
  const EngineConfig cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
  OperatingPoint op = LoadOperatingPoint(cfg.default_operating_point, 6);
  const PeriodicResult base = SolvePeriodic(cfg.model, cfg.params, op, SolverOptions());
  ASSERT_TRUE(base.status.ok) << base.status.message;
  const LoadPointSynthesis R = SynthesizeLoadPoint(kGeom, {1500, 1.0});
  op.pressure.traces = {R.trace};
  op.pressure.trace_of_cylinder.assign(6, 0);
  op.mean_speed = 1500.0 * M_PI / 30.0;
  op.load_torque = R.brake_torque;
  op.balance = Balance::kFriction;
  const PeriodicResult pss = SolvePeriodic(cfg.model, cfg.params, op, SolverOptions());
  ASSERT_TRUE(pss.status.ok) << pss.status.message;
  EXPECT_NEAR(pss.gas_work, 6.0 * IndicatedWork(kGeom, R.trace), 1e-3 * pss.gas_work);
  EXPECT_GT(pss.friction_scale, 0.0);
  EXPECT_LE(pss.stats.steps, base.stats.steps)
      << "synthesised " << pss.stats.steps << " steps, bundled trace " << base.stats.steps;
  EXPECT_LE(pss.stats.error_test_fails, base.stats.error_test_fails)
      << "synthesised " << pss.stats.error_test_fails << " error-test failures, bundled "
      << base.stats.error_test_fails;
}

}  // namespace
}  // namespace flywheel
