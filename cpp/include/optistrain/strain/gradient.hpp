// Displacement gradient G = du/dX on a grid of points (method.md §8, the paper's §3.5): by the
// paper's differences between neighbouring blocks, or by a local least-squares plane fit over a
// strain window; and displacement at arbitrary reference points by the same plane fit.
#pragma once

#include <cstdint>

namespace optistrain::strain {

// Arrays: points (n, 2) reference positions (x, y); u (n, 2) displacements, same unit; valid (n,)
// 0/1 mask; n = rows * cols, row-major grid. grad (n, 4) receives [dux/dx, dux/dy, duy/dx, duy/dy]
// (dimensionless), grad_valid (n,) 0/1. Invalid outputs hold 0, never NaN. `threads`: OpenMP threads
// (0: the default); results do not depend on it.

// Local least-squares plane u ~ a + G (X - X_i) over the valid points of the window x window grid
// neighbourhood of each valid point i (window odd >= 3; clipped at the grid border). A point is
// valid when it is valid itself and its valid neighbours span a plane (>= 3, not collinear).
// Exact for any affine field. Results do not depend on the thread count.
void gradient_fit(const double* points, const double* u, const std::uint8_t* valid, int rows, int cols, int window,
                  double* grad, std::uint8_t* grad_valid, int threads = 0);

// Differences between neighbouring blocks: along the grid row and column, central where both
// neighbours are valid, one-sided (with the point itself) where only one is; G solves
// du_c = G dX_c, du_r = G dX_r for the two grid directions. Invalid where either direction has no
// valid neighbour or the two directions are parallel.
void gradient_differences(const double* points, const double* u, const std::uint8_t* valid, int rows, int cols,
                          double* grad, std::uint8_t* grad_valid, int threads = 0);

// Displacement at nq query points (nq, 2) in the reference configuration: the value at the query
// of the surface fitted to the valid points of the window x window neighbourhood of the grid point
// nearest to it: a plane (order 1: exact for affine fields, but biased by about u'' h^2 / 3 where
// the strain varies, h = grid step) or a quadratic (order 2: exact for quadratic fields; needs
// window >= 5 to be well averaged). A query is valid only if it lies inside the bounding box of
// the valid points of that fit (interpolation, never extrapolation) and they determine the
// surface. out (nq, 2).
void interpolate_fit(const double* points, const double* u, const std::uint8_t* valid, int rows, int cols,
                     int window, int order, const double* query, int nq, double* out, std::uint8_t* out_valid,
                     int threads = 0);

}  // namespace optistrain::strain
