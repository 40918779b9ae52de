// Calibration benchmarks (estimator/fit.h); benchmarks/run_fit_benchmarks.sh runs them.
//
//   flywheel_bench_fit [--sections capacity,jacobian,evaluation,fit,peer] [--reps N]
//                      [--eval-reps N] [--config FIT.json] [--point NAME]
//                      [--points 2,5,10,20] [--threads 1,2]
//                      [--fit-points 2,5,10,20] [--fit-threads 1,2] [--peer-values a,b,c]
//
// Sections (each prints a table; times are wall [steady clock] and process CPU):
//   jacobian    one SpeedBlock (d12_simple, one test-bed point, S6) with n = 3 and n = 10
//               free coordinates: Evaluate with directions (forward sensitivities) warm
//               (right after a residual-only Evaluate at the same p: the periodic solution
//               is reused, as when Ceres asks for an accepted step's Jacobian; a repeated
//               call with the same p and directions would be a pure cache hit) and cold
//               (p moved by 1e-9 relative between repetitions: periodic solve +
//               sensitivity cycle), a residual-only
//               Evaluate (cold), central differences (2n residual-only Evaluates at x ± h)
//               and the max relative difference between the two Jacobians for several h;
//               plus the spread of the block's cost over p moved by 1e-9 relative (the
//               periodic solve's convergence noise). Here and in `evaluation` the blocks
//               do not warm-start their periodic solves (FitSpec::warm_start off): with it,
//               a solve at p moved by 1e-9 would converge in one cycle, which says
//               nothing about a fit's steps. The fits (`fit`, and the 10 × 20 run of
//               run_fit_benchmarks.sh) run with the default warm starts.
//   evaluation  the whole problem's residual (cold) and Jacobian (warm) evaluation, blocks
//               spread over T threads as Ceres does, against the number of points.
//   fit         RunFit against the number of points and threads: wall, CPU, iterations,
//               accepted/rejected steps (from the progress lines, captured), time in the
//               solver and after it (final Jacobian, covariance, reports).
//   capacity    only the 2-thread capacity check (other jobs share the machine)
//   peer        the reduced fit of configs/fits/peer_reduced.json in process with one
//               thread: periodic-solve cycles and sensitivity cycles counted; with
//               --peer-values, the C++ cost at the SciPy peer's estimates too.
// The fit configuration is configs/fits/bench_10x20.json (--config another; --points
// subsets take every (20/k)-th of its points).
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <fstream>
#include <functional>
#include <iostream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "estimator/fit.h"
#include "estimator/fit_config.h"
#include "estimator/fit_problem.h"
#include "model/engine.h"

namespace {
using namespace flywheel;

const std::string kRoot = FLYWHEEL_SOURCE_DIR;
std::string kFit10x20 = kRoot + "/configs/fits/bench_10x20.json";  // --config
const std::string kFitPeer = kRoot + "/configs/fits/peer_reduced.json";

// ---- timing ------------------------------------------------------------------------
double CpuNow() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}
double WallNow() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
struct Span {
  double wall = 0.0, cpu = 0.0;
};
struct Stopwatch {
  double w0 = WallNow(), c0 = CpuNow();
  Span Stop() const { return {WallNow() - w0, CpuNow() - c0}; }
};
std::string LoadAvg() {
  std::ifstream f("/proc/loadavg");
  std::string a, b, c;
  f >> a >> b >> c;
  return a + " " + b + " " + c;
}
double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}
double Min(const std::vector<double>& v) {
  return v.empty() ? NAN : *std::min_element(v.begin(), v.end());
}

struct Samples {
  std::vector<double> wall, cpu;
  void Add(const Span& s) {
    wall.push_back(s.wall);
    cpu.push_back(s.cpu);
  }
  double mw() const { return Median(wall); }
  double mc() const { return Median(cpu); }
  double bw() const { return Min(wall); }
  double bc() const { return Min(cpu); }
};

std::string Fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

// Parallel capacity right now (other jobs share the machine): the same fixed work on one
// thread and split over two, wall-clock speed-up.
double SpinWork(long n) {
  double x = 0.0;
  for (long i = 0; i < n; ++i) x += std::sin(1e-7 * static_cast<double>(i));
  return x;
}
std::string Capacity() {
  const long n = 20000000;
  volatile double sink = 0;
  Stopwatch a;
  sink = sink + SpinWork(n);
  const double w1 = a.Stop().wall;
  Stopwatch b;
  double r2 = 0;
  std::thread t([&] { r2 = SpinWork(n / 2); });
  sink = sink + SpinWork(n / 2);
  t.join();
  sink = sink + r2;
  const double w2 = b.Stop().wall;
  char buf[160];
  std::snprintf(buf, sizeof buf, "2-thread capacity now: %.2fx (fixed work: %.3f s on 1 thread, %.3f s split over 2)",
                w1 / w2, w1, w2);
  return buf;
}

