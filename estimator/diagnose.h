// Sim-to-real gap diagnosis (estimator stage): where the residual of a calibrated model lies,
// which unmodelled effect causes it, and how far it shrinks once that effect is added.
//
// Stage 1, baseline: the fit itself (RunFit); continued once from where it stopped if it
//   did not converge, and reported as unconverged if it still has not.
// Stage 2, gap map: every block's residual decomposed into orders 0.5 … 12 (cos/sin parts
//   of the interval-mean speed residual) and crank-angle windows; each cell's χ² against
//   the noise covariance of those parts, propagated from the samples' σ and AR(1) model
//   through the fit's residual-maker I − H (fitted blocks) or through I + J Σ Jᵀ
//   (held-out blocks, whose prediction carries the parameters' uncertainty). Holm over the
//   whole map.
// Stage 3, candidates: a library of effects, each at its null. Effects differentiable at
//   their null get a score (Lagrange-multiplier) test at the fitted point: their
//   sensitivity columns (one augmented sensitivity solve per block serves every candidate
//   at once), whitened, with the span of the fitted parameters projected out; statistic
//   rᵀ P r over the projected columns' range, dof its rank. Structural effects (a
//   downstream inertia on a compliant coupling, a compliant encoder mount) have no
//   differentiable null the fit can evaluate: their nuisance (the coupling's frequency)
//   is unidentified at the null, so they get a sup-score over a small grid of effect
//   shapes, Bonferroni-calibrated over the grid. p-values are Holm-adjusted over all
//   candidates. The best candidates of the top classes are then refitted (their
//   parameters freed as well): likelihood-ratio statistic, AIC/BIC, held-out change. The
//   refits decide.
// Stage 4, forward selection: add the winning effect, refit, recompute map and scores;
//   repeat until nothing is significant, the held-out points get worse, or max_effects.
#pragma once

#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "estimator/fit.h"
#include "estimator/progress.h"

