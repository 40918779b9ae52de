// Cost of the cylinder-imbalance fast path (issue 15): one estimate of the six cylinder
// gains from one cycle of speed samples (g = K (speed − speed0), K built once per
// operating point by flywheel cylinders' fast path) and its balanced/imbalanced test
// (χ² of the sum-zero projection with a precomputed weight), on S6 (6°, 120 samples per
// cycle) and Rotec (1°, 720 samples) data of the bundled test-bed point 1500rpm_50pct_p3m1.
//
//   build/flywheel_bench_cylinders [repetitions]
//   build/flywheel_bench_cylinders --detection   the detection-rate table (benchmarks/RESULTS.md)
//
// Detection rates: at the campaign's balanced half-load points at 1000, 1500 and 1900 rpm,
// per instrument, the fast path's gain covariance (from the point's σ of the cycle mean)
// is scaled to one cycle (× the point's cycles) and to ten (÷ 10); a single-cylinder offset
// δ (in % of indicated work, on each cylinder in turn) shifts the sum-zero projection by
// Uᵀδe_k, and the test (χ² with the spread, at α = 1 %) detects with probability
// P(χ²₅(λ) > q₀.₉₉), λ its noncentrality, evaluated by Monte Carlo (20 000 draws, fixed
// seed). Linear-Gaussian: measurement noise and the spread, not the synthesis's single
// cycles.
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <string>

#include "estimator/cylinders.h"
#include "estimator/stats.h"

using namespace flywheel;