// ---- tables ------------------------------------------------------------------------
struct Table {
  std::vector<std::string> head;
  std::vector<std::vector<std::string>> rows;
  void Print() const {
    std::vector<size_t> w(head.size(), 0);
    for (size_t c = 0; c < head.size(); ++c) w[c] = head[c].size();
    for (const auto& r : rows)
      for (size_t c = 0; c < r.size() && c < w.size(); ++c) w[c] = std::max(w[c], r[c].size());
    auto line = [&](const std::vector<std::string>& r) {
      for (size_t c = 0; c < w.size(); ++c) {
        const std::string s = c < r.size() ? r[c] : "";
        if (c == 0)
          std::printf("%-*s", static_cast<int>(w[c]), s.c_str());
        else
          std::printf("  %*s", static_cast<int>(w[c]), s.c_str());
      }
      std::printf("\n");
    };
    line(head);
    size_t tot = 0;
    for (size_t x : w) tot += x + 2;
    std::printf("%s\n", std::string(tot - 2, '-').c_str());
    for (const auto& r : rows) line(r);
    std::fflush(stdout);
  }
};

std::vector<int> ParseList(const std::string& s) {
  std::vector<int> v;
  std::stringstream ss(s);
  std::string t;
  while (std::getline(ss, t, ','))
    if (!t.empty()) v.push_back(std::atoi(t.c_str()));
  return v;
}

// Registry values at the fit's start (every free parameter at its initial value).
std::vector<double> StartValues(const FitSpec& spec) {
  std::vector<double> p = spec.engine.params;
  for (const FreeParameter& f : spec.params) p[f.index] = f.initial;
  return p;
}

int PointIndex(const FitSpec& spec, const std::string& name) {
  for (size_t k = 0; k < spec.points.size(); ++k)
    if (spec.points[k].name == name) return static_cast<int>(k);
  std::fprintf(stderr, "bench_fit: no point %s in the fit\n", name.c_str());
  std::exit(2);
}

// Every (N/k)-th point of the spec (an even spread over speeds and loads).
FitSpec Subset(const FitSpec& full, int k) {
  FitSpec s = full;
  s.points.clear();
  const int N = static_cast<int>(full.points.size());
  k = std::min(k, N);
  for (int i = 0; i < k; ++i) s.points.push_back(full.points[static_cast<size_t>(i) * N / k]);
  return s;
}

std::vector<ParameterDirection> Directions(const FitSpec& spec, const std::vector<int>& free,
                                           const std::vector<double>& p) {
  std::vector<ParameterDirection> d;
  for (int i : free) {
    const FreeParameter& f = spec.params[i];
    d.push_back({{{f.index, f.DValueDX(p[f.index])}}});
  }
  return d;
}

void Die(const std::string& what, const std::string& err) {
  std::fprintf(stderr, "bench_fit: %s failed: %s\n", what.c_str(), err.c_str());
  std::exit(3);
}

