#include "model/combustion.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <stdexcept>
#include <string>

#include "model/kinematics.h"

namespace flywheel {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kCycleDeg = 720.0;
constexpr double kAmbient = 1.0e5;   // ambient pressure [Pa] [E]
constexpr double kAfrStoich = 14.5;  // diesel stoichiometric air-fuel ratio [E]
constexpr double kRAir = 287.0;      // J/(kg K)

double WrapDeg(double x) {  // into [0, 720)
  double r = std::fmod(x, kCycleDeg);
  if (r < 0.0) r += kCycleDeg;
  if (r >= kCycleDeg) r -= kCycleDeg;
  return r;
}

// Smoothstep S(t) = 3t² − 2t³ on [0, 1], clamped; C¹.
double Smoothstep(double t) {
  if (t <= 0.0) return 0.0;
  if (t >= 1.0) return 1.0;
  return t * t * (3.0 - 2.0 * t);
}
// ∫_0^t S = t³ − t⁴/2 on [0, 1].
double SmoothstepIntegral(double t) {
  if (t <= 0.0) return 0.0;
  if (t >= 1.0) return 0.5 + (t - 1.0);
  return t * t * t - 0.5 * t * t * t * t;
}

// Wiebe W(φ; θ0, Δθ, m) and dW/dφ [1/deg].
double Wiebe(double phi, double theta0, double dur, double m, double a, double* dw) {
  const double u = (phi - theta0) / dur;
  if (u <= 0.0) {
    *dw = 0.0;
    return 0.0;
  }
  const double um = std::pow(u, m);
  const double e = std::exp(-a * um * u);
  *dw = a * (m + 1.0) * um * e / dur;
  return 1.0 - e;
}

// A valve: open over [open, open + dur) (window coordinates in degrees), C¹ lift shape
// with smoothstep ramps of width rho ≤ dur/2 and a flat top.
struct Valve {
  double open = 0.0, dur = 0.0, rho = 0.0;
  double Lift(double u) const {  // u = angle − open, already wrapped into [0, 720)
    if (u <= 0.0 || u >= dur) return 0.0;
    return Smoothstep(u / rho) * Smoothstep((dur - u) / rho);
  }
  // Cumulative lift fraction ∫_0^u L / ∫_0^dur L.
  double Cumulative(double u) const {
    if (u <= 0.0) return 0.0;
    if (u >= dur) return 1.0;
    const double total = dur - rho;
    double g;
    if (u <= rho) {
      g = rho * SmoothstepIntegral(u / rho);
    } else if (u <= dur - rho) {
      g = 0.5 * rho + (u - rho);
    } else {
      g = total - rho * SmoothstepIntegral((dur - u) / rho);
    }
    return g / total;
  }
};

struct CycleModel {
  double area, r, l, vc, vd, q_total;
  double chi;  // weight of the n_c → n_e blend, min(1, Φ/Φ_sat); 0 when motored
  bool fired;
  CombustionParams P;
  Valve exh, intk;  // in coordinates relative to EVO
  double open_len;  // EVO → IVC length [deg]
  double n_evo;
  double kappa;  // valve relaxation rate at full lift [1/rad]

  // Burn fraction and its slope [1/deg] at window angle phi (degrees in [ivc, ivc + 720)).
  double Burn(double phi, double* dx) const {
    double dwp, dwd;
    const double wp = Wiebe(phi, P.soc_deg, P.premixed_duration_deg, P.premixed_m, P.wiebe_a, &dwp);
    const double wd =
        Wiebe(phi, P.soc_deg + P.diffusion_delay_deg, P.diffusion_duration_deg, P.diffusion_m, P.wiebe_a, &dwd);
    const double b = P.premixed_fraction;
    *dx = b * dwp + (1.0 - b) * dwd;
    return b * wp + (1.0 - b) * wd;
  }

