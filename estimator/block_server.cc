#include "estimator/block_server.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <thread>

#include "estimator/fit_problem.h"

namespace flywheel {

std::vector<std::pair<int, int>> BlockList(const FitSpec& spec) {
  const FitLayout L = MakeLayout(spec);
  std::vector<std::pair<int, int>> list;
  for (int k : L.fit_points)
    for (size_t s = 0; s < spec.points[k].signals.size(); ++s) list.push_back({k, static_cast<int>(s)});
  for (size_t k = 0; k < spec.points.size(); ++k)
    if (spec.points[k].holdout)
      for (size_t s = 0; s < spec.points[k].signals.size(); ++s)
        list.push_back({static_cast<int>(k), static_cast<int>(s)});
  return list;
}

std::vector<int> CyclicBlocks(int num_blocks, int rank, int ranks) {
  std::vector<int> v;
  for (int i = rank; i < num_blocks; i += ranks) v.push_back(i);
  return v;
}

BlockServer::BlockServer(const FitSpec& spec, std::vector<int> owned)
    : spec_(spec), layout_(MakeLayout(spec)), owned_(std::move(owned)) {
  const auto list = BlockList(spec);
  for (const auto& [k, s] : list)
    if (!spec.points[k].holdout) ++num_fitted_;
  for (int i : owned_) blocks_.push_back(std::make_unique<SpeedBlock>(spec, list.at(i).first, list.at(i).second));
}

std::vector<std::pair<int, BlockOutcome>> BlockServer::Evaluate(const std::vector<double>& x, bool jacobian,
                                                                bool report, int threads) const {
  std::vector<int> todo;  // positions in owned_
  for (size_t j = 0; j < owned_.size(); ++j)
    if (report || owned_[j] < num_fitted_) todo.push_back(static_cast<int>(j));
  const int n = static_cast<int>(todo.size());
  std::vector<std::pair<int, BlockOutcome>> out(n);
  const int ns = static_cast<int>(layout_.shared.size()), npp = static_cast<int>(layout_.per_point.size());
  std::atomic<int> next{0};
  auto work = [&]() {
    for (int t; (t = next++) < n;) {
      const int j = todo[t];
      SpeedBlock& b = *blocks_[j];
      BlockOutcome& o = out[t].second;
      out[t].first = owned_[j];
      const int point = b.point();
      const std::vector<double> p = ValuesAt(spec_, layout_, x, point);
      if (!report) {
        // As RunFit's cost function: a block whose coordinates are not finite is not run.
        bool finite = true;
        for (int i = 0; i < ns; ++i) finite = finite && std::isfinite(x[i]);
        const auto it = std::find(layout_.fit_points.begin(), layout_.fit_points.end(), point);
        const int slot = static_cast<int>(it - layout_.fit_points.begin());
        for (int i = 0; i < npp; ++i) finite = finite && std::isfinite(x[ns + slot * npp + i]);
        if (!finite) continue;
      }
      o.evaluated = true;
      std::vector<ParameterDirection> dirs;
      const bool jac = jacobian && !report;
      if (jac) dirs = DirectionsAt(spec_, layout_, point, p);
      o.ok = b.Evaluate(p, jac ? &dirs : nullptr, &o.residual, jac ? &o.jacobian : nullptr, &o.error);
      if (o.ok) {
        o.simulated = b.simulated();
        o.friction_scale = b.last_periodic().friction_scale;
      }
      o.total_cycle_equivalents = b.total_cycle_equivalents();
      o.residual_solves = b.residual_solves();
      o.jacobian_solves = b.jacobian_solves();
    }
  };
  const int nt = std::max(1, std::min(threads, n));
  std::vector<std::thread> pool;
  for (int t = 1; t < nt; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  return out;
}

namespace {
std::vector<int> All(const FitSpec& spec) {
  std::vector<int> v(BlockList(spec).size());
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<int>(i);
  return v;
}
}  // namespace

LocalBlockService::LocalBlockService(const FitSpec& spec, int threads)
    : spec_(std::make_unique<FitSpec>(spec)), threads_(threads) {
  spec_->block_service.reset();
  server_ = std::make_unique<BlockServer>(*spec_, All(*spec_));
}

bool LocalBlockService::RemapPressures(const std::vector<double>& x) {
  double change = 0.0;
  if (!RemapFitPressures(spec_.get(), x, &change).empty()) return false;
  server_ = std::make_unique<BlockServer>(*spec_, All(*spec_));
  return true;
}

std::vector<BlockOutcome> LocalBlockService::EvaluateBlocks(const std::vector<double>& x, bool jacobian, bool report) {
  auto got = server_->Evaluate(x, jacobian, report, threads_);
  std::vector<BlockOutcome> out;
  for (auto& g : got) out.push_back(std::move(g.second));
  return out;
}

}  // namespace flywheel
