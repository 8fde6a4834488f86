// Displacement gradient on the block grid (method.md §8, the paper's §3.5, eq. 12-15): the
// paper's differences between neighbouring blocks, and the local least-squares plane fit over a
// strain window that DIC practice uses by default. Both skip invalid points. The plane fit is
// solved in coordinates centred on the evaluation point and scaled by the neighbourhood's extent,
// so the normal equations are well conditioned in pixels or millimetres alike.
#include "optistrain/strain/gradient.hpp"

#include "strain/nearest_point.hpp"
#include "threads.hpp"

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <limits>

namespace optistrain::strain {

namespace {

struct PlaneFit {
  bool ok = false;
  Eigen::Vector2d value = Eigen::Vector2d::Zero();  // u at X0
  Eigen::Matrix2d grad = Eigen::Matrix2d::Zero();   // du/dX
};

// Fit u ~ a + G (X - X0) (M = 3: a plane) or that plus the three second-order terms (M = 6: a
// quadratic surface) to the valid points of the grid box [r0, r1] x [c0, c1]. With
// require_inside, X0 must lie inside the bounding box of the points used.
template <int M>
PlaneFit fit_poly(const double* points, const double* u, const std::uint8_t* valid, int cols, int r0, int r1, int c0,
                  int c1, const Eigen::Vector2d& X0, bool require_inside) {
  static_assert(M == 3 || M == 6, "plane or quadratic");
  using VecM = Eigen::Matrix<double, M, 1>;
  using MatM = Eigen::Matrix<double, M, M>;
  PlaneFit fit;
  double scale = 0.0;
  int count = 0;
  Eigen::Vector2d lo = Eigen::Vector2d::Constant(std::numeric_limits<double>::infinity());
  Eigen::Vector2d hi = -lo;
  for (int r = r0; r <= r1; ++r)
    for (int c = c0; c <= c1; ++c) {
      const std::size_t k = static_cast<std::size_t>(r) * cols + c;
      if (!valid[k]) continue;
      const Eigen::Vector2d d(points[2 * k] - X0.x(), points[2 * k + 1] - X0.y());
      scale = std::max(scale, d.cwiseAbs().maxCoeff());
      lo = lo.cwiseMin(d), hi = hi.cwiseMax(d);
      ++count;
    }
  if (count < M || !(scale > 0.0)) return fit;
  if (require_inside) {
    const double tol = 1e-9 * scale;
    if (lo.x() > tol || lo.y() > tol || hi.x() < -tol || hi.y() < -tol) return fit;
  }
  MatM A = MatM::Zero();
  Eigen::Matrix<double, M, 2> B = Eigen::Matrix<double, M, 2>::Zero();
  for (int r = r0; r <= r1; ++r)
    for (int c = c0; c <= c1; ++c) {
      const std::size_t k = static_cast<std::size_t>(r) * cols + c;
      if (!valid[k]) continue;
      const double x = (points[2 * k] - X0.x()) / scale, y = (points[2 * k + 1] - X0.y()) / scale;
      VecM p;
      if constexpr (M == 3) p << 1.0, x, y;
      else p << 1.0, x, y, x * x, x * y, y * y;
      A.noalias() += p * p.transpose();
      B.noalias() += p * Eigen::RowVector2d(u[2 * k], u[2 * k + 1]);
    }
  // Collinear points (or, for the quadratic, points on fewer than three lines either way) leave A
  // singular: refuse rather than return a meaningless value.
  const Eigen::SelfAdjointEigenSolver<MatM> eig(A, Eigen::EigenvaluesOnly);
  if (!(eig.eigenvalues()(0) > 1e-8 * eig.eigenvalues()(M - 1))) return fit;
  const Eigen::Matrix<double, M, 2> coef = A.ldlt().solve(B);
  fit.ok = coef.allFinite();
  fit.value = coef.row(0).transpose();
  fit.grad.col(0) = coef.row(1).transpose() / scale;  // column j: du/dX_j
  fit.grad.col(1) = coef.row(2).transpose() / scale;
  return fit;
}

void store(const Eigen::Matrix2d& g, bool ok, double* grad, std::uint8_t* grad_valid, std::size_t i) {
  grad[4 * i] = ok ? g(0, 0) : 0.0, grad[4 * i + 1] = ok ? g(0, 1) : 0.0;
  grad[4 * i + 2] = ok ? g(1, 0) : 0.0, grad[4 * i + 3] = ok ? g(1, 1) : 0.0;
  grad_valid[i] = ok ? 1 : 0;
}

// Difference of u and X along one grid direction at (r, c): central, else one-sided.
bool direction(const double* points, const double* u, const std::uint8_t* valid, int rows, int cols, int r, int c,
               int dr, int dc, Eigen::Vector2d& du, Eigen::Vector2d& dX) {
  auto idx = [&](int rr, int cc) -> long {
    if (rr < 0 || rr >= rows || cc < 0 || cc >= cols) return -1;
    const std::size_t k = static_cast<std::size_t>(rr) * cols + cc;
    return valid[k] ? static_cast<long>(k) : -1;
  };
  long a = idx(r - dr, c - dc), b = idx(r + dr, c + dc);
  const long i = idx(r, c);
  if (a < 0 && b < 0) return false;
  if (a < 0) a = i;
  if (b < 0) b = i;
  du = Eigen::Vector2d(u[2 * b] - u[2 * a], u[2 * b + 1] - u[2 * a + 1]);
  dX = Eigen::Vector2d(points[2 * b] - points[2 * a], points[2 * b + 1] - points[2 * a + 1]);
  return true;
}

}  // namespace

void gradient_fit(const double* points, const double* u, const std::uint8_t* valid, int rows, int cols, int window,
                  double* grad, std::uint8_t* grad_valid, int threads) {
  const int h = window / 2;
#pragma omp parallel for schedule(static) num_threads(thread_count(threads))
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * cols + c;
      PlaneFit fit;
      if (valid[i])
        fit = fit_poly<3>(points, u, valid, cols, std::max(0, r - h), std::min(rows - 1, r + h), std::max(0, c - h),
                          std::min(cols - 1, c + h), Eigen::Vector2d(points[2 * i], points[2 * i + 1]), false);
      store(fit.grad, fit.ok, grad, grad_valid, i);
    }
}