  // dp/dφ = a p + b at phi [rad, any value]; a [1/rad], b [Pa/rad].
  void Coefficients(double phi_rad, double* a, double* b) const {
    const double phi_deg = phi_rad / kDeg;
    const auto kin = SliderKinematics::Eval(phi_rad, r, l);
    const double v = vc + area * kin.s;
    const double dv = area * kin.ds;
    // Window angle from IVC, and from EVO.
    const double from_ivc = WrapDeg(phi_deg - P.ivc_deg);
    const double w = P.ivc_deg + from_ivc;  // in [ivc, ivc + 720)
    const double from_evo = WrapDeg(phi_deg - P.evo_deg);
    double x = 0.0, dx = 0.0;
    if (fired) x = Burn(w, &dx);
    double n;
    double ke = 0.0, ki = 0.0;
    if (from_evo < open_len) {  // gas exchange
      n = n_evo + (P.n_c - n_evo) * intk.Cumulative(from_evo - intk.open);
      const double kv = kappa * vd / v;  // filling and emptying: dp/dt ∝ ṁ / V
      ke = kv * exh.Lift(from_evo - exh.open);
      ki = kv * intk.Lift(from_evo - intk.open);
    } else {
      n = P.n_c + (P.n_e - P.n_c) * chi * x;
    }
    const double dq = q_total * dx / kDeg;  // J/rad
    *a = -n * dv / v - ke - ki;
    *b = (n - 1.0) * dq / v + ke * P.p_exhaust + ki * P.p_boost;
  }
};

void Require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("combustion: " + what);
}

CycleModel MakeModel(const EngineGeometryForCombustion& g, const CombustionParams& P, double fuel) {
  Require(g.bore > 0 && g.stroke > 0 && g.conrod > 0.5 * g.stroke,
          "geometry needs bore, stroke > 0 and conrod > stroke/2");
  Require(P.compression_ratio > 1.0, "compression_ratio must exceed 1");
  Require(P.n_c > 1.0 && P.n_e > 1.0, "polytropic exponents must exceed 1");
  Require(P.p_boost > 0 && P.p_exhaust > 0, "manifold pressures must be positive");
  Require(P.lhv > 0 && P.eta_c > 0 && P.eta_c <= 1.0, "lhv > 0 and 0 < eta_c <= 1");
  Require(P.wall_heat_fraction >= 0.0 && P.wall_heat_fraction < 1.0, "wall_heat_fraction must lie in [0, 1)");
  Require(P.t_ivc > 0.0 && P.n_e_saturation_phi > 0.0, "t_ivc and n_e_saturation_phi must be > 0");
  Require(fuel >= 0.0 && std::isfinite(fuel), "fuel mass must be finite and >= 0");
  Require(P.premixed_fraction >= 0.0 && P.premixed_fraction <= 1.0, "premixed_fraction must lie in [0, 1]");
  Require(P.premixed_duration_deg > 0 && P.diffusion_duration_deg > 0, "Wiebe durations must be positive");
  Require(P.premixed_m > 0 && P.diffusion_m > 0,
          "Wiebe exponents m must be > 0 (m = 0 gives a slope jump at the onset)");
  Require(P.diffusion_delay_deg >= 0 && P.wiebe_a > 0, "diffusion delay >= 0 and a > 0");
  Require(P.valve_ramp_deg > 0 && P.valve_flow_per_deg > 0, "valve ramp and flow must be > 0");
  CycleModel m;
  m.P = P;
  m.area = 0.25 * M_PI * g.bore * g.bore;
  m.r = 0.5 * g.stroke;
  m.l = g.conrod;
  m.vc = m.area * g.stroke / (P.compression_ratio - 1.0);
  m.vd = m.area * g.stroke;
  m.q_total = fuel * P.lhv * P.eta_c * (1.0 - P.wall_heat_fraction);
  m.fired = fuel > 0.0;
  {
    const double v_ivc = m.vc + m.area * SliderKinematics::Eval(P.ivc_deg * kDeg, m.r, m.l).s;
    const double air = P.p_boost * v_ivc / (kRAir * P.t_ivc);
    const double phi_eq = fuel * kAfrStoich / air;
    m.chi = std::min(1.0, phi_eq / P.n_e_saturation_phi);
  }
  m.kappa = P.valve_flow_per_deg / kDeg;
  // Events relative to EVO: 0 < ivo, evc < ivc (= open_len); closed part ivc → evo.
  m.open_len = WrapDeg(P.ivc_deg - P.evo_deg);
  const double ivo = WrapDeg(P.ivo_deg - P.evo_deg);
  const double evc = WrapDeg(P.evc_deg - P.evo_deg);
  Require(m.open_len > 0.0 && ivo > 0.0 && ivo < m.open_len && evc > 0.0 && evc < m.open_len,
          "valve events must run EVO < IVO, EVC < IVC within one 720° cycle");
  m.exh = {0.0, evc, std::min(P.valve_ramp_deg, 0.5 * evc)};
  m.intk = {ivo, m.open_len - ivo, std::min(P.valve_ramp_deg, 0.5 * (m.open_len - ivo))};
  // Start of combustion in the window [ivc, ivc + 720) that the Wiebe functions use.
  m.P.soc_deg = P.ivc_deg + WrapDeg(P.soc_deg - P.ivc_deg);
  Require(m.P.soc_deg > P.ivc_deg && m.P.soc_deg < P.ivc_deg + (kCycleDeg - m.open_len),
          "soc_deg must lie between ivc_deg and evo_deg");
  double dx;
  const double evo_w = P.ivc_deg + WrapDeg(P.evo_deg - P.ivc_deg);
  m.n_evo = m.fired ? P.n_c + (P.n_e - P.n_c) * m.chi * m.Burn(evo_w, &dx) : P.n_c;
  return m;
}

}  // namespace

