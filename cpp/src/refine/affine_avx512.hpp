// AVX-512 versions of the two per-subset passes of affine IC-GN (icgn.cpp, the hot path of the
// refinement): the reference pass (prepare) and the sampling pass of each Gauss-Newton iteration.
// They compute the same sums as icgn.cpp's portable loops, which GCC does not vectorise well:
// the sampling loop not at all (its per-sample 4 x 4 gather defeats it), the reference loop with
// 18 lane-by-lane horizontal reductions per subset row. Internal to cpp/src/refine.
#pragma once

#include <cstddef>

namespace optistrain::refine::detail {

// True when this CPU runs the functions below (AVX-512 F, DQ, BW and VL) and the environment
// variable OPTISTRAIN_PORTABLE_KERNELS is unset, empty or 0; decided once per process.
bool have_avx512();

// Reference pass over the N x N block with top-left `r` (rows `stride` floats apart; the two
// pixels around it on every side are read for the gradients), local coordinates dx = dx0 + j,
// dy = dy0 + i. Writes ft = f - mean(f), gx, gy (Barron's 4-point central differences), N x N
// row-major, and the moments
//   m[0..5]   sum gx gx {1, dx, dy, dx^2, dx dy, dy^2},  m[6..11] the same of gx gy,
//   m[12..17] of gy gy,  m[18..20] sum gx {1, dx, dy},  m[21..23] sum gy {1, dx, dy},
//   m[24..26] sum gx ft {1, dx, dy},  m[27..29] sum gy ft {1, dx, dy};
// returns sum ft^2.
double prepare_affine_avx512(const float* r, std::ptrdiff_t stride, int N, double dx0, double dy0, double* ft,
                             double* gx, double* gy, double m[30]);

// Sampling pass over an N x N subset warped by x' = x0 + a1 dx + a2 dy, y' = y0 + b1 dx + b2 dy
// (x0 = cx + a[0], y0 = cy + b[0]), dx = dx0 + j, dy = dy0 + i, through the B-spline
// coefficients `c` (rows `cw` floats apart, node (ox, oy) first: positions are image positions);
// every sample's 4 x 4 kernel must lie inside them (the caller checks the parallelogram's
// corners). ft, gx, gy from the reference pass.
struct AffinePass {
  const float* c;
  std::ptrdiff_t cw;
  int ox, oy;
  int N;
  double dx0, dy0, x0, y0;
  double a1, a2, b1, b2;
  const double *ft, *gx, *gy;
};

// Writes sums = (sum g, sum g^2, sum ft g, sum gx g {1, dx, dy}, sum gy g {1, dx, dy}). 16 samples
// of a subset row go together: their columns lie within a few more than 16 consecutive ones
// (|du/dx| <= max_gradient), so the taps of one coefficient row come from two contiguous 16-float
// loads and four two-source lane permutes (vpermt2ps), one per tap, instead of 16 gathers. Chunks
// spread over more columns or rows than that covers are sampled one at a time.
void sample_affine_avx512(const AffinePass& p, double sums[9]);

}  // namespace optistrain::refine::detail
