#include "measure/processing.h"

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

namespace flywheel {

namespace {
constexpr double kTwoPi = 2.0 * M_PI;
constexpr double kCycle = 4.0 * M_PI;

double Median(std::vector<double> v) {
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}
}  // namespace

double StampResolution(double t, double clock, bool real32) {
  double r = clock > 0 ? 1.0 / clock : 0.0;
  if (real32) {
    const float f = static_cast<float>(t);
    const double ulp =
        static_cast<double>(std::nextafter(f, std::numeric_limits<float>::infinity())) - static_cast<double>(f);
    r = std::max(r, ulp);
  } else {
    const double ulp = std::nextafter(t, std::numeric_limits<double>::infinity()) - t;
    r = std::max(r, ulp);
  }
  return r;
}

double StampVariance(double t, double clock, bool real32) {
  double v = clock > 0 ? 1.0 / (12.0 * clock * clock) : 0.0;
  if (real32) {
    const float f = static_cast<float>(t);
    const double ulp =
        static_cast<double>(std::nextafter(f, std::numeric_limits<float>::infinity())) - static_cast<double>(f);
    v += ulp * ulp / 12.0;
  }
  return v;
}

void CheckStamps(const std::vector<double>& t, const std::string& channel, double gap_factor) {
  if (t.size() < 3) throw RawDataError(channel, 0, "fewer than 3 time stamps");
  for (size_t i = 0; i < t.size(); ++i)
    if (!std::isfinite(t[i])) throw RawDataError(channel, static_cast<long long>(i), "time stamp is not finite");
  std::vector<double> d(t.size() - 1);
  for (size_t i = 1; i < t.size(); ++i) {
    d[i - 1] = t[i] - t[i - 1];
    if (d[i - 1] < 0) throw RawDataError(channel, static_cast<long long>(i), "time stamp goes backwards");
    if (d[i - 1] == 0) throw RawDataError(channel, static_cast<long long>(i), "time stamp repeats the previous one");
  }
  // Gaps: compare each interval with the median of its neighbourhood (speed varies
  // within a cycle by a few per cent; a missing mark doubles an interval).
  const size_t w = 25;
  for (size_t i = 0; i < d.size(); ++i) {
    const size_t a = i >= w ? i - w : 0, b = std::min(d.size(), i + w + 1);
    std::vector<double> nb(d.begin() + a, d.begin() + b);
    const double med = Median(nb);
    if (d[i] > gap_factor * med)
      throw RawDataError(channel, static_cast<long long>(i + 1),
                         "gap: interval " + std::to_string(d[i]) + " s is " + std::to_string(d[i] / med) +
                             " times its neighbours' (a missing mark or a dropout)");
  }
}

AngleMap MapFromTrigger(const std::vector<double>& pulses, const std::vector<double>& triggers, double pitch,
                        double trigger_angle, double clock, bool real32, const std::string& channel,
                        const std::string& trigger_channel_in) {
  const std::string trigger_channel = trigger_channel_in.empty() ? channel + " trigger" : trigger_channel_in;
  CheckStamps(pulses, channel);
  if (triggers.empty()) throw RawDataError(trigger_channel, 0, "no trigger in the record");
  // First pulse at or after the first trigger: it carries the trigger's angle.
  // The pulse nearest to a trigger carries the trigger's angle (the trigger tooth and
  // the pulse at its angle differ by the disc's spacing error, a fraction of a pitch).
  auto nearest = [&](double tt) -> size_t {
    size_t k = std::lower_bound(pulses.begin(), pulses.end(), tt) - pulses.begin();
    if (k >= pulses.size()) return pulses.size();
    if (k > 0 && tt - pulses[k - 1] < pulses[k] - tt) --k;
    return k;
  };
  // A trigger with no pulse within half a pitch of it (before the first pulse, in a
  // gap) cannot be placed: use the first one that can.
  auto placeable = [&](double tt, size_t k) {
    if (k >= pulses.size()) return false;
    const size_t k1 = std::min(k + 1, pulses.size() - 1), k0 = k > 0 ? k - 1 : 0;
    const double local = 0.5 * (pulses[k1] - pulses[k0]) / std::max<size_t>(1, k1 - k0) * 2.0;
    return std::abs(pulses[k] - tt) < 0.5 * local;
  };
  size_t r0 = 0;
  while (r0 < triggers.size() && !placeable(triggers[r0], nearest(triggers[r0]))) ++r0;
  if (r0 >= triggers.size()) throw RawDataError(trigger_channel, 0, "no trigger falls inside the pulse record");
  const size_t i0 = nearest(triggers[r0]);
  AngleMap m;
  for (size_t i = i0; i < pulses.size(); ++i) {
    m.t.push_back(pulses[i]);
    m.angle.push_back(trigger_angle + pitch * static_cast<double>(i - i0));
    m.resolution.push_back(StampResolution(pulses[i], clock, real32));
    m.variance.push_back(StampVariance(pulses[i], clock, real32));
  }
  // Consistency: the next triggers must fall on whole revolutions, one revolution after
  // the previous one (a trigger missing mid-record is an error, not a label skipped),
  // and the pulses must not run on for more than a revolution after the last trigger.
  const long long per_rev = std::llround(kTwoPi / pitch);
  long long prev_k = static_cast<long long>(i0);
  for (size_t r = r0 + 1; r < triggers.size(); ++r) {
    if (triggers[r] > pulses.back()) break;
    const size_t k = nearest(triggers[r]);
    if (k >= pulses.size() || k < i0) break;
    const double turns = (m.angle[k - i0] - trigger_angle) / kTwoPi;
    if (std::abs(turns - std::round(turns)) > 1e-6)
      throw RawDataError(trigger_channel, static_cast<long long>(r),
                         "trigger not a whole revolution after the first (pulses missing or extra): " +
                             std::to_string(turns) + " turns");
    const long long since = (static_cast<long long>(k) - prev_k) / per_rev;
    if (since != 1)
      throw RawDataError(trigger_channel, static_cast<long long>(r),
                         since < 1 ? "trigger repeats within a revolution"
                                   : "trigger missing: " + std::to_string(since) +
                                         " revolutions since the previous trigger (expected 1)");
    prev_k = static_cast<long long>(k);
  }
  if (static_cast<long long>(pulses.size()) - 1 - prev_k > per_rev + 1)
    throw RawDataError(trigger_channel, static_cast<long long>(triggers.size()),
                       "trigger missing: the pulses run on for " +
                           std::to_string((static_cast<long long>(pulses.size()) - 1 - prev_k) / per_rev) +
                           " revolution(s) after the last trigger");
  return m;
}

AngleMap MapFromS6(const std::vector<long long>& ticks, int bores, double clock) {
  AngleMap m;
  if (ticks.size() < 3) throw RawDataError("s6", 0, "fewer than 3 time differences");
  double t = 0.0;
  m.t.push_back(0.0);
  m.angle.push_back(0.0);
  m.resolution.push_back(1.0 / clock);
  m.variance.push_back(StampVariance(0.0, clock, false));
  const double pitch = kTwoPi / bores;
  for (size_t i = 0; i < ticks.size(); ++i) {
    if (ticks[i] <= 0) throw RawDataError("s6", static_cast<long long>(i), "time difference not positive");
    t += static_cast<double>(ticks[i]) / clock;
    m.t.push_back(t);
    m.angle.push_back(pitch * static_cast<double>(i + 1));
    m.resolution.push_back(1.0 / clock);
    m.variance.push_back(StampVariance(t, clock, false));
  }
  try {
    CheckStamps(m.t, "s6");
  } catch (const RawDataError& e) {
    // Stamp i is the sum of ticks 0..i−1: name the tick.
    throw RawDataError("s6", e.index > 0 ? e.index - 1 : 0, e.detail);
  }
  return m;
}

void ApplySpacingCorrection(AngleMap* map, const std::vector<double>& corr, double pitch) {
  const int n = static_cast<int>(corr.size());
  map->correction.assign(map->angle.size(), 0.0);
  for (size_t i = 0; i < map->angle.size(); ++i) {
    const long long k = std::llround(map->angle[i] / pitch);
    map->correction[i] = corr[((k % n) + n) % n];
  }
}

double PhaseFromPressure(AngleMap* map, const std::vector<double>& pt, const std::vector<double>& p, double phase) {
  // Mean pressure within ±30° of the cylinder's TDC on each of the two revolutions
  // of the first whole cycle in the map: the firing one is far higher.
  auto angle_at = [&](double t) {
    auto it = std::upper_bound(map->t.begin(), map->t.end(), t);
    if (it == map->t.begin() || it == map->t.end()) return std::numeric_limits<double>::quiet_NaN();
    const size_t k = it - map->t.begin();
    const double a = (t - map->t[k - 1]) / (map->t[k] - map->t[k - 1]);
    return (1 - a) * map->angle[k - 1] + a * map->angle[k];
  };
  double s0 = 0, s1 = 0;
  int n0 = 0, n1 = 0;
  for (size_t j = 0; j < pt.size(); ++j) {
    const double a = angle_at(pt[j]);
    if (!std::isfinite(a)) continue;
    double own = std::fmod(a - phase, kCycle);
    if (own < 0) own += kCycle;
    const double d0 = std::min(own, kCycle - own);  // distance to 0 (firing if phase right)
    const double d1 = std::abs(own - kTwoPi);       // distance to 360°
    if (d0 < M_PI / 6) {
      s0 += p[j];
      ++n0;
    }
    if (d1 < M_PI / 6) {
      s1 += p[j];
      ++n1;
    }
  }
  if (n0 == 0 || n1 == 0) throw RawDataError("pressure", 0, "pressure samples do not cover both revolutions");
  if (s1 / n1 > s0 / n0) {
    for (double& a : map->angle) a += kTwoPi;
    return kTwoPi;
  }
  return 0.0;
}

IntervalSpeed SpeedFromMap(const AngleMap& m) {
  IntervalSpeed s;
  for (size_t i = 1; i < m.t.size(); ++i) {
    const double dth = m.True(i) - m.True(i - 1), dt = m.t[i] - m.t[i - 1];
    const double w = dth / dt;
    s.angle.push_back(0.5 * (m.angle[i] + m.angle[i - 1]));
    s.speed.push_back(w);
    // Each stamp may be off by up to its resolution: eq. (3.2) with the two stamps'.
    const double ts = 0.5 * (m.resolution[i] + m.resolution[i - 1]);
    s.resolution.push_back(0.5 * (dth / (dt - 2 * ts) - dth / (dt + 2 * ts)));
    // The standard deviation of the same error: δω = −ω δΔt/Δt, var δΔt the two stamps' sum.
    auto var = [&](size_t k) { return m.variance.empty() ? m.resolution[k] * m.resolution[k] / 12.0 : m.variance[k]; };
    s.quantisation_sd.push_back(std::abs(w) * std::sqrt(var(i) + var(i - 1)) / dt);
  }
  return s;
}

CycleAverage AverageCycles(const IntervalSpeed& s, int per) {
  CycleAverage A;
  // Start at the first sample whose mid-angle is the first of a cycle.
  size_t i0 = 0;
  const double pitch = s.angle.size() > 1 ? s.angle[1] - s.angle[0] : 1.0;
  while (i0 < s.angle.size()) {
    double r = std::fmod(s.angle[i0] - 0.5 * pitch, kCycle);
    if (r < 0) r += kCycle;
    if (std::min(r, kCycle - r) < 1e-6 * pitch + 1e-9) break;
    ++i0;
  }
  const size_t avail = s.angle.size() - std::min(i0, s.angle.size());
  const int K = static_cast<int>(avail / per);
  if (K < 1) throw RawDataError("speed", static_cast<long long>(s.angle.size()), "record shorter than one whole cycle");
  A.cycles = K;
  A.angle.resize(per);
  A.mean.assign(per, 0.0);
  A.sigma.assign(per, 0.0);
  A.floor.assign(per, 0.0);
  for (int j = 0; j < per; ++j) {
    double r = std::fmod(s.angle[i0 + j], kCycle);
    if (r < 0) r += kCycle;
    A.angle[j] = r;
    double sum = 0, qvar = 0;
    for (int k = 0; k < K; ++k) {
      const size_t i = i0 + k * per + j;
      sum += s.speed[i];
      // Rounding-error std of the sample; from the eq.-3.2 figure when a caller gave only
      // that: resolution ≈ 2ωu/Δt for stamps of resolution u, whose rounding std is
      // ωu/(√6 Δt) = resolution/(2√6).
      const double q = s.quantisation_sd.empty() ? s.resolution[i] / (2.0 * std::sqrt(6.0)) : s.quantisation_sd[i];
      qvar += q * q;
    }
    A.mean[j] = sum / K;
    double ss = 0;
    for (int k = 0; k < K; ++k) {
      const double d = s.speed[i0 + k * per + j] - A.mean[j];
      ss += d * d;
    }
    const double sd_mean = K > 1 ? std::sqrt(ss / (K - 1) / K) : 0.0;
    A.floor[j] = std::sqrt(qvar) / K;
    if (A.floor[j] >= sd_mean) ++A.low_resolution_samples;
    A.sigma[j] = std::max(sd_mean, A.floor[j]);
  }
  // Lag-1 correlation of the deviations from the cycle mean, pooled over cycles.
  double num = 0, den = 0;
  for (int k = 0; k < K; ++k)
    for (int j = 0; j < per; ++j) {
      const double d0 = s.speed[i0 + k * per + j] - A.mean[j];
      den += d0 * d0;
      if (j + 1 < per) num += d0 * (s.speed[i0 + k * per + j + 1] - A.mean[j + 1]);
    }
  A.lag1_correlation = den > 0 ? num / den : 0.0;
  return A;
}

namespace {
// Where one cycle's samples own[js..je), pr[..] are lowest: the centre of the ±half
// window (wholly inside the cycle) with the lowest mean.
double LowestWindow(const std::vector<double>& own, const std::vector<double>& pr, size_t js, size_t je, double half) {
  size_t a = js, b = js;
  double acc = 0.0, best = std::numeric_limits<double>::infinity();
  double centre = own[js];
  for (size_t i = js; i < je; ++i) {
    while (b < je && own[b] <= own[i] + half) acc += pr[b++];
    while (own[a] < own[i] - half) acc -= pr[a++];
    const bool whole = own[i] - half >= own[js] && own[i] + half <= own[je - 1];
    const double mean = acc / static_cast<double>(b - a);
    if (whole && mean < best) {
      best = mean;
      centre = own[i];
    }
  }
  return centre;
}

// The pressure at angle c0 from a least-squares quadratic in angle over the samples
// within ±half of it, its standard error (from the fit's residual scatter), and the
// sample nearest to c0 (its time is the peg's time).
struct Peg {
  double value = 0.0, se = 0.0;
  size_t at = 0;
};
Peg PressureAt(const std::vector<double>& own, const std::vector<double>& pr, size_t js, size_t je, double c0,
               double half) {
  size_t lo = js;
  while (lo < je && own[lo] < c0 - half) ++lo;
  size_t hi = lo;
  while (hi < je && own[hi] <= c0 + half) ++hi;
  Peg peg;
  peg.at = lo;
  for (size_t k = lo; k < hi; ++k)
    if (std::abs(own[k] - c0) < std::abs(own[peg.at] - c0)) peg.at = k;
  const int n = static_cast<int>(hi - lo);
  if (n < 6) {
    peg.at = std::min(peg.at, je - 1);
    peg.value = pr[peg.at];
    return peg;
  }
  Eigen::MatrixXd X(n, 3);
  Eigen::VectorXd y(n);
  for (int k = 0; k < n; ++k) {
    const double x = (own[lo + k] - c0) / half;  // conditioned on [−1, 1]
    X(k, 0) = 1.0;
    X(k, 1) = x;
    X(k, 2) = x * x;
    y[k] = pr[lo + k];
  }
  const Eigen::Matrix3d XtX = X.transpose() * X;
  const auto ldlt = XtX.ldlt();
  const Eigen::Vector3d c = ldlt.solve(X.transpose() * y);
  peg.value = c[0];
  const double s2 = (y - X * c).squaredNorm() / std::max(1, n - 3);
  peg.se = std::sqrt(s2 * ldlt.solve(Eigen::Vector3d(1, 0, 0))[0]);
  return peg;
}
}  // namespace

AnglePressure PressureToAngle(const AngleMap& m, const std::vector<double>& time, const std::vector<double>& u,
                              double gain, double phase, double p_exh, double step) {
  AnglePressure P;
  // Angle of each sample: linear between the marks that wedge it (eqs. 3.5–3.7).
  std::vector<double> own, pr, tm;
  std::vector<long long> src;  // the file's sample index of each mapped sample
  for (size_t j = 0; j < time.size(); ++j) {
    if (!std::isfinite(time[j]) || !std::isfinite(u[j]))
      throw RawDataError("pressure", static_cast<long long>(j), "sample is not finite");
    if (j > 0 && !(time[j] > time[j - 1]))
      throw RawDataError("pressure", static_cast<long long>(j), "sample time does not increase");
    auto it = std::upper_bound(m.t.begin(), m.t.end(), time[j]);
    if (it == m.t.begin() || it == m.t.end()) continue;
    const size_t k = it - m.t.begin();
    const double a = (time[j] - m.t[k - 1]) / (m.t[k] - m.t[k - 1]);
    own.push_back((1 - a) * m.True(k - 1) + a * m.True(k) - phase);
    pr.push_back(u[j] / gain);
    tm.push_back(time[j]);
    src.push_back(static_cast<long long>(j));
  }
  if (own.size() < 10) throw RawDataError("pressure", 0, "no pressure samples inside the speed record");
  // Interpolation error of the angle map: between two marks the angle is taken linear in
  // time; with the speed changing from one interval to the next by Δω, the true angle
  // departs from the chord by at most |Δω|·Δt/8 (a parabola through the marks).
  for (size_t k = 2; k < m.t.size(); ++k) {
    const double w1 = (m.True(k - 1) - m.True(k - 2)) / (m.t[k - 1] - m.t[k - 2]);
    const double w2 = (m.True(k) - m.True(k - 1)) / (m.t[k] - m.t[k - 1]);
    P.map_phase_error = std::max(P.map_phase_error, std::abs(w2 - w1) * (m.t[k] - m.t[k - 1]) / 8.0);
  }
  // Whole own cycles: [4πc, 4π(c+1)).
  const long long c0 = static_cast<long long>(std::ceil(own.front() / kCycle));
  const long long c1 = static_cast<long long>(std::floor(own.back() / kCycle));
  const int K = static_cast<int>(c1 - c0);
  if (K < 1) throw RawDataError("pressure", src.back(), "record shorter than one whole cycle");
  std::vector<long long> cycle_start(K, 0);
  std::vector<size_t> first(K), last(K);
  // Pegs: each cycle's lowest pressure, its time and standard error.
  std::vector<double> peg_t(K), peg_o(K);
  double se2 = 0.0;
  size_t j = 0;
  for (int c = 0; c < K; ++c) {
    const double base = kCycle * static_cast<double>(c0 + c);
    while (j < own.size() && own[j] < base) ++j;
    const size_t js = j;
    while (j < own.size() && own[j] < base + kCycle) ++j;
    if (j - js < 4) throw RawDataError("pressure", src[std::min(js, src.size() - 1)], "too few samples in a cycle");
    cycle_start[c] = src[std::min(js, src.size() - 1)];
    first[c] = js;
    last[c] = j;
  }
  // The pegs' angle: the median over the cycles of each cycle's lowest window (one angle
  // for all, so that the noise does not choose each cycle's own lowest and bias it).
  const double half = kPegHalfWidthDeg * M_PI / 180.0;
  std::vector<double> lows(K);
  for (int c = 0; c < K; ++c)
    lows[c] = LowestWindow(own, pr, first[c], last[c], half) - kCycle * static_cast<double>(c0 + c);
  const double peg_angle = Median(lows);
  for (int c = 0; c < K; ++c) {
    const double base = kCycle * static_cast<double>(c0 + c);
    const Peg pg = PressureAt(own, pr, first[c], last[c], base + peg_angle, half);
    peg_t[c] = tm[pg.at];
    peg_o[c] = p_exh - pg.value;
    se2 += pg.se * pg.se;
    P.peg_offset.push_back(peg_o[c]);
    P.peg_angle.push_back(peg_angle);
  }
  P.peg_sigma = std::sqrt(se2) / K;
  // The chain's offset at time t: linear between the pegs, extrapolated by the nearest
  // segment (constant with one cycle).
  auto offset_at = [&](double t) {
    if (K == 1) return peg_o[0];
    size_t s = std::upper_bound(peg_t.begin(), peg_t.end(), t) - peg_t.begin();
    s = std::clamp<size_t>(s, 1, K - 1);
    const double f = (t - peg_t[s - 1]) / (peg_t[s] - peg_t[s - 1]);
    return (1 - f) * peg_o[s - 1] + f * peg_o[s];
  };
  const int ng = static_cast<int>(std::llround(kCycle / step));
  std::vector<std::vector<double>> grid(K, std::vector<double>(ng, 0.0));
  for (int c = 0; c < K; ++c) {
    const double base = kCycle * static_cast<double>(c0 + c);
    const size_t js = first[c];
    // Resample: linear interpolation onto the uniform grid (samples are denser than it).
    size_t q = js > 0 ? js - 1 : js;
    for (int g = 0; g < ng; ++g) {
      const double a = base + step * g;
      while (q + 1 < own.size() && own[q + 1] <= a) ++q;
      const size_t q1 = std::min(q + 1, own.size() - 1);
      const double f = (own[q1] > own[q]) ? (a - own[q]) / (own[q1] - own[q]) : 0.0;
      grid[c][g] = (1 - f) * (pr[q] + offset_at(tm[q])) + f * (pr[q1] + offset_at(tm[q1]));
    }
  }
  // Sanity: a pressure that never comes near the exhaust pressure (the peg moved it
  // by more than the record's own range) is not a cylinder pressure.
  for (int c = 0; c < K; ++c) {
    const double mx = *std::max_element(grid[c].begin(), grid[c].end());
    if (!(mx > 3.0 * p_exh))
      throw RawDataError(
          "pressure", cycle_start[c],
          "cycle " + std::to_string(c + 1) +
              " (from this sample) never rises above 3x the exhaust pressure: not a cylinder pressure or wrong gain");
  }
  P.cycles = K;
  P.angle.resize(ng);
  P.pressure.assign(ng, 0.0);
  P.sigma.assign(ng, 0.0);
  for (int g = 0; g < ng; ++g) {
    P.angle[g] = step * g;
    double s = 0;
    for (int c = 0; c < K; ++c) s += grid[c][g];
    P.pressure[g] = s / K;
    double ss = 0;
    for (int c = 0; c < K; ++c) ss += (grid[c][g] - P.pressure[g]) * (grid[c][g] - P.pressure[g]);
    P.sigma[g] = K > 1 ? std::sqrt(ss / (K - 1) / K) : 0.0;
  }
  return P;
}

std::vector<double> EstimateSpacing(const AngleMap& m, const std::vector<double>& wtrue, int per_rev,
                                    int virtual_mark) {
  // Interval i spans marks i−1..i; the model's angle increment is ω_true·Δt, the nominal
  // one the pitch. Per whole revolution from a mark 0 to the next, the increments are
  // scaled to sum to 2π: the model's speed is scaled to the revolution's measured
  // duration, so an error in the mean speed (the stated set-point, or the angle- against
  // time-mean difference) leaves no linear ramp over the revolution. The displacement of
  // mark r from mark 0 is the running sum of (scaled increment − pitch).
  const double pitch = kTwoPi / per_rev;
  std::vector<double> sum(per_rev, 0.0);
  int revolutions = 0;
  auto pos = [&](size_t i) {
    const long long k = std::llround(m.angle[i] / pitch);
    return static_cast<int>(((k % per_rev) + per_rev) % per_rev);
  };
  const int ref = virtual_mark >= 0 ? (virtual_mark + 1) % per_rev : 0;
  size_t i0 = 0;
  while (i0 < m.angle.size() && pos(i0) != ref) ++i0;
  std::vector<double> inc(per_rev);
  for (; i0 + per_rev < m.t.size(); i0 += per_rev) {
    if (std::abs(m.angle[i0 + per_rev] - m.angle[i0] - kTwoPi) > 1e-6 * pitch) break;  // not one revolution
    double total = 0.0;
    for (int r = 0; r < per_rev; ++r) {
      const size_t i = i0 + r + 1;
      inc[r] = wtrue[i - 1] * (m.t[i] - m.t[i - 1]);
      total += inc[r];
    }
    const double scale = kTwoPi / total;
    double cum = 0.0;
    for (int r = 1; r < per_rev; ++r) {
      cum += scale * inc[r - 1] - pitch;
      sum[(ref + r) % per_rev] += cum;
    }
    ++revolutions;
  }
  std::vector<double> corr(per_rev, 0.0);
  if (revolutions == 0) return corr;
  for (int r = 0; r < per_rev; ++r) corr[r] = sum[r] / revolutions;
  if (virtual_mark >= 0)
    corr[virtual_mark] = 0.5 * (corr[(virtual_mark + per_rev - 1) % per_rev] + corr[(virtual_mark + 1) % per_rev]);
  double mean = 0;
  for (int r = 0; r < per_rev; ++r) mean += corr[r];
  mean /= per_rev;
  for (double& c : corr) c -= mean;
  return corr;
}

}  // namespace flywheel
