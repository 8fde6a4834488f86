// Direct spatial-domain cross-correlation of a block with a search area: the hot kernel of the
// integer search (method.md §3). No FFT and no wrap-around: every value is the plain sum.
#pragma once

#include <cstddef>

namespace optistrain::match {

// Candidate columns are computed in groups of this many; the area must be readable (zero-padded)
// this far to the right of the last candidate.
constexpr int kCorrelateLanes = 8;

// Number of floats a row of the search area must hold for `n`-pixel blocks and `dx_count`
// horizontal candidates (the kernel reads whole lane groups).
inline int correlate_row_length(int n, int dx_count) {
  return n + (dx_count + kCorrelateLanes - 1) / kCorrelateLanes * kCorrelateLanes;
}

// out[dy * dx_count + dx] = sum_{r<n, c<n} tmpl[r*n + c] * area[(r+dy)*area_stride + c + dx]
// for 0 <= dy < dy_count, 0 <= dx < dx_count. `area` needs n + dy_count - 1 rows of
// correlate_row_length(n, dx_count) readable floats. Sums are accumulated in float32.
void cross_correlate(const float* tmpl, int n, const float* area, std::ptrdiff_t area_stride,
                     int dx_count, int dy_count, float* out);

}  // namespace optistrain::match