// ---- section 1: one block's Jacobian -----------------------------------------------
void SectionJacobian(const std::string& point, int reps) {
  std::printf("\n== 1. Jacobian of one SpeedBlock: forward sensitivities vs central differences ==\n");
  std::printf("load average at start: %s\n", LoadAvg().c_str());
  FitSpec spec = LoadFitSpec(kFit10x20);
  spec.progress = false;
  spec.warm_start = false;  // cold means the harmonic start (see the header)
  const int pi = PointIndex(spec, point);
  const std::vector<double> p0 = StartValues(spec);
  const std::vector<std::string> three = {"mass.flywheel.inertia", "element.shaft_6_fw.stiffness", "pressure.shift"};
  const int fw = spec.engine.model.registry.Find("mass.flywheel.inertia");
  std::printf(
      "model %s, point %s, instrument %s, solver rtol %g, pss_tol_speed %g rad/s, pss_tol_angle %g rad, "
      "sens_rtol %g; p at the fit's start (%s)\n",
      spec.engine.model.name.c_str(), point.c_str(), spec.points[pi].signals[0].instrument.c_str(), spec.solver.rtol,
      spec.solver.pss_tol_speed, spec.solver.pss_tol_angle, spec.solver.sens_rtol, kFit10x20.c_str());
  Table T;
  T.head = {"n", "what", "wall med [ms]", "wall best [ms]", "CPU med [ms]", "CPU best [ms]", "cycle-eq", "reps"};
  Table D;
  D.head = {"n", "h (in x)", "max rel diff", "worst column", "median col rel diff"};
  Table N;
  N.head = {"what", "cost (1/2 sum w^2)", "spread max-min", "sd", "reps"};
  Table S;
  S.head = {"n", "cycle", "steps", "RHS evals", "Newton iters", "Jacobians df/dy", "error-test fails"};
  Table R;
  R.head = {"n",
            "CD / sens cold (wall)",
            "CD / sens cold (CPU)",
            "CD / sens warm (CPU)",
            "forward-diff / sens cold (CPU, est.)",
            "sens warm / residual (CPU)"};
  double bump = 1.0;  // distinct p for every cold evaluation of the whole section
  auto next_p = [&]() {
    std::vector<double> p = p0;
    bump += 1e-9;
    p[fw] *= bump;
    return p;
  };
  bool noise_done = false;
  for (int n : {3, 10}) {
    std::vector<int> free;
    if (n == 3) {
      for (const auto& nm : three)
        for (size_t i = 0; i < spec.params.size(); ++i)
          if (spec.params[i].name == nm) free.push_back(static_cast<int>(i));
    } else {
      for (size_t i = 0; i < spec.params.size(); ++i) free.push_back(static_cast<int>(i));
    }
    if (static_cast<int>(free.size()) != n) Die("parameter selection", "expected " + std::to_string(n));
    SpeedBlock blk(spec, pi, 0);
    const std::vector<ParameterDirection> dirs = Directions(spec, free, p0);
    Eigen::VectorXd r;
    Eigen::MatrixXd J;
    std::string err;
    // Warm-up (first call allocates the CVODES workspaces).
    if (!blk.Evaluate(next_p(), &dirs, &r, &J, &err)) Die("warm-up", err);
    // Cold: periodic solve + sensitivity cycle.
    Samples cold, warm, res, cd;
    double ce_cold = 0, ce_warm = 0, ce_res = 0;
    for (int k = 0; k < reps; ++k) {
      const std::vector<double> p = next_p();
      Stopwatch sw;
      if (!blk.Evaluate(p, &dirs, &r, &J, &err)) Die("cold sensitivities", err);
      cold.Add(sw.Stop());
      ce_cold = blk.cycle_equivalents();
    }
    // Residual only, cold, then the Jacobian at the same p: warm (the block reuses the
    // periodic solution; as Ceres asks for an accepted step's Jacobian). The costs give
    // the noise of the periodic solve.
    std::vector<double> costs;
    for (int k = 0; k < std::max(reps, 8); ++k) {
      const std::vector<double> p = next_p();
      Stopwatch sw;
      if (!blk.Evaluate(p, nullptr, &r, nullptr, &err)) Die("residual", err);
      const Span s = sw.Stop();
      ce_res = blk.cycle_equivalents();
      costs.push_back(0.5 * r.squaredNorm());
      if (k >= reps) continue;
      res.Add(s);
      Stopwatch sw2;
      if (!blk.Evaluate(p, &dirs, &r, &J, &err)) Die("warm sensitivities", err);
      warm.Add(sw2.Stop());
      ce_warm = blk.cycle_equivalents();
    }
    // The reference Jacobian at p0 (residual first, then the warm Jacobian).
    Eigen::MatrixXd Jsens;
    if (!blk.Evaluate(p0, nullptr, &r, nullptr, &err)) Die("residual at p0", err);
    if (!blk.Evaluate(p0, &dirs, &r, &Jsens, &err)) Die("sensitivities at p0", err);
    if (!noise_done) {
      double mean = 0, sd = 0;
      for (double c : costs) mean += c / costs.size();
      for (double c : costs) sd += (c - mean) * (c - mean) / std::max<size_t>(1, costs.size() - 1);
      sd = std::sqrt(sd);
      const auto [lo, hi] = std::minmax_element(costs.begin(), costs.end());
      N.rows.push_back({"block cost at p(1 + k 1e-9), residual-only, cold", Fmt("%.9g", mean), Fmt("%.2e", *hi - *lo),
                        Fmt("%.2e", sd), std::to_string(costs.size())});
      noise_done = true;
    }
    // Central differences.
    auto central = [&](double h, Eigen::MatrixXd* Jfd) {
      const int m = blk.num_residuals();
      Jfd->resize(m, n);
      for (int c = 0; c < n; ++c) {
        const FreeParameter& f = spec.params[free[c]];
        Eigen::VectorXd rp, rm;
        std::vector<double> p = p0;
        p[f.index] = f.FromX(f.ToX(p0[f.index]) + h);
        if (!blk.Evaluate(p, nullptr, &rp, nullptr, &err)) Die("CD +h", err);
        p[f.index] = f.FromX(f.ToX(p0[f.index]) - h);
        if (!blk.Evaluate(p, nullptr, &rm, nullptr, &err)) Die("CD -h", err);
        Jfd->col(c) = (rp - rm) / (2 * h);
      }
    };
    Eigen::MatrixXd Jfd;
    for (int k = 0; k < std::max(1, std::min(reps, 3)); ++k) {
      Stopwatch sw;
      central(1e-2, &Jfd);
      cd.Add(sw.Stop());
    }
    auto diff = [&](double h, const Eigen::MatrixXd& Jf) {
      double worst = 0;
      int wc = 0;
      std::vector<double> cols;
      for (int c = 0; c < n; ++c) {
        const double sc = Jf.col(c).cwiseAbs().maxCoeff();
        const double d = (Jsens.col(c) - Jf.col(c)).cwiseAbs().maxCoeff() / (sc > 0 ? sc : 1.0);
        cols.push_back(d);
        if (d > worst) {
          worst = d;
          wc = c;
        }
      }
      D.rows.push_back(
          {std::to_string(n), Fmt("%g", h), Fmt("%.2e", worst), spec.params[free[wc]].name, Fmt("%.2e", Median(cols))});
    };
    diff(1e-2, Jfd);
    for (double h : {3e-2, 1e-3, 1e-4, 1e-5}) {
      Eigen::MatrixXd Jh;
      central(h, &Jh);
      diff(h, Jh);
    }
    // Integrator counts: a plain cycle of the periodic solve against the sensitivity cycle.
    {
      OperatingPoint op = spec.points[pi].op;
      op.mean_speed = blk.mean_speed();
      op.balance = spec.balance;
      const SpeedSamples& sm = blk.samples();
      std::vector<double> angles;
      for (double th : sm.angle)
        for (double a : {th - 0.5 * sm.interval, th + 0.5 * sm.interval}) {
          const double c = 4.0 * M_PI;
          angles.push_back(a - c * std::floor(a / c));
        }
      const PeriodicSensitivity ps = SolvePeriodicSensitivity(blk.model(), p0, op, spec.solver, angles, &dirs);
      if (!ps.status.ok) Die("SolvePeriodicSensitivity", ps.status.message);
      const double it = ps.pss.iterations;
      const SolverStats& a = ps.pss.stats;
      const SolverStats& b = ps.sens_stats;
      S.rows.push_back({std::to_string(n), "plain (periodic solve, per cycle, " + Fmt("%.0f", it) + " cycles)",
                        Fmt("%.0f", a.steps / it), Fmt("%.0f", a.rhs_evals / it), Fmt("%.0f", a.nonlin_iters / it),
                        Fmt("%.0f", a.jac_evals / it), Fmt("%.0f", a.error_test_fails / it)});
      S.rows.push_back({std::to_string(n),
                        "sensitivity cycle, N_s = " + std::to_string(dirs.size() + 2 * blk.model().num_masses()),
                        std::to_string(b.steps), std::to_string(b.rhs_evals), std::to_string(b.nonlin_iters),
                        std::to_string(b.jac_evals), std::to_string(b.error_test_fails)});
    }
    auto row = [&](const std::string& what, const Samples& s, double ce, size_t nrep, double scale) {
      T.rows.push_back({std::to_string(n), what, Fmt("%.1f", s.mw() * scale * 1e3), Fmt("%.1f", s.bw() * scale * 1e3),
                        Fmt("%.1f", s.mc() * scale * 1e3), Fmt("%.1f", s.bc() * scale * 1e3),
                        ce >= 0 ? Fmt("%.0f", ce) : "", std::to_string(nrep)});
    };
    row("sensitivities, warm (after a residual at the same p)", warm, ce_warm, warm.wall.size(), 1.0);
    row("sensitivities, cold (periodic solve + sens cycle)", cold, ce_cold, cold.wall.size(), 1.0);
    row("residual only, cold (periodic solve)", res, ce_res, res.wall.size(), 1.0);
    row("central differences, 2n residuals (h = 1e-2)", cd, 2 * n * ce_res, cd.wall.size(), 1.0);
    R.rows.push_back({std::to_string(n), Fmt("%.2f", cd.mw() / cold.mw()), Fmt("%.2f", cd.mc() / cold.mc()),
                      Fmt("%.2f", cd.mc() / warm.mc()), Fmt("%.2f", n * res.mc() / cold.mc()),
                      Fmt("%.2f", warm.mc() / res.mc())});
  }
  T.Print();
  std::printf("\nratios (medians; forward differences = n residuals beyond the one a fit has anyway):\n");
  R.Print();
  std::printf(
      "\nintegrator counts (state equations; the sensitivity cycle's N_s directions: 2N - 1 section\n"
      "states, the balance unknown, n parameters):\n");
  S.Print();
  std::printf(
      "\nJacobian agreement, sensitivities (warm, at p0) vs central differences; per column\n"
      "max_k |J_sens - J_cd| / max_k |J_cd|, worst and median over the columns:\n");
  D.Print();
  std::printf("\nperiodic-solve noise of the cost (the fit's trust-region steps compare cost changes with it):\n");
  N.Print();
}