namespace flywheel {

struct DiagnoseSpec {
  std::string file, name, description;
  FitSpec fit;                          // the baseline fit
  std::vector<std::string> candidates;  // requested entry names or class labels; empty: all
  double alpha = 0.01;                  // family-wise false-alarm probability
  int max_effects = 3;
  int refit_classes = 3;  // classes refitted per step (at least 3)
  // Iteration cap of a candidate's refit (config "refit_max_iterations"; it was 20, which
  // left strong effects' refits unconverged and so judged on the held-out points unfairly).
  int refit_max_iterations = 50;
  // Relative cost change at which a ranking refit stops (config "refit_rank_tolerance"):
  // the refits rank candidates by LR, which needs the cost to a part in 1e3, not 1e5; the
  // winner's refit is then continued at the fit's own function_tolerance before it becomes
  // the current model. 0: every refit at the fit's tolerance.
  double refit_rank_tolerance = 1e-3;
  bool progress = true;
  ProgressCallback on_progress;  // one line per stage / refit
};

// Loads a flywheel-diagnose/1 config. `campaign` (if not empty) replaces the fit config's
// data.campaign. Throws InputError (file, key, expected) on bad input.
DiagnoseSpec LoadDiagnoseSpec(const std::string& path, const std::string& campaign = "");

// One cell of the gap map: an order of one block's residual, or a crank-angle window.
struct GapCell {
  std::string point, instrument;
  bool holdout = false;
  std::string kind;                                          // "order", "window_60", "firing_interval"
  double order = 0.0;                                        // order, or the window's start [deg]
  double cos_rpm = 0.0, sin_rpm = 0.0, amplitude_rpm = 0.0;  // orders; windows: rms [rpm]
  double floor_rpm = 0.0;                                    // rms amplitude of noise alone in this cell [rpm]
  double chi2 = 0.0, dof = 0.0, p = 1.0, p_adjusted = 1.0;
};
struct GapBlock {
  std::string point, instrument;
  bool holdout = false;
  double chi2 = 0.0, dof = 0.0, p = 1.0;
};
struct GapMap {
  std::vector<GapCell> orders, windows;
  std::vector<GapBlock> blocks;
  std::string summary;  // where the gap lies, one sentence
  int significant = 0;  // order cells significant after Holm
};

struct CandidateResult {
  std::string name, cls, applies, method;  // method: "score" | "sup_score_grid" | "not_evaluated" (why: refit_message)
  std::vector<std::string> params;
  int dof = 0;
  double score = 0.0, p = 1.0, p_adjusted = 1.0;
  double holdout_score = 0.0, holdout_p = 1.0;
  std::string grid_best;  // structural: the grid point that gave the sup
  bool refitted = false, refit_ok = false;
  double refit_chi2 = 0.0, lr = 0.0, lr_p = 1.0, lr_p_adjusted = 1.0, delta_aic = 0.0, delta_bic = 0.0;
  double holdout_chi2_before = 0.0, holdout_chi2_after = 0.0;
  // The held-out change's noise standard deviation (2|δ|, δ the whitened change of the
  // held-out residual) and whether the change exceeds z(α)·that: a worsening the data show.
  double holdout_change_sd = 0.0;
  bool holdout_worse = false;
  // Where it failed the held-out rule alone: the joint refit with the next candidate on top.
  std::string pair_partner;
  double pair_chi2 = 0.0, pair_holdout_chi2 = 0.0;
  bool pair_holdout_worse = false;
  int refit_iterations = 0;
  double refit_cycle_equivalents = 0.0;  // the refit's integration work (fitted blocks)
  // χ² where the refit started: the current model with the candidate at its start values
  // (for a score entry its null, so the current model's own χ²).
  double refit_initial_chi2 = 0.0;
  bool refit_converged = false;
  std::vector<EstimateRow> estimates;  // the candidate's own parameters after the refit
  std::string refit_message;
};

struct Indistinguishable {
  std::string a, b;
  double cosine = 0.0;
  std::string reason, proposal;
};

struct DiagnosisStep {
  int step = 0;
  std::string baseline_message;
  bool converged = false;
  double chi2 = 0.0, dof = 0.0, holdout_chi2 = 0.0;
  GapMap gap;
  std::vector<CandidateResult> candidates;  // sorted: refitted first by refit rank, then by p
  std::vector<Indistinguishable> indistinguishable;
  std::string winner;  // empty: nothing added at this step
  std::string stop_reason;
};

struct Diagnosis {
  bool ok = false;
  std::string message;
  std::vector<std::string> warnings;
  std::vector<DiagnosisStep> steps;                           // step 0: the baseline; step k: after k effects
  std::vector<std::pair<std::string, std::string>> selected;  // (name, class), in order
  bool significant_gap = false;                               // the baseline's gap is significant
  double initial_chi2 = 0.0, final_chi2 = 0.0, final_dof = 0.0;
  double fraction_explained = 0.0;        // of the baseline's significant order cells' χ²
  std::map<std::string, double> timings;  // seconds per stage
  // Integration work per stage in cycle equivalents (a cycle with N_s sensitivity
  // directions counts 1 + N_s, as a fit's "work"): independent of the machine's load.
  std::map<std::string, double> work;
  double fit_cycle_equivalents = 0.0;  // the baseline fit's own work
  double fit_wall_seconds = 0.0;       // the baseline fit's own wall time
};

Diagnosis RunDiagnosis(const DiagnoseSpec& spec);

nlohmann::json DiagnosisJson(const DiagnoseSpec& spec, const Diagnosis& d);
std::string DiagnosisGapCsv(const Diagnosis& d);
std::string DiagnosisCandidatesCsv(const Diagnosis& d);
std::string DiagnosisStepsCsv(const Diagnosis& d);
std::string DiagnosisSummaryText(const DiagnoseSpec& spec, const Diagnosis& d);

// Building blocks, exposed for tests.
// The held-out points' χ² change from `before` to `after`, against what the noise alone
// gives it. With δ the change of the whitened held-out residual, Δχ² = −2 r·δ + |δ|²; the
// measurement noise in r moves it by a standard deviation of 2|δ|. A change below
// z·2|δ| (one-sided, z at α) is not a worsening the data show: the held-out points cannot
// tell the two models apart. δ is whitened as the fit whitens (AR(1) with each signal's
// lag-1 correlation, from `spec`); blocks are matched by point and instrument.
struct HoldoutChange {
  double delta = 0.0;  // χ²_after − χ²_before
  double sd = 0.0;     // 2|δ|
  bool worse = false;  // delta > z·sd
};
HoldoutChange CompareHoldout(const FitSpec& spec, const FitResult& before, const FitResult& after, double alpha);
// The score statistic of columns Z against residual r after projecting out the
// orthonormal columns U (the fitted span): (r, Z̃ = Z − U Uᵀ Z) → rᵀ P_Z̃ r and rank(Z̃).
double ScoreStatistic(const Eigen::VectorXd& r, const Eigen::MatrixXd& U, const Eigen::MatrixXd& Z, int* rank);
// Largest cosine of the principal angles between the ranges of A and B (after projecting
// out U from both).
double LargestPrincipalCosine(const Eigen::MatrixXd& U, const Eigen::MatrixXd& A, const Eigen::MatrixXd& B);

}  // namespace flywheel