double PistonArea(const EngineGeometryForCombustion& g) {
  return 0.25 * M_PI * g.bore * g.bore;
}
double SweptVolume(const EngineGeometryForCombustion& g) {
  return PistonArea(g) * g.stroke;
}
double ClearanceVolume(const EngineGeometryForCombustion& g, double rc) {
  return SweptVolume(g) / (rc - 1.0);
}
double CylinderVolume(const EngineGeometryForCombustion& g, double rc, double phi_rad) {
  const auto kin = SliderKinematics::Eval(phi_rad, 0.5 * g.stroke, g.conrod);
  return ClearanceVolume(g, rc) + PistonArea(g) * kin.s;
}
double MeanPistonSpeed(const EngineGeometryForCombustion& g, double rpm) {
  return 2.0 * g.stroke * rpm / 60.0;
}

double BurnFraction(const CombustionParams& P, double phi_deg, double* dx) {
  // Angle and start of combustion in the window [ivc, ivc + 720).
  const double w = P.ivc_deg + WrapDeg(phi_deg - P.ivc_deg);
  const double soc = P.ivc_deg + WrapDeg(P.soc_deg - P.ivc_deg);
  double dwp, dwd;
  const double wp = Wiebe(w, soc, P.premixed_duration_deg, P.premixed_m, P.wiebe_a, &dwp);
  const double wd = Wiebe(w, soc + P.diffusion_delay_deg, P.diffusion_duration_deg, P.diffusion_m, P.wiebe_a, &dwd);
  const double b = P.premixed_fraction;
  if (dx) *dx = b * dwp + (1.0 - b) * dwd;
  return b * wp + (1.0 - b) * wd;
}

