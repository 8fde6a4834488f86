// Full search on a block grid with correlations shared between overlapping blocks.
// With a'' = (a - c0) g and b'' = (gain * b + offset - c1) g (c0, c1: one grey level of each image
// for the whole grid, g: a power of two), sum_block a'' b'' (dx, dy) = sum over the block's cells
// of sum_cell a'' b'' (dx, dy) (or, at dense steps, over its column strips); the CSM follows from
// these sums and per-block box sums (csm.cpp, RawCorrelation).
#include "optistrain/match/match_grid.hpp"

#include <omp.h>

#include <algorithm>
#include <optional>
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "optistrain/match/correlate.hpp"
#include "match/cell_sums.hpp"
#include "match/grey_scale.hpp"
#include "match/strip_correlate.hpp"
#include "threads.hpp"

namespace optistrain::match {
namespace {

// Beyond this much memory for the ring of cell correlations (a search window far larger than
// the blocks), the per-point search is used instead: its memory is bounded by the image.
constexpr double kMaxCellBytes = 256.0 * 1024 * 1024;
// Block rows matched per band: the cells of a band's new cell rows are computed in one parallel
// loop and its blocks in the next, so the threads meet twice per band rather than twice per row
// (every meeting costs the early thread a spin-wait, a long one on a loaded machine). The ring
// then holds m + band - 1 cell rows; the band shrinks to keep it within kBandBytes.
constexpr int kBandRows = 8;
constexpr double kBandBytes = 32.0 * 1024 * 1024;
// The candidates' box sums are computed once per band for all its blocks (candidate_box_sums, in
// chunks of this many columns, one task each) where they take at most kBoxBytes; else per block.
constexpr int kBoxChunk = 256;
constexpr double kBoxBytes = 64.0 * 1024 * 1024;
// From m = 5 cells per block side (step < block / 4), a block's sums are those of its m column
// strips (n rows by step columns, each correlated with the window directly, strip_correlate.hpp),
// shared by the m blocks of its row that contain them: per point, one strip (n step multiply-adds
// per candidate) and m additions, against m^2 cell additions from a ring of m cell rows (which
// at step 1 made the cost per point grow fourfold, memory-bound). Up to m = 4 the cells cost no
// more (bench_search BM_MatchGridStep), and steps block / 2 (the default) to block / 4 keep their
// sums bit for bit.
constexpr int kStripMinCells = 5;
// Blocks of one row per task of the strip path: their chunk + m - 1 strips are computed once. The
// chunk shrinks so that a thread's strips take at most kStripBytes (never below m blocks).
constexpr int kStripChunk = 32;
constexpr double kStripBytes = 4.0 * 1024 * 1024;

}  // namespace

GreyLevels grid_grey_levels(const ImageView& ref, const ImageView& cur, const BlockGrid& g, int n, double gain,
                            double offset) {
  const std::int64_t x1 = g.x0 + static_cast<std::int64_t>(g.cols - 1) * g.step + n;
  const std::int64_t y1 = g.y0 + static_cast<std::int64_t>(g.rows - 1) * g.step + n;
  // Every k-th pixel of every k-th row, k >= 4, at most ~65k samples.
  const double area = static_cast<double>(x1 - g.x0) * static_cast<double>(y1 - g.y0);
  const std::int64_t k = std::max<std::int64_t>(4, static_cast<std::int64_t>(std::ceil(std::sqrt(area / 65536.0))));
  std::vector<double> a, b;
  for (std::int64_t y = g.y0; y < y1; y += k)
    for (std::int64_t x = g.x0; x < x1; x += k) {
      a.push_back(ref.at(static_cast<int>(x), static_cast<int>(y)));
      if (x < cur.width && y < cur.height) b.push_back(gain * cur.at(static_cast<int>(x), static_cast<int>(y)) + offset);
    }
  auto median = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
    return v[v.size() / 2];
  };
  GreyLevels l;
  l.c0 = median(a);
  l.c1 = b.empty() ? l.c0 : median(b);
  for (double& v : a) v = std::abs(v - l.c0);
  l.scale = grey_scale(median(a));
  return l;
}

