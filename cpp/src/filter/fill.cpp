// Lost-point filling by local plane fits over growing windows (see fill.hpp).
#include "optistrain/filter/fill.hpp"

#include <omp.h>

#include <algorithm>
#include <array>
#include <cstddef>
#include <vector>

namespace optistrain::filter {
namespace {

// The window sums a plane fit needs, as summed-area tables over the grid: weights, first and second
// moments of the grid coordinates (relative to the grid centre, to keep the sums small), and the
// two components' zeroth and first moments.
enum Moment { kW, kX, kY, kXX, kYY, kXY, kU0, kU0X, kU0Y, kU1, kU1X, kU1Y, kMoments };

class WindowSums {
 public:
  WindowSums(const double* u, const std::uint8_t* valid, int rows, int cols, double xc, double yc)
      : rows_(rows), cols_(cols), table_(static_cast<std::size_t>(rows + 1) * (cols + 1)) {
    for (int r = 0; r < rows; ++r) {
      std::array<double, kMoments> row{};
      for (int c = 0; c < cols; ++c) {
        const std::size_t i = static_cast<std::size_t>(r) * cols + c;
        if (valid[i]) {
          const double x = c - xc, y = r - yc, a = u[2 * i], b = u[2 * i + 1];
          const std::array<double, kMoments> m{1.0, x, y, x * x, y * y, x * y, a, a * x, a * y, b, b * x, b * y};
          for (int k = 0; k < kMoments; ++k) row[k] += m[k];
        }
        auto& out = at(r + 1, c + 1);
        const auto& up = at(r, c + 1);
        for (int k = 0; k < kMoments; ++k) out[k] = up[k] + row[k];
      }
    }
  }

  // Sums over rows r0..r1 and columns c0..c1 (inclusive, inside the grid).
  std::array<double, kMoments> box(int r0, int r1, int c0, int c1) const {
    std::array<double, kMoments> s;
    const auto &a = at(r1 + 1, c1 + 1), &b = at(r0, c1 + 1), &c = at(r1 + 1, c0), &d = at(r0, c0);
    for (int k = 0; k < kMoments; ++k) s[k] = a[k] - b[k] - c[k] + d[k];
    return s;
  }

 private:
  std::array<double, kMoments>& at(int r, int c) { return table_[static_cast<std::size_t>(r) * (cols_ + 1) + c]; }
  const std::array<double, kMoments>& at(int r, int c) const {
    return table_[static_cast<std::size_t>(r) * (cols_ + 1) + c];
  }
  int rows_, cols_;
  std::vector<std::array<double, kMoments>> table_;
};

}  // namespace

void fill_lost(double* u, const std::uint8_t* valid, int rows, int cols, int threads, int max_radius) {
  if (rows <= 0 || cols <= 0) return;
  const std::size_t n = static_cast<std::size_t>(rows) * cols;
  std::vector<std::size_t> todo;
  std::size_t n_valid = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (valid[i]) ++n_valid;
    else todo.push_back(i);
  }
  if (todo.empty() || n_valid == 0) return;
  const double xc = 0.5 * (cols - 1), yc = 0.5 * (rows - 1);
  const WindowSums sums(u, valid, rows, cols, xc, yc);  // from the measured values only
  const int nt = threads > 0 ? threads : omp_get_max_threads();
  std::vector<std::uint8_t> done(todo.size(), 0);
  for (int radius = 2;; radius *= 2) {
    const std::ptrdiff_t m = static_cast<std::ptrdiff_t>(todo.size());
#pragma omp parallel for schedule(static) num_threads(nt)
    for (std::ptrdiff_t k = 0; k < m; ++k) {
      if (done[k]) continue;
      const std::size_t i = todo[k];
      const int r = static_cast<int>(i / cols), c = static_cast<int>(i % cols);
      const auto s = sums.box(std::max(0, r - radius), std::min(rows - 1, r + radius), std::max(0, c - radius),
                              std::min(cols - 1, c + radius));
      const double count = s[kW];
      if (count < 0.5) continue;  // no valid point in this window yet
      const double mx = s[kX] / count, my = s[kY] / count;
      const double cxx = s[kXX] / count - mx * mx, cyy = s[kYY] / count - my * my, cxy = s[kXY] / count - mx * my;
      const double det = cxx * cyy - cxy * cxy;
      const bool plane = count >= 2.5 && det > 0.05;
      const double x0 = c - xc, y0 = r - yc;
      for (int comp = 0; comp < 2; ++comp) {
        const int base = comp == 0 ? kU0 : kU1;
        const double md = s[base] / count;
        const double cxd = s[base + 1] / count - mx * md, cyd = s[base + 2] / count - my * md;
        const double gx = plane ? (cyy * cxd - cxy * cyd) / det : 0.0;
        const double gy = plane ? (cxx * cyd - cxy * cxd) / det : 0.0;
        u[2 * i + comp] = md + gx * (x0 - mx) + gy * (y0 - my);
      }
      done[k] = 1;
    }
    if (radius > std::max(rows, cols) || (max_radius > 0 && radius >= max_radius)) break;
  }
}

}  // namespace optistrain::filter
