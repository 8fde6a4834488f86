// The combined similarity metric CSM = R / (1 + k NMSE) (method.md §3, the paper's eq. 3),
// evaluated for every integer displacement of one reference block inside a search window.
#pragma once

#include <cstdint>
#include <vector>

#include "optistrain/image_view.hpp"
#include "optistrain/status.hpp"

namespace optistrain::match {

// A rectangle of integer displacements, inclusive bounds. 64-bit, so that a window around any
// int centre with any int half-width is exact (centre + half of two ints cannot overflow); an
// evaluated window (CsmSurface::window) is clipped to the image, so its bounds fit in an int.
struct Window {
  std::int64_t dx_min = 0, dx_max = -1, dy_min = 0, dy_max = -1;
  std::int64_t width() const { return dx_max - dx_min + 1; }
  std::int64_t height() const { return dy_max - dy_min + 1; }
  bool empty() const { return width() <= 0 || height() <= 0; }
  // Displacements (cx - half .. cx + half, cy - half .. cy + half); empty for half < 0.
  static Window around(std::int64_t cx, std::int64_t cy, std::int64_t half) {
    return Window{cx - half, cx + half, cy - half, cy + half};
  }
};

// Correlation sums computed elsewhere for one block (e.g. from cells shared by overlapping
// blocks): values[(dy - window.dy_min) * window.width() + dx - window.dx_min] =
// sum over the block of (a - c0) s * (gain * b + offset - c1) s, for the candidates of `window`
// (c0 and c1: any levels near each image's, which keep the float sums accurate; s: the power of
// two the grey levels were scaled by; non-finite sums make their candidates score 0).
// Optionally also the candidates' n x n box sums of b1 = (gain * b + offset - c1) s and of b1^2,
// shared by the blocks whose candidates they cover (candidate_box_sums with the same c1 and s):
// those of the candidate block with top-left pixel (X, Y) of cur at
// box_s/box_q[(Y - box_y0) * box_stride + X - box_x0]; they must cover every candidate of the
// window that lies inside cur.
struct RawCorrelation {
  const double* values = nullptr;
  Window window;
  double c0 = 0.0, c1 = 0.0, scale = 1.0;
  const double *box_s = nullptr, *box_q = nullptr;
  std::ptrdiff_t box_stride = 0;
  std::int64_t box_x0 = 0, box_y0 = 0;
};

// The n x n box sums of b1 = (gain * b + offset - c1) s (s: a power of two) and of b1^2 for the
// candidate blocks of cur with top-left pixels (x .. x + cols - 1, y .. y + rows - 1), all inside
// cur: s_out/q_out[(Y - y) * out_stride + X - x]. Each value is, bit for bit, the one
// CsmSurface::search forms for that candidate with a RawCorrelation of levels c1 and scale s (times
// the power of two relating the scales), whatever the rectangle it is computed in.
void candidate_box_sums(const ImageView& cur, int x, int y, int cols, int rows, int n, double gain, double offset,
                        double c1, double scale, double* s_out, double* q_out, std::ptrdiff_t out_stride);

// The CSM of one reference block against each candidate of a window, with the per-thread
// scratch buffers it needs (reuse one instance per thread: evaluate() does not allocate
// once its buffers have grown to the largest window seen; they never exceed a few times the
// image, however large the window asked for, since it is clipped to the image first).
// Scale-free: both images' grey levels are multiplied by the power of two nearest to 1 / (the
// block's grey-level std) before the float32 correlation, which is exact (the values are those of
// the unscaled computation, bit for bit, wherever that one neither overflows nor underflows) and
// keeps every product and sum in range for any finite grey levels. Box sums are formed without
// subtraction, so a huge value (a hot pixel) changes only the candidates whose block contains it.
// Candidates whose sums are not finite (grey levels near the float32 limit) score 0: no NaN is
// ever produced. The current image's grey levels are taken relative to a level of their own (the
// median of 25 samples of cur at the block's position), so that a brightness difference between
// the images costs the float32 sums no digits either. A candidate's value does not depend on the
// window it is evaluated in.
class CsmSurface {
 public:
  // Takes the n x n block whose top-left pixel in `ref` is (x0, y0) as the template: its mean,
  // variance and zero-mean copy. Returns ok, outside (block leaves `ref`) or low_texture
  // (grey-level std <= min_std). search() needs a block set with status ok.
  Status set_block(const ImageView& ref, int x0, int y0, int n, double min_std);

