// Anomalous-vector replacement (method.md §5.1): the paper's neighbour-RMS test and the
// normalised median test. Both decide on the input field and write to a copy (Jacobi).
#include "optistrain/filter/outliers.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include "optistrain/status.hpp"

namespace optistrain::filter {
namespace {

// Gathers the valid 8-neighbours of point (r, c): component values into xs, ys.
void neighbours(const double* u, const std::uint8_t* status, int rows, int cols, int r, int c,
                std::vector<double>& xs, std::vector<double>& ys) {
  xs.clear(), ys.clear();
  for (int dr = -1; dr <= 1; ++dr)
    for (int dc = -1; dc <= 1; ++dc) {
      const int rr = r + dr, cc = c + dc;
      if ((!dr && !dc) || rr < 0 || rr >= rows || cc < 0 || cc >= cols) continue;
      const std::size_t k = static_cast<std::size_t>(rr) * cols + cc;
      if (!is_valid(static_cast<Status>(status[k]))) continue;
      xs.push_back(u[2 * k]), ys.push_back(u[2 * k + 1]);
    }
}

double median(std::vector<double> v) {  // by value: callers keep their order
  const std::size_t m = v.size() / 2;
  std::nth_element(v.begin(), v.begin() + m, v.end());
  const double hi = v[m];
  if (v.size() % 2) return hi;
  return 0.5 * (hi + *std::max_element(v.begin(), v.begin() + m));
}

// Runs `decide(xs, ys, ux, uy, out_x, out_y) -> replace?` on every valid point with enough
// valid neighbours, reading the original field, then writes the replacements.
template <typename Decide>
std::size_t replace_where(double* u, std::uint8_t* status, int rows, int cols, int min_neighbours, Decide decide) {
  const std::size_t n = static_cast<std::size_t>(rows) * cols;
  std::vector<double> replacement(2 * n);
  std::vector<std::uint8_t> replace(n, 0);
  std::vector<double> xs, ys;
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * cols + c;
      if (!is_valid(static_cast<Status>(status[i]))) continue;
      neighbours(u, status, rows, cols, r, c, xs, ys);
      if (static_cast<int>(xs.size()) < std::max(1, min_neighbours)) continue;
      replace[i] = decide(xs, ys, u[2 * i], u[2 * i + 1], &replacement[2 * i], &replacement[2 * i + 1]);
    }
  std::size_t count = 0;
  for (std::size_t i = 0; i < n; ++i)
    if (replace[i]) {
      u[2 * i] = replacement[2 * i], u[2 * i + 1] = replacement[2 * i + 1];
      status[i] = static_cast<std::uint8_t>(Status::replaced);
      ++count;
    }
  return count;
}

}  // namespace

std::size_t replace_anomalous_rms(double* u, std::uint8_t* status, int rows, int cols, double factor,
                                  double floor, int min_neighbours) {
  return replace_where(u, status, rows, cols, min_neighbours,
                       [&](const std::vector<double>& xs, const std::vector<double>& ys, double ux, double uy,
                           double* ox, double* oy) {
                         bool anomalous = false;
                         double mean[2];
                         const std::vector<double>* comp[2] = {&xs, &ys};
                         const double val[2] = {ux, uy};
                         for (int d = 0; d < 2; ++d) {
                           double s = 0.0, q = 0.0;
                           for (double v : *comp[d]) s += v, q += v * v;
                           const double m = static_cast<double>(comp[d]->size());
                           mean[d] = s / m;
                           const double rms = std::sqrt(q / m);
                           anomalous = anomalous || std::abs(val[d] - mean[d]) > std::max(factor * rms, floor);
                         }
                         *ox = mean[0], *oy = mean[1];
                         return anomalous;
                       });
}

std::size_t replace_normalized_median(double* u, std::uint8_t* status, int rows, int cols, double threshold,
                                      double eps, int min_neighbours) {
  return replace_where(u, status, rows, cols, min_neighbours,
                       [&](const std::vector<double>& xs, const std::vector<double>& ys, double ux, double uy,
                           double* ox, double* oy) {
                         bool anomalous = false;
                         double med[2];
                         const std::vector<double>* comp[2] = {&xs, &ys};
                         const double val[2] = {ux, uy};
                         for (int d = 0; d < 2; ++d) {
                           med[d] = median(*comp[d]);
                           std::vector<double> dev(comp[d]->size());
                           for (std::size_t j = 0; j < dev.size(); ++j) dev[j] = std::abs((*comp[d])[j] - med[d]);
                           const double residual = std::abs(val[d] - med[d]) / (median(dev) + eps);
                           anomalous = anomalous || residual > threshold;
                         }
                         *ox = med[0], *oy = med[1];
                         return anomalous;
                       });
}

}  // namespace optistrain::filter
