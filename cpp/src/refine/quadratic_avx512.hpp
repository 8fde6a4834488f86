// AVX-512 versions of the two per-subset passes of second-order (quadratic, 12-parameter) IC-GN
// (icgn.cpp), by moments as the affine ones (affine_avx512.hpp): J = (gx, gy) x phi with
// phi = (1, dx, dy, dx^2 / 2, dx dy, dy^2 / 2), so every entry of H = sum J J^T is a moment
// sum w dx^p dy^q (p + q <= 4) of one of the three gradient products w = gx gx, gx gy, gy gy, and
// sum J, sum J f and sum J g are moments of degree <= 2 of gx, gy times 1, f or g. Only ft, gx and
// gy are stored (3 planes instead of icgn.cpp's portable 12 Jacobian planes + ft). Run where
// have_avx512() (affine_avx512.hpp) says so; internal to cpp/src/refine.
#pragma once

#include <cstddef>

namespace optistrain::refine::detail {

// Monomials dx^p dy^q with p + q <= 4, ordered by degree d = p + q and then by q: index
// d (d + 1) / 2 + q.
constexpr int monomial(int p, int q) { return (p + q) * (p + q + 1) / 2 + q; }
constexpr int kMonomials = 15;  // up to degree 4
constexpr int kMonomials2 = 6;  // up to degree 2

// Layout of the reference pass's moments.
constexpr int kQuadWeights = 0;                               // 3 x 15: gx gx, gx gy, gy gy x monomial
constexpr int kQuadGx = 3 * kMonomials;                       // 6: gx x monomial (degree <= 2)
constexpr int kQuadGy = kQuadGx + kMonomials2;                // 6: gy
constexpr int kQuadGxF = kQuadGy + kMonomials2;               // 6: gx ft
constexpr int kQuadGyF = kQuadGxF + kMonomials2;              // 6: gy ft
constexpr int kQuadMoments = kQuadGyF + kMonomials2;          // 69

// Reference pass over the N x N block with top-left `r` (rows `stride` floats apart; the two pixels
// around it on every side are read for the gradients), local coordinates dx = dx0 + j,
// dy = dy0 + i. Writes ft = f - mean(f), gx, gy (Barron's 4-point central differences), N x N
// row-major, and the moments in the layout above; returns sum ft^2.
double prepare_quadratic_avx512(const float* r, std::ptrdiff_t stride, int N, double dx0, double dy0, double* ft,
                                double* gx, double* gy, double m[kQuadMoments]);

// Sampling pass over an N x N subset warped by
//   x' = x0 + a[0] dx + a[1] dy + a[2] dx^2 + a[3] dx dy + a[4] dy^2   (y' likewise with b),
// dx = dx0 + j, dy = dy0 + i, through the B-spline coefficients `c` (width cw x height ch, node
// (ox, oy) first: positions are image positions). ft, gx, gy from the reference pass.
struct QuadraticPass {
  const float* c;
  std::ptrdiff_t cw;
  int ch, ox, oy;
  int N;
  double dx0, dy0, x0, y0;
  double a[5], b[5];
  const double *ft, *gx, *gy;
};

// Writes sums = (sum g, sum g^2, sum ft g, sum J_m g for the 12 parameters in the Jacobian's order
// (u, ux, uy, uxx, uxy, uyy, v, ...)) and returns true; returns false (sums unset) as soon as a
// sample's 4 x 4 kernel would leave the coefficients (BSplineImage::inside), before reading them.
bool sample_quadratic_avx512(const QuadraticPass& p, double sums[15]);

}  // namespace optistrain::refine::detail
