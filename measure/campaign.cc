#include "measure/campaign.h"

#include <cmath>

namespace flywheel {

namespace {
constexpr double kCycle = 4.0 * M_PI;

// Cycle-mean interval-mean speed of body b over marks pitch apart starting at `zero`,
// over whole cycles of the record. Returns one value per interval of a cycle.
std::vector<double> TrueIntervalSpeed(const MotionRecord& rec, int b, int per_rev, double zero) {
  const double pitch = 2.0 * M_PI / per_rev;
  const int per_cycle = 2 * per_rev;
  const double a0 = rec.angle[b].front(), a1 = rec.angle[b].back();
  // First mark that starts a cycle (angle ≡ zero mod 4π) inside the record.
  double start = zero + kCycle * std::ceil((a0 - zero) / kCycle);
  std::vector<double> sum(per_cycle, 0.0);
  int K = 0;
  for (; start + kCycle <= a1; start += kCycle, ++K) {
    double tp = rec.TimeAt(b, start);
    for (int j = 0; j < per_cycle; ++j) {
      const double tn = rec.TimeAt(b, start + pitch * (j + 1));
      sum[j] += pitch / (tn - tp);
      tp = tn;
    }
  }
  for (double& s : sum) s /= std::max(K, 1);
  return sum;
}
}  // namespace

int ThrowOf(const EngineModel& m, int c) {
  return m.cylinders.at(c - 1).mass;
}

SynthPointResult SynthesizePoint(const EngineModel& truth, const std::vector<double>& p, const SynthPoint& pt,
                                 const InstrumentSet& inst, const SynthOptions& opt) {
  SynthPointResult R;
  R.point = pt;
  const int nc = static_cast<int>(truth.cylinders.size());
  EngineGeometryForCombustion geom;
  geom.bore = p[truth.geometry.bore];
  geom.stroke = p[truth.geometry.stroke];
  geom.conrod = p[truth.geometry.conrod_length];
  // Nominal load point: fuel, friction, combustion parameters.
  CombustionParams cp;
  double fuel = 0.0;
  if (pt.motored) {
    cp = CombustionParamsForLoadPoint({pt.speed_rpm, 0.0});
    fuel = 0.0;
  } else {
    const LoadPointSynthesis lps = SynthesizeLoadPoint(geom, {pt.speed_rpm, pt.load_fraction}, nc);
    cp = lps.params;
    fuel = lps.fuel_per_cylinder_kg;
    R.friction_torque = lps.friction_torque;
  }
  R.exhaust_pressure = cp.p_exhaust;
  R.boost_pressure = cp.p_boost;
  std::vector<double> fuel_c(nc, fuel);
  for (const auto& [c, mg] : pt.fuel_offset_mg) {
    if (c < 1 || c > nc) throw std::invalid_argument("fuel offset for cylinder " + std::to_string(c) + " out of range");
    fuel_c[c - 1] = std::max(0.0, fuel + mg * 1e-6);
  }
  for (double f : fuel_c) R.fuel_mg.push_back(f * 1e6);
  // Nominal traces per cylinder (different when imbalanced).
  PressureSet nominal;
  nominal.crankcase_pressure = 1.0e5;
  for (int c = 0; c < nc; ++c) {
    nominal.traces.push_back(SynthesizePressure(geom, cp, fuel_c[c], 0.1));
    nominal.trace_of_cylinder.push_back(c);
  }
  nominal.source = "synthesised (double Wiebe, single zone)";
  R.mean_pressure = nominal;
  const int meas = inst.pressure_setup.cylinder;
  R.peak_pressure = nominal.traces[meas - 1].Max();
  // Indicated work of the nominal traces → brake torque at this point: the load the
  // dynamometer holds. Motored: the load is negative (the dynamometer drives).
  const double w_ind = [&] {
    double w = 0;
    for (int c = 0; c < nc; ++c) w += IndicatedWork(geom, nominal.traces[c]);
    return w;
  }();
  const double t_ind = w_ind / kCycle;
  double brake;
  if (pt.motored) {
    // Friction from the synthesis model at the motored peak pressure; the brake torque
    // is minus what the dynamometer supplies.
    const double fmep = FrictionMeanEffectivePressure(geom, pt.speed_rpm, R.peak_pressure);
    R.friction_torque = fmep * SweptVolume(geom) * nc / kCycle;
    brake = t_ind - R.friction_torque;
  } else {
    brake = t_ind - R.friction_torque;
  }
  R.brake_torque = brake;
  // Load on the truth's load mass in its frame: the crank torque times the speed ratio.
  R.load_torque = brake / truth.rho(truth.load_mass);
  // Periodic state with the nominal pressure: the truth's energy balance sets friction.
  OperatingPoint op;
  op.name = pt.name;
  op.mean_speed = pt.speed_rpm * M_PI / 30.0;
  op.load_torque = R.load_torque;
  op.balance = Balance::kFriction;
  op.pressure = nominal;
  SolverOptions so = opt.solver;
  so.output_step = 1.0 * M_PI / 180.0;
  const PeriodicResult pss = SolvePeriodic(truth, p, op, so);
  if (!pss.status.ok) {
    R.status = pss.status;
    return R;
  }
  R.friction_scale = pss.friction_scale;
  // Per-cycle pressure with cycle-to-cycle variation, per cylinder.
  std::mt19937_64 rng(opt.seed);
  const int ncyc = opt.warmup_cycles + opt.cycles;
  std::vector<std::vector<PeriodicHermite>> ev(ncyc, std::vector<PeriodicHermite>(nc));
  for (int k = 0; k < ncyc; ++k)
    for (int c = 0; c < nc; ++c) {
      if (fuel_c[c] > 0) {
        const CycleDraw d = DrawCycle(cp, fuel_c[c], opt.variation, rng);
        ev[k][c] = SynthesizePressure(geom, d.params, d.fuel_kg, 0.1);
      } else {
        ev[k][c] = nominal.traces[c];
      }
    }
  std::vector<PressureSet> per_cycle(ncyc);
  for (int k = 0; k < ncyc; ++k) {
    PressureSet& ps = per_cycle[k];
    ps.crankcase_pressure = nominal.crankcase_pressure;
    for (int c = 0; c < nc; ++c) ps.traces.push_back(ev[k][c]);
    for (int c = 0; c < nc; ++c) ps.traces.push_back(k > 0 ? ev[k - 1][c] : nominal.traces[c]);
    for (int c = 0; c < nc; ++c) {
      ps.trace_of_cylinder.push_back(c);
      ps.previous_trace_of_cylinder.push_back(nc + c);
    }
  }
  // Warm-up then record: integrate all cycles, keep the last opt.cycles.
  std::vector<std::string> bodies;
  bodies.push_back(inst.s6_body);
  if (inst.rotec && inst.rotec_body != inst.s6_body) bodies.push_back(inst.rotec_body);
  const std::string throw_name = truth.masses[ThrowOf(truth, meas)].name;
  bodies.push_back(throw_name);
  MotionRecord full;
  SimStatus st;
  if (!RecordMotion(truth, p, per_cycle, R.load_torque, R.friction_scale, pss.y0, opt.motion_step_deg * M_PI / 180.0,
                    bodies, so, &full, &st)) {
    R.status = st;
    return R;
  }
  // Cut the warm-up: keep points from the start of cycle warmup_cycles.
  const int per = static_cast<int>(std::llround(720.0 / opt.motion_step_deg));
  MotionRecord rec;
  rec.bodies = full.bodies;
  const size_t cut = static_cast<size_t>(opt.warmup_cycles) * per;
  rec.t.assign(full.t.begin() + cut, full.t.end());
  rec.angle.resize(full.angle.size());
  rec.speed.resize(full.speed.size());
  for (size_t b = 0; b < full.angle.size(); ++b) {
    rec.angle[b].assign(full.angle[b].begin() + cut, full.angle[b].end());
    rec.speed[b].assign(full.speed[b].begin() + cut, full.speed[b].end());
  }
  rec.cycles = opt.cycles;
  std::vector<PressureSet> rec_cycles(per_cycle.begin() + opt.warmup_cycles, per_cycle.end());
  // The recorded angles start near 4π·warmup; the instrument models work in absolute
  // angles, so the pressure record needs the same cycle indexing: rebase angles.
  const double base = kCycle * opt.warmup_cycles;
  for (size_t b = 0; b < rec.angle.size(); ++b) {
    const int mi = [&] {
      for (int i = 0; i < truth.num_masses(); ++i)
        if (truth.masses[i].name == rec.bodies[b]) return i;
      return 0;
    }();
    for (double& a : rec.angle[b]) a -= base * truth.rho(mi);
  }
  R.mean_speed = kCycle * opt.cycles / (rec.t.back() - rec.t.front());
  const int fwb = rec.Body(inst.s6_body);
  if (inst.s6) {
    R.s6_ticks = RecordS6(rec, fwb, inst.s6_setup);
    R.truth_s6_speed = TrueIntervalSpeed(rec, fwb, inst.s6_setup.rim.teeth, 0.0);
  }
  if (inst.rotec) {
    const int db = rec.Body(inst.rotec_body);
    R.rotec = RecordRotec(rec, db, inst.rotec_setup);
    // Truth at the import's resolution: teeth, or for the extrapolating scaler the
    // pulses that coincide with teeth (every 5th of 1800, i.e. 1°).
    int ppr = inst.rotec_setup.scaler == Scaler::kTeeth ? inst.rotec_setup.disc.teeth : inst.rotec_setup.pulses_per_rev;
    if (inst.rotec_setup.scaler == Scaler::kExtrapolate) ppr /= 5;
    R.truth_rotec_speed = TrueIntervalSpeed(rec, db, ppr, 0.0);
  }
  if (inst.pressure) {
    std::mt19937_64 prng(opt.seed ^ 0x9E3779B97F4A7C15ULL);
    const double phase = truth.cylinders[meas - 1].phase;
    R.pressure = RecordPressure(rec, rec.Body(throw_name), phase, rec_cycles, meas - 1, inst.pressure_setup, &prng);
    // Truth pressure: cycle mean of the measured cylinder's per-cycle traces.
    // The record holds whole own cycles of this cylinder (firing TDC to firing TDC)
    // for events 0 … K−1 when it fires at the record's start, else 0 … K−2.
    R.truth_pressure.assign(1440, 0.0);
    const int kev = phase > 1e-9 ? opt.cycles - 1 : opt.cycles;
    for (int k = 0; k < kev; ++k)
      for (int g = 0; g < 1440; ++g)
        R.truth_pressure[g] += ev[opt.warmup_cycles + k][meas - 1](g * 0.5 * M_PI / 180.0) / kev;
  }
  return R;
}

}  // namespace flywheel