  // Evaluates the template against the candidates (x0 + dx, y0 + dy) of `cur` for (dx, dy) in
  // `wanted`, clipped to the candidates whose block lies inside `cur` (and, with `raw`, to its
  // window). Returns ok, or outside when no candidate is inside.
  // cur's grey levels are mapped b -> gain * b + offset first. With `raw` (whose window must
  // contain `wanted`) its sums replace the correlation kernel; only the box sums are computed.
  Status search(const ImageView& cur, int x0, int y0, const Window& wanted, double k, double gain = 1.0,
                double offset = 0.0, const RawCorrelation* raw = nullptr);

  // The nine candidates (-1..1)^2 of the block at (1, 1) of `area`, an (n + 2) x (n + 2) image (n:
  // the block set): the search of an image-shift step. The values are search(area, 1, 1,
  // {-1, 1, -1, 1}, k, gain, offset)'s but for float rounding (the sums run in another order:
  // neighbourhood_sums.hpp), the same on every CPU. Returns ok, or low_texture without a block;
  // window() and values() then hold the nine values as after search(). Needs n >= 3.
  Status search_neighbourhood(const ImageView& area, double k, double gain = 1.0, double offset = 0.0);
  // The grey-level map that search_neighbourhood() applies to its area, b1 = fgain * b + fshift,
  // from the 25 samples it takes cur's level from: samples[5 i + j] = area.at(1 + j (n - 1) / 4,
  // 1 + i (n - 1) / 4) (unmapped); c1: the level that map subtracts exactly. Needs a block set.
  struct AreaMap {
    float fgain = 1.0f, fshift = 0.0f;
    double c1 = 0.0;
  };
  AreaMap area_map(const float samples[25], double gain, double offset) const;
  // search_neighbourhood() of an area already mapped by area_map(): `mapped` holds its n + 2 rows,
  // mapped_row_length(n) floats apart, zero from column n + 2 on (the image-shift step resamples
  // straight into that layout, match_points.cpp). The values are search_neighbourhood()'s for an
  // area mapped alike (search_neighbourhood maps with or without fused multiply-adds, by CPU:
  // the last bit of a mapped grey level may differ). Returns ok, or low_texture without a block.
  Status search_neighbourhood_mapped(const float* mapped, const AreaMap& map, double k);
  // The row length (floats) of search_neighbourhood_mapped()'s area for blocks of side n >= 3: whole
  // vectors, at least n + 2.
  static int mapped_row_length(int n);

  // set_block(ref, x0, y0, ...) then search(cur, x0, y0, ...).
  Status evaluate(const ImageView& ref, const ImageView& cur, int x0, int y0, int n,
                  const Window& wanted, double k, double min_std, double gain = 1.0, double offset = 0.0);

  // The window actually evaluated (after clipping) and its values, row-major [dy][dx].
  const Window& window() const { return window_; }
  // (Empty while no window is evaluated. The values' storage is kept between calls, so that a
  // search of the same size fills it without zeroing it first.)
  const std::vector<double>& values() const { return window_.empty() ? no_values() : values_; }
  double at(std::int64_t dx, std::int64_t dy) const {
    return values_[static_cast<std::size_t>((dy - window_.dy_min) * window_.width() + (dx - window_.dx_min))];
  }
  // Position of the largest value (first in row-major order on ties).
  void argmax(int* dx, int* dy, double* value) const;

 private:
  Window window_;
  int n_ = 0;
  double mean_ = 0.0, s_tt_ = 0.0;  // block mean and sum (a - mean)^2, grey levels as given
  double scale_ = 1.0;              // power of two applied to the grey levels (see above)
  double tmpl_sum_ = 0.0;           // sum of the float template (0 but for its rounding)
  std::vector<float> tmpl_, area_, corr_;
  std::vector<float> tmpl_padded_;  // tmpl_ with rows of neighbourhood_row_length(n) floats, zero-padded
  std::vector<double> col_, box_scratch_, box_s_, box_q_, raw_, values_;
  static const std::vector<double>& no_values();
};

}  // namespace optistrain::match
