// Strain measures from the displacement gradient (method.md §8, the paper's §3.5): F = I + G;
// small strain (G + G^T)/2; Green-Lagrange (F^T F - I)/2; logarithmic (Hencky) (1/2) ln(F^T F) by
// eigen-decomposition of the right Cauchy-Green tensor; principal values and direction in closed
// form; equivalent (von Mises) strain under incompressibility.
#include "optistrain/strain/measures.hpp"

#include "threads.hpp"

#include <Eigen/Dense>

#include <cmath>

namespace optistrain::strain {

namespace {

struct Principal {
  double e1, e2, angle, von_mises;
};

Principal principal_of(const Eigen::Matrix2d& e) {
  const double mean = 0.5 * (e(0, 0) + e(1, 1));
  const double half = 0.5 * (e(0, 0) - e(1, 1));
  const double radius = std::hypot(half, e(0, 1));
  Principal p;
  p.e1 = mean + radius, p.e2 = mean - radius;
  p.angle = radius > 0.0 ? 0.5 * std::atan2(e(0, 1), half) : 0.0;  // atan2(2 exy, exx - eyy) / 2
  if (p.angle <= -M_PI / 2) p.angle += M_PI;
  p.von_mises = 2.0 / std::sqrt(3.0) * std::sqrt(std::max(0.0, p.e1 * p.e1 + p.e1 * p.e2 + p.e2 * p.e2));
  return p;
}

}  // namespace

void measures(const double* grad, const std::uint8_t* valid, std::size_t n, Measure of, double* tensors,
              double* principal, std::uint8_t* out_valid, int threads) {
#pragma omp parallel for schedule(static) num_threads(thread_count(threads))
  for (long li = 0; li < static_cast<long>(n); ++li) {
    const std::size_t i = static_cast<std::size_t>(li);
    Eigen::Matrix2d G;
    G << grad[4 * i], grad[4 * i + 1], grad[4 * i + 2], grad[4 * i + 3];
    const Eigen::Matrix2d F = Eigen::Matrix2d::Identity() + G;
    const bool ok = valid[i] && G.allFinite() && F.determinant() > 0.0;
    Eigen::Matrix2d e[3] = {Eigen::Matrix2d::Zero(), Eigen::Matrix2d::Zero(), Eigen::Matrix2d::Zero()};
    if (ok) {
      e[0] = 0.5 * (G + G.transpose());
      const Eigen::Matrix2d C = F.transpose() * F;
      e[1] = 0.5 * (C - Eigen::Matrix2d::Identity());
      const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(C);
      const Eigen::Vector2d lnl = eig.eigenvalues().array().log();
      e[2] = 0.5 * eig.eigenvectors() * lnl.asDiagonal() * eig.eigenvectors().transpose();
    }
    for (int m = 0; m < 3; ++m) {
      tensors[9 * i + 3 * m] = e[m](0, 0);
      tensors[9 * i + 3 * m + 1] = e[m](1, 1);
      tensors[9 * i + 3 * m + 2] = 0.5 * (e[m](0, 1) + e[m](1, 0));
    }
    const Principal p = ok ? principal_of(e[static_cast<int>(of)]) : Principal{0.0, 0.0, 0.0, 0.0};
    principal[4 * i] = p.e1, principal[4 * i + 1] = p.e2, principal[4 * i + 2] = p.angle;
    principal[4 * i + 3] = p.von_mises;
    out_valid[i] = ok ? 1 : 0;
  }
}

}  // namespace optistrain::strain
