// RhsJacobians (model/engine.h): ∂f/∂y and ∂f/∂p for every registry parameter of
// d12_simple, against central finite differences at the periodic steady state of the
// default operating point (1500 rpm, 1700 N m), at several encoder angles including
// cylinder 1's firing TDC and the combustion peak just after it.
//
// Tolerance. For a column j with step h (relative: h = 1e-4·max(|x_j|, typ_j)),
//   D(h) = (f(x + h e_j) − f(x − h e_j)) / 2h = J_j + c h² + O(h⁴) + rounding/h,
// so D(2h) − D(h) = 3 c h² + …: the truncation error of D(h) is ≈ |D(2h) − D(h)|/3
// (Richardson). We allow |J − D(h)| ≤ |D(2h) − D(h)| (three times that estimate) plus
// the rounding bound 2δ_i/h, δ_i = 64 ε S_i, where S_i = |f_i| + Σ_k |J_ik|·scale_k
// is the size of the terms summed into f_i. The test also asserts that FD has
// converged (the Richardson estimate is below 1e-6 of the column's size), so the
// tolerance stays small enough that a missing or wrong term fails.
//
// The pressure spline is only C¹: across a knot the FD error is O(h·jump of p'')
// rather than O(h²). Every cylinder's spline argument is checked to be further than
// 4 h_max from a knot at each test angle, where h_max is the largest angular step.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "io/config.h"
#include "model/engine.h"
#include "model/simulator.h"

