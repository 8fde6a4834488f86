// Thin-template correlation (strip_correlate.hpp). Register tiles of kStripTileRows candidate rows
// x kStripTileCols candidate columns: 8 independent 16-lane accumulators (8 x 1) (GCC vector extensions,
// split into narrower registers on the clones without AVX-512), so the multiply-adds do not wait
// on each other and each template value, broadcast once, feeds 8 of them. Candidates beyond the
// window (the tile's padding) are computed on the zero-padded area and not written.
#include "match/strip_correlate.hpp"

#include <algorithm>
#include <cstring>

#include "clones.hpp"

namespace optistrain::match {
namespace {

#pragma GCC diagnostic ignored "-Wpsabi"  // vectors never cross a non-inlined call boundary
typedef float v16 __attribute__((vector_size(64)));
constexpr int kGroups = kStripTileCols / kStripLanes;
static_assert(kStripLanes == 16 && kGroups * kStripLanes == kStripTileCols, "tiles of whole 16-lane groups");

inline __attribute__((always_inline)) v16 load(const float* p) {
  v16 v;
  std::memcpy(&v, p, sizeof v);  // unaligned load
  return v;
}

}  // namespace

OPTISTRAIN_CLONES
void correlate_strip(const float* tmpl, int rows, int cols, const float* area, std::ptrdiff_t stride, int dx_count,
                     int dy_count, float* out) {
  constexpr int R = kStripTileRows;
  for (int dy0 = 0; dy0 < dy_count; dy0 += R)
    for (int dx0 = 0; dx0 < dx_count; dx0 += kStripTileCols) {
      v16 acc[R][kGroups] = {};
      for (int r = 0; r < rows; ++r)
        for (int c = 0; c < cols; ++c) {
          const float t = tmpl[r * cols + c];
          const float* a = area + (r + dy0) * stride + c + dx0;
#pragma GCC unroll 8
          for (int j = 0; j < R; ++j)
#pragma GCC unroll 2
            for (int k = 0; k < kGroups; ++k) acc[j][k] += load(a + j * stride + k * kStripLanes) * t;
        }
      const int height = std::min(R, dy_count - dy0), width = std::min(kStripTileCols, dx_count - dx0);
      for (int j = 0; j < height; ++j) {
        float row[kStripTileCols];
        std::memcpy(row, acc[j], sizeof row);
        std::copy(row, row + width, out + (dy0 + j) * dx_count + dx0);
      }
    }
}

}  // namespace optistrain::match
