// Correlation of a rows x cols template with every candidate of a window, for the column strips
// of the dense grid search (match_grid.cpp: a strip is the block's height by the step's width, and
// a block's sums are the sums of its n / step strips). The square blocks' kernel is
// cross_correlate (correlate.hpp); this one takes thin templates, one pixel wide at step 1.
#pragma once

#include <cstddef>

namespace optistrain::match {

// Candidate columns and rows per register tile of the kernel: the area must be readable this far
// beyond the last candidate (zero-padded), see strip_area_cols and strip_area_rows.
constexpr int kStripLanes = 16, kStripTileCols = 16, kStripTileRows = 8;

// Floats per row, and rows, that the search area of correlate_strip must hold.
inline int strip_area_cols(int cols, int dx_count) {
  return cols + (dx_count + kStripTileCols - 1) / kStripTileCols * kStripTileCols;
}
inline int strip_area_rows(int rows, int dy_count) {
  return rows + (dy_count + kStripTileRows - 1) / kStripTileRows * kStripTileRows - 1;
}

// out[dy * dx_count + dx] = sum_{r<rows, c<cols} tmpl[r * cols + c] * area[(r + dy) * stride + c + dx]
// for 0 <= dy < dy_count, 0 <= dx < dx_count. Float sums, each in the order r, then c, one
// multiply-add per term (fused on the AVX clones, as cross_correlate's): the same sums for any
// tiling of the candidates. `area` needs strip_area_rows(rows, dy_count) rows of
// strip_area_cols(cols, dx_count) readable floats, `stride` apart.
void correlate_strip(const float* tmpl, int rows, int cols, const float* area, std::ptrdiff_t stride, int dx_count,
                     int dy_count, float* out);

}  // namespace optistrain::match
