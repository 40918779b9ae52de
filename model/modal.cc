#include "model/modal.h"

#include <algorithm>
#include <cmath>

#include "model/simulator.h"

namespace flywheel {

ModalResult ComputeModes(const EngineModel& m, const std::vector<double>& p, double friction_scale) {
  const LinearModel L = Linearise(m, p, friction_scale);
  const int n = m.num_masses();
  ModalResult R;
  R.mean_inertia = L.J;
  // Symmetric standard form: J^{-1/2} K J^{-1/2}.
  const Eigen::VectorXd s = L.J.cwiseSqrt().cwiseInverse();
  const Eigen::MatrixXd Ks = s.asDiagonal() * L.K * s.asDiagonal();
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(Ks);
  const double kscale = std::max(1e-300, Ks.cwiseAbs().maxCoeff());
  for (int k = 0; k < n; ++k) {
    Mode md;
    const double lam = es.eigenvalues()[k];
    md.frequency_hz = (lam > 1e-12 * kscale) ? std::sqrt(lam) / (2.0 * M_PI) : 0.0;
    Eigen::VectorXd phi = s.asDiagonal() * es.eigenvectors().col(k);
    Eigen::Index imax;
    phi.cwiseAbs().maxCoeff(&imax);
    phi /= phi[imax];
    md.shape = phi;
    R.modes.push_back(md);
  }
  std::sort(R.modes.begin(), R.modes.end(),
            [](const Mode& a, const Mode& b) { return a.frequency_hz < b.frequency_hz; });
  // Damped eigenvalues.
  Eigen::MatrixXd A = Eigen::MatrixXd::Zero(2 * n, 2 * n);
  A.block(0, n, n, n).setIdentity();
  const Eigen::VectorXd Jinv = L.J.cwiseInverse();
  A.block(n, 0, n, n) = -(Jinv.asDiagonal() * L.K);
  A.block(n, n, n, n) = -(Jinv.asDiagonal() * L.C);
  Eigen::EigenSolver<Eigen::MatrixXd> ev(A, false);
  double lam_max = 0.0;
  for (int k = 0; k < 2 * n; ++k) lam_max = std::max(lam_max, std::abs(ev.eigenvalues()[k]));
  for (int k = 0; k < 2 * n; ++k) {
    const std::complex<double> lam = ev.eigenvalues()[k];
    if (lam.imag() <= 1e-9 * std::max(1.0, std::abs(lam))) continue;  // one of each pair
    // An undamped free system's rigid mode is a defective double zero; rounding splits
    // it into ±√(ε‖A‖)·i, which is not an oscillatory mode.
    if (std::abs(lam) <= 1e-6 * lam_max) continue;
    DampedMode d;
    d.frequency_hz = lam.imag() / (2.0 * M_PI);
    d.natural_hz = std::abs(lam) / (2.0 * M_PI);
    d.damping_ratio = -lam.real() / std::abs(lam);
    R.damped_modes.push_back(d);
  }
  std::sort(R.damped_modes.begin(), R.damped_modes.end(),
            [](const DampedMode& a, const DampedMode& b) { return a.frequency_hz < b.frequency_hz; });
  return R;
}

}  // namespace flywheel
