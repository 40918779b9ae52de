// Residual blocks of a fit evaluated on behalf of RunFit elsewhere (issue 14). A
// BlockServer owns some of the fit's blocks (each with its own CVODES workspaces, caches
// and warm starts) and evaluates them exactly as RunFit's Ceres cost function does in one
// process: same registry values from x, same sensitivity directions, same calls in the
// same order, so a block's results do not depend on where it runs.
//
// Blocks are numbered in FitProblem order: the fitted blocks (fitted points in layout
// order, each point's signals in order), then the held-out blocks.
#pragma once

#include <memory>
#include <vector>

#include "estimator/fit.h"

namespace flywheel {

// (point, signal) of every block, fitted then held out.
std::vector<std::pair<int, int>> BlockList(const FitSpec& spec);
// Block-cyclic ownership: block i on rank i mod ranks.
std::vector<int> CyclicBlocks(int num_blocks, int rank, int ranks);

class BlockServer {
 public:
  // Builds the owned blocks (global indices into BlockList). The spec must outlive it.
  BlockServer(const FitSpec& spec, std::vector<int> owned);
  const std::vector<int>& owned() const { return owned_; }
  int num_fitted() const { return num_fitted_; }
  // The owned blocks' outcomes at x, in owned order: in a solve (report false) the owned
  // fitted blocks, in a report the owned fitted and held-out ones. Up to `threads` threads.
  std::vector<std::pair<int, BlockOutcome>> Evaluate(const std::vector<double>& x, bool jacobian, bool report,
                                                     int threads) const;

 private:
  const FitSpec& spec_;
  FitLayout layout_;
  std::vector<int> owned_;
  int num_fitted_ = 0;
  std::vector<std::unique_ptr<SpeedBlock>> blocks_;  // per owned block
};

// All blocks in this process (tests; RunFit then goes through the service path).
class LocalBlockService : public BlockService {
 public:
  LocalBlockService(const FitSpec& spec, int threads);
  std::vector<BlockOutcome> EvaluateBlocks(const std::vector<double>& x, bool jacobian, bool report) override;
  bool RemapPressures(const std::vector<double>& x) override;

 private:
  std::unique_ptr<FitSpec> spec_;  // its own copy (remapped in place)
  std::unique_ptr<BlockServer> server_;
  int threads_;
};

}  // namespace flywheel
