// Measure stage against closed forms and published figures: the speed-uncertainty bound
// of eq. (3.2), the instrument forward models (S6, Rotec's frequency scaler, clock and
// REAL32 resolution), pegging of the pressure chain, spacing-error estimation and
// compensation, and cycle averaging. Everything here is built by hand (no engine model),
// so each expected value is a formula, and each tolerance is derived next to it.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <numeric>
#include <random>
#include <vector>

#include "measure/instruments.h"
#include "measure/processing.h"
#include "model/orders.h"

namespace flywheel {
namespace {

constexpr double kDeg = M_PI / 180.0;
constexpr double kRpm = M_PI / 30.0;  // rpm -> rad/s

// ---- motion records built by hand ------------------------------------------------------

// One body ("flywheel") on a 0.1° grid from angle a0 to a1 with t(θ), ω(θ) given.
template <class T, class W>
MotionRecord HandRecord(double a1, T time_of, W speed_of, double a0 = 0.0, double step = 0.1 * kDeg) {
  MotionRecord r;
  r.bodies = {"flywheel"};
  r.angle.assign(1, {});
  r.speed.assign(1, {});
  const long long n0 = static_cast<long long>(std::floor(a0 / step + 1e-9));
  const long long n = static_cast<long long>(std::ceil(a1 / step));
  for (long long i = n0; i <= n; ++i) {
    const double a = step * static_cast<double>(i);
    r.t.push_back(time_of(a));
    r.angle[0].push_back(a);
    r.speed[0].push_back(speed_of(a));
  }
  r.cycles = static_cast<int>(a1 / (4 * M_PI));
  return r;
}

// Constant speed w from t0 at angle 0.
MotionRecord ConstantSpeed(double w, double a1, double t0) {
  return HandRecord(
      a1, [&](double a) { return t0 + a / w; }, [&](double) { return w; });
}

// Constant acceleration: θ(t) = w0 t + α t²/2, so t(θ) = 2θ / (w0 + √(w0² + 2αθ)) (the
// form without cancellation) and ω(θ) = √(w0² + 2αθ).
double AccelTime(double w0, double alpha, double a) {
  return 2 * a / (w0 + std::sqrt(w0 * w0 + 2 * alpha * a));
}
double AccelSpeed(double w0, double alpha, double a) {
  return std::sqrt(w0 * w0 + 2 * alpha * a);
}
MotionRecord ConstantAcceleration(double w0, double alpha, double a1) {
  return HandRecord(
      a1, [&](double a) { return AccelTime(w0, alpha, a); }, [&](double a) { return AccelSpeed(w0, alpha, a); });
}

// Third-order speed variation ω(θ) = ω̄ (1 + ε cos(3θ + φ)). Exact time:
// ∫ dx/(1 + ε cos x) = (x − 2 atan(β sin x / (1 + β cos x))) / √(1 − ε²), β = ε/(1 + √(1 − ε²)),
// with x = 3θ + φ, so t(θ) = (F(3θ + φ) − F(φ)) / (3ω̄).
struct ThirdOrder {
  double wbar, eps, phi;
  double F(double x) const {
    const double s = std::sqrt(1 - eps * eps), b = eps / (1 + s);
    return (x - 2 * std::atan2(b * std::sin(x), 1 + b * std::cos(x))) / s;
  }
  double Time(double a) const { return (F(3 * a + phi) - F(phi)) / (3 * wbar); }
  double Speed(double a) const { return wbar * (1 + eps * std::cos(3 * a + phi)); }
  // From −1° (so that mark 0 is inside the record whatever its spacing error) to a1.
  MotionRecord Record(double a1) const {
    return HandRecord(
        a1, [&](double a) { return Time(a); }, [&](double a) { return Speed(a); }, -1 * kDeg);
  }
};

double Rms(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x * x;
  return std::sqrt(s / v.size());
}

// =====================================================================================
// 1. Eq. (3.2) against the thesis's figures (shared/reference/VALIDATION.md).
// =====================================================================================

// The thesis prints "about 54 rpm", "about 5.4 rpm", "about 0.027 rpm", "about 0.9 rpm":
// each must round to the printed figure, i.e. lie within half a unit of its last digit.
TEST(SpeedUncertainty, ReproducesThesisFigures) {
  const double w = 1500 * kRpm;
  struct Case {
    const char* what;
    double dtheta_deg, clock, printed_rpm, half_unit_rpm;
  } cases[] = {
      {"Indiscope 500 kHz, 1 deg", 1.0, 5e5, 54.0, 0.5},
      {"Indiscope resampled to 10 deg", 10.0, 5e5, 5.4, 0.05},
      {"Rotec 1 GHz, 1 deg", 1.0, 1e9, 0.027, 0.0005},
      {"S6 5 MHz, 6 deg", 6.0, 5e6, 0.9, 0.05},
  };
  for (const Case& c : cases) {
    const double b = SpeedUncertaintyBound(c.dtheta_deg * kDeg, 1.0 / c.clock, w) / kRpm;
    std::printf("[eq. 3.2] %-32s %.6g rpm (thesis: about %g)\n", c.what, b, c.printed_rpm);
    EXPECT_NEAR(b, c.printed_rpm, c.half_unit_rpm) << c.what;
  }
  // The closed form itself: Δθ/(Δt − T_s) − Δθ/(Δt + T_s) with Δt = Δθ/ω (a time difference
  // of two floored counter readings is within ±T_s of the true one).
  const double dth = 6 * kDeg, ts = 2e-7, dt = dth / w;
  EXPECT_NEAR(SpeedUncertaintyBound(dth, ts, w), dth / (dt - ts) - dth / (dt + ts), 1e-12);
}

// The bound is what a floored counter actually does: over many start phases the measured
// Δθ/Δt at a fixed true speed never spreads by more than the bound, and (since a floored
// difference takes one of two neighbouring tick counts n, n+1) it spreads by about
// Δθ/(n T_s) − Δθ/((n+1) T_s) ≈ T_s ω²/Δθ, half the bound: > 0.45 of it — unless Δt/T_s is
// an integer (1000 rpm with 6° at 5 MHz is exactly 5000 ticks: no spread at all).
TEST(SpeedUncertainty, BoundsFlooredCounterSpread) {
  std::mt19937_64 g(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (double rpm : {1013.7, 1500.0, 1897.3}) {
    const double w = rpm * kRpm, dth = 6 * kDeg, f = 5e6, dt = dth / w;
    double lo = 1e300, hi = -1e300;
    for (int k = 0; k < 20000; ++k) {
      const double t0 = 1e-3 + u(g) * 1e-3;
      const double n = std::floor((t0 + dt) * f) - std::floor(t0 * f);
      const double wm = dth / (n / f);
      lo = std::min(lo, wm);
      hi = std::max(hi, wm);
    }
    const double b = SpeedUncertaintyBound(dth, 1 / f, w);
    EXPECT_LE(hi - lo, b * (1 + 1e-12)) << rpm;
    EXPECT_GT(hi - lo, 0.45 * b) << rpm;
  }
}

// =====================================================================================
// 2. Instrument forward models against closed forms.
// =====================================================================================

TEST(Instruments, QuantiseToClockFloors) {
  const std::vector<double> t = {0.0, 1.5e-9, 2.999e-9, 0.999e-9, -0.5e-9, 7.25e-6};
  const std::vector<double> q = QuantiseToClock(t, 1e9);
  const std::vector<double> want = {0.0, 1e-9, 2e-9, 0.0, -1e-9, 7250e-9};  // floor, not round
  ASSERT_EQ(q.size(), want.size());
  for (size_t i = 0; i < q.size(); ++i) EXPECT_NEAR(q[i], want[i], 1e-18) << i;
}

// REAL32 stores a time stamp with 24 significant bits: at t = 100 s (2^6 ≤ t < 2^7) the
// spacing is 2^(6−23) = 2^−17 = 7.62939453125e-6 s, far above the 1 ns clock (fig. 3.6).
TEST(Instruments, StampResolutionReal32) {
  EXPECT_EQ(StampResolution(100.0, 1e9, true), 7.62939453125e-6);
  // Below 2^−6 s the float is finer than 1 ns: the clock sets the resolution.
  EXPECT_EQ(StampResolution(1e-3, 1e9, true), 1e-9);
  // Just above 1/64 s the float's spacing is 2^(−6−23) = 2^−29 ≈ 1.86 ns > 1 ns.
  EXPECT_EQ(StampResolution(0.016, 1e9, true), std::ldexp(1.0, -29));
  // In [0.5, 1) s (the end of an 8-cycle record at 1500 rpm): 2^−24 = 59.6 ns.
  EXPECT_EQ(StampResolution(0.64, 1e9, true), std::ldexp(1.0, -24));
  // Stored as REAL64: the clock.
  EXPECT_EQ(StampResolution(100.0, 1e9, false), 1e-9);
  EXPECT_EQ(StampResolution(100.0, 5e6, false), 2e-7);
}

// S6 at constant speed: bore i (6° apart, from TDC of cylinder 1) passes at
// t_i = t0 + iΔθ/ω; the counter floors each, ticks are differences of floors. The virtual
// bore (every 60th) is bridged as the mean of its neighbours, which at constant speed is
// its own time; the first bore (TDC itself, virtual) is extrapolated backwards, likewise
// exact. The speed (1487.3 rpm) is chosen so that no t_i·f lies near an integer (where a
// roundoff of 1e-16 could flip a floor); 5e6/1487.3 has no short period.
TEST(Instruments, S6TicksAtConstantSpeed) {
  const double w = 1487.3 * kRpm, f = 5e6, t0 = 1.234567e-3, dth = 2 * M_PI / 60;
  const MotionRecord rec = ConstantSpeed(w, 4 * M_PI * 2 + 3 * kDeg, t0);
  const std::vector<int64_t> ticks = RecordS6(rec, 0, S6Setup{});
  ASSERT_EQ(ticks.size(), 240u);  // 241 bores from 0° to 1440°
  for (size_t i = 1; i <= ticks.size(); ++i) {
    const double ti = t0 + dth * i / w, tp = t0 + dth * (i - 1) / w;
    const int64_t want = static_cast<int64_t>(std::floor(ti * f) - std::floor(tp * f));
    ASSERT_EQ(ticks[i - 1], want) << "interval " << i - 1;
    // and that is round(Δθ/ω·f) or its neighbour: |ticks − Δθ/ω·f| < 1
    EXPECT_LT(std::abs(static_cast<double>(ticks[i - 1]) - dth / w * f), 1.0);
  }
  // Sum of ticks = the floored span of 240 bores exactly.
  const int64_t sum = std::accumulate(ticks.begin(), ticks.end(), int64_t{0});
  EXPECT_EQ(sum, static_cast<int64_t>(std::floor((t0 + 240 * dth / w) * f) - std::floor(t0 * f)));
}

// S6 under a constant acceleration, against the exact passage times t(θ) (no copy of the
// bridging rule here): every interval not touching a virtual bore is the floored
// difference of the true times; the two intervals beside the virtual bore 60 together
// span the true 12° (their sum is exact), split evenly (within a tick of each other),
// although the true 6° halves differ by ≈ αΔθ²/ω³ (2.1 µs, ~10 ticks here) — the bridged
// bore comes early by αΔθ²/(2ω³): the bridging's error, which the import carries in those
// intervals' σ.
TEST(Instruments, S6VirtualBoreBridging) {
  const double w0 = 1500 * kRpm, alpha = 3000.0, f = 5e6, dth = 2 * M_PI / 60;
  const MotionRecord rec = ConstantAcceleration(w0, alpha, 4 * M_PI + 3 * kDeg);
  const std::vector<int64_t> ticks = RecordS6(rec, 0, S6Setup{});
  ASSERT_EQ(ticks.size(), 120u);
  auto T = [&](int i) { return AccelTime(w0, alpha, dth * i); };
  auto floored = [&](int a, int b) { return static_cast<int64_t>(std::floor(T(b) * f) - std::floor(T(a) * f)); };
  for (int i = 2; i <= 120; ++i) {
    if (i == 60 || i == 61) continue;  // the intervals touching the virtual bore 60
    ASSERT_EQ(ticks[i - 1], floored(i - 1, i)) << i - 1;
  }
  EXPECT_EQ(ticks[59] + ticks[60], floored(59, 61));
  EXPECT_LE(std::abs(ticks[59] - ticks[60]), 1);
  const double w60 = AccelSpeed(w0, alpha, 60 * dth);
  const double true_split = (T(60) - T(59)) - (T(61) - T(60));  // ≈ αΔθ²/ω³
  EXPECT_NEAR(true_split, alpha * dth * dth / std::pow(w60, 3), 0.02 * alpha * dth * dth / std::pow(w60, 3));
  EXPECT_GT(true_split * f, 8.0);  // the even split is the bridging, not the motion
}

// Rotec at constant speed: extrapolating the last tooth interval is exact, so the
// extrapolating scaler and the ideal one give the same pulses, at t = m·pitch/ω from the
// record's start, floored to the 1 GHz clock (within 1 tick: two roundings of the same
// time may straddle a tick).
TEST(Instruments, RotecScalersAgreeAtConstantSpeed) {
  const double w = 1523.7 * kRpm, t0 = 0.0123;
  const MotionRecord rec = ConstantSpeed(w, 2 * M_PI + 5 * kDeg, t0);
  RotecSetup s;
  s.scaler = Scaler::kIdeal;
  const RotecRecord ideal = RecordRotec(rec, 0, s);
  s.scaler = Scaler::kExtrapolate;
  const RotecRecord ex = RecordRotec(rec, 0, s);
  ASSERT_GT(ideal.pulse_times.size(), 1800u);
  // The extrapolating scaler may place up to 2 pulses past the last tooth (forward
  // extrapolation); the ideal one stops at the record's end.
  ASSERT_GE(ex.pulse_times.size(), ideal.pulse_times.size());
  ASSERT_LE(ex.pulse_times.size(), ideal.pulse_times.size() + 2);
  EXPECT_EQ(ex.first_pulse, ideal.first_pulse);
  int differ = 0;
  for (size_t j = 0; j < ideal.pulse_times.size(); ++j) {
    const double exact = (ideal.first_pulse + static_cast<long long>(j)) * ideal.pulse_pitch / w;
    EXPECT_LE(ideal.pulse_times[j], exact + 1e-15) << j;  // floored
    EXPECT_GT(ideal.pulse_times[j], exact - 1e-9 - 1e-15) << j;
    EXPECT_LE(std::abs(ex.pulse_times[j] - ideal.pulse_times[j]), 1e-9 + 1e-15) << j;
    differ += ex.pulse_times[j] != ideal.pulse_times[j];
  }
  EXPECT_LT(differ, 20);  // only where rounding straddles a tick
  // The trigger: once per revolution at disc angle 0.
  ASSERT_EQ(ideal.trigger_times.size(), 2u);
  EXPECT_NEAR(ideal.trigger_times[1], 2 * M_PI / w, 1e-9);
}

// Rotec under constant acceleration α: the scaler places pulse m at δ past tooth k by
// extrapolating the previous (slower) tooth interval; to first order in α
//   t_est − t_true = α δ (τ + δ) / (2 ω_k³),   τ = tooth pitch (0.5°), ω_k at tooth k,
// (from t_k − t_{k−1} = τ/ω_k + ατ²/(2ω_k³) and t(θ_k+δ) − t_k = δ/ω_k − αδ²/(2ω_k³)).
// Second-order terms are relatively ατ/ω² ≈ 1e-3 here; tolerance 1 % + 1 clock tick.
// The ideal scaler has only the clock's floor (≤ 1 ns).
TEST(Instruments, RotecExtrapolationErrorFirstOrderInAcceleration) {
  const double w0 = 1500 * kRpm, tau = 2 * M_PI / 720;
  for (double clock : {1e9, 1e15}) {  // the Rotec clock, and a virtually exact one (1 fs)
    double worst_rel = 0, max_err = 0;
    for (double alpha : {3000.0, 6000.0}) {
      const MotionRecord rec = ConstantAcceleration(w0, alpha, 2 * M_PI + 3 * kDeg);
      RotecSetup s;
      s.clock = clock;
      s.scaler = Scaler::kExtrapolate;
      const RotecRecord ex = RecordRotec(rec, 0, s);
      s.scaler = Scaler::kIdeal;
      const RotecRecord id = RecordRotec(rec, 0, s);
      const double tick = 1.0 / clock;
      for (size_t j = 0; j < id.pulse_times.size(); ++j) {
        const long long m = ex.first_pulse + static_cast<long long>(j);
        const double am = m * ex.pulse_pitch;
        const double t_true = AccelTime(w0, alpha, am);
        const long long k = static_cast<long long>(std::floor(am / tau + 1e-12));
        const double delta = am - k * tau;
        const double wk = AccelSpeed(w0, alpha, k * tau);
        const double pred = alpha * delta * (tau + delta) / (2 * wk * wk * wk);
        const double err = ex.pulse_times[j] - t_true;
        ASSERT_NEAR(err, pred, tick + 1e-15 + 0.01 * pred) << "alpha " << alpha << " pulse " << j;
        ASSERT_LE(id.pulse_times[j], t_true + 1e-15);
        ASSERT_GT(id.pulse_times[j], t_true - tick - 1e-15);
        if (pred > 20e-9) worst_rel = std::max(worst_rel, std::abs(err - pred) / pred);
        max_err = std::max(max_err, err);
      }
    }
    std::printf(
        "[rotec scaler] clock %.0e Hz: max extrapolation error %.1f ns (alpha = 6000 rad/s^2); worst "
        "relative deviation from the first-order form %.2g\n",
        clock, max_err * 1e9, worst_rel);
    EXPECT_GT(max_err, 50e-9);  // the effect is far above the 1 ns clock: a real check
    if (clock > 1e12) {
      EXPECT_LT(worst_rel, 5e-3);  // second order alone: ≈ ατ/ω² ≈ 2e-3
    }
  }
}

// =====================================================================================
// 4. Pegging recovers a known offset.
// =====================================================================================

// Synthetic chain: own angle φ = θ − ψ, p(φ) = p_exh + A cos²(π(φ − φc)/(2w)) for
// |φ − φc| < w (wrapped over 720°), else p_exh; u = gain·p + offset + drift·t.
// Noise-free, each cycle's lowest part is the flat p_exh, where the quadratic fit is exact
// (a line in time: the drift), so the peg of cycle c is exactly −(offset + drift·t_c)/gain
// at the peg's time t_c (its sample), and with the offset interpolated linearly between
// the pegs a linear drift leaves nothing: the pegged pressure is the true one. Remaining
// error: linear interpolation of samples 0.18° apart (h²/8·max p'' = h²/8 · 2A(π/2w)² ≈
// 6e-4 bar) twice (map, then grid): tolerance 2e-3 bar — against a drift of 0.032 bar per
// cycle that pegging to one lowest sample per cycle used to leave as a ramp.
TEST(Pegging, RecoversKnownOffsetAndDrift) {
  const double w = 1500 * kRpm, psi = 240 * kDeg;  // cylinder phase
  const double gain = 0.05 / 1e5, offset = 0.5, drift = 0.02, p_exh = 1.6e5, A = 100e5;
  const double phic = 15 * kDeg, hw = 60 * kDeg, rate = 50e3;
  auto wrapc = [](double x) {
    x = std::fmod(x, 4 * M_PI);
    if (x < 0) x += 4 * M_PI;
    return x > 2 * M_PI ? x - 4 * M_PI : x;  // (−360°, 360°]
  };
  auto p_true = [&](double own) {
    const double d = wrapc(own - phic);
    if (std::abs(d) >= hw) return p_exh;
    const double c = std::cos(M_PI * d / (2 * hw));
    return p_exh + A * c * c;
  };
  // Angle map: 1° marks, constant speed, 4 cycles.
  AngleMap map;
  for (int i = 0; i <= 4 * 720; ++i) {
    map.t.push_back(i * kDeg / w);
    map.angle.push_back(i * kDeg);
    map.resolution.push_back(1e-9);
  }
  std::vector<double> time, u;
  for (int j = 0;; ++j) {
    const double t = j / rate;
    if (t > map.t.back()) break;
    time.push_back(t);
    u.push_back(gain * p_true(w * t - psi) + offset + drift * t);
  }
  const double step = 0.5 * kDeg;
  const AnglePressure P = PressureToAngle(map, time, u, gain, psi, p_exh, step);
  // Own cycles [0, 4π) + 4πc that fit: θ from ψ to ψ + 4π·3 → 3 whole cycles.
  ASSERT_EQ(P.cycles, 3);
  ASSERT_EQ(P.peg_offset.size(), 3u);
  for (int c = 0; c < 3; ++c) {
    const double t_c = (psi + 4 * M_PI * c + P.peg_angle[c]) / w;
    const double want = -(offset + drift * t_c) / gain;
    std::printf("[pegging] cycle %d: peg at %.2f deg, offset %.6f bar, injected -(offset + drift t)/gain = %.6f bar\n",
                c, P.peg_angle[c] / kDeg, P.peg_offset[c] / 1e5, want / 1e5);
    EXPECT_NEAR(P.peg_offset[c], want, 1e-6 * std::abs(want));
    EXPECT_GE(std::abs(wrapc(P.peg_angle[c] - phic)), hw - 1e-9);  // on the flat part
  }
  double worst = 0;
  for (size_t g = 0; g < P.angle.size(); ++g) worst = std::max(worst, std::abs(P.pressure[g] - p_true(P.angle[g])));
  std::printf("[pegging] max |pegged - true| = %.2e bar (drift over a cycle: %.3f bar)\n", worst / 1e5,
              drift * 4 * M_PI / w / gain / 1e5);
  EXPECT_LT(worst, 2e-3 * 1e5);
  EXPECT_LT(P.peg_sigma, 1e-6 * 1e5);  // noise-free: the fits are exact
}

// Pegging to the single lowest sample picked the noise's extreme (E[−min of n] ≈ 3.4σ for
// the ~3700 flat samples per cycle: +0.14 bar at 2 mV and 0.05 V/bar). Now each cycle's
// peg is a quadratic over ±15° (n ≈ 170 samples at 1500 rpm) evaluated at its centre, an
// unbiased estimate with standard error σ·√(9/(4n)) ≈ 0.115σ per cycle (the intercept of
// a quadratic on a uniform grid over [−1, 1]), so over the 5 cycles peg_sigma ≈ 0.052σ;
// the cycle-mean flat part must sit within 4 peg_sigma of p_exh (was 3.4σ ≈ 65 of them)
// and peg_sigma match its derivation to 20 % (its own scatter from 5 × 167 residuals).
TEST(Pegging, UnbiasedWithNoise) {
  const double w = 1500 * kRpm, gain = 0.05 / 1e5, sigma = 0.002, p_exh = 1.6e5;
  AngleMap map;
  for (int i = 0; i <= 6 * 720; ++i) {
    map.t.push_back(i * kDeg / w);
    map.angle.push_back(i * kDeg);
    map.resolution.push_back(1e-9);
  }
  std::mt19937_64 g(11);
  std::normal_distribution<double> nz(0.0, sigma);
  std::vector<double> time, u;
  for (int j = 0;; ++j) {
    const double t = j / 50e3;
    if (t > map.t.back()) break;
    const double own = std::fmod(w * t, 4 * M_PI);
    const double p = p_exh + (own < 60 * kDeg ? 50e5 * std::sin(3 * own) * std::sin(3 * own) : 0.0);
    time.push_back(t);
    u.push_back(gain * p + 0.3 + nz(g));
  }
  const AnglePressure P = PressureToAngle(map, time, u, gain, 0.0, p_exh, 0.5 * kDeg);
  double flat = 0;
  int n = 0;
  for (size_t k = 0; k < P.angle.size(); ++k)
    if (P.angle[k] > 90 * kDeg) flat += P.pressure[k], ++n;
  const double bias_sigma = (flat / n - p_exh) * gain / sigma;
  std::printf("[pegging] noise %.1f mV: flat part pegged %+.3f sigma (%+.4f bar) from p_exh; peg_sigma %.3f sigma\n",
              sigma * 1e3, bias_sigma, bias_sigma * sigma / gain / 1e5, P.peg_sigma * gain / sigma);
  EXPECT_LT(std::abs(bias_sigma), 4 * P.peg_sigma * gain / sigma);
  const int ncyc = P.cycles;
  const double n_win = 30.0 / (1500 * 6.0) * 50e3;  // samples in ±15° at 1500 rpm, 50 kHz
  EXPECT_NEAR(P.peg_sigma * gain / sigma, std::sqrt(9.0 / (4 * n_win)) / std::sqrt(ncyc),
              0.2 * std::sqrt(9.0 / (4 * n_win)) / std::sqrt(ncyc));
}

// =====================================================================================
// 5. Spacing compensation.
// =====================================================================================

namespace spacing {
// A 60-mark wheel's error: a third-harmonic part (so that it would bias the third order
// of the speed) plus a random part, 0.01° rms in all, mean removed.
std::vector<double> WheelError() {
  std::vector<double> e(60);
  std::mt19937_64 g(2024);
  std::normal_distribution<double> n(0.0, 0.008 * kDeg);
  double mean = 0;
  for (int k = 0; k < 60; ++k) {
    e[k] = 0.006 * kDeg * std::sin(3 * 2 * M_PI * k / 60 + 0.7) + n(g);
    mean += e[k];
  }
  for (double& x : e) x -= mean / 60;
  return e;
}

AngleMap Map(const MotionRecord& rec, const ToothWheel& w) {
  long long k0;
  AngleMap m;
  m.t = MarkTimes(rec, 0, w, &k0);
  for (size_t i = 0; i < m.t.size(); ++i) {
    m.angle.push_back(2 * M_PI * static_cast<double>(k0 + static_cast<long long>(i)) / w.teeth);
    m.resolution.push_back(1e-12);
  }
  return m;
}
}  // namespace spacing

// Calibration record: ω̄ = 1000 rpm, ε = 0.01, 8 revolutions. Truth (the model's role)
// gives the interval-mean speed over each NOMINAL interval, as EstimateSpacingFromMotored
// computes it; the true increments are over the displaced intervals, so each increment is
// off by Δt·(ω̄_displaced − ω̄_nominal), |·| ≤ (p/(ω̄(1−ε)))·3εω̄·max(|e_{k−1}|,|e_k|); the
// cumulative error of mark k is bounded by the sum over the revolution, doubled for the
// mean removal. With the truth over the displaced (true) intervals it is exact up to
// roundoff (1e-12 rad).
TEST(Spacing, EstimateRecoversKnownError) {
  const std::vector<double> e = spacing::WheelError();
  const ThirdOrder mo{1000 * kRpm, 0.01, 0.3};
  const MotionRecord rec = mo.Record(8 * 2 * M_PI + 1 * kDeg);
  ToothWheel w{60, 0.0, e};
  const AngleMap map = spacing::Map(rec, w);
  ASSERT_EQ(map.angle.front(), 0.0);
  const double p = 2 * M_PI / 60;
  std::vector<double> w_nominal, w_exact;
  for (size_t i = 1; i < map.t.size(); ++i) {
    const double a0 = map.angle[i - 1], a1 = map.angle[i];
    w_nominal.push_back((a1 - a0) / (mo.Time(a1) - mo.Time(a0)));
    w_exact.push_back((w.MarkAngle(i) - w.MarkAngle(i - 1)) / (map.t[i] - map.t[i - 1]));
  }
  const std::vector<double> est = EstimateSpacing(map, w_nominal, 60);
  const std::vector<double> est_exact = EstimateSpacing(map, w_exact, 60);
  double bound = 0, worst = 0, worst_exact = 0;
  for (int k = 0; k < 60; ++k)
    bound += 3 * mo.eps * p / (1 - mo.eps) * std::max(std::abs(e[k]), std::abs(e[(k + 59) % 60]));
  bound *= 2;
  std::vector<double> diff(60);
  for (int k = 0; k < 60; ++k) {
    diff[k] = est[k] - e[k];
    worst = std::max(worst, std::abs(diff[k]));
    worst_exact = std::max(worst_exact, std::abs(est_exact[k] - e[k]));
  }
  std::printf(
      "[spacing] wheel error rms %.5f deg; estimate error max %.2e deg (%.2f %% of rms; "
      "bound %.2e deg); with exact-interval truth %.1e deg\n",
      Rms(e) / kDeg, worst / kDeg, 100 * worst / Rms(e), bound / kDeg, worst_exact / kDeg);
  EXPECT_LT(worst, bound);
  EXPECT_LT(worst, 0.05 * Rms(e));  // in practice the bound is loose; 5 % of rms is stated
  EXPECT_LT(worst_exact, 1e-12);
}

// Closure: the model's speed is scaled to each revolution's measured duration, so a
// model running 2 rpm fast or slow (a stated set-point error) — which, unclosed, leaves
// a ramp of 2/1000·360° = 0.72° per revolution in the estimate — gives the same estimate
// as the exact one (to roundoff); and a perfect wheel gets no correction at all.
TEST(Spacing, ClosureIgnoresTheModelsMeanSpeed) {
  const std::vector<double> e = spacing::WheelError();
  const ThirdOrder mo{1000 * kRpm, 0.01, 0.3};
  const MotionRecord rec = mo.Record(8 * 2 * M_PI + 1 * kDeg);
  for (const bool perfect : {false, true}) {
    ToothWheel w{60, 0.0, perfect ? std::vector<double>{} : e};
    const AngleMap map = spacing::Map(rec, w);
    std::vector<double> w_exact, w_fast, w_slow;
    for (size_t i = 1; i < map.t.size(); ++i) {
      const double v = (w.MarkAngle(i) - w.MarkAngle(i - 1)) / (map.t[i] - map.t[i - 1]);
      w_exact.push_back(v);
      w_fast.push_back(v * 1002.0 / 1000.0);
      w_slow.push_back(v * 998.0 / 1000.0);
    }
    const std::vector<double> a = EstimateSpacing(map, w_exact, 60), b = EstimateSpacing(map, w_fast, 60),
                              c = EstimateSpacing(map, w_slow, 60);
    double d = 0, err = 0;
    for (int k = 0; k < 60; ++k) {
      d = std::max({d, std::abs(b[k] - a[k]), std::abs(c[k] - a[k])});
      err = std::max(err, std::abs(a[k] - (perfect ? 0.0 : e[k])));
    }
    std::printf("[spacing] %s wheel: estimate error %.1e deg; model speed +-2 rpm moves it by %.1e deg\n",
                perfect ? "perfect" : "0.01 deg", err / kDeg, d / kDeg);
    EXPECT_LT(err, 1e-12);
    EXPECT_LT(d, 1e-12);
  }
}

// Compensation on a different record (1900 rpm, ε = 0.02, another phase): after
// ApplySpacingCorrection with the estimate, each interval speed matches the truth over the
// nominal interval within ω·|Δ(est − e)|/p (the estimate's residual) + 3εω̄·max|e| (the
// interval is the displaced one); and the third-order amplitude matches truth to 1e-3
// relative, while uncorrected it is off by ~1 % (the wheel's 3rd harmonic). The truth's
// own 3rd order is ω̄ε·sinc(3p/2) to O(ε²) relative (4e-4): checked too.
TEST(Spacing, CompensationKeepsThirdOrder) {
  const std::vector<double> e = spacing::WheelError();
  ToothWheel wheel{60, 0.0, e};
  const double p = 2 * M_PI / 60;
  std::vector<double> est;
  {
    const ThirdOrder cal{1000 * kRpm, 0.01, 0.3};
    const AngleMap map = spacing::Map(cal.Record(8 * 2 * M_PI + 1 * kDeg), wheel);
    std::vector<double> wt;
    for (size_t i = 1; i < map.t.size(); ++i) wt.push_back(p / (cal.Time(map.angle[i]) - cal.Time(map.angle[i - 1])));
    est = EstimateSpacing(map, wt, 60);
  }
  const ThirdOrder mo{1900 * kRpm, 0.02, -1.1};
  const int K = 4;  // cycles
  AngleMap map = spacing::Map(mo.Record(K * 4 * M_PI + 1 * kDeg), wheel);
  const IntervalSpeed raw = SpeedFromMap(map);
  ApplySpacingCorrection(&map, est, p);
  const IntervalSpeed cor = SpeedFromMap(map);
  const int M = 120 * K;
  ASSERT_GE(static_cast<int>(cor.speed.size()), M);
  std::vector<double> truth(M), s_raw(M), s_cor(M);
  double res_max = 0, e_max = 0;
  for (int k = 0; k < 60; ++k) {
    res_max = std::max(res_max, std::abs((est[k] - e[k]) - (est[(k + 59) % 60] - e[(k + 59) % 60])));
    e_max = std::max(e_max, std::abs(e[k]));
  }
  const double tol = 1.05 * mo.wbar * (1 + mo.eps) * res_max / p + 3 * mo.eps * mo.wbar * e_max + 1e-9;
  double worst = 0;
  for (int i = 0; i < M; ++i) {
    truth[i] = p / (mo.Time(p * (i + 1)) - mo.Time(p * i));
    s_raw[i] = raw.speed[i];
    s_cor[i] = cor.speed[i];
    worst = std::max(worst, std::abs(s_cor[i] - truth[i]));
  }
  EXPECT_LT(worst, tol);
  const OrderComponent o_true = ComputeOrders(truth, K, 6).orders[5];  // orders 0.5, 1, …: [5] = 3
  ASSERT_EQ(o_true.order, 3.0);
  const OrderComponent o_raw = ComputeOrders(s_raw, K, 6).orders[5];
  const OrderComponent o_cor = ComputeOrders(s_cor, K, 6).orders[5];
  const double a_true = o_true.amplitude, a_raw = o_raw.amplitude, a_cor = o_cor.amplitude;
  const double x = 3 * p / 2, analytic = mo.wbar * mo.eps * std::sin(x) / x;
  const double v_raw = std::abs(o_raw.coefficient - o_true.coefficient) / a_true;
  const double v_cor = std::abs(o_cor.coefficient - o_true.coefficient) / a_true;
  std::printf(
      "[spacing] 3rd order: truth %.6f rad/s (analytic %.6f); uncorrected %.6f (amplitude %.3g rel, "
      "complex %.3g rel); corrected %.6f (amplitude %.3g rel, complex %.3g rel); interval speeds within "
      "%.2e rad/s (tol %.2e)\n",
      a_true, analytic, a_raw, a_raw / a_true - 1, v_raw, a_cor, a_cor / a_true - 1, v_cor, worst, tol);
  EXPECT_NEAR(a_true / analytic, 1.0, 1e-3);
  EXPECT_NEAR(a_cor / a_true, 1.0, 1e-3);
  EXPECT_LT(v_cor, 1e-3);  // amplitude and phase
  // The compensation was needed: the wheel's 3rd harmonic moves the uncorrected 3rd
  // order by ω̄·2 sin(3p/2)·A₃/p ≈ 1.6 % of ω̄ε (as a vector; its amplitude alone may move
  // less, depending on the relative phase).
  EXPECT_GT(v_raw, 5e-3);
}

// EstimateSpacing references each revolution at mark 0, but a map that starts elsewhere
// (MapFromTrigger starts at the trigger, which may be at any mark: trigger_angle_deg)
// has its first partial revolution referenced to its first mark instead: those marks'
// estimates are biased by (e_0 − e_first)/R. Documents the bug reported to the lead; the
// expectation below holds once EstimateSpacing skips marks before the first mark 0.
TEST(Spacing, EstimateFromMapNotStartingAtMarkZero) {
  const std::vector<double> e = spacing::WheelError();
  const ThirdOrder mo{1000 * kRpm, 0.0, 0.0};
  ToothWheel w{60, 0.0, e};
  AngleMap full = spacing::Map(mo.Record(8 * 2 * M_PI + 1 * kDeg), w);
  AngleMap m;  // start at mark 17
  for (size_t i = 17; i < full.t.size(); ++i) {
    m.t.push_back(full.t[i]);
    m.angle.push_back(full.angle[i]);
    m.resolution.push_back(full.resolution[i]);
  }
  std::vector<double> wt;
  for (size_t i = 1; i < m.t.size(); ++i) wt.push_back(mo.wbar);
  const std::vector<double> est = EstimateSpacing(m, wt, 60);
  for (int k = 0; k < 60; ++k) EXPECT_NEAR(est[k], e[k], 1e-9) << k;
}

// =====================================================================================
// 6. Cycle averaging.
// =====================================================================================

namespace avg {
// Interval speeds of K cycles of `per` samples at mid-angles (j + ½)p + 4πk.
IntervalSpeed Make(int K, int per, const std::vector<std::vector<double>>& dev, double res) {
  IntervalSpeed s;
  const double p = 4 * M_PI / per;
  for (int k = 0; k < K; ++k)
    for (int j = 0; j < per; ++j) {
      s.angle.push_back((j + 0.5) * p + 4 * M_PI * k);
      s.speed.push_back(150.0 + 3.0 * std::sin(3 * (j + 0.5) * p) + (dev.empty() ? 0.0 : dev[k][j]));
      s.resolution.push_back(res);
    }
  return s;
}
}  // namespace avg

// White noise σ_n per sample: sigma[j] is the sample std of the cycle mean,
// √(Σ(x − x̄)²/(K−1)/K) (checked exactly), and its average over the 120 samples is
// σ_n/√K within 5 × its own scatter, 1/√(2(K−1))/√120 relative (0.9 % for K = 50).
TEST(CycleAverage, SigmaIsStdOfCycleMean) {
  const int K = 50, per = 120;
  const double sn = 0.4;
  std::mt19937_64 g(5);
  std::normal_distribution<double> n(0.0, sn);
  std::vector<std::vector<double>> dev(K, std::vector<double>(per));
  for (auto& r : dev)
    for (double& x : r) x = n(g);
  const IntervalSpeed s = avg::Make(K, per, dev, 1e-9);
  const CycleAverage A = AverageCycles(s, per);
  ASSERT_EQ(A.cycles, K);
  double mean_sigma = 0;
  for (int j = 0; j < per; ++j) {
    double m = 0, ss = 0;
    for (int k = 0; k < K; ++k) m += s.speed[k * per + j] / K;
    for (int k = 0; k < K; ++k) ss += (s.speed[k * per + j] - m) * (s.speed[k * per + j] - m);
    EXPECT_NEAR(A.mean[j], m, 1e-12);
    EXPECT_NEAR(A.sigma[j], std::sqrt(ss / (K - 1) / K), 1e-12);
    EXPECT_NEAR(A.mean[j], 150.0 + 3.0 * std::sin(3 * A.angle[j]), 5 * sn / std::sqrt(K));
    mean_sigma += A.sigma[j] / per;
  }
  const double want = sn / std::sqrt(K), rel = 1.0 / std::sqrt(2.0 * (K - 1)) / std::sqrt(per);
  EXPECT_NEAR(mean_sigma / want, 1.0, 5 * rel);
  EXPECT_EQ(A.low_resolution_samples, 0);
}

// Noise-free data: the std of the cycle mean is 0, sigma is the floor > 0. Given only the
// eq.-3.2 figure res ≈ 2ωu/Δt, the rounding std per sample is ωu/(√6Δt) = res/(2√6), so
// the floor of the mean of K is res/(2√(6K)); given each sample's rounding std q, it is
// √(Σq²)/K.
TEST(CycleAverage, NoiseFreeGetsFloor) {
  const int K = 9, per = 120;
  const double res = 0.05;
  IntervalSpeed with_sd = avg::Make(K, per, {}, res);
  for (size_t i = 0; i < with_sd.speed.size(); ++i) with_sd.quantisation_sd.push_back(0.01 * (1 + (i / per) % 3));
  const CycleAverage B = AverageCycles(with_sd, per);
  // q cycles through 0.01, 0.02, 0.03 over the 9 cycles: Σq² = 3·(1 + 4 + 9)·1e-4.
  for (int j = 0; j < per; ++j) EXPECT_DOUBLE_EQ(B.floor[j], std::sqrt(3 * 14e-4) / K);
  const CycleAverage A = AverageCycles(avg::Make(K, per, {}, res), per);
  for (int j = 0; j < per; ++j) {
    EXPECT_GT(A.sigma[j], 0.0);
    EXPECT_NEAR(A.floor[j], res / (2 * std::sqrt(6.0 * K)), 1e-15);
    EXPECT_DOUBLE_EQ(A.sigma[j], A.floor[j]);
  }
  EXPECT_EQ(A.low_resolution_samples, per);
}

// The floor on a real quantised record: constant speed, stamps floored to a 5 MHz clock.
// Each cycle is recorded from its own random clock phase (in a real record the
// cycle-to-cycle variation shifts the phase by many ticks; a single constant-speed record
// would not, and its errors would be correlated from cycle to cycle). The error of the
// cycle mean is then the quantisation alone; its rms over the samples must not exceed the
// floor (the floor is meant as an upper estimate). Derivation: with Δt·f = n + a (a the
// fractional part) a floored difference is n or n + 1, its error Bernoulli(a) − a with
// variance a(1−a) ticks², so the speed's std is ω²T_s√(a(1−a))/Δθ, divided by √K for the
// mean. The floor is the rounding's std averaged over the fractional part: two stamps
// each uniform over one period give a triangular difference of variance T_s²/6, the mean
// of a(1−a) over a uniform a, so floor/actual = 1/√(6a(1−a)) at one fixed a (0.82 at a = ½,
// ≥ 1 only for a(1−a) ≤ 1/6), and 1 over samples whose a spread uniformly (speed varies
// through a cycle), checked below with 40 speeds that step a through [0, 1).
TEST(CycleAverage, FloorCoversQuantisation) {
  const double w = 1487.3 * kRpm, f = 5e6, dth = 6 * kDeg;
  const int K = 400;
  std::mt19937_64 g(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<long long> ticks;
  for (int k = 0; k < K; ++k) {
    const MotionRecord rec = ConstantSpeed(w, 4 * M_PI + 1 * kDeg, 0.01 + u(g) / f);
    const std::vector<int64_t> t = RecordS6(rec, 0, S6Setup{});
    ASSERT_EQ(t.size(), 120u);
    ticks.insert(ticks.end(), t.begin(), t.end());
  }
  ticks.push_back(ticks.front());  // close the last cycle (AverageCycles needs K·120 intervals)
  const AngleMap map = MapFromS6(ticks, 60, f);
  const CycleAverage A = AverageCycles(SpeedFromMap(map), 120);
  ASSERT_EQ(A.cycles, K);
  double se = 0, sf = 0;
  for (int j = 0; j < 120; ++j) {
    se += (A.mean[j] - w) * (A.mean[j] - w) / 120;
    sf += A.floor[j] * A.floor[j] / 120;
  }
  const double actual = std::sqrt(se), floor = std::sqrt(sf);
  const double n = dth / w * f, a = n - std::floor(n);
  const double predicted = w * w / (f * dth) * std::sqrt(a * (1 - a) / K);
  std::printf(
      "[cycle average] quantisation error of the cycle mean: rms %.3e rad/s (predicted %.3e); "
      "floor %.3e rad/s (floor/actual %.2f, derived %.2f)\n",
      actual, predicted, floor, floor / actual, 1 / std::sqrt(6 * a * (1 - a)));
  EXPECT_NEAR(floor / predicted, 1 / std::sqrt(6 * a * (1 - a)), 0.02);
  // All 120 samples of a cycle follow from that cycle's one clock phase, so the rms over
  // samples scatters like an rms over K independent draws: ≈ 1/√(2K) = 3.5 %; 5σ ≈ 0.18.
  EXPECT_NEAR(actual / predicted, 1.0, 0.18);
  // Fractional parts spread over [0, 1): speed i of 40 makes Δt·f = n + (i + ½)/40.
  const int Ks = 50, S = 40;
  const double n0 = std::floor(dth / w * f);
  double se2 = 0, sf2 = 0;
  for (int i = 0; i < S; ++i) {
    const double wi = dth * f / (n0 + (i + 0.5) / S);
    std::vector<long long> tk;
    for (int k = 0; k < Ks; ++k) {
      const MotionRecord rec = ConstantSpeed(wi, 4 * M_PI + 1 * kDeg, 0.01 + u(g) / f);
      const std::vector<int64_t> t = RecordS6(rec, 0, S6Setup{});
      tk.insert(tk.end(), t.begin(), t.end());
    }
    tk.push_back(tk.front());
    const CycleAverage B = AverageCycles(SpeedFromMap(MapFromS6(tk, 60, f)), 120);
    for (int j = 0; j < 120; ++j) {
      se2 += (B.mean[j] - wi) * (B.mean[j] - wi);
      sf2 += B.floor[j] * B.floor[j];
    }
  }
  // S·Ks = 2000 independent clock phases: the rms's own scatter 1/√(2·2000) = 1.6 %; 5σ.
  std::printf("[cycle average] fractional parts spread: quantisation error rms / floor = %.3f\n", std::sqrt(se2 / sf2));
  EXPECT_NEAR(std::sqrt(se2 / sf2), 1.0, 0.08);
}

// AR(1) deviations d_j = φ d_{j−1} + √(1−φ²) η_j within each cycle (stationary start),
// independent between cycles. The pooled lag-1 correlation Σ d_j d_{j+1} / Σ d_j² over
// pairs inside a cycle estimates φ·(per−1)/per (the denominator also counts each cycle's
// last sample), with std √((1−φ²)/N), N = K·per; tolerance 5 std. White noise: 0 ± 5/√N.
TEST(CycleAverage, Lag1CorrelationOfAr1) {
  const int K = 200, per = 120, N = K * per;
  for (double phi : {0.0, 0.6, 0.9}) {
    std::mt19937_64 g(17);
    std::normal_distribution<double> n(0.0, 1.0);
    std::vector<std::vector<double>> dev(K, std::vector<double>(per));
    for (auto& r : dev) {
      double d = n(g);
      for (int j = 0; j < per; ++j) {
        if (j > 0) d = phi * d + std::sqrt(1 - phi * phi) * n(g);
        r[j] = 0.1 * d;
      }
    }
    const CycleAverage A = AverageCycles(avg::Make(K, per, dev, 1e-9), per);
    const double want = phi * (per - 1) / per, sd = std::sqrt((1 - phi * phi) / N);
    std::printf("[cycle average] AR(1) phi = %.1f: lag-1 correlation %.4f (expected %.4f +- %.4f)\n", phi,
                A.lag1_correlation, want, sd);
    EXPECT_NEAR(A.lag1_correlation, want, 5 * sd + 1e-12) << phi;
  }
}

}  // namespace
}  // namespace flywheel
