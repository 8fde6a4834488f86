// The point nearest to a query among n fixed points, by a uniform bucket grid: building it is O(n)
// and a query looks at the buckets around its own only, so n queries cost O(n) in all where a scan
// of every point costs O(n^2). Exact: the same point as a full scan (Euclidean distance, the lowest
// index among equals), whatever the points' layout; a layout far from uniform only costs time.
#pragma once

#include <cstddef>
#include <vector>

namespace optistrain::strain {

class NearestPoint {
 public:
  // points: (n, 2) row-major (x, y). Non-finite points are never returned. The array must outlive
  // this object.
  NearestPoint(const double* points, std::size_t n);

  // Index of the point nearest to (x, y); 0 when no point is finite or the query is not.
  std::size_t find(double x, double y) const;

 private:
  const double* points_;
  double x0_ = 0.0, y0_ = 0.0, cell_ = 1.0;
  long nx_ = 1, ny_ = 1;
  std::vector<std::size_t> start_;  // bucket b holds order_[start_[b] .. start_[b + 1]), ascending
  std::vector<std::size_t> order_;

  long column(double x) const;
  long row(double y) const;
};

}  // namespace optistrain::strain