namespace {

// The search area of a patch at (x, y) of ref against the candidates of `window`: rows x cols
// values gain * cur + shift from (x + dx_min, y + dy_min), `row_len` apart; candidates reaching
// outside `cur` read zeros (blocks never use them: the window is clipped), as does the padding.
void fill_area(const ImageView& cur, std::int64_t ax, std::int64_t ay, std::int64_t rows, std::int64_t cols,
               int row_len, float gain, float shift, float* area) {
  for (std::int64_t r = 0; r < rows; ++r) {
    float* dst = area + static_cast<std::size_t>(r) * row_len;
    std::fill(dst, dst + row_len, 0.0f);
    const std::int64_t yy = ay + r;
    if (yy < 0 || yy >= cur.height) continue;
    const std::int64_t c_begin = std::max<std::int64_t>(0, -ax), c_end = std::min<std::int64_t>(cols, cur.width - ax);
    const float* src = cur.row(static_cast<int>(yy));
    for (std::int64_t c = c_begin; c < c_end; ++c) dst[c] = gain * src[ax + c] + shift;
  }
}

// Correlation of one cell with every candidate of a window of displacements, as float sums.
class CellCorrelator {
 public:
  CellCorrelator(int cell, const Window& window)
      : cell_(cell), nx_(static_cast<int>(window.width())), ny_(static_cast<int>(window.height())),
        dx_min_(static_cast<int>(window.dx_min)), dy_min_(static_cast<int>(window.dy_min)) {
    row_len_ = correlate_row_length(cell_, nx_);
    tmpl_.resize(static_cast<std::size_t>(cell_) * cell_);
    area_.resize(static_cast<std::size_t>(cell_ + ny_ - 1) * row_len_);
  }

  void run(const ImageView& ref, const ImageView& cur, int x, int y, float c0, float scale, float gain, float shift,
           float* out) {
    for (int r = 0; r < cell_; ++r)
      for (int c = 0; c < cell_; ++c) tmpl_[r * cell_ + c] = (ref.at(x + c, y + r) - c0) * scale;
    fill_area(cur, static_cast<std::int64_t>(x) + dx_min_, static_cast<std::int64_t>(y) + dy_min_, cell_ + ny_ - 1,
              cell_ + nx_ - 1, row_len_, gain, shift, area_.data());
    cross_correlate(tmpl_.data(), cell_, area_.data(), row_len_, nx_, ny_, out);
  }

 private:
  int cell_, nx_, ny_, dx_min_, dy_min_, row_len_;
  std::vector<float> tmpl_, area_;
};

// The same for a column strip: `height` rows (the block side) by `width` columns (the step).
class StripCorrelator {
 public:
  StripCorrelator(int width, int height, const Window& window)
      : width_(width), height_(height), nx_(static_cast<int>(window.width())), ny_(static_cast<int>(window.height())),
        dx_min_(static_cast<int>(window.dx_min)), dy_min_(static_cast<int>(window.dy_min)) {
    row_len_ = strip_area_cols(width_, nx_);
    rows_ = strip_area_rows(height_, ny_);
    tmpl_.resize(static_cast<std::size_t>(width_) * height_);
    area_.resize(static_cast<std::size_t>(rows_) * row_len_);
  }

  void run(const ImageView& ref, const ImageView& cur, int x, int y, float c0, float scale, float gain, float shift,
           float* out) {
    for (int r = 0; r < height_; ++r)
      for (int c = 0; c < width_; ++c) tmpl_[r * width_ + c] = (ref.at(x + c, y + r) - c0) * scale;
    fill_area(cur, static_cast<std::int64_t>(x) + dx_min_, static_cast<std::int64_t>(y) + dy_min_, rows_,
              width_ + nx_ - 1, row_len_, gain, shift, area_.data());
    correlate_strip(tmpl_.data(), height_, width_, area_.data(), row_len_, nx_, ny_, out);
  }

 private:
  int width_, height_, nx_, ny_, dx_min_, dy_min_, row_len_, rows_;
  std::vector<float> tmpl_, area_;
};

}  // namespace