namespace flywheel {
namespace {

constexpr double kEps = std::numeric_limits<double>::epsilon();
constexpr double kDeg = M_PI / 180.0;
constexpr double kRel = 1e-4;

struct Fixture {
  EngineConfig cfg;
  OperatingPoint op;
  PeriodicResult pss;
  OperatingInputs in;
};

const Fixture& Get() {
  static const Fixture* f = [] {
    auto* x = new Fixture;
    x->cfg = LoadEngineConfig(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/d12_simple.json");
    x->op =
        LoadOperatingPoint(std::string(FLYWHEEL_SOURCE_DIR) + "/configs/operating_points/d12_1500rpm_1700Nm.json", 6);
    SolverOptions opt;
    x->pss = SolvePeriodic(x->cfg.model, x->cfg.params, x->op, opt);
    x->in.pressure = &x->op.pressure;
    x->in.load_torque = x->pss.load_torque;
    x->in.friction_scale = x->pss.friction_scale;
    return x;
  }();
  return *f;
}

Eigen::VectorXd Rhs(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in, double th,
                    const Eigen::VectorXd& y) {
  const Resolved<double> P = Resolve(m, p.data(), in);
  Eigen::VectorXd dy(m.num_states());
  EXPECT_TRUE(AngleRhs(m, P, in, th, y.data(), dy.data()));
  return dy;
}

// Typical magnitudes of the state components (for the relative step's floor).
double StateScale(const EngineModel& m, int j) {
  if (j == m.time_index()) return 0.1;      // s
  if (j >= m.omega_index(0)) return 100.0;  // rad/s
  return 1e-3;                              // rad of twist
}

// Distance of every cylinder's spline argument to the nearest knot [rad].
double MinKnotDistance(const EngineModel& m, const std::vector<double>& p, const OperatingInputs& in, double th_e,
                       const Eigen::VectorXd& y) {
  std::vector<double> theta(m.num_masses()), omega(m.num_masses());
  Unpack(m, th_e, y.data(), theta.data(), omega.data());
  double dmin = 1e9;
  for (size_t c = 0; c < m.cylinders.size(); ++c) {
    const Cylinder& cy = m.cylinders[c];
    const PeriodicHermite& tr = in.pressure->traces[in.pressure->trace_of_cylinder[c]];
    const double arg = theta[cy.mass] - cy.phase - p[m.pressure.shift] - p[cy.pressure_shift];
    for (double xk : tr.x()) dmin = std::min(dmin, std::abs(std::remainder(arg - xk, tr.period())));
  }
  return dmin;
}

class JacobianAtAngle : public ::testing::TestWithParam<int> {};

TEST_P(JacobianAtAngle, MatchesCentralDifferences) {
  const Fixture& F = Get();
  ASSERT_TRUE(F.pss.status.ok) << F.pss.status.message;
  const EngineModel& m = F.cfg.model;
  const std::vector<double>& p = F.cfg.params;
  const int n = m.num_states();
  const int np = static_cast<int>(p.size());
  ASSERT_EQ(np, m.registry.size());
  const int deg = GetParam();
  ASSERT_EQ(F.pss.trace.theta.size(), 720u);
  const double th = F.pss.trace.theta[deg];
  ASSERT_NEAR(th, deg * kDeg, 1e-12);
  const Eigen::VectorXd y = F.pss.trace.y.row(deg).transpose();

  // Largest step that moves a spline argument: a twist step (≤ 1e-4·|q| or 1e-7 rad)
  // or a pressure-shift step (1e-4·1°); D(2h) doubles it.
  const double h_max = 2.0 * kRel * std::max(1e-3, kDeg);
  ASSERT_GT(MinKnotDistance(m, p, F.in, th, y), 4.0 * h_max)
      << "test angle " << deg << "° puts a cylinder's spline argument on a knot";

  std::vector<double> Jy(n * n), Jp(n * np);
  ASSERT_TRUE(RhsJacobians(m, p, F.in, th, y.data(), Jy.data(), Jp.data()));
  const Eigen::VectorXd f0 = Rhs(m, p, F.in, th, y);

  // Size of the terms in each f_i, for the rounding bound.
  std::vector<double> S(n);
  for (int i = 0; i < n; ++i) {
    S[i] = std::abs(f0[i]);
    for (int k = 0; k < n; ++k) S[i] += std::abs(Jy[i * n + k]) * std::max(std::abs(y[k]), StateScale(m, k));
    for (int k = 0; k < np; ++k) S[i] += std::abs(Jp[i * np + k]) * std::max(std::abs(p[k]), m.registry.info(k).scale);
  }

  auto check_column = [&](const std::string& what, double h, const Eigen::VectorXd& d1, const Eigen::VectorXd& d2,
                          const double* analytic, int stride) {
    double col = 0.0;
    for (int i = 0; i < n; ++i) col = std::max(col, std::abs(analytic[i * stride]));
    for (int i = 0; i < n; ++i) {
      const double a = analytic[i * stride];
      const double rich = std::abs(d2[i] - d1[i]);
      const double round = 2.0 * 64.0 * kEps * S[i] / h;
      EXPECT_NEAR(a, d1[i], rich + round)
          << what << ", row " << i << " at " << deg << "°: Jet " << a << " FD " << d1[i];
      // FD converged: truncation estimate small against the column.
      EXPECT_LE(rich / 3.0, 1e-6 * col + round) << what << ", row " << i << " FD not converged";
    }
  };

  for (int j = 0; j < n; ++j) {
    const double h = kRel * std::max(std::abs(y[j]), StateScale(m, j));
    Eigen::VectorXd d[2];
    for (int s = 0; s < 2; ++s) {
      const double hs = h * (s + 1);
      Eigen::VectorXd yp = y, ym = y;
      yp[j] += hs;
      ym[j] -= hs;
      d[s] = (Rhs(m, p, F.in, th, yp) - Rhs(m, p, F.in, th, ym)) / (2 * hs);
    }
    check_column("dfdy col " + std::to_string(j), h, d[0], d[1], &Jy[j], n);
  }
  for (int j = 0; j < np; ++j) {
    const double h = kRel * std::max(std::abs(p[j]), m.registry.info(j).scale);
    Eigen::VectorXd d[2];
    for (int s = 0; s < 2; ++s) {
      const double hs = h * (s + 1);
      std::vector<double> pp = p, pm = p;
      pp[j] += hs;
      pm[j] -= hs;
      d[s] = (Rhs(m, pp, F.in, th, y) - Rhs(m, pm, F.in, th, y)) / (2 * hs);
    }
    check_column("dfdp " + m.registry.info(j).name, h, d[0], d[1], &Jp[j], np);
  }
}

// 1°, 7°, 15°: cylinder 1 at and after firing TDC (combustion peak ≈ 10° ATDC);
// 121°, 247°, 363°, 605°: near the TDCs of cylinders 5, 3, 6 and 4, and between.
INSTANTIATE_TEST_SUITE_P(Angles, JacobianAtAngle, ::testing::Values(1, 7, 15, 121, 247, 363, 605),
                         [](const ::testing::TestParamInfo<int>& i) { return "deg" + std::to_string(i.param); });

TEST(Jacobian, StructureOfTheAngleDomainRhs) {
  // Closed-form entries: f_t = 1/ω_e, so ∂f_t/∂ω_e = −1/ω_e² and f_t depends on
  // nothing else; no component depends on t itself; ∂f_q_i/∂ω_i = 1/ω_e.
  const Fixture& F = Get();
  ASSERT_TRUE(F.pss.status.ok);
  const EngineModel& m = F.cfg.model;
  const int n = m.num_states();
  const Eigen::VectorXd y = F.pss.trace.y.row(100).transpose();
  std::vector<double> Jy(n * n);
  ASSERT_TRUE(RhsJacobians(m, F.cfg.params, F.in, F.pss.trace.theta[100], y.data(), Jy.data(), nullptr));
  const int e = m.encoder_mass;
  const double we = y[m.omega_index(e)];
  const int it = m.time_index();
  for (int k = 0; k < n; ++k) {
    EXPECT_EQ(Jy[k * n + it], 0.0) << "row " << k << " depends on t";
    if (k != m.omega_index(e)) EXPECT_EQ(Jy[it * n + k], 0.0);
  }
  EXPECT_NEAR(Jy[it * n + m.omega_index(e)], -1.0 / (we * we), 4 * kEps / (we * we));
  for (int i = 0; i < m.num_masses(); ++i) {
    if (m.q_index(i) < 0) continue;
    EXPECT_NEAR(Jy[m.q_index(i) * n + m.omega_index(i)], 1.0 / we, 4 * kEps / we);
  }
  // A non-positive encoder speed is reported, not differentiated.
  Eigen::VectorXd bad = y;
  bad[m.omega_index(e)] = 0.0;
  EXPECT_FALSE(RhsJacobians(m, F.cfg.params, F.in, 0.0, bad.data(), Jy.data(), nullptr));
}

}  // namespace
}  // namespace flywheel