// ---- section 2: whole-problem evaluation vs points and threads -----------------------
void ParallelFor(int threads, int n, const std::function<void(int)>& f) {
  std::atomic<int> next{0};
  auto work = [&] {
    for (int i = next++; i < n; i = next++) f(i);
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < threads; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
}

void SectionEvaluation(const std::vector<int>& points, const std::vector<int>& threads, int reps) {
  std::printf("\n== 3a. Whole-problem evaluation: residual (cold) and Jacobian (warm), 10 coordinates ==\n");
  std::printf("load average at start: %s; %s\n", LoadAvg().c_str(), Capacity().c_str());
  FitSpec full = LoadFitSpec(kFit10x20);
  full.progress = false;
  full.warm_start = false;  // every residual a full periodic solve from the harmonic start
  const std::vector<double> p0 = StartValues(full);
  const int fw = full.engine.model.registry.Find("mass.flywheel.inertia");
  std::vector<int> all(full.params.size());
  for (size_t i = 0; i < all.size(); ++i) all[i] = static_cast<int>(i);
  const std::vector<ParameterDirection> dirs = Directions(full, all, p0);
  Table T;
  T.head = {"points",
            "threads",
            "residual wall [s]",
            "residual CPU [s]",
            "Jacobian wall [s]",
            "Jacobian CPU [s]",
            "res+Jac wall [s]",
            "CPU/wall",
            "per block res+Jac CPU [s]",
            "speed-up res+Jac (wall, vs 1 thread)",
            "reps"};
  double bump = 1.0;
  for (int np : points) {
    FitSpec spec = Subset(full, np);
    const FitProblem problem(spec);  // every block of every point (fitted, then held out)
    std::vector<SpeedBlock*> blocks;
    for (const auto* list : {&problem.blocks(), &problem.held()})
      for (const auto& b : *list) blocks.push_back(b.get());
    const int nb = static_cast<int>(blocks.size());
    double base_wall = 0.0;
    for (int th : threads) {
      Samples res, jac, both;
      for (int k = 0; k < reps; ++k) {
        std::vector<double> p = p0;
        bump += 1e-9;
        p[fw] *= bump;
        std::atomic<bool> ok{true};
        Stopwatch s1;
        ParallelFor(th, nb, [&](int b) {
          Eigen::VectorXd r;
          std::string e;
          if (!blocks[b]->Evaluate(p, nullptr, &r, nullptr, &e)) ok = false;
        });
        const Span a = s1.Stop();
        Stopwatch s2;
        ParallelFor(th, nb, [&](int b) {
          Eigen::VectorXd r;
          Eigen::MatrixXd J;
          std::string e;
          if (!blocks[b]->Evaluate(p, &dirs, &r, &J, &e)) ok = false;
        });
        const Span j = s2.Stop();
        if (!ok) Die("evaluation", "a block failed");
        res.Add(a);
        jac.Add(j);
        both.Add({a.wall + j.wall, a.cpu + j.cpu});
      }
      if (th == threads.front()) base_wall = both.mw();
      T.rows.push_back({std::to_string(np), std::to_string(th), Fmt("%.2f", res.mw()), Fmt("%.2f", res.mc()),
                        Fmt("%.2f", jac.mw()), Fmt("%.2f", jac.mc()), Fmt("%.2f", both.mw()),
                        Fmt("%.2f", both.mc() / both.mw()), Fmt("%.3f", both.mc() / nb),
                        th == threads.front() ? "" : Fmt("%.2fx", base_wall / both.mw()), std::to_string(reps)});
    }
  }
  T.Print();
  std::printf(
      "(blocks handed out to threads one at a time, as Ceres's ParallelFor; medians over reps;\n"
      " an accepted Ceres iteration costs one residual + one Jacobian evaluation, a rejected one a residual)\n");
}

// ---- fit runs with captured progress -------------------------------------------------
struct ProgressLine {
  int iter = 0;
  double cost = 0, change = 0, cum = 0;
  bool accepted = false;
};
struct FitRun {
  FitResult r;
  Span span;
  std::vector<ProgressLine> lines;
  long long rhs = 0;  // RHS evaluations on the calling thread (threads = 1: all of them)
};

FitRun RunCaptured(FitSpec spec) {
  spec.progress = true;
  std::fflush(stderr);
  char path[] = "/tmp/bench_fit_progress_XXXXXX";
  const int fd = mkstemp(path);
  const int saved = dup(2);
  if (fd >= 0) dup2(fd, 2);
  FitRun out;
  const long long rhs0 = RhsEvaluationCounter();
  Stopwatch sw;
  out.r = RunFit(spec);
  out.span = sw.Stop();
  out.rhs = RhsEvaluationCounter() - rhs0;
  std::fflush(stderr);
  if (fd >= 0) {
    dup2(saved, 2);
    close(saved);
    close(fd);
    std::ifstream f(path);
    std::string line;
    while (std::getline(f, line)) {
      ProgressLine p;
      char status[32] = {0};
      double step, grad, radius;
      if (std::sscanf(line.c_str(), "fit: iter %d cost %lf change %lf |step| %lf |grad| %lf radius %lf %31s %lf s",
                      &p.iter, &p.cost, &p.change, &step, &grad, &radius, status, &p.cum) == 8) {
        p.accepted = std::strcmp(status, "accepted") == 0;
        out.lines.push_back(p);
      } else {
        std::fprintf(stderr, "%s\n", line.c_str());
      }
    }
    unlink(path);
  }
  return out;
}

struct RunSummary {
  int accepted = 0, rejected = 0;
  double solver_wall = 0, t_acc = 0, t_rej = 0, t_iter0 = 0;
};
RunSummary Summarise(const FitRun& f) {
  RunSummary s;
  double prev = 0;
  for (const ProgressLine& p : f.lines) {
    const double dt = p.cum - prev;
    prev = p.cum;
    if (p.iter == 0) {
      s.t_iter0 = dt;
      continue;
    }
    if (p.accepted) {
      ++s.accepted;
      s.t_acc += dt;
    } else {
      ++s.rejected;
      s.t_rej += dt;
    }
  }
  s.solver_wall = prev;
  return s;
}

void SectionFit(const std::vector<int>& points, const std::vector<int>& threads) {
  std::printf("\n== 3b. Fit time against points and threads (%s, 10 coordinates) ==\n", kFit10x20.c_str());
  std::printf("load average at start: %s; %s\n", LoadAvg().c_str(), Capacity().c_str());
  FitSpec full = LoadFitSpec(kFit10x20);
  Table T;
  T.head = {"points",  "threads",    "load@start",   "wall [s]",     "CPU [s]",          "CPU/wall", "iters",
            "acc/rej", "iter 0 [s]", "per acc. [s]", "per rej. [s]", "after solver [s]", "cost",     "termination"};
  for (int np : points)
    for (int th : threads) {
      FitSpec spec = Subset(full, np);
      spec.threads = th;
      const std::string load = LoadAvg();
      const FitRun f = RunCaptured(spec);
      const RunSummary s = Summarise(f);
      T.rows.push_back({std::to_string(np), std::to_string(th), load.substr(0, load.find(' ')),
                        Fmt("%.1f", f.span.wall), Fmt("%.1f", f.span.cpu), Fmt("%.2f", f.span.cpu / f.span.wall),
                        std::to_string(f.r.iterations), std::to_string(s.accepted) + "/" + std::to_string(s.rejected),
                        Fmt("%.2f", s.t_iter0), s.accepted ? Fmt("%.2f", s.t_acc / s.accepted) : "-",
                        s.rejected ? Fmt("%.2f", s.t_rej / s.rejected) : "-",
                        Fmt("%.1f", f.r.wall_seconds - s.solver_wall), Fmt("%.6g", f.r.final_cost),
                        f.r.termination + (f.r.ran ? "" : " (did not run)")});
      std::fprintf(stderr, "bench_fit: fit %d points, %d threads: %.1f s wall (%s)\n", np, th, f.span.wall,
                   f.r.message.c_str());
    }
  T.Print();
  std::printf(
      "(load@start: 1-min load average; per acc./rej.: mean wall of an accepted / rejected iteration from the\n"
      " progress lines; after solver: RunFit's wall minus the solver's: the Jacobian at the solution (a\n"
      " periodic solve + sensitivity cycle per block unless the last trial was accepted), the\n"
      " covariance and the block reports)\n");
}

// ---- section 4: the reduced fit's cycle counts ----------------------------------------
void SectionPeer(const std::vector<double>& peer_values) {
  std::printf("\n== 4. Reduced fit (configs/fits/peer_reduced.json) in process, 1 thread: cycle counts ==\n");
  std::printf("load average at start: %s\n", LoadAvg().c_str());
  FitSpec spec = LoadFitSpec(kFitPeer);
  spec.threads = 1;
  const FitRun f = RunCaptured(spec);
  const RunSummary s = Summarise(f);
  // RHS evaluations per plain cycle of each block (periodic solve at the estimate).
  const FitLayout L = MakeLayout(spec);
  double rhs_per_cycle = 0, cycles_per_solve = 0, ce_jac = 0, cost_own = 0, cost_peer = 0;
  int nb = 0;
  for (int k : L.fit_points) {
    SpeedBlock b(spec, k, 0);
    const std::vector<double> p = ValuesAt(spec, L, f.r.x, k);
    Eigen::VectorXd r;
    Eigen::MatrixXd J;
    std::string err;
    const long long r0 = RhsEvaluationCounter();
    if (!b.Evaluate(p, nullptr, &r, nullptr, &err)) Die("peer block", err);
    const long long dr = RhsEvaluationCounter() - r0;
    cost_own += 0.5 * r.squaredNorm();
    if (peer_values.size() == spec.params.size()) {
      std::vector<double> q = p;
      for (size_t i = 0; i < spec.params.size(); ++i) q[spec.params[i].index] = peer_values[i];
      Eigen::VectorXd rq;
      if (!b.Evaluate(q, nullptr, &rq, nullptr, &err)) Die("peer block at the peer's estimate", err);
      cost_peer += 0.5 * rq.squaredNorm();
      if (!b.Evaluate(p, nullptr, &r, nullptr, &err)) Die("peer block", err);
    }
    rhs_per_cycle += double(dr) / b.last_periodic().iterations;
    cycles_per_solve += b.last_periodic().iterations;
    std::vector<int> all(spec.params.size());
    for (size_t i = 0; i < all.size(); ++i) all[i] = static_cast<int>(i);
    const auto dirs = Directions(spec, all, p);
    if (!b.Evaluate(p, &dirs, &r, &J, &err)) Die("peer block Jacobian", err);
    ce_jac = b.cycle_equivalents();
    ++nb;
  }
  rhs_per_cycle /= nb;
  cycles_per_solve /= nb;
  // Ceres: iteration 0 = residual + Jacobian; each later iteration a residual at the trial
  // point and, if accepted, the Jacobian there (periodic solution reused). After the
  // solver: the Jacobian at the solution (problem.Evaluate; the block's cache has it when
  // the last trial was accepted, else a periodic solve + sensitivity cycle), the
  // covariance's (cached) and the block reports (cached).
  const int res_evals = 1 + s.accepted + s.rejected;
  const bool last_rejected = !f.lines.empty() && !f.lines.back().accepted && f.lines.back().iter > 0;
  const int jac_evals = 1 + s.accepted + (last_rejected ? 1 : 0);
  const double plain_cycles = double(f.rhs) / rhs_per_cycle;
  Table T;
  T.head = {"quantity", "value"};
  T.rows = {
      {"wall [s] / CPU [s]", Fmt("%.2f", f.span.wall) + " / " + Fmt("%.2f", f.span.cpu)},
      {"solver wall [s] (progress lines), after solver [s]",
       Fmt("%.2f", s.solver_wall) + ", " + Fmt("%.2f", f.r.wall_seconds - s.solver_wall)},
      {"iterations (accepted / rejected)",
       std::to_string(f.r.iterations) + " (" + std::to_string(s.accepted) + " / " + std::to_string(s.rejected) + ")"},
      {"final cost", Fmt("%.8g", f.r.final_cost)},
      {"termination", f.r.termination + ": " + f.r.message},
      {"blocks", std::to_string(nb)},
      {"residual evaluations per block in the solver (1 + iterations)", std::to_string(res_evals)},
      {"sensitivity cycles per block (1 + accepted, + 1 after the solver if the last trial was rejected)",
       std::to_string(jac_evals)},
      {"RHS evaluations (double) in the whole run", Fmt("%.0f", double(f.rhs))},
      {"RHS per plain cycle (periodic solve at the estimate)", Fmt("%.0f", rhs_per_cycle)},
      {"plain cycles integrated (RHS / RHS per cycle), all blocks", Fmt("%.0f", plain_cycles)},
      {"cycles per periodic solve from the harmonic start (at the estimate)", Fmt("%.1f", cycles_per_solve)},
      {"sensitivity cycles, all blocks", std::to_string(nb * jac_evals)},
      {"cycle-equivalents per warm Jacobian (1 + N_s)", Fmt("%.0f", ce_jac)},
      {"cycle-equivalents in all (plain + sensitivity)", Fmt("%.0f", plain_cycles + nb * jac_evals * ce_jac)},
  };
  T.rows.push_back({"C++ cost at the C++ estimate, re-evaluated (cold)", Fmt("%.8g", cost_own)});
  if (peer_values.size() == spec.params.size())
    T.rows.push_back({"C++ cost at the peer's estimate (--peer-values)", Fmt("%.8g", cost_peer)});
  T.Print();
  std::printf("estimates:");
  for (const EstimateRow& e : f.r.estimates) std::printf("  %s = %.9g", e.name.c_str(), e.value);
  std::printf(
      "\n(the RHS counter is per thread and the sensitivity integrator's RHS is not counted, so with one\n"
      " thread it counts every plain cycle: periodic solves only)\n");
}

}  // namespace