PeriodicHermite SynthesizePressure(const EngineGeometryForCombustion& geom, const CombustionParams& params, double fuel,
                                   double step_deg, SynthesisReport* report) {
  Require(step_deg > 0.0 && step_deg <= 10.0, "step_deg must lie in (0, 10]");
  const long n_steps = std::lround(kCycleDeg / step_deg);
  Require(n_steps >= 72 && std::abs(n_steps * step_deg - kCycleDeg) < 1e-9 * kCycleDeg, "step_deg must divide 720");
  const CycleModel m = MakeModel(geom, params, fuel);
  const int nsub = std::max(1, static_cast<int>(std::ceil(step_deg / 0.1 - 1e-9)));
  const double h = step_deg * kDeg / nsub;

  // Affine RK4 map of each output step: p_{k+1} = alpha_k p_k + beta_k.
  std::vector<double> alpha(n_steps), beta(n_steps);
  double a0, b0;
  m.Coefficients(0.0, &a0, &b0);
  for (long k = 0; k < n_steps; ++k) {
    double al = 1.0, be = 0.0;
    for (int j = 0; j < nsub; ++j) {
      const double phi = (static_cast<double>(k) * nsub + j) * h;
      double am, bm, a1, b1;
      m.Coefficients(phi + 0.5 * h, &am, &bm);
      m.Coefficients(phi + h, &a1, &b1);
      // One RK4 step of p' = a p + b, as p ↦ A p + B.
      auto step = [&](double p, bool with_b) {
        const double c0 = with_b ? b0 : 0.0, cm = with_b ? bm : 0.0, c1 = with_b ? b1 : 0.0;
        const double k1 = a0 * p + c0;
        const double k2 = am * (p + 0.5 * h * k1) + cm;
        const double k3 = am * (p + 0.5 * h * k2) + cm;
        const double k4 = a1 * (p + h * k3) + c1;
        return p + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
      };
      const double A = step(1.0, false);
      const double B = step(0.0, true);
      al = A * al;
      be = A * be + B;
      a0 = a1;
      b0 = b1;
    }
    alpha[k] = al;
    beta[k] = be;
  }
  double al_tot = 1.0, be_tot = 0.0;
  for (long k = 0; k < n_steps; ++k) {
    al_tot = alpha[k] * al_tot;
    be_tot = alpha[k] * be_tot + beta[k];
  }
  Require(al_tot < 1.0 - 1e-12, "cycle map is not contracting (valve flow too small?)");
  std::vector<double> x(n_steps), y(n_steps);
  double p = be_tot / (1.0 - al_tot);
  const double p0 = p;
  for (long k = 0; k < n_steps; ++k) {
    x[k] = k * step_deg * kDeg;
    y[k] = p;
    p = alpha[k] * p + beta[k];
  }
  Require(std::all_of(y.begin(), y.end(), [](double v) { return v > 0.0 && std::isfinite(v); }),
          "synthesised pressure is not positive and finite");
  PeriodicHermite trace(x, y, 4.0 * M_PI);
  if (report) {
    report->closure_residual = std::abs(p - p0);
    report->v_c = m.vc;
    report->v_ivc = CylinderVolume(geom, params.compression_ratio, params.ivc_deg * kDeg);
    report->p_ivc = trace(params.ivc_deg * kDeg);
    report->p_evo = trace(params.evo_deg * kDeg);
    report->heat_released = fuel * params.lhv * params.eta_c;
    report->heat_to_gas = m.q_total;
    report->exponent_blend = m.chi;
    const long imax = std::max_element(y.begin(), y.end()) - y.begin();
    double ang = imax * step_deg;
    if (ang >= 360.0) ang -= kCycleDeg;
    report->peak_angle_deg = ang;
  }
  return trace;
}

