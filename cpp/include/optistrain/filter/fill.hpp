// Filling lost points of a vector field on its grid from their valid neighbours (used by the
// tracking loop, method.md §6: a point lost in a frame follows the material around it, so its
// search window stays centred where it should be in the next frame).
#pragma once

#include <cstdint>

namespace optistrain::filter {

// Each invalid point of u (n, 2), n = rows * cols row-major, gets the value at its own grid
// position of a plane (in grid coordinates) fitted by least squares to the valid points of the
// smallest window of half-width 2, 4, 8, ... grid steps (clipped at the grid border) that holds at
// least one of them: a plane where at least 3 are spread in two directions (covariance
// determinant > 0.05 grid units^4; exact for an affine field, also when extrapolating at a border),
// their mean otherwise. Valid points are unchanged; with no valid point, nothing changes. The
// window sums come from summed-area tables, so the cost is O(n) per window size whatever the size
// of the lost regions. `max_radius` > 0 stops after the first window half-width >= it (points with
// no valid point that close keep their value); 0: no limit. Results do not depend on `threads`
// (0: the OpenMP default).
void fill_lost(double* u, const std::uint8_t* valid, int rows, int cols, int threads = 0, int max_radius = 0);

}  // namespace optistrain::filter