void gradient_differences(const double* points, const double* u, const std::uint8_t* valid, int rows, int cols,
                          double* grad, std::uint8_t* grad_valid, int threads) {
#pragma omp parallel for schedule(static) num_threads(thread_count(threads))
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * cols + c;
      Eigen::Matrix2d dU, dX, g = Eigen::Matrix2d::Zero();
      Eigen::Vector2d du, dx;
      bool ok = valid[i] != 0;
      if (ok && direction(points, u, valid, rows, cols, r, c, 0, 1, du, dx)) dU.col(0) = du, dX.col(0) = dx;
      else ok = false;
      if (ok && direction(points, u, valid, rows, cols, r, c, 1, 0, du, dx)) dU.col(1) = du, dX.col(1) = dx;
      else ok = false;
      if (ok) {
        const double det = dX.determinant();
        ok = std::abs(det) > 1e-8 * dX.col(0).norm() * dX.col(1).norm();  // not parallel
        if (ok) g = dU * dX.inverse();
      }
      store(g, ok && g.allFinite(), grad, grad_valid, i);
    }
}

void interpolate_fit(const double* points, const double* u, const std::uint8_t* valid, int rows, int cols,
                     int window, int order, const double* query, int nq, double* out, std::uint8_t* out_valid,
                     int threads) {
  const int h = window / 2;
  const NearestPoint nearest(points, static_cast<std::size_t>(rows) * cols);  // O(n), then O(1) a query
#pragma omp parallel for schedule(static) num_threads(thread_count(threads))
  for (int q = 0; q < nq; ++q) {
    const Eigen::Vector2d X(query[2 * q], query[2 * q + 1]);
    const std::size_t best = nearest.find(X.x(), X.y());
    const int r = static_cast<int>(best / cols), c = static_cast<int>(best % cols);
    PlaneFit fit;
    const int r0 = std::max(0, r - h), r1 = std::min(rows - 1, r + h);
    const int c0 = std::max(0, c - h), c1 = std::min(cols - 1, c + h);
    if (X.allFinite())
      fit = order == 2 ? fit_poly<6>(points, u, valid, cols, r0, r1, c0, c1, X, true)
                       : fit_poly<3>(points, u, valid, cols, r0, r1, c0, c1, X, true);
    out[2 * q] = fit.ok ? fit.value.x() : 0.0;
    out[2 * q + 1] = fit.ok ? fit.value.y() : 0.0;
    out_valid[q] = fit.ok ? 1 : 0;
  }
}

}  // namespace optistrain::strain