namespace {

int Detection(const std::string& src) {
  const std::vector<double> offsets = {1, 2, 3, 5, 7.5, 10, 15, 20, 30, 50};
  std::printf("| speed | data | cycles | false alarm | offset [%% work]: ");
  for (double o : offsets) std::printf("%g | ", o);
  std::printf("\n");
  for (const char* inst : {"s6", "rotec"}) {
    nlohmann::json j = {{"format", "flywheel-cylinders/1"},
                        {"name", "detection"},
                        {"engine", src + "/configs/d12_testbed.json"},
                        {"data",
                         {{"campaign", src + "/datasets/d12_testbed/campaign.json"},
                          {"points", {"1000rpm_50pct", "1500rpm_50pct", "1900rpm_50pct"}}}},
                        {"instruments", {inst}},
                        {"options", {{"progress", false}, {"threads", 2}}}};
    const std::string cfg = "/tmp/flywheel_bench_detection_" + std::string(inst) + ".json";
    std::ofstream(cfg) << j.dump();
    const CylindersSpec spec = LoadCylindersSpec(cfg);
    std::remove(cfg.c_str());
    const CylindersResult r = RunCylinders(spec);
    for (size_t k = 0; k < r.points.size(); ++k) {
      const PointCylinders& p = r.points[k];
      if (!p.ok || !p.fast.ok) {
        std::fprintf(stderr, "%s %s: %s %s\n", inst, p.point.c_str(), p.error.c_str(), p.fast.error.c_str());
        return 3;
      }
      const int n = static_cast<int>(p.fast.gains.size());
      Eigen::MatrixXd C = Eigen::MatrixXd::Identity(n, n) - Eigen::MatrixXd::Constant(n, n, 1.0 / n);
      Eigen::JacobiSVD<Eigen::MatrixXd> svd(C, Eigen::ComputeFullU);
      const Eigen::MatrixXd U = svd.matrixU().leftCols(n - 1);
      const double tg = spec.spread_pct / 100.0;
      const double q = ChiSquareQuantile(0.99, n - 1);
      for (int nc : {1, 10}) {
        // σ of one cycle = σ of the mean × √(cycles averaged); of nc cycles ÷ √nc.
        const double scale = static_cast<double>(p.cycles_averaged) / nc;
        const Eigen::MatrixXd S =
            U.transpose() * (p.fast.cov_gain * scale + tg * tg * Eigen::MatrixXd::Identity(n, n)) * U;
        const Eigen::MatrixXd W = S.inverse();
        const Eigen::LLT<Eigen::MatrixXd> L(S);
        std::mt19937_64 rng(15);
        std::normal_distribution<double> z(0.0, 1.0);
        auto rate = [&](double off_pct) {
          long hits = 0, draws = 0;
          for (int cyl = 0; cyl < n; ++cyl) {
            Eigen::VectorXd g = Eigen::VectorXd::Zero(n);
            g[cyl] = off_pct / 100.0;
            const Eigen::VectorXd mu = U.transpose() * g;
            for (int d = 0; d < 20000 / n; ++d, ++draws) {
              Eigen::VectorXd e(n - 1);
              for (int i = 0; i < n - 1; ++i) e[i] = z(rng);
              const Eigen::VectorXd y = mu + L.matrixL() * e;
              hits += y.dot(W * y) > q;
            }
          }
          return static_cast<double>(hits) / draws;
        };
        std::printf("| %.0f rpm | %s | %d | %.3f | ", p.speed_rpm, std::strcmp(inst, "s6") ? "Rotec 1 deg" : "S6 6 deg",
                    nc, rate(0.0));
        for (double o : offsets) std::printf("%.2f | ", rate(o));
        std::printf("\n");
      }
    }
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const std::string src = FLYWHEEL_SOURCE_DIR;
  if (argc > 1 && !std::strcmp(argv[1], "--detection")) return Detection(src);
  const long reps = argc > 1 ? std::atol(argv[1]) : 200000;
  for (const char* inst : {"s6", "rotec"}) {
    nlohmann::json j = {
        {"format", "flywheel-cylinders/1"},
        {"name", "bench"},
        {"engine", src + "/configs/d12_testbed.json"},
        {"data", {{"campaign", src + "/datasets/d12_testbed/campaign.json"}, {"points", {"1500rpm_50pct_p3m1"}}}},
        {"instruments", {inst}},
        {"options", {{"progress", false}, {"threads", 1}}}};
    const std::string cfg = "/tmp/flywheel_bench_cylinders_" + std::string(inst) + ".json";
    std::ofstream(cfg) << j.dump();
    const CylindersSpec spec = LoadCylindersSpec(cfg);
    std::remove(cfg.c_str());
    const auto t0 = std::chrono::steady_clock::now();
    const CylindersResult r = RunCylinders(spec);
    const double setup = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const PointCylinders& p = r.points.at(0);
    if (!p.ok || !p.fast.ok) {
      std::fprintf(stderr, "%s: %s %s\n", inst, p.error.c_str(), p.fast.error.c_str());
      return 3;
    }
    Eigen::VectorXd speed(p.fast.samples);
    int k = 0;
    for (const SpeedSamples& s : spec.fit.points[0].signals)
      for (double v : s.speed) speed[k++] = v;
    // The test's weight, precomputed once per operating point as the fast path would.
    const int n = static_cast<int>(p.fast.gains.size());
    Eigen::MatrixXd C = Eigen::MatrixXd::Identity(n, n) - Eigen::MatrixXd::Constant(n, n, 1.0 / n);
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(C, Eigen::ComputeFullU);
    const Eigen::MatrixXd U = svd.matrixU().leftCols(n - 1);
    const double tg = spec.spread_pct / 100.0;
    const Eigen::MatrixXd W =
        (U.transpose() * (p.fast.cov_gain + tg * tg * Eigen::MatrixXd::Identity(n, n)) * U).inverse();
    const Eigen::MatrixXd UW = U * W * U.transpose();  // χ² = gᵀ U W Uᵀ g
    double sink = 0.0;
    const auto t1 = std::chrono::steady_clock::now();
    for (long i = 0; i < reps; ++i) {
      speed[i % speed.size()] += 1e-12;  // defeat hoisting
      const Eigen::VectorXd g = FastEstimate(p.fast, speed);
      sink += g[0];
    }
    const double est = std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count() / reps;
    const auto t2 = std::chrono::steady_clock::now();
    for (long i = 0; i < reps; ++i) {
      speed[i % speed.size()] += 1e-12;
      const Eigen::VectorXd g = FastEstimate(p.fast, speed);
      sink += g.dot(UW * g);
    }
    const double est_test = std::chrono::duration<double>(std::chrono::steady_clock::now() - t2).count() / reps;
    std::printf(
        "%-6s %4d samples/cycle: estimate %.3f us, estimate + chi2 test %.3f us per cycle; "
        "built once per point (periodic solve + sensitivities + nonlinear solve) in %.1f s; "
        "max |g_fast - g_nonlinear| %.4f (%.1f sd)  [%g]\n",
        inst, p.fast.samples, 1e6 * est, 1e6 * est_test, setup, p.fast.max_abs_diff, p.fast.max_diff_sigmas,
        sink * 0.0);
  }
  return 0;
}
