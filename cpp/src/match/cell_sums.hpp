// A block's correlation sums from its m x m cells (match_grid.cpp). Every sum is in double over
// float cells, in a fixed order that depends only on the block's own cells, never on the grid's
// extent, its tiling or the thread count: each block's value is the plain sum of its cells (a
// hot pixel reaches only the blocks that contain it; no running sum adds and subtracts it).
#pragma once

#include <cstddef>

namespace optistrain::match {

// sums[v] += cell[v] (float to double), v < count.
void add_cell(const float* cell, std::size_t count, double* sums);
// sums[v] += part[v], v < count.
void add_sums(const double* part, std::size_t count, double* sums);

// The direct sum: out = sum over p < m, q < m of cells[p * m + q], added in that order (row by
// row), starting from 0. m^2 additions of `count` values.
void block_sum_direct(const float* const* cells, int m, std::size_t count, double* out);

// A column strip: out = sum over p < m of column[p], in order p, starting from 0.
void strip_sum(const float* const* column, int m, std::size_t count, double* out);
// A block from its m column strips (each from strip_sum): out = sum over q < m of strips[q], in
// order q, starting from 0. With the strips shared by the m blocks of a row that contain them,
// a block costs about 2m additions instead of m^2. It differs from block_sum_direct only in the
// order of the additions: |difference| <= 2 m^2 2^-53 sum |cells| (both are within m^2 2^-53
// sum |cells| of the exact sum), and nothing when every partial sum is exact.
void block_sum_from_strips(const double* const* strips, int m, std::size_t count, double* out);

}  // namespace optistrain::match
