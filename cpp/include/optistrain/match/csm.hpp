// The combined similarity metric CSM = R / (1 + k NMSE) (method.md §3, the paper's eq. 3),
// evaluated for every integer displacement of one reference block inside a search window.
#pragma once

#include <vector>

#include "optistrain/image_view.hpp"
#include "optistrain/status.hpp"

namespace optistrain::match {

// A rectangle of integer displacements, inclusive bounds.
struct Window {
  int dx_min = 0, dx_max = -1, dy_min = 0, dy_max = -1;
  int width() const { return dx_max - dx_min + 1; }
  int height() const { return dy_max - dy_min + 1; }
  bool empty() const { return width() <= 0 || height() <= 0; }
};

// Correlation sums computed elsewhere for one block (e.g. from cells shared by overlapping
// blocks): values[(dy - window.dy_min) * window.width() + dx - window.dx_min] =
// sum over the block of (a - c0) * (gain * b + offset - c0), for the candidates of `window`.
struct RawCorrelation {
  const double* values = nullptr;
  Window window;
  double c0 = 0.0;
};

// The CSM of one reference block against each candidate of a window, with the per-thread
// scratch buffers it needs (reuse one instance per thread: evaluate() does not allocate
// once its buffers have grown to the largest window seen).
class CsmSurface {
 public:
  // Takes the n x n block whose top-left pixel in `ref` is (x0, y0) as the template: its mean,
  // variance and zero-mean copy. Returns ok, outside (block leaves `ref`) or low_texture
  // (grey-level std <= min_std). search() needs a block set with status ok.
  Status set_block(const ImageView& ref, int x0, int y0, int n, double min_std);

  // Evaluates the template against the candidates (x0 + dx, y0 + dy) of `cur` for (dx, dy) in
  // `wanted`, clipped to the candidates whose block lies inside `cur`. Returns ok, or outside
  // when no candidate is inside.
  // cur's grey levels are mapped b -> gain * b + offset first. With `raw` (whose window must
  // contain `wanted`) its sums replace the correlation kernel; only the box sums are computed.
  Status search(const ImageView& cur, int x0, int y0, const Window& wanted, double k, double gain = 1.0,
                double offset = 0.0, const RawCorrelation* raw = nullptr);

  // set_block(ref, x0, y0, ...) then search(cur, x0, y0, ...).
  Status evaluate(const ImageView& ref, const ImageView& cur, int x0, int y0, int n,
                  const Window& wanted, double k, double min_std, double gain = 1.0, double offset = 0.0);

  // The window actually evaluated (after clipping) and its values, row-major [dy][dx].
  const Window& window() const { return window_; }
  const std::vector<double>& values() const { return values_; }
  double at(int dx, int dy) const {
    return values_[static_cast<std::size_t>(dy - window_.dy_min) * window_.width() + (dx - window_.dx_min)];
  }
  // Position of the largest value (first in row-major order on ties).
  void argmax(int* dx, int* dy, double* value) const;

 private:
  Window window_;
  int n_ = 0;
  double mean_ = 0.0, s_tt_ = 0.0;
  std::vector<float> tmpl_, area_, corr_;
  std::vector<double> box_sum_, box_sq_, box_col_s_, box_col_q_, row_s_, row_q_, raw_, values_;
};

}  // namespace optistrain::match