double IndicatedWork(const EngineGeometryForCombustion& geom, const PeriodicHermite& trace) {
  // 4-point Gauss–Legendre on [−1, 1].
  static const std::array<double, 4> gx = {-0.8611363115940526, -0.3399810435848563, 0.3399810435848563,
                                           0.8611363115940526};
  static const std::array<double, 4> gw = {0.3478548451374538, 0.6521451548625461, 0.6521451548625461,
                                           0.3478548451374538};
  const auto& xs = trace.x();
  const size_t n = xs.size();
  const double area = PistonArea(geom), r = 0.5 * geom.stroke, l = geom.conrod;
  double w = 0.0;
  for (size_t k = 0; k < n; ++k) {
    const double x0 = xs[k];
    const double x1 = (k + 1 < n) ? xs[k + 1] : xs[0] + trace.period();
    const double c = 0.5 * (x0 + x1), hw = 0.5 * (x1 - x0);
    double s = 0.0;
    for (int j = 0; j < 4; ++j) {
      const double phi = c + hw * gx[j];
      const auto kin = SliderKinematics::Eval(phi, r, l);
      s += gw[j] * trace(phi) * area * kin.ds;
    }
    w += hw * s;
  }
  return w;
}

double IndicatedMeanEffectivePressure(const EngineGeometryForCombustion& geom, const PeriodicHermite& trace) {
  return IndicatedWork(geom, trace) / SweptVolume(geom);
}

double PeakPressure(const PeriodicHermite& trace) {
  return trace.Max();
}

double FuelForIndicatedWork(const EngineGeometryForCombustion& geom, const CombustionParams& params, double target,
                            double step_deg) {
  auto work = [&](double fuel) { return IndicatedWork(geom, SynthesizePressure(geom, params, fuel, step_deg)); };
  const double w0 = work(0.0);
  Require(std::isfinite(target) && target > w0, "target indicated work " + std::to_string(target) +
                                                    " J is not above the motored (fuel 0) work " + std::to_string(w0) +
                                                    " J");
  // Upper bracket: start from a 30 % conversion guess and double.
  double hi = (target - w0) / (0.3 * params.lhv * params.eta_c);
  double whi = work(hi);
  int doublings = 0;
  while (whi <= target) {
    Require(++doublings <= 40, "target indicated work not reachable");
    hi *= 2.0;
    whi = work(hi);
  }
  double lo = 0.0, wlo = w0;
  // Illinois (bracketed secant with halving of the stale end's residual).
  double flo = wlo - target, fhi = whi - target;
  int side = 0;
  for (int it = 0; it < 200; ++it) {
    const double mid = hi - fhi * (hi - lo) / (fhi - flo);
    const double fm = work(mid) - target;
    if (fm == 0.0) return mid;
    if ((fm < 0.0) == (flo < 0.0)) {
      lo = mid;
      flo = fm;
      if (side == -1) fhi *= 0.5;
      side = -1;
    } else {
      hi = mid;
      fhi = fm;
      if (side == +1) flo *= 0.5;
      side = +1;
    }
    if (hi - lo <= 1e-9 * hi || std::abs(fm) <= 1e-12 * std::abs(target)) return mid;
  }
  return 0.5 * (lo + hi);
}

double TrappedAirMass(const SynthesisReport& rep, const CombustionParams& P) {
  return rep.p_ivc * rep.v_ivc / (kRAir * P.t_ivc);
}
double Lambda(const SynthesisReport& rep, const CombustionParams& P, double fuel) {
  return TrappedAirMass(rep, P) / (fuel * kAfrStoich);
}

// ---- operating map ----------------------------------------------------------------------

namespace {
double Interp(const std::vector<std::array<double, 2>>& t, double x) {
  for (size_t i = 1; i < t.size(); ++i) {
    if (x <= t[i][0]) {
      const double u = (x - t[i - 1][0]) / (t[i][0] - t[i - 1][0]);
      return t[i - 1][1] + u * (t[i][1] - t[i - 1][1]);
    }
  }
  return t.back()[1];
}
void RequireSpeed(double rpm) {
  Require(std::isfinite(rpm) && rpm >= 600.0 && rpm <= 2100.0,
          "speed " + std::to_string(rpm) + " rpm outside the map (600–2100 rpm)");
}
}  // namespace

