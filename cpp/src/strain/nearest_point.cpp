// Uniform bucket grid for nearest-point queries (see nearest_point.hpp).
#include "strain/nearest_point.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace optistrain::strain {

namespace {
bool finite_point(const double* p) { return std::isfinite(p[0]) && std::isfinite(p[1]); }

// Bucket index of coordinate offset t = (x - origin) / cell, clamped to [0, count - 1].
long clamped(double t, long count) {
  t = std::floor(t);
  if (!(t > 0.0)) return 0;
  if (t >= static_cast<double>(count - 1)) return count - 1;
  return static_cast<long>(t);
}
}  // namespace

NearestPoint::NearestPoint(const double* points, std::size_t n) : points_(points) {
  constexpr double inf = std::numeric_limits<double>::infinity();
  double x0 = inf, y0 = inf, x1 = -inf, y1 = -inf;
  std::size_t count = 0;
  for (std::size_t k = 0; k < n; ++k) {
    const double* p = points + 2 * k;
    if (!finite_point(p)) continue;
    x0 = std::min(x0, p[0]), x1 = std::max(x1, p[0]);
    y0 = std::min(y0, p[1]), y1 = std::max(y1, p[1]);
    ++count;
  }
  if (count > 0) {
    x0_ = x0, y0_ = y0;
    const double ex = x1 - x0, ey = y1 - y0;
    // About one point a bucket; never more than `count` buckets along a side (a thin layout),
    // so there are at most ~3 count buckets. A single bucket if the extent overflows or is nil.
    double cell = std::max(ex, ey) / static_cast<double>(count);
    if (ex > 0.0 && ey > 0.0) cell = std::max(cell, std::sqrt(ex / static_cast<double>(count) * ey));
    if (std::isfinite(ex) && std::isfinite(ey) && cell > 0.0 && std::isfinite(cell)) {
      cell_ = cell;
      nx_ = static_cast<long>(ex / cell) + 1, ny_ = static_cast<long>(ey / cell) + 1;
    }
  }
  const std::size_t buckets = static_cast<std::size_t>(nx_) * static_cast<std::size_t>(ny_);
  start_.assign(buckets + 1, 0);
  std::vector<std::size_t> bucket_of(n, buckets);
  for (std::size_t k = 0; k < n; ++k)
    if (finite_point(points + 2 * k)) {
      bucket_of[k] = static_cast<std::size_t>(row(points[2 * k + 1])) * nx_ + column(points[2 * k]);
      ++start_[bucket_of[k] + 1];
    }
  for (std::size_t b = 0; b < buckets; ++b) start_[b + 1] += start_[b];
  order_.resize(start_[buckets]);
  std::vector<std::size_t> fill(start_.begin(), start_.end() - 1);
  for (std::size_t k = 0; k < n; ++k)  // in index order: each bucket ascending
    if (bucket_of[k] < buckets) order_[fill[bucket_of[k]]++] = k;
}

long NearestPoint::column(double x) const { return clamped((x - x0_) / cell_, nx_); }
long NearestPoint::row(double y) const { return clamped((y - y0_) / cell_, ny_); }

std::size_t NearestPoint::find(double x, double y) const {
  if (!std::isfinite(x) || !std::isfinite(y) || order_.empty()) return 0;
  const long cx = column(x), cy = row(y);
  const long last_ring = std::max({cx, nx_ - 1 - cx, cy, ny_ - 1 - cy});
  std::size_t best = 0;
  double best_d = std::numeric_limits<double>::infinity();
  auto scan = [&](long i, long j) {
    if (i < 0 || i >= nx_ || j < 0 || j >= ny_) return;
    const std::size_t b = static_cast<std::size_t>(j) * nx_ + i;
    for (std::size_t s = start_[b]; s < start_[b + 1]; ++s) {
      const std::size_t k = order_[s];
      const double dx = points_[2 * k] - x, dy = points_[2 * k + 1] - y;
      const double d = dx * dx + dy * dy;
      if (d < best_d || (d == best_d && k < best)) best_d = d, best = k;
    }
  };
  for (long r = 0; r <= last_ring; ++r) {
    for (long i = cx - r; i <= cx + r; ++i) scan(i, cy - r);  // the ring of Chebyshev radius r
    if (r > 0) {
      for (long i = cx - r; i <= cx + r; ++i) scan(i, cy + r);
      for (long j = cy - r + 1; j <= cy + r - 1; ++j) scan(cx - r, j), scan(cx + r, j);
    }
    // A point in a later ring is at least r cells from the query (the query lies in, or beyond
    // the border next to, bucket (cx, cy)); the margin covers the rounding of the bucket indices.
    const double reach = (static_cast<double>(r) - 1e-6) * cell_;
    if (reach > 0.0 && best_d < reach * reach) break;
  }
  return best;
}

}  // namespace optistrain::strain
