// Full search on a block grid with correlations shared between overlapping blocks.
// With a'' = a - c0 and b'' = gain * b + offset - c0 (c0: one grey level for the whole image),
// sum_block a'' b'' (dx, dy) = sum over the block's cells of sum_cell a'' b'' (dx, dy); the CSM
// follows from these sums and per-block box sums (csm.cpp, RawCorrelation).
#include "optistrain/match/match_grid.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "optistrain/match/correlate.hpp"

namespace optistrain::match {
namespace {

// Correlation of one cell with every candidate of the +-S window, as float sums.
class CellCorrelator {
 public:
  CellCorrelator(int cell, int search) : cell_(cell), side_(2 * search + 1), search_(search) {
    row_len_ = correlate_row_length(cell_, side_);
    tmpl_.resize(static_cast<std::size_t>(cell_) * cell_);
    area_.resize(static_cast<std::size_t>(cell_ + side_ - 1) * row_len_);
  }

  void run(const ImageView& ref, const ImageView& cur, int x, int y, float c0, float gain, float shift,
           float* out) {
    for (int r = 0; r < cell_; ++r)
      for (int c = 0; c < cell_; ++c) tmpl_[r * cell_ + c] = ref.at(x + c, y + r) - c0;
    // Candidates reaching outside `cur` read zeros; blocks never use them (they are clipped).
    const int ax = x - search_, ay = y - search_;
    for (int r = 0; r < cell_ + side_ - 1; ++r) {
      float* dst = area_.data() + static_cast<std::size_t>(r) * row_len_;
      std::fill(dst, dst + row_len_, 0.0f);
      const int yy = ay + r;
      if (yy < 0 || yy >= cur.height) continue;
      const int c_begin = std::max(0, -ax), c_end = std::min(cell_ + side_ - 1, cur.width - ax);
      const float* src = cur.row(yy) + ax;
      for (int c = c_begin; c < c_end; ++c) dst[c] = gain * src[c] + shift;
    }
    cross_correlate(tmpl_.data(), cell_, area_.data(), row_len_, side_, side_, out);
  }

 private:
  int cell_, side_, search_, row_len_;
  std::vector<float> tmpl_, area_;
};

}  // namespace

// Subtracting the mean grey level of the grid area keeps the float32 products small.
double grid_grey_offset(const ImageView& ref, const BlockGrid& g, int n) {
  const int x1 = g.x0 + (g.cols - 1) * g.step + n, y1 = g.y0 + (g.rows - 1) * g.step + n;
  double sum = 0.0;
  std::size_t count = 0;
  for (int y = g.y0; y < y1; y += 4)
    for (int x = g.x0; x < x1; x += 4) sum += ref.at(x, y), ++count;
  return count ? sum / static_cast<double>(count) : 0.0;
}

void match_grid(const ImageView& ref, const ImageView& cur, const BlockGrid& g, const std::uint8_t* active,
                const Settings& s, PointResults out, std::optional<double> grey_offset) {
  const int n = s.block, step = g.step;
  const std::ptrdiff_t count = static_cast<std::ptrdiff_t>(g.rows) * g.cols;
  const int threads = s.threads > 0 ? s.threads : omp_get_max_threads();
  const int m = (step > 0 && n % step == 0) ? n / step : 0;
  if (m < 2) {  // no cell structure: plain per-point search
    std::vector<double> centres(2 * count);
    const double half = 0.5 * (n - 1);
    for (std::ptrdiff_t i = 0; i < count; ++i)
      centres[2 * i] = g.x0 + (i % g.cols) * step + half, centres[2 * i + 1] = g.y0 + (i / g.cols) * step + half;
    match_points(ref, cur, centres.data(), nullptr, active, static_cast<std::size_t>(count), s, out);
    return;
  }

  const int side = 2 * s.search + 1;
  const std::size_t cell_values = static_cast<std::size_t>(side) * side;
  const int cell_cols = g.cols + m - 1;
  const double c0 = grey_offset ? *grey_offset : grid_grey_offset(ref, g, n);
  const float fc0 = static_cast<float>(c0), fgain = static_cast<float>(s.gain);
  const float fshift = static_cast<float>(s.offset - c0);
  auto is_active = [&](std::ptrdiff_t i) { return !active || active[i]; };

  // Ring of m cell rows; cell row r lives in slot r % m.
  std::vector<float> cells(static_cast<std::size_t>(m) * cell_cols * cell_values);
  auto cell_at = [&](int r, int c) { return cells.data() + (static_cast<std::size_t>(r % m) * cell_cols + c) * cell_values; };
  // A cell is needed when an active block contains it.
  auto cell_needed = [&](int r, int c) {
    for (int i = std::max(0, r - m + 1); i <= std::min(g.rows - 1, r); ++i)
      for (int j = std::max(0, c - m + 1); j <= std::min(g.cols - 1, c); ++j)
        if (is_active(static_cast<std::ptrdiff_t>(i) * g.cols + j)) return true;
    return false;
  };

#pragma omp parallel num_threads(threads)
  {
    CellCorrelator correlator(step, s.search);
    PointMatcher matcher(s);
    std::vector<double> block_sums(cell_values);
    const Window full{-s.search, s.search, -s.search, s.search};
    for (int row = 0; row < g.rows; ++row) {
      // Cell rows row .. row + m - 1 are needed; all but the last were computed for earlier rows.
      const int first_new = row == 0 ? 0 : row + m - 1;
#pragma omp for schedule(dynamic, 4)
      for (int k = 0; k < (row + m - first_new) * cell_cols; ++k) {
        const int r = first_new + k / cell_cols, c = k % cell_cols;
        if (cell_needed(r, c))
          correlator.run(ref, cur, g.x0 + c * step, g.y0 + r * step, fc0, fgain, fshift, cell_at(r, c));
      }  // implicit barrier: the cells of this row are complete
#pragma omp for schedule(dynamic, 4)
      for (int col = 0; col < g.cols; ++col) {
        const std::ptrdiff_t i = static_cast<std::ptrdiff_t>(row) * g.cols + col;
        if (!is_active(i)) {
          out.u[2 * i] = out.u[2 * i + 1] = 0.0;
          out.score[i] = 0.0;
          out.status[i] = static_cast<std::uint8_t>(Status::outside);
          continue;
        }
        std::fill(block_sums.begin(), block_sums.end(), 0.0);
        for (int p = 0; p < m; ++p)
          for (int q = 0; q < m; ++q) {
            const float* cell = cell_at(row + p, col + q);
            for (std::size_t v = 0; v < cell_values; ++v) block_sums[v] += cell[v];
          }
        const RawCorrelation raw{block_sums.data(), full, c0};
        matcher.match(ref, cur, g.x0 + col * step, g.y0 + row * step, 0, 0, s.search, out.u + 2 * i,
                      out.score + i, out.status + i, &raw);
      }  // implicit barrier before the ring slot of this row is overwritten
    }
  }
}

}  // namespace optistrain::match
