#include "estimator/fit_problem.h"

#include <algorithm>
#include <atomic>
#include <thread>

namespace flywheel {

FitProblem::FitProblem(const FitSpec& spec) : spec_(spec), layout_(MakeLayout(spec)) {
  for (int k : layout_.fit_points)
    for (size_t s = 0; s < spec.points[k].signals.size(); ++s)
      blocks_.push_back(std::make_unique<SpeedBlock>(spec, k, static_cast<int>(s)));
  for (size_t k = 0; k < spec.points.size(); ++k)
    if (spec.points[k].holdout)
      for (size_t s = 0; s < spec.points[k].signals.size(); ++s)
        held_.push_back(std::make_unique<SpeedBlock>(spec, static_cast<int>(k), static_cast<int>(s)));
}

std::vector<double> FitProblem::InitialX() const {
  std::vector<double> x;
  for (int i : layout_.shared) x.push_back(spec_.params[i].ToX(spec_.params[i].initial));
  for (size_t k = 0; k < layout_.fit_points.size(); ++k)
    for (int j : layout_.per_point) x.push_back(spec_.params[j].ToX(spec_.params[j].initial));
  return x;
}

int FitProblem::Slot(int point) const {
  const auto it = std::find(layout_.fit_points.begin(), layout_.fit_points.end(), point);
  return it == layout_.fit_points.end() ? -1 : static_cast<int>(it - layout_.fit_points.begin());
}

std::vector<int> FitProblem::Columns(int point) const {
  std::vector<int> c;
  const int ns = static_cast<int>(layout_.shared.size()), npp = static_cast<int>(layout_.per_point.size());
  for (int i = 0; i < ns; ++i) c.push_back(i);
  const int slot = Slot(point);
  if (slot >= 0)
    for (int j = 0; j < npp; ++j) c.push_back(ns + slot * npp + j);
  return c;
}

std::vector<double> FitProblem::Values(const std::vector<double>& x, int point) const {
  return ValuesAt(spec_, layout_, x, point);
}

std::vector<ParameterDirection> DirectionsAt(const FitSpec& spec, const FitLayout& layout, int point,
                                             const std::vector<double>& p) {
  std::vector<ParameterDirection> dirs;
  for (int i : layout.shared) {
    const FreeParameter& f = spec.params[i];
    dirs.push_back({{{f.index, f.DValueDX(p[f.index])}}});
  }
  if (std::find(layout.fit_points.begin(), layout.fit_points.end(), point) != layout.fit_points.end())
    for (int j : layout.per_point) {
      const FreeParameter& f = spec.params[j];
      dirs.push_back({{{f.index, f.DValueDX(p[f.index])}}});
    }
  return dirs;
}

std::vector<ParameterDirection> FitProblem::Directions(int point, const std::vector<double>& p) const {
  return DirectionsAt(spec_, layout_, point, p);
}

FitProblem::Evaluation FitProblem::Evaluate(const std::vector<double>& x, bool want_jacobian,
                                            const std::vector<ParameterDirection>& extra, bool holdout,
                                            int threads) const {
  Evaluation E;
  std::vector<SpeedBlock*> list;
  for (const auto& b : blocks_) list.push_back(b.get());
  if (holdout)
    for (const auto& b : held_) list.push_back(b.get());
  const int nb = static_cast<int>(list.size());
  const int n = num_coordinates(), ne = static_cast<int>(extra.size());
  const bool jac = want_jacobian || ne > 0;
  std::vector<Eigen::VectorXd> r(nb);
  std::vector<Eigen::MatrixXd> J(nb);
  std::vector<std::string> err(nb);
  std::vector<char> ok(nb, 0);
  std::atomic<int> next{0};
  auto work = [&]() {
    for (int b; (b = next++) < nb;) {
      SpeedBlock* blk = list[b];
      const std::vector<double> p = Values(x, blk->point());
      std::vector<ParameterDirection> dirs;
      if (jac) {
        dirs = Directions(blk->point(), p);
        dirs.insert(dirs.end(), extra.begin(), extra.end());
      }
      ok[b] = blk->Evaluate(p, jac ? &dirs : nullptr, &r[b], jac ? &J[b] : nullptr, &err[b]);
    }
  };
  const int nt = std::max(1, std::min(threads, nb));
  std::vector<std::thread> pool;
  for (int t = 1; t < nt; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  int rows = 0;
  for (int b = 0; b < nb; ++b) {
    if (!ok[b]) {
      E.error = spec_.points[list[b]->point()].name + "/" + list[b]->samples().instrument + ": " + err[b];
      return E;
    }
    E.block_offset.push_back(rows);
    E.block.push_back(list[b]);
    rows += static_cast<int>(r[b].size());
  }
  E.residual.resize(rows);
  if (want_jacobian) E.jacobian = Eigen::MatrixXd::Zero(rows, n);
  if (ne) E.extra.resize(rows, ne);
  for (int b = 0; b < nb; ++b) {
    const SpeedBlock* blk = list[b];
    const int o = E.block_offset[b], m = static_cast<int>(r[b].size());
    E.residual.segment(o, m) = r[b];
    const std::vector<int> cols = Columns(blk->point());
    if (want_jacobian)
      for (size_t c = 0; c < cols.size(); ++c) E.jacobian.block(o, cols[c], m, 1) = J[b].col(c);
    if (ne) E.extra.block(o, 0, m, ne) = J[b].rightCols(ne);
    int signal = 0;
    const FitPoint& fp = spec_.points[blk->point()];
    for (size_t s = 0; s < fp.signals.size(); ++s)
      if (fp.signals[s].instrument == blk->samples().instrument) signal = static_cast<int>(s);
    for (int k = 0; k < m; ++k) E.rows.push_back({blk->point(), signal, k, -1});
  }
  E.ok = true;
  return E;
}

}  // namespace flywheel