void validate(const BlockGrid& g, const ImageView& ref, int n) {
  const std::int64_t x1 = g.x0 + static_cast<std::int64_t>(g.cols - 1) * g.step + n;
  const std::int64_t y1 = g.y0 + static_cast<std::int64_t>(g.rows - 1) * g.step + n;
  if (g.rows < 1 || g.cols < 1 || g.step < 1 || g.x0 < 0 || g.y0 < 0 || x1 > ref.width || y1 > ref.height)
    throw std::invalid_argument("the block grid (" + std::to_string(g.rows) + " x " + std::to_string(g.cols) +
                                " blocks of " + std::to_string(n) + " px, step " + std::to_string(g.step) +
                                ", origin " + std::to_string(g.x0) + ", " + std::to_string(g.y0) +
                                ") must have rows, cols, step >= 1 and lie inside the reference image");
}

void match_grid(const ImageView& ref, const ImageView& cur, const BlockGrid& g, const std::uint8_t* active,
                const Settings& s, PointResults out, std::optional<GreyLevels> levels) {
  validate(s);
  const int n = s.block, step = g.step;
  validate(g, ref, n);
  const std::ptrdiff_t count = static_cast<std::ptrdiff_t>(g.rows) * g.cols;
  const int threads = thread_count(s.threads);

  // The displacements some block of the grid can take with its block inside `cur`, within +-S:
  // the window is clipped to what the images allow, so memory and work never grow beyond them.
  const std::int64_t x_last = g.x0 + static_cast<std::int64_t>(g.cols - 1) * step;
  const std::int64_t y_last = g.y0 + static_cast<std::int64_t>(g.rows - 1) * step;
  const Window window{std::max<std::int64_t>(-s.search, -x_last), std::min<std::int64_t>(s.search, cur.width - n - g.x0),
                      std::max<std::int64_t>(-s.search, -y_last), std::min<std::int64_t>(s.search, cur.height - n - g.y0)};
  const int m = (n % step == 0) ? n / step : 0;
  const int cell_cols = g.cols + std::max(m, 1) - 1;
  const double values =
      window.empty() ? 0.0 : static_cast<double>(window.width()) * static_cast<double>(window.height());
  // Dense steps: per thread, the strips of one task of `chunk` blocks of a row (no ring of cells).
  const bool use_strips = m >= kStripMinCells;
  const int chunk =
      std::clamp(static_cast<int>(std::min(1e9, kStripBytes / (4.0 * std::max(values, 1.0)))) - (m - 1), m,
                 kStripChunk);
  const double cell_bytes =
      use_strips ? 4.0 * threads * (chunk + m - 1) * values : 4.0 * std::max(m, 1) * cell_cols * values;
  if (m < 2 || window.empty() || cell_bytes > kMaxCellBytes) {  // no (affordable) cell structure: per point
    std::vector<double> centres(2 * count);
    const double half = 0.5 * (n - 1);
    for (std::ptrdiff_t i = 0; i < count; ++i)
      centres[2 * i] = g.x0 + static_cast<double>(i % g.cols) * step + half,
      centres[2 * i + 1] = g.y0 + static_cast<double>(i / g.cols) * step + half;
    match_points(ref, cur, centres.data(), nullptr, active, static_cast<std::size_t>(count), s, out);
    return;
  }

  const std::size_t cell_values = static_cast<std::size_t>(window.width()) * static_cast<std::size_t>(window.height());
  const GreyLevels grey = levels ? *levels : grid_grey_levels(ref, cur, g, n, s.gain, s.offset);
  const float fc0 = static_cast<float>(grey.c0), fscale = static_cast<float>(grey.scale);
  const float fgain = static_cast<float>(s.gain * grey.scale);
  const float fshift = static_cast<float>((s.offset - grey.c1) * grey.scale);
  // The levels the float cells actually subtract (c0, c1 rounded to float, scaled): what the sums are relative to.
  const double c0 = fc0, c1 = s.offset - static_cast<double>(fshift) / grey.scale;
  auto is_active = [&](std::ptrdiff_t i) { return !active || active[i]; };

  // Ring of m + band - 1 cell rows (the cell rows of one band of block rows); cell row r lives in
  // slot r % slots.
  const double row_bytes = cell_bytes / m;
  const int band = use_strips ? kBandRows
                              : static_cast<int>(std::clamp<double>(std::floor(kBandBytes / row_bytes) - (m - 1), 1.0,
                                                                    kBandRows));
  const int slots = m + band - 1;
  std::vector<float> cells(use_strips ? 0 : static_cast<std::size_t>(slots) * cell_cols * cell_values);
  auto cell_at = [&](std::int64_t r, std::int64_t c) {
    return cells.data() + (static_cast<std::size_t>(r % slots) * cell_cols + static_cast<std::size_t>(c)) * cell_values;
  };
  // A cell is needed when an active block contains it.
  auto cell_needed = [&](int r, int c) {
    for (int i = std::max(0, r - m + 1); i <= std::min(g.rows - 1, r); ++i)
      for (int j = std::max(0, c - m + 1); j <= std::min(g.cols - 1, c); ++j)
        if (is_active(static_cast<std::ptrdiff_t>(i) * g.cols + j)) return true;
    return false;
  };

  // The band's table of candidate box sums: candidates (X, Y) of cur reachable from its blocks.
  const std::int64_t box_x0 = std::max<std::int64_t>(0, g.x0 + window.dx_min);
  const std::int64_t box_x1 = std::min<std::int64_t>(cur.width - n, x_last + window.dx_max);
  const std::int64_t box_cols = box_x1 - box_x0 + 1;
  const std::int64_t box_rows_max = static_cast<std::int64_t>(band - 1) * step + window.height();
  const bool share_boxes =
      box_cols > 0 && 16.0 * static_cast<double>(box_cols) * static_cast<double>(box_rows_max) <= kBoxBytes;
  std::vector<double> box_s(share_boxes ? static_cast<std::size_t>(box_cols * box_rows_max) : 0), box_q(box_s.size());
  const std::int64_t box_chunks = share_boxes ? (box_cols + kBoxChunk - 1) / kBoxChunk : 0;

  const std::int64_t chunks = (g.cols + chunk - 1) / chunk;

#pragma omp parallel num_threads(threads)
  {
    // Only the path taken gets its buffers (each holds a search area: large for large windows).
    CellCorrelator correlator(step, use_strips ? Window{} : window);
    StripCorrelator strip_correlator(step, n, use_strips ? window : Window{});
    PointMatcher matcher(s);
    std::vector<double> block_sums(cell_values);
    std::vector<float> strips(use_strips ? static_cast<std::size_t>(chunk + m - 1) * cell_values : 0);
    std::vector<const float*> parts(use_strips ? m : m * m);
    for (int row0 = 0; row0 < g.rows; row0 += band) {
      // Block rows row0 .. row1 - 1 need cell rows row0 .. row1 + m - 2; those before row0 + m - 1
      // were computed for the band before.
      const int row1 = std::min(g.rows, row0 + band);
      const int first_new = row0 == 0 ? 0 : row0 + m - 1;
      const std::int64_t new_cells = use_strips ? 0 : static_cast<std::int64_t>(row1 + m - 1 - first_new) * cell_cols;
#pragma omp for schedule(dynamic, 4) nowait
      for (std::int64_t k = 0; k < new_cells; ++k) {
        const int r = first_new + static_cast<int>(k / cell_cols), c = static_cast<int>(k % cell_cols);
        if (cell_needed(r, c))
          correlator.run(ref, cur, g.x0 + c * step, g.y0 + r * step, fc0, fscale, fgain, fshift, cell_at(r, c));
      }
      const std::int64_t box_y0 = std::max<std::int64_t>(0, g.y0 + static_cast<std::int64_t>(row0) * step + window.dy_min);
      const std::int64_t box_y1 = std::min<std::int64_t>(
          cur.height - n, g.y0 + static_cast<std::int64_t>(row1 - 1) * step + window.dy_max);
      const bool band_boxes = share_boxes && box_y1 >= box_y0;
      const std::int64_t band_chunks = band_boxes ? box_chunks : 0;
#pragma omp for schedule(dynamic, 1)
      for (std::int64_t k = 0; k < band_chunks; ++k) {
        const std::int64_t x = box_x0 + k * kBoxChunk, cols = std::min<std::int64_t>(kBoxChunk, box_x1 + 1 - x);
        candidate_box_sums(cur, static_cast<int>(x), static_cast<int>(box_y0), static_cast<int>(cols),
                           static_cast<int>(box_y1 - box_y0 + 1), n, s.gain, s.offset, c1, grey.scale,
                           box_s.data() + (x - box_x0), box_q.data() + (x - box_x0), box_cols);
      }  // implicit barrier: the cells and box sums of this band are complete
      const RawCorrelation raw{block_sums.data(), window, c0, c1, grey.scale,
                               band_boxes ? box_s.data() : nullptr, band_boxes ? box_q.data() : nullptr,
                               box_cols, box_x0, box_y0};
      // Block (row, col) from its sums in block_sums (or marked outside when inactive).
      auto finish_block = [&](int row, int col, bool summed) {
        const std::ptrdiff_t i = static_cast<std::ptrdiff_t>(row) * g.cols + col;
        if (!summed) {
          out.u[2 * i] = out.u[2 * i + 1] = 0.0;
          out.score[i] = 0.0;
          out.status[i] = static_cast<std::uint8_t>(Status::outside);
          return;
        }
        matcher.match(ref, cur, g.x0 + col * step, g.y0 + row * step, 0, 0, s.search, out.u + 2 * i,
                      out.score + i, out.status + i, &raw);
      };
      if (use_strips) {
        // Tasks of `chunk` blocks of one row: the strips of the cell columns they cover, then each
        // block from its m strips.
        const std::int64_t tasks = static_cast<std::int64_t>(row1 - row0) * chunks;
#pragma omp for schedule(dynamic, 1)
        for (std::int64_t t = 0; t < tasks; ++t) {
          const int row = row0 + static_cast<int>(t / chunks);
          const int j0 = static_cast<int>(t % chunks) * chunk, j1 = std::min(g.cols, j0 + chunk);
          const std::ptrdiff_t first = static_cast<std::ptrdiff_t>(row) * g.cols;
          // The strip of cell column c is needed when an active block of the task contains it.
          int last_active = -1 - m;
          for (int c = j0; c < j1 + m - 1; ++c) {
            if (c < j1 && is_active(first + c)) last_active = c;
            if (c - last_active >= m) continue;
            strip_correlator.run(ref, cur, g.x0 + c * step, g.y0 + row * step, fc0, fscale, fgain, fshift,
                                 strips.data() + static_cast<std::size_t>(c - j0) * cell_values);
          }
          for (int col = j0; col < j1; ++col) {
            const bool on = is_active(first + col);
            if (on) {
              for (int q = 0; q < m; ++q)
                parts[q] = strips.data() + static_cast<std::size_t>(col - j0 + q) * cell_values;
              sum_parts(parts.data(), m, cell_values, block_sums.data());
            }
            finish_block(row, col, on);
          }
        }
      } else {
        const std::int64_t band_blocks = static_cast<std::int64_t>(row1 - row0) * g.cols;
#pragma omp for schedule(dynamic, 4)
        for (std::int64_t b = 0; b < band_blocks; ++b) {
          const int row = row0 + static_cast<int>(b / g.cols), col = static_cast<int>(b % g.cols);
          const bool on = is_active(static_cast<std::ptrdiff_t>(row) * g.cols + col);
          if (on) {
            for (int p = 0; p < m; ++p)
              for (int q = 0; q < m; ++q) parts[p * m + q] = cell_at(row + p, col + q);
            sum_parts(parts.data(), m * m, cell_values, block_sums.data());
          }
          finish_block(row, col, on);
        }
      }  // implicit barrier (either loop) before the ring slots of this band are overwritten
    }
  }
}

}  // namespace optistrain::match
