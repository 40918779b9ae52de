// Cylinder-pressure synthesis for synthetic test-bed campaigns (model stage).
//
// A single-zone model over the cylinder's own angle φ (0 at firing TDC, cycle 720°),
// written as ONE linear ODE in p that holds over the whole cycle:
//
//   dp/dφ = −n(φ) p/V dV/dφ + (n(φ) − 1)/V dQ/dφ − k_e(φ) (p − p_exh) − k_i(φ) (p − p_boost)
//
//   V(φ)  = V_c + A_p s(φ),  V_c = V_d / (r_c − 1),  s from SliderKinematics.
//   Q(φ)  = m_f · LHV · η_c · x(φ), double Wiebe
//           x = β W(φ; θ0, Δθ_p, m_p) + (1 − β) W(φ; θ0 + d, Δθ_d, m_d),
//           W = 1 − exp(−a ((φ − θ0)/Δθ)^(m+1)) for φ > θ0, a = 6.9.
//   Q(φ)  reaching the gas: the above times (1 − wall_heat_fraction) (heat lost to the walls
//         while burning; the polytropic exponents carry the rest of the heat transfer).
//   n(φ)  closed part (IVC..EVO): n_c + (n_e − n_c)·χ·x(φ), χ = min(1, Φ/Φ_sat), Φ the
//         overall equivalence ratio m_f·14.5 / m_air, m_air = p_boost V_ivc / (R T_ivc).
//         χ is an addition to the brief's blend: without it the switch to the lower n_e is a
//         free source of work (≈ 160 J/cycle, 0.8 bar IMEP, in a trial at 2.8 bar boost) that
//         does not vanish as m_f → 0, so W(m_f) would jump at 0 and light-load fuel would be
//         badly underestimated. With χ the exponent drops only as far as the charge has
//         been heated (lean, light-load cycles stay near n_c). χ = 0 when m_f = 0 (motored).
//         open part (EVO..IVC):   n(EVO) + (n_c − n(EVO))·F_i(φ), F_i the intake valve's
//                                 cumulative-lift fraction (0 before IVO, 1 at IVC), so n is
//                                 continuous at both valve events.
//   k_e, k_i: linear "filling and emptying" valve-flow rates, κ·L(φ)·V_d/V(φ), with L a C¹
//         lift shape (smoothstep ramps of valve_ramp_deg at opening and closing, flat between)
//         and the 1/V factor of dp/dt = R T ṁ / V (a small cylinder volume near gas-exchange
//         TDC follows the manifolds closely). Both are zero from IVC to EVO, which is then
//         exactly the closed-cycle equation of the brief.
//
// Gas exchange, then, is blow-down from EVO towards p_exh (the cylinder relaxes with the
// exhaust valve's growing lift), the exhaust stroke a little above p_exh (piston pumping
// against a finite valve flow), the intake stroke a little below p_boost, and compression from
// IVC at p(IVC) ≈ p_boost (slightly above: the piston has risen for ivc − (−180)° before the
// intake valve shut). The right-hand side is continuous in φ, so p is C¹ (the Wiebe terms are
// continuous at their onsets for m > 0; the valve rates are C¹). Because the ODE is linear in p,
// the 720°-periodic solution is found exactly: one RK4 pass gives the affine cycle map
// p(720°) = α p(0) + β and p(0) = β / (1 − α). The samples on the uniform grid become a
// PeriodicHermite; closure at 720° holds to rounding and is checked (see SynthesisReport).
//
// Angles in the parameters are in degrees of the cylinder's own crank angle after firing TDC;
// valve events may be given in any 720° window (ivc −150 ≡ 570). Pressures absolute, in Pa.
//
// Flags: [S] standard / primary, [E] estimate (see /work/shared/reference/PARAMETERS.md,
// "Pressure synthesis" and "Engine geometry").
#pragma once

#include <cstdint>
#include <random>
#include <vector>

#include "model/pressure.h"