double FullLoadBrakeTorque(double rpm) {
  RequireSpeed(rpm);
  // [E, D12 420-hp class]: peak torque plateau near 1250 rpm, rated power near 1900 rpm,
  // governor droop above; below 1000 rpm limited by smoke (low boost).
  static const std::vector<std::array<double, 2>> t = {{600, 1000},  {800, 1450},  {1000, 1850}, {1250, 2000},
                                                       {1500, 1950}, {1700, 1800}, {1900, 1600}, {2100, 1250}};
  return Interp(t, rpm);
}

CombustionParams CombustionParamsForLoadPoint(const LoadPoint& lp) {
  RequireSpeed(lp.speed_rpm);
  Require(lp.load_fraction >= 0.0 && lp.load_fraction <= 1.0, "load_fraction must lie in [0, 1]");
  const double n = lp.speed_rpm, L = lp.load_fraction;
  const double sn = (n - 1000.0) / 900.0;  // 0 at 1000 rpm, 1 at 1900 rpm
  CombustionParams P;
  // Full-load boost (abs) [E]: a fixed-geometry wastegated turbo, low at low speed.
  static const std::vector<std::array<double, 2>> boost = {{600, 1.35e5}, {800, 1.8e5},   {1000, 2.45e5},
                                                           {1250, 2.7e5}, {1500, 2.85e5}, {1700, 2.9e5},
                                                           {1900, 2.9e5}, {2100, 2.7e5}};
  // Part load: boost pressure rise ∝ load^1.3 [E].
  P.p_boost = kAmbient + (Interp(boost, n) - kAmbient) * std::pow(L, 1.3);
  // Exhaust manifold a little below boost (positive scavenging Δp, no EGR) plus
  // 0.03 bar after-treatment back pressure [E].
  P.p_exhaust = kAmbient + 0.03e5 + 0.92 * (P.p_boost - kAmbient);
  P.t_ivc = 315.0 + 20.0 * L;                        // [E]
  P.compression_ratio = 17.5;                        // [E]
  P.n_c = std::clamp(1.35 + 0.01 * sn, 1.32, 1.37);  // less heat loss time at speed [E]
  P.n_e = 1.28;                                      // fully heated charge; lighter loads blend less far (χ) [E]
  P.eta_c = 0.97 + 0.01 * L;                         // [E]
  // Wall heat loss while burning: relatively larger at light load [E].
  P.wall_heat_fraction = 0.15 + 0.05 * (1.0 - L);
  // Valve flow per crank degree falls with speed (less time per degree) [E].
  P.valve_flow_per_deg = 0.15 * 1500.0 / n;
  // Start of combustion = injection + ignition delay [E]: injection advanced with speed
  // (3.5° BTDC at 1000 rpm, 7° at 1900), delay 0.7 ms at full load, 1.2 ms at zero load.
  const double soi = -3.5 - 3.5 * sn;
  const double delay_ms = 0.7 + 0.5 * (1.0 - L);
  P.soc_deg = soi + 6.0 * n * delay_ms * 1e-3;
  // Double Wiebe [E]: premixed share grows at light load (longer delay, less fuel);
  // diffusion burn longer in crank degrees at higher speed and with more fuel.
  P.premixed_fraction = 0.10 + 0.35 * (1.0 - L) * (1.0 - L);
  P.premixed_duration_deg = 6.0 + 2.0 * (1.0 - L);
  P.premixed_m = 2.5;
  P.diffusion_duration_deg = std::clamp(40.0 + 10.0 * L + 10.0 * sn, 40.0, 70.0);
  P.diffusion_m = 0.7;
  P.diffusion_delay_deg = 2.0;
  return P;
}

double FrictionMeanEffectivePressure(const EngineGeometryForCombustion& geom, double rpm, double pmax,
                                     const FrictionModel& fm) {
  const double cm = MeanPistonSpeed(geom, rpm);
  const double bar = fm.a_bar + fm.b * (pmax / 1e5) + fm.c_bar_per_mps * cm + fm.d_bar_per_mps2 * cm * cm;
  return bar * 1e5;
}

