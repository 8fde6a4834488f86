// Gaussian smoothing of a vector field on its grid (method.md §5.2). Each point gets the value
// at its own position of a plane fitted by Gaussian-weighted least squares to the valid points
// around it. Inside a full neighbourhood the weights are symmetric, so this is exactly the
// Gaussian-weighted mean; at borders and holes the plane keeps linear fields (uniform strain)
// unbiased, where a plain normalised mean would pull them towards the interior.
#include "optistrain/filter/smooth.hpp"

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <vector>

#include "optistrain/status.hpp"
#include "threads.hpp"

namespace optistrain::filter {

void gaussian_smooth(double* u, const std::uint8_t* status, int rows, int cols, double sigma, int threads) {
  if (!(sigma > 0.0)) return;
  // Weights beyond the grid are never used: capping the radius there changes nothing and keeps a
  // huge sigma (1e10) from overflowing the int or allocating its weights.
  const int radius = static_cast<int>(std::min<double>(std::ceil(3.0 * sigma), std::max(rows, cols)));
  std::vector<double> w(2 * radius + 1);
  for (int d = -radius; d <= radius; ++d) w[d + radius] = std::exp(-0.5 * d * d / (sigma * sigma));
  const std::size_t n = static_cast<std::size_t>(rows) * cols;
  std::vector<double> out(u, u + 2 * n);
  auto valid = [&](std::size_t k) { return is_valid(static_cast<Status>(status[k])); };
  // Valid points per row: a row with all of them valid needs no check point by point.
  std::vector<int> valid_in_row(rows, 0);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) valid_in_row[r] += valid(static_cast<std::size_t>(r) * cols + c);
  const double w_sum = [&] {
    double sum = 0.0;
    for (int dr = -radius; dr <= radius; ++dr)
      for (int dc = -radius; dc <= radius; ++dc) sum += w[dr + radius] * w[dc + radius];
    return sum;
  }();
  // Whether every point of the (2 radius + 1)^2 neighbourhood of (r, c) is inside the grid and valid.
  auto full_neighbourhood = [&](int r, int c) {
    if (r < radius || r + radius >= rows || c < radius || c + radius >= cols) return false;
    for (int rr = r - radius; rr <= r + radius; ++rr) {
      if (valid_in_row[rr] == cols) continue;
      for (int cc = c - radius; cc <= c + radius; ++cc)
        if (!valid(static_cast<std::size_t>(rr) * cols + cc)) return false;
    }
    return true;
  };
#pragma omp parallel for schedule(static) num_threads(thread_count(threads))
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * cols + c;
      if (!valid(i)) continue;
      if (full_neighbourhood(r, c)) {
        // Symmetric weights about the point: the plane's normal equations decouple (the sums of
        // w dr, w dc and w dr dc vanish), and its value at the point is the weighted mean.
        double su = 0.0, sv = 0.0;
        for (int dr = -radius; dr <= radius; ++dr) {
          const double* row = u + 2 * (static_cast<std::size_t>(r + dr) * cols + c - radius);
          for (int dc = -radius; dc <= radius; ++dc) {
            const double wk = w[dr + radius] * w[dc + radius];
            su += wk * row[2 * (dc + radius)], sv += wk * row[2 * (dc + radius) + 1];
          }
        }
        out[2 * i] = su / w_sum, out[2 * i + 1] = sv / w_sum;
        continue;
      }
      // Weighted sums for a local plane fit u ~ a + b dr + e dc; the smoothed value is a.
      Eigen::Matrix3d A = Eigen::Matrix3d::Zero();
      Eigen::Matrix<double, 3, 2> B = Eigen::Matrix<double, 3, 2>::Zero();
      for (int dr = -radius; dr <= radius; ++dr) {
        const int rr = r + dr;
        if (rr < 0 || rr >= rows) continue;
        for (int dc = -radius; dc <= radius; ++dc) {
          const int cc = c + dc;
          if (cc < 0 || cc >= cols) continue;
          const std::size_t k = static_cast<std::size_t>(rr) * cols + cc;
          if (!valid(k)) continue;
          const Eigen::Vector3d p(1.0, dr, dc);
          const double wk = w[dr + radius] * w[dc + radius];
          A.noalias() += wk * p * p.transpose();
          B.row(0) += wk * Eigen::RowVector2d(u[2 * k], u[2 * k + 1]);
          B.row(1) += wk * dr * Eigen::RowVector2d(u[2 * k], u[2 * k + 1]);
          B.row(2) += wk * dc * Eigen::RowVector2d(u[2 * k], u[2 * k + 1]);
        }
      }
      const Eigen::FullPivLU<Eigen::Matrix3d> lu(A);
      if (lu.rank() == 3) {
        const Eigen::Matrix<double, 3, 2> coef = lu.solve(B);
        out[2 * i] = coef(0, 0), out[2 * i + 1] = coef(0, 1);
      } else {  // neighbours on a line or alone: the weighted mean (sw >= 1, the point itself)
        out[2 * i] = B(0, 0) / A(0, 0), out[2 * i + 1] = B(0, 1) / A(0, 0);
      }
    }
  std::copy(out.begin(), out.end(), u);
}

}  // namespace optistrain::filter
