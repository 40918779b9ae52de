// The fit's problem structure (estimator stage), shared by RunFit, the benchmarks and the
// gap diagnosis: the residual blocks (one per operating point and speed instrument,
// fitted and held out), the coordinate layout, the mapping from coordinates x to registry
// values per point, and the assembly of sensitivity directions.
//
// Rows of a stacked evaluation are the blocks' whitened residuals in block order (fitted
// blocks: the layout's fitted points in order, each point's signals in order; then, when
// asked for, the held-out blocks), each block's samples in order. Columns of the Jacobian
// are the coordinates x (FitLayout order). Extra directions (any registry parameters of the
// spec's engine, e.g. a candidate effect's parameters at its null) are evaluated by the same
// sensitivity solve as the coordinates: one forward-sensitivity cycle per block serves all.
#pragma once

#include <Eigen/Dense>
#include <memory>
#include <string>
#include <vector>

#include "estimator/fit.h"

namespace flywheel {

// Sensitivity directions ∂p/∂x of the coordinates acting on `point` (shared ones, then
// the point's per-point ones), at registry values p (FitProblem::Directions).
std::vector<ParameterDirection> DirectionsAt(const FitSpec& spec, const FitLayout& layout, int point,
                                             const std::vector<double>& p);

class FitProblem {
 public:
  // Builds every block (throws InputError where a signal's body is not a mass).
  explicit FitProblem(const FitSpec& spec);

  const FitSpec& spec() const { return spec_; }
  const FitLayout& layout() const { return layout_; }
  int num_coordinates() const { return layout_.num_coordinates(); }
  // The start: every free parameter's initial value in x.
  std::vector<double> InitialX() const;
  // Fitted blocks (fitted points in layout order, signals in order) and held-out blocks.
  const std::vector<std::unique_ptr<SpeedBlock>>& blocks() const { return blocks_; }
  const std::vector<std::unique_ptr<SpeedBlock>>& held() const { return held_; }
  // Index of `point` among the fitted points, or −1 for a held-out point.
  int Slot(int point) const;
  // The coordinates that act on `point` (shared ones, then the point's own per-point ones):
  // their column in x, in that order. Empty per-point part for a held-out point.
  std::vector<int> Columns(int point) const;
  // Registry values at x for `point` (ValuesAt).
  std::vector<double> Values(const std::vector<double>& x, int point) const;
  // Sensitivity directions ∂p/∂x of Columns(point), at registry values p.
  std::vector<ParameterDirection> Directions(int point, const std::vector<double>& p) const;

  struct Evaluation {
    bool ok = false;
    std::string error;         // the first failure: "point/instrument: message"
    Eigen::VectorXd residual;  // whitened, stacked
    Eigen::MatrixXd jacobian;  // rows × num_coordinates (empty without)
    Eigen::MatrixXd extra;     // rows × extra directions (empty without)
    std::vector<ResidualRow> rows;
    std::vector<int> block_offset;         // first row of each evaluated block
    std::vector<const SpeedBlock*> block;  // the evaluated blocks, in row order
  };
  // Evaluates the fitted blocks (and the held-out ones after them when `holdout`) at x.
  // With want_jacobian the coordinates' columns; `extra` directions come from the same
  // solve (a Jacobian is then computed even if want_jacobian is false). Blocks run on up to
  // `threads` threads, each block with its own workspaces.
  Evaluation Evaluate(const std::vector<double>& x, bool want_jacobian,
                      const std::vector<ParameterDirection>& extra = {}, bool holdout = false, int threads = 1) const;

 private:
  const FitSpec& spec_;
  FitLayout layout_;
  std::vector<std::unique_ptr<SpeedBlock>> blocks_, held_;
};

}  // namespace flywheel
