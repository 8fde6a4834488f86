// The sums behind the CSM of one block at the nine integer shifts (-1..1)^2 around its position
// in a small area: the only search of an image-shift step (match_points.cpp), where the generic
// window kernels (correlate.cpp, csm.cpp's box sums) spend most of their time on set-up.
// Every sum has a fixed order whatever the CPU (no fused multiply-adds: this file is compiled with
// -ffp-contract=off), so the AVX-512, AVX2 and portable clones give the same values bit for bit.
#pragma once

#include <cstddef>

namespace optistrain::match::detail {

// Lanes of the correlation's vectors: templates and areas are read in whole groups of these.
constexpr int kNeighbourhoodLanes = 16;

// Row length (floats) of the padded template and area that the kernels read: a multiple of the
// lanes, at least round_up(n, lanes) + 2 (the loads of the shift dx = 2 reach that far).
inline int neighbourhood_row_length(int n) {
  return (n + kNeighbourhoodLanes - 1) / kNeighbourhoodLanes * kNeighbourhoodLanes + kNeighbourhoodLanes;
}

// x[3 dy + dx] = sum over j, c < n of t[j][c] b[j + dy][c + dx], for dx, dy = 0..2, in float:
// lane l of a 16-lane sum takes the columns c = l (mod 16), groups of 16 columns in order and rows in
// order within each, and the lanes are then added pairwise (8 + 8, 4 + 4, ...). t: n rows `t_stride` apart, zero from column n to
// round_up(n, 16); b: n + 2 rows `b_stride` apart, zero from column n + 2 to
// neighbourhood_row_length(n).
void correlate_neighbourhood(const float* t, std::ptrdiff_t t_stride, int n, const float* b,
                             std::ptrdiff_t b_stride, double x[9]);

// s[3 dy + dx] = sum of b, q[3 dy + dx] = sum of b^2 over the n x n block at (dx, dy), in double and
// without any subtraction (a huge value, a hot pixel, changes only the blocks that contain it).
// b as for correlate_neighbourhood (zero from column n + 2 on); n >= 3; `scratch`: 6 x
// neighbourhood_row_length(n) doubles.
void box_sums_neighbourhood(const float* b, std::ptrdiff_t b_stride, int n, double* scratch, double s[9],
                            double q[9]);

}  // namespace optistrain::match::detail
