// Gaussian smoothing of a displacement field on its grid (method.md §5.2).
#pragma once

#include <cstdint>

namespace optistrain::filter {

// Gaussian smoothing with standard deviation `sigma` (grid units, kernel truncated at 3 sigma):
// each valid point becomes the value at its position of the plane fitted, with Gaussian weights,
// to the valid points around it: the Gaussian-weighted mean in a full neighbourhood, and
// unbiased for linear fields at borders and holes. Invalid points are neither used nor changed.
// sigma <= 0 leaves u unchanged.
void gaussian_smooth(double* u, const std::uint8_t* status, int rows, int cols, double sigma, int threads = 0);

}  // namespace optistrain::filter
