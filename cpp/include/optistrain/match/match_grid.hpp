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
// cells), in parallel within a row, so results do not depend on the thread count. At dense steps
// (m >= 5: block 16 at steps 1 and 2), a block's sums are instead those of its m column strips
// (block rows x step columns), each correlated once and shared by the m blocks of a grid row that
// contain it, so the cost per point does not grow as the step falls. Either way each block's sums
// are the plain sums of its own parts in a fixed order: the same for any thread count or tiling.
// Throws std::invalid_argument unless rows, cols, step >= 1 and every n-pixel block of the grid
// lies inside `ref` (checked in 64 bits). match_grid calls it before any work.
void validate(const BlockGrid& grid, const ImageView& ref, int n);

// The grid's grey-level origins and scale: c0, the median of a sparse sample of the reference grid
// area, c1 that of the mapped current image (gain, offset) over the same area, and `scale`, a power
// of two from the reference sample's median absolute deviation. Medians, so that one huge value (a
// hot pixel) cannot move them: c0 and c1 keep the float32 products small, the scale keeps them in
// range for any finite grey levels. None of them changes the results more than the float rounding.
struct GreyLevels {
  double c0 = 0.0, c1 = 0.0, scale = 1.0;
};
GreyLevels grid_grey_levels(const ImageView& ref, const ImageView& cur, const BlockGrid& grid, int n, double gain,
                            double offset);

// The search window is clipped to the displacements the images allow (some block inside `cur`),
// so work and memory are bounded by the image whatever `settings.search` is; where the cells of
// that window would need more than 256 MiB, the blocks are searched one by one (match_points).
// The correlation sums are taken relative to `levels` (default grid_grey_levels of this grid): a
// sub-grid given the whole grid's levels, and images covering its blocks and search windows, gets
// the whole grid's results bit for bit (tiles of one grid on several machines).
void match_grid(const ImageView& ref, const ImageView& cur, const BlockGrid& grid, const std::uint8_t* active,
                const Settings& settings, PointResults out, std::optional<GreyLevels> levels = std::nullopt);

}  // namespace optistrain::match
