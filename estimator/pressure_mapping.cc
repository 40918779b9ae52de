#include "estimator/pressure_mapping.h"

#include <algorithm>
#include <cmath>

namespace flywheel {

namespace {
constexpr double kCycle = 4.0 * M_PI;
// Passes of the mapping with its own result as the forcing (below), and the change of the
// mapped pressure [Pa] between two passes under which it counts as converged.
constexpr int kMaxMappingPasses = 6;
constexpr double kMappingPassTolerance = 1.0;
double Wrap(double a) {
  a = std::fmod(a, kCycle);
  return a < 0.0 ? a + kCycle : a;
}
// Periodic four-point (cubic Lagrange) interpolation on a uniform grid of step h from 0:
// exact for cubics, O(h⁴), and, unlike the monotone Hermite of model/pressure.h, it does not
// flatten the peak (a resampling by a tenth of a degree near TDC must not cut it).
double Lagrange4(const std::vector<double>& v, double h, double a) {
  const int n = static_cast<int>(v.size());
  const double u = Wrap(a) / h;
  int i = static_cast<int>(std::floor(u));
  const double t = u - i;
  auto at = [&](int k) { return v[((k % n) + n) % n]; };
  const double ym = at(i - 1), y0 = at(i), y1 = at(i + 1), y2 = at(i + 2);
  return -t * (t - 1) * (t - 2) / 6.0 * ym + (t + 1) * (t - 1) * (t - 2) / 2.0 * y0 - (t + 1) * t * (t - 2) / 2.0 * y1 +
         (t + 1) * t * (t - 1) / 6.0 * y2;
}
}  // namespace

bool MapPressureToThrow(const EngineModel& model, const std::vector<double>& params, OperatingPoint* op, int trace,
                        int cylinder, int timebase, const SolverOptions& opt, PressureMapping* info,
                        std::string* error) {
  const PeriodicHermite& T = op->pressure.traces.at(trace);
  const Cylinder& cy = model.cylinders.at(cylinder);
  EngineModel m = model;
  m.encoder_mass = timebase;
  m.Finalize();
  info->cylinder = cylinder + 1;
  info->throw_mass = m.masses[cy.mass].name;
  info->timebase_mass = m.masses[timebase].name;
  const int qi = m.q_index(cy.mass);
  if (qi < 0 || std::abs(m.rho(cy.mass) - 1.0) > 1e-12) {
    info->note = qi < 0 ? "the throw is the timebase body: nothing to map" : "the throw is not in the crank frame";
    return true;
  }
  // w on the table's own grid x_k (encoder angle x_k + ψ); the grid is the trace's.
  const std::vector<double>& x = T.x();
  // The table's grid must be uniform from 0 over the cycle (as every point dataset's is).
  const double h = kCycle / static_cast<double>(x.size());
  for (size_t k = 0; k < x.size(); ++k)
    if (std::abs(x[k] - h * static_cast<double>(k)) > 1e-9 * kCycle) {
      info->note = "the pressure table's grid is not uniform over the cycle: not mapped";
      return true;
    }
  std::vector<double> angles(x.size());
  for (size_t k = 0; k < x.size(); ++k) angles[k] = Wrap(x[k] + cy.phase);
  // The twist is the shaft's response to the forcing, and the forcing is the pressure over
  // the throw's angle, i.e. the mapped one: the solve is repeated with the mapped pressure
  // as the forcing until the mapping stands still (a fixed point; each pass moves it by
  // the twist's response to the previous pass's change, about 1 % of it). Solved with the
  // table as measured, w is off by that response (0.002–0.006° on d12_simple at full load,
  // which biased the damper's damping by 3 sd).
  const std::vector<double>& t = T.y();
  std::vector<double> wv(x.size()), y(t), prev;
  OperatingPoint solve_op = *op;
  for (int pass = 0; pass < kMaxMappingPasses; ++pass) {
    solve_op.pressure.traces[trace] = PeriodicHermite(x, y, kCycle);
    const PeriodicResult pr = SolvePeriodic(m, params, solve_op, opt, nullptr, &angles);
    if (!pr.status.ok) {
      *error = "the periodic solve for the pressure's throw mapping failed: " + pr.status.message;
      return false;
    }
    for (size_t k = 0; k < x.size(); ++k) wv[k] = pr.extra_states(static_cast<Eigen::Index>(k), qi);
    prev = y;
    for (size_t k = 0; k < x.size(); ++k) {
      double yk = x[k] - wv[k];
      for (int it = 0; it < 6; ++it) yk = x[k] - Lagrange4(wv, h, yk);
      y[k] = Lagrange4(t, h, yk);
    }
    double step = 0.0;
    for (size_t k = 0; k < x.size(); ++k) step = std::max(step, std::abs(y[k] - prev[k]));
    info->passes = pass + 1;
    info->last_pass_change = step;
    if (pass > 0 && step < kMappingPassTolerance) break;
  }
  double s = 0.0, s2 = 0.0, mx = 0.0;
  info->twist_min = *std::min_element(wv.begin(), wv.end());
  info->twist_max = *std::max_element(wv.begin(), wv.end());
  for (size_t k = 0; k < x.size(); ++k) {
    const double d = y[k] - t[k];
    s += wv[k];
    s2 += d * d;
    mx = std::max(mx, std::abs(d));
  }
  info->twist_mean = s / static_cast<double>(x.size());
  info->max_change = mx;
  info->rms_change = std::sqrt(s2 / static_cast<double>(x.size()));
  op->pressure.traces[trace] = PeriodicHermite(x, y, kCycle);
  info->mapped = true;
  return true;
}

}  // namespace flywheel