namespace flywheel {

struct EngineGeometryForCombustion {
  double bore = 0.127;    // m [M] DC12 piston-kit listings
  double stroke = 0.154;  // m [E] from bore and 11.7 L
  double conrod = 0.255;  // m [E] (r/l ≈ 0.30)
};

// Defaults: a D12-like full-load point near 1500 rpm (all [E] unless noted).
struct CombustionParams {
  double compression_ratio = 17.5;       // [E] 17–18
  double n_c = 1.35;                     // compression polytropic exponent [E] 1.32–1.37
  double n_e = 1.28;                     // expansion polytropic exponent [E] 1.25–1.32
  double p_boost = 2.8e5;                // intake-manifold (boost) pressure, abs [Pa] [E] 2–3 bar
  double p_exhaust = 2.65e5;             // exhaust-manifold pressure, abs [Pa] [E]
  double t_ivc = 330.0;                  // charge temperature at IVC [K] [E]; for the trapped
                                         // air (λ report and the Φ of χ), not the gas law
  double lhv = 42.7e6;                   // diesel lower heating value [J/kg] [S]
  double eta_c = 0.98;                   // combustion efficiency [E]
  double wall_heat_fraction = 0.15;      // share of the released heat lost to the walls while
                                         // burning [E]; sets the fuel-conversion efficiency
  double n_e_saturation_phi = 0.65;      // Φ at which the exponent blend reaches n_e (λ ≈ 1.5) [E]
  double ivc_deg = -150.0;               // intake valve closing, 30° ABDC [E]
  double evo_deg = 130.0;                // exhaust valve opening, 50° BBDC [E]
  double ivo_deg = 345.0;                // intake valve opening, 15° BTDC gas exchange [E]
  double evc_deg = 375.0;                // exhaust valve closing, 15° ATDC gas exchange [E]
  double valve_ramp_deg = 30.0;          // lift ramp (C¹ smoothstep) at opening and closing [E]
  double valve_flow_per_deg = 0.15;      // relaxation rate at full lift [1/deg] [E]: ≈ 5 e-folds
                                         // of blow-down by BDC, ≈ 0.3 bar pumping over the strokes
  double soc_deg = 1.0;                  // start of combustion θ0 [deg ATDC] [E] 0–5
  double premixed_fraction = 0.10;       // β [E] 0.05–0.15 full load, 0.3–0.5 light load
  double premixed_duration_deg = 6.0;    // Δθ_p [E] 5–10
  double premixed_m = 2.5;               // m_p [E] 2–3
  double diffusion_duration_deg = 55.0;  // Δθ_d [E] 40–70
  double diffusion_m = 0.7;              // m_d [E] 0.5–1.5
  double diffusion_delay_deg = 2.0;      // d: diffusion Wiebe starts at θ0 + d [E]
  double wiebe_a = 6.9;                  // 99.9 % burnt at Δθ [S, standard]
};

// What one synthesis produced besides the trace (for tests and reports).
struct SynthesisReport {
  double p_ivc = 0.0;             // pressure at IVC [Pa]
  double p_evo = 0.0;             // pressure at EVO [Pa]
  double v_c = 0.0;               // clearance volume [m³]
  double v_ivc = 0.0;             // volume at IVC [m³]
  double heat_released = 0.0;     // m_f LHV η_c [J]
  double heat_to_gas = 0.0;       // heat_released · (1 − wall_heat_fraction) [J]
  double exponent_blend = 0.0;    // χ of the n_c → n_e blend
  double closure_residual = 0.0;  // |p(720°) − p(0°)| of the integrated samples [Pa]
  double peak_angle_deg = 0.0;    // angle of the peak sample, in [−360, 360)
};

// The trace, sampled on φ_k = k·step_deg, k = 0 … 720/step − 1 (step must divide 720).
// The RK4 integration uses sub-steps of at most 0.1°. Throws std::invalid_argument on bad
// parameters (r_c ≤ 1, n ≤ 1, negative fuel, β outside [0, 1], valve events out of order, …).
PeriodicHermite SynthesizePressure(const EngineGeometryForCombustion& geom, const CombustionParams& params,
                                   double fuel_mass_per_cycle_kg, double step_deg = 0.1,
                                   SynthesisReport* report = nullptr);

// Burn fraction x(φ) of the double Wiebe (φ in degrees, any value; wrapped into the cycle
// window that starts at IVC). dxdphi_deg, if given, gets dx/dφ [1/deg].
double BurnFraction(const CombustionParams& params, double phi_deg, double* dxdphi_deg = nullptr);

// Geometry helpers.
double PistonArea(const EngineGeometryForCombustion& geom);   // m²
double SweptVolume(const EngineGeometryForCombustion& geom);  // m³ per cylinder
double ClearanceVolume(const EngineGeometryForCombustion& geom, double compression_ratio);
double CylinderVolume(const EngineGeometryForCombustion& geom, double compression_ratio, double phi_rad);
double MeanPistonSpeed(const EngineGeometryForCombustion& geom, double speed_rpm);  // m/s

// ∮ p dV over the cycle [J] (net indicated work, pumping loop included), p from the trace
// (absolute; a constant back pressure adds nothing over a closed cycle). Gauss–Legendre,
// 4 points per Hermite piece.
double IndicatedWork(const EngineGeometryForCombustion& geom, const PeriodicHermite& trace);
// IMEP = W / V_d [Pa].
double IndicatedMeanEffectivePressure(const EngineGeometryForCombustion& geom, const PeriodicHermite& trace);
// Largest sample [Pa] (the Fritsch–Carlson pieces never overshoot their samples).
double PeakPressure(const PeriodicHermite& trace);

// Fuel per cycle [kg] whose trace has IndicatedWork = target_work [J]. W(m_f) is increasing
// and continuous (also at 0, thanks to χ); bracket [0, m_hi] (m_hi from a 30 % conversion
// guess, doubled until it brackets), then Illinois (bracketed secant) to 1e-9 relative in
// fuel (≈ 1e-9 relative in work). Throws std::invalid_argument when the target is not above
// the motored work (fuel 0: the pumping loop alone, slightly negative) or is not finite.
double FuelForIndicatedWork(const EngineGeometryForCombustion& geom, const CombustionParams& params, double target_work,
                            double step_deg = 0.1);

// Trapped air [kg] at IVC (ideal gas, p_ivc V_ivc / (R T_ivc)) and the relative air-fuel
// ratio λ = m_air / (m_f · 14.5) [E stoichiometric AFR of diesel]. Reports only.
double TrappedAirMass(const SynthesisReport& report, const CombustionParams& params);
double Lambda(const SynthesisReport& report, const CombustionParams& params, double fuel_mass_per_cycle_kg);

// ---- D12-like operating map ------------------------------------------------------------

struct LoadPoint {
  double speed_rpm = 1500.0;
  double load_fraction = 1.0;  // brake torque / full-load brake torque, 0 … 1
};

// Full-load brake torque of the whole engine [N m], piecewise linear through
//   600:1000, 800:1450, 1000:1850, 1250:2000, 1500:1950, 1700:1800, 1900:1600, 2100:1250
// [E, D12 420-hp class; 1600 N m at 1900 rpm is 318 kW]. Throws outside 600–2100 rpm.
double FullLoadBrakeTorque(double speed_rpm);

// Combustion parameters of a load point (all [E], see the .cc for each law).
CombustionParams CombustionParamsForLoadPoint(const LoadPoint& lp);

// Chen–Flynn friction mean effective pressure [Pa]:
//   FMEP = A + B·p_max + C·c_m + D·c_m²,  p_max in bar, c_m mean piston speed [m/s],
//   A = 0.3 bar, B = 0.005, C = 0.08 bar/(m/s), D = 0.0006 bar/(m/s)²  [E, heavy-duty].
struct FrictionModel {
  double a_bar = 0.3;
  double b = 0.005;
  double c_bar_per_mps = 0.08;
  double d_bar_per_mps2 = 0.0006;
};
double FrictionMeanEffectivePressure(const EngineGeometryForCombustion& geom, double speed_rpm, double peak_pressure_pa,
                                     const FrictionModel& fm = {});

// A load point solved through: the friction depends on p_max, which depends on the fuel, so
// fuel and friction are iterated to a fixed point (|Δp_max| < 1 Pa; a few passes).
// Torques are whole-engine [N m] (four-stroke: T = MEP · V_d,total / 4π).
struct LoadPointSynthesis {
  LoadPoint point;
  CombustionParams params;
  PeriodicHermite trace;  // one cylinder, all cylinders alike
  SynthesisReport report;
  double fuel_per_cylinder_kg = 0.0;  // per cycle
  double brake_torque = 0.0;
  double friction_torque = 0.0;
  double indicated_torque = 0.0;              // from ∮ p dV of the trace (net, pumping included)
  double bmep = 0.0, fmep = 0.0, imep = 0.0;  // [Pa]
  double peak_pressure = 0.0;                 // [Pa]
  double lambda = 0.0;
  int iterations = 0;
};
LoadPointSynthesis SynthesizeLoadPoint(const EngineGeometryForCombustion& geom, const LoadPoint& lp, int cylinders = 6,
                                       double step_deg = 0.1, const FrictionModel& fm = {});

// ---- cycle-to-cycle variation --------------------------------------------------------------

struct CycleVariation {
  double soc_rms_deg = 0.3;            // start-of-combustion jitter [deg rms] [E]
  double fuel_rms_relative = 0.01;     // fuel per cycle [relative rms] [E]
  double premixed_fraction_rms = 0.0;  // absolute, β clamped to [0, 1]
  double clip_sigma = 4.0;             // draws are clipped at ±clip_sigma σ (fuel stays > 0)
};
struct CycleDraw {
  CombustionParams params;
  double fuel_kg = 0.0;
};
// One cycle's perturbed parameters. Deterministic for a given generator state on every
// platform: the normal deviates come from the raw 64-bit output of mt19937_64 (specified by
// the standard) through Box–Muller, not std::normal_distribution (whose algorithm is not).
// Exactly three normals (six raw draws) are consumed per call.
CycleDraw DrawCycle(const CombustionParams& nominal, double nominal_fuel_kg, const CycleVariation& var,
                    std::mt19937_64& rng);
// n_cycles draws from a generator seeded with seed.
std::vector<CycleDraw> DrawCycles(const CombustionParams& nominal, double nominal_fuel_kg, const CycleVariation& var,
                                  std::uint64_t seed, int n_cycles);

}  // namespace flywheel
