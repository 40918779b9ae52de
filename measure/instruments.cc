#include "measure/instruments.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace flywheel {

namespace {
double Hermite(double x0, double x1, double y0, double y1, double d0, double d1, double x) {
  const double h = x1 - x0, s = (x - x0) / h;
  const double s2 = s * s, s3 = s2 * s;
  return (2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0 + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * d1;
}
}  // namespace

int MotionRecord::Body(const std::string& name) const {
  for (size_t i = 0; i < bodies.size(); ++i)
    if (bodies[i] == name) return static_cast<int>(i);
  throw std::out_of_range("motion record has no body '" + name + "'");
}

double MotionRecord::TimeAt(int b, double a) const {
  const auto& A = angle[b];
  if (a < A.front() || a > A.back()) throw std::out_of_range("angle outside the motion record");
  size_t k = std::upper_bound(A.begin(), A.end(), a) - A.begin();
  if (k == 0) k = 1;
  if (k >= A.size()) k = A.size() - 1;
  const size_t j = k - 1;
  return Hermite(A[j], A[k], t[j], t[k], 1.0 / speed[b][j], 1.0 / speed[b][k], a);
}

double MotionRecord::AngleAt(int b, double tt) const {
  if (tt < t.front() || tt > t.back()) throw std::out_of_range("time outside the motion record");
  size_t k = std::upper_bound(t.begin(), t.end(), tt) - t.begin();
  if (k == 0) k = 1;
  if (k >= t.size()) k = t.size() - 1;
  const size_t j = k - 1;
  return Hermite(t[j], t[k], angle[b][j], angle[b][k], speed[b][j], speed[b][k], tt);
}

bool RecordMotion(const EngineModel& m, const std::vector<double>& params, const std::vector<PressureSet>& pressure,
                  double load_torque, double friction_scale, const Eigen::VectorXd& y0, double step,
                  const std::vector<std::string>& bodies, const SolverOptions& opt, MotionRecord* rec,
                  SimStatus* status) {
  const int n = m.num_masses();
  std::vector<int> idx;
  for (const auto& b : bodies) {
    int f = -1;
    for (int i = 0; i < n; ++i)
      if (m.masses[i].name == b) f = i;
    if (f < 0) throw std::invalid_argument("no mass named '" + b + "' to record");
    idx.push_back(f);
  }
  const int per = static_cast<int>(std::llround(4.0 * M_PI / step));
  std::vector<double> grid(per);
  for (int k = 0; k < per; ++k) grid[k] = 4.0 * M_PI * k / per;
  *rec = MotionRecord();
  rec->bodies = bodies;
  rec->angle.assign(bodies.size(), {});
  rec->speed.assign(bodies.size(), {});
  CycleIntegrator integ(m, opt);
  Eigen::VectorXd y = y0, ye;
  Eigen::MatrixXd out;
  double t0 = 0.0;
  std::vector<double> th(n), om(n);
  for (size_t c = 0; c < pressure.size(); ++c) {
    OperatingInputs in{&pressure[c], load_torque, friction_scale};
    y[m.time_index()] = 0.0;
    SimStatus st = integ.Integrate(params, in, y, 0.0, 4.0 * M_PI, &grid, &out, &ye);
    if (!st.ok) {
      *status = st;
      status->message = "recording cycle " + std::to_string(c + 1) + ": " + st.message;
      return false;
    }
    const double base = 4.0 * M_PI * static_cast<double>(c);
    for (int k = 0; k < per; ++k) {
      const Eigen::VectorXd yk = out.row(k).transpose();
      Unpack(m, grid[k], yk.data(), th.data(), om.data());
      rec->t.push_back(t0 + yk[m.time_index()]);
      for (size_t b = 0; b < idx.size(); ++b) {
        rec->angle[b].push_back(th[idx[b]] + m.rho(idx[b]) * base);
        rec->speed[b].push_back(om[idx[b]]);
      }
    }
    t0 += ye[m.time_index()];
    y = ye;
  }
  // Close the record with the final state.
  Unpack(m, 4.0 * M_PI, ye.data(), th.data(), om.data());
  rec->t.push_back(t0);
  for (size_t b = 0; b < idx.size(); ++b) {
    rec->angle[b].push_back(th[idx[b]] + m.rho(idx[b]) * 4.0 * M_PI * (pressure.size() - 1));
    rec->speed[b].push_back(om[idx[b]]);
  }
  rec->cycles = static_cast<int>(pressure.size());
  *status = SimStatus();
  return true;
}

double ToothWheel::MarkAngle(long long k) const {
  const long long r = ((k % teeth) + teeth) % teeth;
  const double err = spacing_error.empty() ? 0.0 : spacing_error[r];
  return zero + 2.0 * M_PI * static_cast<double>(k) / teeth + err;
}

std::vector<double> MarkTimes(const MotionRecord& rec, int body, const ToothWheel& w, long long* first_mark) {
  const double a0 = rec.angle[body].front(), a1 = rec.angle[body].back();
  long long k = static_cast<long long>(std::ceil((a0 - w.zero) * w.teeth / (2.0 * M_PI))) - 1;
  while (w.MarkAngle(k) < a0) ++k;
  *first_mark = k;
  std::vector<double> t;
  for (; w.MarkAngle(k) <= a1; ++k) t.push_back(rec.TimeAt(body, w.MarkAngle(k)));
  return t;
}

std::vector<double> QuantiseToClock(const std::vector<double>& t, double f) {
  std::vector<double> q(t.size());
  for (size_t i = 0; i < t.size(); ++i) q[i] = std::floor(t[i] * f) / f;
  return q;
}

std::vector<int64_t> RecordS6(const MotionRecord& rec, int fw, const S6Setup& s) {
  long long k0;
  std::vector<double> t = MarkTimes(rec, fw, s.rim, &k0);
  // Start at the first bore position that is TDC of cylinder 1 (index ≡ 0 mod 60).
  size_t i0 = 0;
  // (a firing TDC: mark index ≡ 0 mod 2·bores, since angle 0 is firing TDC of cylinder 1)
  while (i0 < t.size() && ((k0 + static_cast<long long>(i0)) % (2 * s.rim.teeth)) != 0) ++i0;
  std::vector<double> tt(t.begin() + i0, t.end());
  // The virtual bore: its time is bridged as the mean of its neighbours'.
  for (size_t i = 0; i < tt.size(); ++i) {
    if (i % s.rim.teeth == 0 && i > 0 && i + 1 < tt.size()) tt[i] = 0.5 * (tt[i - 1] + tt[i + 1]);
  }
  if (!tt.empty() && tt.size() > 1) tt[0] = tt[1] - (tt[2] - tt[1]);  // first one too
  const std::vector<double> q = QuantiseToClock(tt, s.clock);
  std::vector<int64_t> ticks;
  for (size_t i = 1; i < q.size(); ++i) ticks.push_back(std::llround((q[i] - q[i - 1]) * s.clock));
  return ticks;
}

RotecRecord RecordRotec(const MotionRecord& rec, int disc, const RotecSetup& s) {
  RotecRecord out;
  long long k0;
  const std::vector<double> teeth = MarkTimes(rec, disc, s.disc, &k0);
  const double t_start = rec.t.front();
  std::vector<double> pulses;
  if (s.scaler == Scaler::kTeeth) {
    pulses = teeth;
    out.pulse_pitch = 2.0 * M_PI / s.disc.teeth;
    out.first_pulse = k0;
  } else {
    const double pitch = 2.0 * M_PI / s.pulses_per_rev;
    out.pulse_pitch = pitch;
    const double tooth = 2.0 * M_PI / s.disc.teeth;
    // Nominal tooth angles (the scaler knows nominal, not true, spacing).
    auto nominal = [&](long long k) { return s.disc.zero + tooth * static_cast<double>(k); };
    long long m = static_cast<long long>(std::ceil((nominal(k0 + 1) - s.disc.zero) / pitch));
    out.first_pulse = m;
    for (;; ++m) {
      const double am = s.disc.zero + pitch * static_cast<double>(m);
      // Last tooth passed at or before the pulse's nominal angle.
      const long long k = static_cast<long long>(std::floor((am - s.disc.zero) / tooth + 1e-12));
      const long long i = k - k0;  // index into teeth
      if (i < 1) continue;
      if (i >= static_cast<long long>(teeth.size())) break;
      double tp;
      if (s.scaler == Scaler::kIdeal) {
        if (am > rec.angle[disc].back()) break;
        tp = rec.TimeAt(disc, am);
      } else {
        const double frac = (am - nominal(k)) / tooth;
        tp = teeth[i] + frac * (teeth[i] - teeth[i - 1]);
      }
      pulses.push_back(tp);
    }
  }
  for (double& p : pulses) p -= t_start;
  out.pulse_times = QuantiseToClock(pulses, s.clock);
  // Trigger tooth: once per revolution at trigger_angle.
  const double a0 = rec.angle[disc].front(), a1 = rec.angle[disc].back();
  long long r = static_cast<long long>(std::ceil((a0 - s.trigger_angle) / (2.0 * M_PI)));
  std::vector<double> trig;
  for (;; ++r) {
    const double a = s.trigger_angle + 2.0 * M_PI * static_cast<double>(r);
    if (a > a1) break;
    if (a < a0) continue;
    trig.push_back(rec.TimeAt(disc, a) - t_start);
  }
  out.trigger_times = QuantiseToClock(trig, s.clock);
  return out;
}

std::vector<double> RecordIndiscope(const MotionRecord& rec, int disc, const IndiscopeSetup& s) {
  long long k0;
  std::vector<double> t = MarkTimes(rec, disc, s.disc, &k0);
  for (double& x : t) x -= rec.t.front();
  return QuantiseToClock(t, s.clock);
}

PressureRecord RecordPressure(const MotionRecord& rec, int throw_body, double phase,
                              const std::vector<PressureSet>& per_cycle, int cylinder_index,
                              const PressureChainSetup& s, std::mt19937_64* rng) {
  PressureRecord out;
  std::normal_distribution<double> noise(0.0, s.noise);
  const double dt = 1.0 / s.rate;
  const double lsb = 2.0 * s.range / std::pow(2.0, s.bits);
  const double t0 = rec.t.front(), t1 = rec.t.back();
  for (long long j = 0;; ++j) {
    const double t = t0 + dt * static_cast<double>(j);
    if (t > t1) break;
    const double th = rec.AngleAt(throw_body, t);  // cumulative over the record
    // Encoder cycle k and the angle within it, as RecordMotion drove the model.
    int k = static_cast<int>(std::floor(th / (4.0 * M_PI)));
    k = std::clamp(k, 0, static_cast<int>(per_cycle.size()) - 1);
    const double thc = th - 4.0 * M_PI * k;
    const PressureSet& ps = per_cycle[k];
    const double p = ps.Trace(cylinder_index, thc, phase)(thc - phase);
    double u = s.gain * p + s.offset + s.drift * (t - t0) + noise(*rng);
    u = std::clamp(std::round(u / lsb) * lsb, -s.range, s.range - lsb);
    out.time.push_back(t - t0);
    out.voltage.push_back(u);
  }
  return out;
}

double SpeedUncertaintyBound(double dtheta, double ts, double omega) {
  return 2.0 * dtheta * ts * omega * omega / (dtheta * dtheta - ts * ts * omega * omega);
}

}  // namespace flywheel
