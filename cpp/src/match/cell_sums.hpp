// A block's correlation sums from parts shared with other blocks (match_grid.cpp): its m x m
// cells, or at dense steps its m column strips. In double over float parts, in a fixed order
// that depends only on the block's own parts, never on the grid's extent, its tiling or the thread
// count: each block's value is the plain sum of its parts (a hot pixel reaches only the blocks
// that contain it; no running sum adds and subtracts it).
#pragma once

#include <cstddef>

namespace optistrain::match {

// sums[v] += part[v] (float to double), v < count.
void add_cell(const float* part, std::size_t count, double* sums);

// out[v] = sum over i < k of parts[i][v], added in the order i = 0 .. k - 1, starting from 0.
void sum_parts(const float* const* parts, int k, std::size_t count, double* out);

}  // namespace optistrain::match
