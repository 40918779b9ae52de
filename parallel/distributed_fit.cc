#include "parallel/distributed_fit.h"

#include <algorithm>
#include <chrono>

namespace flywheel {

namespace {
enum Command : int { kEvaluate = 1, kStop = 2, kRemap = 3 };

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void PackOutcome(mpi::Packer* m, int index, const BlockOutcome& o) {
  m->Put<int>(index);
  m->Put<char>(o.evaluated);
  m->Put<char>(o.ok);
  m->PutString(o.error);
  m->PutDoubles(o.residual.data(), o.residual.size());
  m->Put<long>(o.jacobian.rows());
  m->PutDoubles(o.jacobian.data(), o.jacobian.size());
  m->PutDoubles(o.simulated.data(), o.simulated.size());
  m->Put<double>(o.friction_scale);
  m->Put<double>(o.total_cycle_equivalents);
  m->Put<long>(o.residual_solves);
  m->Put<long>(o.jacobian_solves);
}

BlockOutcome UnpackOutcome(mpi::Unpacker* u, int* index) {
  BlockOutcome o;
  *index = u->Get<int>();
  o.evaluated = u->Get<char>();
  o.ok = u->Get<char>();
  o.error = u->GetString();
  const std::vector<double> r = u->GetDoubles();
  o.residual = Eigen::Map<const Eigen::VectorXd>(r.data(), static_cast<long>(r.size()));
  const long rows = u->Get<long>();
  const std::vector<double> j = u->GetDoubles();
  if (rows > 0) o.jacobian = Eigen::Map<const Eigen::MatrixXd>(j.data(), rows, static_cast<long>(j.size()) / rows);
  const std::vector<double> s = u->GetDoubles();
  o.simulated = Eigen::Map<const Eigen::VectorXd>(s.data(), static_cast<long>(s.size()));
  o.friction_scale = u->Get<double>();
  o.total_cycle_equivalents = u->Get<double>();
  o.residual_solves = u->Get<long>();
  o.jacobian_solves = u->Get<long>();
  return o;
}

std::string PackAll(const std::vector<std::pair<int, BlockOutcome>>& outs, double seconds) {
  mpi::Packer m;
  m.Put<double>(seconds);
  m.Put<int>(static_cast<int>(outs.size()));
  for (const auto& [i, o] : outs) PackOutcome(&m, i, o);
  return std::move(m.bytes());
}
}  // namespace

MpiBlockService::MpiBlockService(const FitSpec& spec, const mpi::Session& session)
    : spec_(std::make_unique<FitSpec>(spec)), session_(session), num_blocks_(static_cast<int>(BlockList(spec).size())) {
  spec_->block_service.reset();
  local_ = std::make_unique<BlockServer>(*spec_, CyclicBlocks(num_blocks_, 0, session.size()));
}

bool MpiBlockService::RemapPressures(const std::vector<double>& x) {
  mpi::Packer m;
  m.Put<int>(kRemap);
  m.PutDoubles(x.data(), x.size());
  mpi::Broadcast(&m.bytes(), 0);
  double change = 0.0;
  const bool ok = RemapFitPressures(spec_.get(), x, &change).empty();
  local_ = std::make_unique<BlockServer>(*spec_, CyclicBlocks(num_blocks_, 0, session_.size()));
  // Every rank's word that its remap went (a rank whose solve failed keeps its old tables).
  const std::vector<std::string> all = mpi::Gather(std::string(ok ? "1" : "0"), 0);
  bool every = ok;
  for (size_t r = 1; r < all.size(); ++r) every = every && all[r] == "1";
  return every;
}

MpiBlockService::~MpiBlockService() {
  Stop();
}

void MpiBlockService::Stop() {
  if (stopped_) return;
  stopped_ = true;
  mpi::Packer m;
  m.Put<int>(kStop);
  mpi::Broadcast(&m.bytes(), 0);
}

std::vector<BlockOutcome> MpiBlockService::EvaluateBlocks(const std::vector<double>& x, bool jacobian, bool report) {
  const double t0 = Now();
  mpi::Packer m;
  m.Put<int>(kEvaluate);
  m.Put<char>(jacobian);
  m.Put<char>(report);
  m.PutDoubles(x.data(), x.size());
  mpi::Broadcast(&m.bytes(), 0);
  const double t1 = Now();
  auto mine = local_->Evaluate(x, jacobian, report, spec_->threads);
  const double t2 = Now();
  const std::vector<std::string> all = mpi::Gather(std::string(), 0);
  const double t3 = Now();
  ++traffic_.evaluations;
  if (jacobian && !report) ++traffic_.jacobian_evaluations;
  traffic_.bytes_sent += static_cast<double>(m.bytes().size()) * (session_.size() - 1);
  traffic_.seconds_local += t2 - t1;
  traffic_.seconds_round += t3 - t0;
  double slowest = t2 - t1, sum = t2 - t1;
  const int expected = report ? num_blocks_ : local_->num_fitted();
  std::vector<BlockOutcome> out(expected);
  std::vector<char> seen(expected, 0);
  for (auto& [i, o] : mine) {
    out.at(i) = std::move(o);
    seen.at(i) = 1;
  }
  for (size_t r = 1; r < all.size(); ++r) {
    traffic_.bytes_received += static_cast<double>(all[r].size());
    mpi::Unpacker u(all[r]);
    const double secs = u.Get<double>();
    slowest = std::max(slowest, secs);
    sum += secs;
    const int n = u.Get<int>();
    for (int k = 0; k < n; ++k) {
      int i = -1;
      BlockOutcome o = UnpackOutcome(&u, &i);
      out.at(i) = std::move(o);
      seen.at(i) = 1;
    }
  }
  traffic_.seconds_slowest_rank += slowest;
  traffic_.seconds_mean_rank += sum / session_.size();
  for (int i = 0; i < expected; ++i)
    if (!seen[i]) throw std::runtime_error("fit --distributed: block " + std::to_string(i) + " came back from no rank");
  return out;
}

void ServeFitBlocks(const FitSpec& spec_in, const mpi::Session& session) {
  FitSpec spec = spec_in;
  const std::vector<int> owned = CyclicBlocks(static_cast<int>(BlockList(spec).size()), session.rank(), session.size());
  auto server = std::make_unique<BlockServer>(spec, owned);
  for (;;) {
    std::string msg;
    mpi::Broadcast(&msg, 0);
    mpi::Unpacker u(msg);
    const int cmd = u.Get<int>();
    if (cmd == kStop) return;
    if (cmd == kRemap) {
      const std::vector<double> x = u.GetDoubles();
      double change = 0.0;
      const bool ok = RemapFitPressures(&spec, x, &change).empty();
      server = std::make_unique<BlockServer>(spec, owned);
      mpi::Gather(std::string(ok ? "1" : "0"), 0);
      continue;
    }
    const bool jacobian = u.Get<char>();
    const bool report = u.Get<char>();
    const std::vector<double> x = u.GetDoubles();
    const double t0 = Now();
    auto outs = server->Evaluate(x, jacobian, report, spec.threads);
    mpi::Gather(PackAll(outs, Now() - t0), 0);
  }
}

}  // namespace flywheel
