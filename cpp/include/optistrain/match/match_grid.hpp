// Full search on a regular grid of blocks, with the correlation work shared between
// overlapping blocks (method.md §2-§3: the very same spatial sums, computed faster).
#pragma once

#include <cstdint>
#include <optional>

#include "optistrain/image_view.hpp"
#include "optistrain/match/match_points.hpp"
#include "optistrain/match/settings.hpp"

namespace optistrain::match {

// A rows x cols grid of n-pixel blocks; block (i, j) has its top-left pixel at
// (x0 + j * step, y0 + i * step). Points are numbered row-major.
struct BlockGrid {
  int x0 = 0, y0 = 0, step = 1, rows = 0, cols = 0;
};

// Same results as match_points() with every search centre at zero (to float rounding of the
// correlation sums). When the block side is a multiple m >= 2 of the step, every block is the
// union of m x m cells of step x step pixels, each shared by up to m^2 blocks: the correlation
// of each cell with the search window is computed once, and a block's is the sum of its cells'
// (m^2 times fewer multiply-adds). Cells are computed one grid row at a time (memory: m rows of
// cells), in parallel within a row, so results do not depend on the thread count.
//
// The correlation sums are taken of the grey levels minus one level c0 for the whole grid (float
// precision): `grey_offset` (default grid_grey_offset() of this grid). A sub-grid given the whole
// grid's value, and images covering its blocks and search windows, gets the whole grid's results
// bit for bit (tiles of one grid on several machines).
void match_grid(const ImageView& ref, const ImageView& cur, const BlockGrid& grid, const std::uint8_t* active,
                const Settings& settings, PointResults out, std::optional<double> grey_offset = std::nullopt);

// The grey level match_grid subtracts: the mean of `ref` over the grid's blocks (block side n),
// sampled every 4th pixel of every 4th row from the grid's top-left pixel.
double grid_grey_offset(const ImageView& ref, const BlockGrid& grid, int n);

}  // namespace optistrain::match
