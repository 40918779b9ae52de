// fit --distributed (issue 14): the fit's residual blocks spread over MPI ranks.
//
// Every rank loads the same fit config. The blocks (fitted, then held out, FitProblem
// order) are dealt block-cyclically: block i lives on rank i mod N, with its own CVODES
// workspaces, caches and warm starts, for the whole fit. Rank 0 runs Ceres; before every
// evaluation Ceres asks for, it broadcasts the coordinates x (and whether Jacobians are
// wanted), every rank evaluates its own blocks exactly as the one-process fit would, and
// rank 0 gathers the residuals and Jacobians. Each block therefore sees the same sequence
// of evaluations as in one process, and the fit is bit-identical to it (tested).
#pragma once

#include <memory>

#include "estimator/block_server.h"
#include "parallel/mpi_env.h"

namespace flywheel {

// Traffic of a distributed fit, counted on rank 0 (payload bytes of the messages).
struct FitTraffic {
  long evaluations = 0;  // broadcasts of x (solve and report)
  long jacobian_evaluations = 0;
  double bytes_sent = 0;      // rank 0 → workers (x, times the workers)
  double bytes_received = 0;  // workers → rank 0 (residuals, Jacobians, ...)
  // Summed over evaluations: the whole round on rank 0 (broadcast, its own blocks, gather),
  // rank 0's own blocks, the slowest rank's blocks, the ranks' mean. round − slowest is
  // what broadcast and gather cost beyond the work; slowest − mean is the imbalance.
  double seconds_round = 0, seconds_local = 0, seconds_slowest_rank = 0, seconds_mean_rank = 0;
};

// Rank 0's side: a BlockService whose blocks live on all ranks. Its destructor tells the
// workers to stop.
class MpiBlockService : public BlockService {
 public:
  MpiBlockService(const FitSpec& spec, const mpi::Session& session);
  ~MpiBlockService() override;
  std::vector<BlockOutcome> EvaluateBlocks(const std::vector<double>& x, bool jacobian, bool report) override;
  // Every rank remaps its copy of the spec at x (the same deterministic computation) and
  // rebuilds its blocks.
  bool RemapPressures(const std::vector<double>& x) override;
  const FitTraffic& traffic() const { return traffic_; }
  int num_blocks() const { return num_blocks_; }
  void Stop();

 private:
  std::unique_ptr<FitSpec> spec_;  // own copy (remapped in place)
  const mpi::Session& session_;
  std::unique_ptr<BlockServer> local_;
  int num_blocks_ = 0;
  bool stopped_ = false;
  FitTraffic traffic_;
};

// A worker's side (rank > 0): serves evaluations of its blocks until rank 0 says stop.
void ServeFitBlocks(const FitSpec& spec, const mpi::Session& session);

}  // namespace flywheel