int main(int argc, char** argv) {
  std::string sections = "jacobian,evaluation,fit,peer", point = "1500rpm_100pct";
  int reps = 5, eval_reps = 2;
  std::vector<double> peer_values;
  std::vector<int> points = {2, 5, 10, 20}, threads = {1, 2}, fit_points = {2, 5, 10, 20}, fit_threads = {1, 2};
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto val = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "bench_fit: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--sections")
      sections = val();
    else if (a == "--reps")
      reps = std::max(1, std::atoi(val().c_str()));
    else if (a == "--eval-reps")
      eval_reps = std::max(1, std::atoi(val().c_str()));
    else if (a == "--point")
      point = val();
    else if (a == "--config")
      kFit10x20 = val();
    else if (a == "--points")
      points = ParseList(val());
    else if (a == "--threads")
      threads = ParseList(val());
    else if (a == "--fit-points")
      fit_points = ParseList(val());
    else if (a == "--fit-threads")
      fit_threads = ParseList(val());
    else if (a == "--peer-values") {
      std::stringstream ss(val());
      std::string t;
      while (std::getline(ss, t, ',')) peer_values.push_back(std::atof(t.c_str()));
    } else if (a == "--help" || a == "-h") {
      std::printf(
          "usage: flywheel_bench_fit [--sections capacity,jacobian,evaluation,fit,peer] [--reps N] [--eval-reps N]\n"
          "                          [--config FIT.json]  (default configs/fits/bench_10x20.json)\n"
          "                          [--point NAME] [--points 2,5,10,20] [--threads 1,2]\n"
          "                          [--fit-points 2,5,10,20] [--fit-threads 1,2]\n"
          "                          [--peer-values v1,v2,v3]  (the peer's estimates, in the order of\n"
          "                                                     peer_reduced.json's parameters)\n");
      return 0;
    } else {
      std::fprintf(stderr, "bench_fit: unknown option %s\n", a.c_str());
      return 2;
    }
  }
  auto has = [&](const char* s) {
    return ("," + sections + ",").find("," + std::string(s) + ",") != std::string::npos;
  };
  std::printf("flywheel_bench_fit: load average %s, %u hardware threads\n", LoadAvg().c_str(),
              std::thread::hardware_concurrency());
  try {
    if (has("capacity")) std::printf("%s\n", Capacity().c_str());
    if (has("jacobian")) SectionJacobian(point, reps);
    if (has("evaluation")) SectionEvaluation(points, threads, eval_reps);
    if (has("fit")) SectionFit(fit_points, fit_threads);
    if (has("peer")) SectionPeer(peer_values);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_fit: %s\n", e.what());
    return 2;
  }
  return 0;
}