LoadPointSynthesis SynthesizeLoadPoint(const EngineGeometryForCombustion& geom, const LoadPoint& lp, int cylinders,
                                       double step_deg, const FrictionModel& fm) {
  Require(cylinders >= 1, "cylinders must be >= 1");
  LoadPointSynthesis R;
  R.point = lp;
  R.params = CombustionParamsForLoadPoint(lp);
  const double vd = SweptVolume(geom);
  const double vd_total = cylinders * vd;
  const double to_torque = vd_total / (4.0 * M_PI);  // MEP [Pa] → engine torque [N m]
  R.brake_torque = lp.load_fraction * FullLoadBrakeTorque(lp.speed_rpm);
  R.bmep = R.brake_torque / to_torque;
  double pmax = 140e5;  // first guess
  for (int it = 1; it <= 50; ++it) {
    R.iterations = it;
    R.fmep = FrictionMeanEffectivePressure(geom, lp.speed_rpm, pmax, fm);
    const double target = (R.bmep + R.fmep) * vd;
    R.fuel_per_cylinder_kg = FuelForIndicatedWork(geom, R.params, target, step_deg);
    R.trace = SynthesizePressure(geom, R.params, R.fuel_per_cylinder_kg, step_deg, &R.report);
    const double pnew = PeakPressure(R.trace);
    const bool done = std::abs(pnew - pmax) < 1.0;
    pmax = pnew;
    if (done) break;
  }
  R.peak_pressure = pmax;
  R.fmep = FrictionMeanEffectivePressure(geom, lp.speed_rpm, pmax, fm);
  R.friction_torque = R.fmep * to_torque;
  R.imep = IndicatedMeanEffectivePressure(geom, R.trace);
  R.indicated_torque = R.imep * to_torque;
  R.lambda = Lambda(R.report, R.params, R.fuel_per_cylinder_kg);
  return R;
}

// ---- cycle-to-cycle variation ---------------------------------------------------------------

namespace {
// Uniform in (0, 1) from the top 53 bits of one raw draw.
double Uniform01(std::mt19937_64& rng) {
  return (static_cast<double>(rng() >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}
double StandardNormal(std::mt19937_64& rng) {  // Box–Muller, cosine branch only
  const double u1 = Uniform01(rng), u2 = Uniform01(rng);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}
}  // namespace

CycleDraw DrawCycle(const CombustionParams& nominal, double fuel, const CycleVariation& v, std::mt19937_64& rng) {
  auto clip = [&](double z) { return std::clamp(z, -v.clip_sigma, v.clip_sigma); };
  const double z_soc = clip(StandardNormal(rng));
  const double z_fuel = clip(StandardNormal(rng));
  const double z_beta = clip(StandardNormal(rng));
  CycleDraw d;
  d.params = nominal;
  d.params.soc_deg = nominal.soc_deg + v.soc_rms_deg * z_soc;
  d.params.premixed_fraction = std::clamp(nominal.premixed_fraction + v.premixed_fraction_rms * z_beta, 0.0, 1.0);
  d.fuel_kg = std::max(0.0, fuel * (1.0 + v.fuel_rms_relative * z_fuel));
  return d;
}

std::vector<CycleDraw> DrawCycles(const CombustionParams& nominal, double fuel, const CycleVariation& v,
                                  std::uint64_t seed, int n_cycles) {
  Require(n_cycles >= 0, "n_cycles must be >= 0");
  std::mt19937_64 rng(seed);
  std::vector<CycleDraw> out;
  out.reserve(n_cycles);
  for (int i = 0; i < n_cycles; ++i) out.push_back(DrawCycle(nominal, fuel, v, rng));
  return out;
}

}  // namespace flywheel
