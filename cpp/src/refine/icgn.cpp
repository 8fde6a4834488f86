// Inverse-compositional Gauss-Newton subset refinement (Pan, Li & Tong, Exp. Mech. 2013), ZNSSD
// criterion, first- or second-order shape function; second-order inverse composition through the
// 6x6 lifted warp matrix of Gao et al. (Opt. Lasers Eng. 2015).
//
// For a subset of n pixels with local coordinates (dx, dy) about its centre, reference values f,
// f~ = f - mean(f), |f~| = sqrt(sum f~^2), and the current image g sampled at W(dx, dy; p):
//   C(p) = sum (f~ / |f~| - g~ / |g~|)^2,
//   dp   = -H^-1 sum J^T (f~ - |f~| / |g~| g~),  J = grad f . dW/dp at p = 0,  H = sum J^T J,
//   W(p) <- W(p) o W(dp)^-1.
// J and H depend on the reference only, so they are built once per point; each iteration costs one
// pass over the subset, which accumulates sum g, sum g^2, sum f~ g and sum J g (since sum f~ = 0,
// sum J g~ = sum J g - mean(g) sum J), so the residual itself is never stored.
#include "optistrain/refine/icgn.hpp"

#include <omp.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "clones.hpp"
#include "refine/affine_avx512.hpp"
#include "refine/quadratic_avx512.hpp"
#include "threads.hpp"

namespace optistrain::refine {

namespace {

using Mat6 = Eigen::Matrix<double, 6, 6>;

// Warp coefficients: x' = cx + a . phi, y' = cy + b . phi with phi = (1, dx, dy, dx^2, dx dy, dy^2).
struct Warp {
  double a[6], b[6];
};

Warp warp_from_params(const double* p) {  // p in the public layout (see kParams)
  return Warp{{p[0], 1.0 + p[2], p[3], 0.5 * p[6], p[7], 0.5 * p[8]},
              {p[1], p[4], 1.0 + p[5], 0.5 * p[9], p[10], 0.5 * p[11]}};
}

void params_from_warp(const Warp& w, double* p) {
  p[0] = w.a[0], p[1] = w.b[0];
  p[2] = w.a[1] - 1.0, p[3] = w.a[2], p[4] = w.b[1], p[5] = w.b[2] - 1.0;
  p[6] = 2.0 * w.a[3], p[7] = w.a[4], p[8] = 2.0 * w.a[5];
  p[9] = 2.0 * w.b[3], p[10] = w.b[4], p[11] = 2.0 * w.b[5];
}

// Lifted matrix acting on (dx^2, dx dy, dy^2, dx, dy, 1) (Gao et al. 2015): exact for affine warps,
// third- and fourth-order terms dropped for quadratic ones.
Mat6 lifted(const Warp& w) {
  const double *a = w.a, *b = w.b;  // a[0] + a[1] dx + a[2] dy + a[3] dx^2 + a[4] dx dy + a[5] dy^2
  Mat6 m;
  m << a[1] * a[1] + 2 * a[0] * a[3], 2 * a[1] * a[2] + 2 * a[0] * a[4], a[2] * a[2] + 2 * a[0] * a[5],
      2 * a[0] * a[1], 2 * a[0] * a[2], a[0] * a[0],
      a[1] * b[1] + a[0] * b[3] + b[0] * a[3], a[1] * b[2] + a[2] * b[1] + a[0] * b[4] + b[0] * a[4],
      a[2] * b[2] + a[0] * b[5] + b[0] * a[5], a[0] * b[1] + b[0] * a[1], a[0] * b[2] + b[0] * a[2], a[0] * b[0],
      b[1] * b[1] + 2 * b[0] * b[3], 2 * b[1] * b[2] + 2 * b[0] * b[4], b[2] * b[2] + 2 * b[0] * b[5],
      2 * b[0] * b[1], 2 * b[0] * b[2], b[0] * b[0],
      a[3], a[4], a[5], a[1], a[2], a[0],
      b[3], b[4], b[5], b[1], b[2], b[0],
      0, 0, 0, 0, 0, 1;
  return m;
}

Warp from_lifted(const Mat6& m) {
  return Warp{{m(3, 5), m(3, 3), m(3, 4), m(3, 0), m(3, 1), m(3, 2)},
              {m(4, 5), m(4, 3), m(4, 4), m(4, 0), m(4, 1), m(4, 2)}};
}

// Per-thread scratch, sized once for the largest subset: nothing is allocated inside the loop.
template <int P>
struct Scratch {
  std::vector<double> ft;  // n: f~
  std::vector<double> J;   // P x n: steepest-descent images, one plane per parameter (SIMD-friendly)
  explicit Scratch(std::size_t n) : ft(n), J(n * P) {}
};

// Subset geometry: N x N pixels with top-left (x0, y0) in ref's pixels; local coordinates
// dx = dx0 + j, dx0 = (the top-left's image column) - cx; the centre (cx, cy) in image coordinates.
struct Subset {
  int N, x0, y0;
  double cx, cy, dx0, dy0;
};

// The generic kernels, for any number of parameters P, straight from the definitions: the build
// uses them for the second-order shape (P = 12) where the CPU lacks AVX-512 (elsewhere
// quadratic_avx512.cpp's moment passes run); the affine shape (P = 6) has the faster moment
// kernels below, which tests/test_refine.py checks against a literal implementation.
// Builds f~ (returns sum f~^2), J, the lower triangle of H and the sums of J and J f~ over the subset.
template <int P>
inline __attribute__((always_inline)) double prepare_impl(const ImageView& ref, const Subset& q, double* ft,
                                                          double* J, double* H, double* sJ, double* sJf) {
  constexpr int half = P / 2;
  const int N = q.N, n = N * N;
  double sum_f = 0.0;
  for (int i = 0; i < N; ++i) {
    const float* r = ref.row(q.y0 + i) + q.x0;
    for (int j = 0; j < N; ++j) sum_f += r[j];
  }
  const double fm = sum_f / n;
  double ff = 0.0, h[P * P] = {}, s1[P] = {}, s2[P] = {};
  for (int i = 0; i < N; ++i) {
    const int y = q.y0 + i;
    const float* r = ref.row(y) + q.x0;
    const float *rm1 = ref.row(y - 1) + q.x0, *rm2 = ref.row(y - 2) + q.x0;
    const float *rp1 = ref.row(y + 1) + q.x0, *rp2 = ref.row(y + 2) + q.x0;
    const double dy = q.dy0 + i;
    const int k0 = i * N;
    // The sums' order is fixed by the build, never by the thread count.
#pragma omp simd reduction(+ : ff, h[:P * P], s1[:P], s2[:P])
    for (int j = 0; j < N; ++j) {
      const int k = k0 + j;
      const double f = r[j] - fm;
      ft[k] = f;
      ff += f * f;
      const double gx = (r[j - 2] - 8.0 * r[j - 1] + 8.0 * r[j + 1] - r[j + 2]) * (1.0 / 12.0);
      const double gy = (rm2[j] - 8.0 * rm1[j] + 8.0 * rp1[j] - rp2[j]) * (1.0 / 12.0);
      const double dx = q.dx0 + j;
      const double phi[6] = {1.0, dx, dy, 0.5 * dx * dx, dx * dy, 0.5 * dy * dy};
      double Jk[P];
      for (int m = 0; m < half; ++m) Jk[m] = gx * phi[m], Jk[half + m] = gy * phi[m];
      for (int a = 0; a < P; ++a) {
        J[static_cast<std::size_t>(a) * n + k] = Jk[a];
        s1[a] += Jk[a];
        s2[a] += Jk[a] * f;
        for (int b = 0; b <= a; ++b) h[a * P + b] += Jk[a] * Jk[b];
      }
    }
  }
  for (int m = 0; m < P * P; ++m) H[m] = h[m];
  for (int m = 0; m < P; ++m) sJ[m] = s1[m], sJf[m] = s2[m];
  return ff;
}

// One pass over the warped subset: sums[0..2] = sum g, sum g^2, sum f~ g; sums[3..] = sum J g.
// Returns false when a sample's 4x4 B-spline kernel leaves the current image.
template <int P>
inline __attribute__((always_inline)) bool sample_impl(const BSplineImage& cur, const Subset& q, const Warp& w,
                                                       const double* ft, const double* J, double* sums) {
  const int N = q.N, n = N * N;
  const float* c = cur.coefficients();
  const std::ptrdiff_t cw = cur.width();
  if (P == 6) {  // affine: the warped subset is a parallelogram, inside iff its corners are
    const double e = N - 1;
    for (int corner = 0; corner < 4; ++corner) {
      const double dx = q.dx0 + (corner & 1) * e, dy = q.dy0 + (corner >> 1) * e;
      if (!cur.inside(q.cx + w.a[0] + w.a[1] * dx + w.a[2] * dy, q.cy + w.b[0] + w.b[1] * dx + w.b[2] * dy))
        return false;
    }
  }
  double sg = 0.0, sgg = 0.0, sfg = 0.0, sJg[P] = {};
  int outside = 0;
  for (int i = 0, k = 0; i < N; ++i) {
    const double dy = q.dy0 + i;
    const double xr = q.cx + w.a[0] + w.a[2] * dy, yr = q.cy + w.b[0] + w.b[2] * dy;
    const int k0 = k;
    k += N;
    // The sums' order is fixed by the build, never by the thread count.
#pragma omp simd reduction(+ : sg, sgg, sfg, sJg[:P]) reduction(| : outside)
    for (int j = 0; j < N; ++j) {
      const int kk = k0 + j;
      const double dx = q.dx0 + j;
      double xw = xr + w.a[1] * dx, yw = yr + w.b[1] * dx;
      if (P == 12) {
        const double xx = dx * dx, xy = dx * dy, yy = dy * dy;
        xw += w.a[3] * xx + w.a[4] * xy + w.a[5] * yy;
        yw += w.b[3] * xx + w.b[4] * xy + w.b[5] * yy;
        const bool in = cur.inside(xw, yw);
        outside |= !in;
        xw = in ? xw : cur.origin_x() + 1.0, yw = in ? yw : cur.origin_y() + 1.0;  // a safe read; the pass is discarded anyway
      }
      const int ix = static_cast<int>(xw), iy = static_cast<int>(yw);  // floor: both are >= 1 here
      double wx[4], wy[4];
      bspline_weights(xw - ix, wx);
      bspline_weights(yw - iy, wy);
      const double g = bspline_kernel(c + cur.offset(ix - 1, iy - 1), cw, wx, wy);
      sg += g;
      sgg += g * g;
      sfg += ft[kk] * g;
      for (int m = 0; m < P; ++m) sJg[m] += J[static_cast<std::size_t>(m) * n + kk] * g;
    }
  }
  if (outside) return false;
  sums[0] = sg, sums[1] = sgg, sums[2] = sfg;
  for (int m = 0; m < P; ++m) sums[3 + m] = sJg[m];
  return true;
}

// The affine case, which is the default and the hot path, by moments: J = (gx, gx dx, gx dy, gy,
// gy dx, gy dy), so every entry of H = sum J J^T is a moment sum w * {1, dx, dy, dx^2, dx dy, dy^2}
// of one of the three gradient products w = gx gx, gx gy, gy gy, and sum J, sum J f and (in the
// sampling pass) sum J g are moments {1, dx, dy} of gx, gy times 1, f or g. dy is constant along a
// subset row, so each row accumulates only the dx moments (a few scalar sums the compiler keeps in
// vector registers) and the dy factors are applied once per row. Only gx and gy are stored.
struct Moments {  // of one weight w over the subset: sum w, w dx, w dy, w dx^2, w dx dy, w dy^2
  double m[6] = {};
  void add_row(double dy, double s0, double s1, double s2) {
    m[0] += s0, m[1] += s1, m[2] += dy * s0, m[3] += s2, m[4] += dy * s1, m[5] += dy * dy * s0;
  }
};

// The lower triangle of H, sum J and sum J f~ from the reference pass's moments (layout of
// detail::prepare_affine_avx512).
inline void affine_from_moments(const double* m, double* H, double* sJ, double* sJf) {
  // phi_i phi_j for phi = (1, dx, dy) as an index into the moments {1, dx, dy, dx^2, dx dy, dy^2}
  static constexpr int prod[3][3] = {{0, 1, 2}, {1, 3, 4}, {2, 4, 5}};
  for (int a = 0; a < 6; ++a)
    for (int b = 0; b <= a; ++b) {
      const double* w = m + (a < 3 ? 0 : (b < 3 ? 6 : 12));  // a >= b: (gx, gx), (gy, gx) or (gy, gy)
      H[a * 6 + b] = w[prod[a % 3][b % 3]];
    }
  for (int k = 0; k < 6; ++k) sJ[k] = m[18 + k], sJf[k] = m[24 + k];
}

inline __attribute__((always_inline)) double prepare_affine_impl(const ImageView& ref, const Subset& q, double* ft,
                                                                 double* gxs, double* gys, double* H, double* sJ,
                                                                 double* sJf) {
  const int N = q.N, n = N * N;
  double sum_f = 0.0;
  for (int i = 0; i < N; ++i) {
    const float* r = ref.row(q.y0 + i) + q.x0;
    // In SIMD lanes, not one serial chain of N^2 dependent additions (15 % of this function);
    // the order is fixed by the build, never by the thread count.
#pragma omp simd reduction(+ : sum_f)
    for (int j = 0; j < N; ++j) sum_f += r[j];
  }
  const double fm = sum_f / n;
  double ff = 0.0;
  Moments xx, xy, yy;                              // gradient products
  double gx1[3] = {}, gy1[3] = {}, gxf[3] = {}, gyf[3] = {};  // {1, dx, dy} moments of gx, gy, gx f, gy f
  for (int i = 0; i < N; ++i) {
    const int y = q.y0 + i;
    const float* r = ref.row(y) + q.x0;
    const float *rm1 = ref.row(y - 1) + q.x0, *rm2 = ref.row(y - 2) + q.x0;
    const float *rp1 = ref.row(y + 1) + q.x0, *rp2 = ref.row(y + 2) + q.x0;
    const double dy = q.dy0 + i;
    const int k0 = i * N;
    double sff = 0.0, a0 = 0.0, a1 = 0.0, a2 = 0.0, b0 = 0.0, b1 = 0.0, b2 = 0.0, c0 = 0.0, c1 = 0.0, c2 = 0.0;
    double x0 = 0.0, x1 = 0.0, y0 = 0.0, y1 = 0.0, xf0 = 0.0, xf1 = 0.0, yf0 = 0.0, yf1 = 0.0;
    // The sums' order is fixed by the build, never by the thread count.
#pragma omp simd reduction(+ : sff, a0, a1, a2, b0, b1, b2, c0, c1, c2, x0, x1, y0, y1, xf0, xf1, yf0, yf1)
    for (int j = 0; j < N; ++j) {
      const double f = r[j] - fm;
      const double gx = (r[j - 2] - 8.0 * r[j - 1] + 8.0 * r[j + 1] - r[j + 2]) * (1.0 / 12.0);
      const double gy = (rm2[j] - 8.0 * rm1[j] + 8.0 * rp1[j] - rp2[j]) * (1.0 / 12.0);
      const double dx = q.dx0 + j;
      ft[k0 + j] = f, gxs[k0 + j] = gx, gys[k0 + j] = gy;
      sff += f * f;
      const double wxx = gx * gx, wxy = gx * gy, wyy = gy * gy;
      a0 += wxx, a1 += wxx * dx, a2 += wxx * dx * dx;
      b0 += wxy, b1 += wxy * dx, b2 += wxy * dx * dx;
      c0 += wyy, c1 += wyy * dx, c2 += wyy * dx * dx;
      x0 += gx, x1 += gx * dx, y0 += gy, y1 += gy * dx;
      xf0 += gx * f, xf1 += gx * f * dx, yf0 += gy * f, yf1 += gy * f * dx;
    }
    ff += sff;
    xx.add_row(dy, a0, a1, a2), xy.add_row(dy, b0, b1, b2), yy.add_row(dy, c0, c1, c2);
    gx1[0] += x0, gx1[1] += x1, gx1[2] += dy * x0;
    gy1[0] += y0, gy1[1] += y1, gy1[2] += dy * y0;
    gxf[0] += xf0, gxf[1] += xf1, gxf[2] += dy * xf0;
    gyf[0] += yf0, gyf[1] += yf1, gyf[2] += dy * yf0;
  }
  double m[30];  // in detail::prepare_affine_avx512's layout
  for (int k = 0; k < 6; ++k) m[k] = xx.m[k], m[6 + k] = xy.m[k], m[12 + k] = yy.m[k];
  for (int k = 0; k < 3; ++k) m[18 + k] = gx1[k], m[21 + k] = gy1[k], m[24 + k] = gxf[k], m[27 + k] = gyf[k];
  affine_from_moments(m, H, sJ, sJf);
  return ff;
}

inline __attribute__((always_inline)) bool sample_affine_impl(const BSplineImage& cur, const Subset& q, const Warp& w,
                                                              const double* ft, const double* gxs, const double* gys,
                                                              double* sums) {
  const int N = q.N;
  const float* c = cur.coefficients();
  const std::ptrdiff_t cw = cur.width();
  const double e = N - 1;  // the warped subset is a parallelogram, inside iff its corners are
  for (int corner = 0; corner < 4; ++corner) {
    const double dx = q.dx0 + (corner & 1) * e, dy = q.dy0 + (corner >> 1) * e;
    if (!cur.inside(q.cx + w.a[0] + w.a[1] * dx + w.a[2] * dy, q.cy + w.b[0] + w.b[1] * dx + w.b[2] * dy))
      return false;
  }
  double sg = 0.0, sgg = 0.0, sfg = 0.0, jx[3] = {}, jy[3] = {};
  for (int i = 0; i < N; ++i) {
    const double dy = q.dy0 + i;
    const double xr = q.cx + w.a[0] + w.a[2] * dy, yr = q.cy + w.b[0] + w.b[2] * dy;
    const int k0 = i * N;
    double rg = 0.0, rgg = 0.0, rfg = 0.0, x0 = 0.0, x1 = 0.0, y0 = 0.0, y1 = 0.0;
#pragma omp simd reduction(+ : rg, rgg, rfg, x0, x1, y0, y1)
    for (int j = 0; j < N; ++j) {
      const double dx = q.dx0 + j;
      const double xw = xr + w.a[1] * dx, yw = yr + w.b[1] * dx;
      const int ix = static_cast<int>(xw), iy = static_cast<int>(yw);  // floor: both are >= 1 here
      // The 4 x 4 taps in single precision (16 lanes per AVX-512 vector): their rounding, ~1e-5 GL,
      // is far below any image noise; positions and sums stay in double.
      float wx[4], wy[4];
      bspline_weights(static_cast<float>(xw - ix), wx);
      bspline_weights(static_cast<float>(yw - iy), wy);
      const double g = bspline_kernel(c + cur.offset(ix - 1, iy - 1), cw, wx, wy);
      rg += g, rgg += g * g, rfg += ft[k0 + j] * g;
      const double gxg = gxs[k0 + j] * g, gyg = gys[k0 + j] * g;
      x0 += gxg, x1 += gxg * dx, y0 += gyg, y1 += gyg * dx;
    }
    sg += rg, sgg += rgg, sfg += rfg;
    jx[0] += x0, jx[1] += x1, jx[2] += dy * x0;
    jy[0] += y0, jy[1] += y1, jy[2] += dy * y0;
  }
  sums[0] = sg, sums[1] = sgg, sums[2] = sfg;
  for (int m = 0; m < 3; ++m) sums[3 + m] = jx[m], sums[6 + m] = jy[m];
  return true;
}

// The hot loops, compiled for AVX-512, AVX2 and the baseline and dispatched at run time.
OPTISTRAIN_CLONES double prepare6_portable(const ImageView& ref, const Subset& q, double* ft, double* J, double* H,
                                           double* sJ, double* sJf) {
  const std::size_t n = static_cast<std::size_t>(q.N) * q.N;
  return prepare_affine_impl(ref, q, ft, J, J + n, H, sJ, sJf);  // J holds the gx and gy planes
}
// The affine reference pass: by detail::prepare_affine_avx512 where the CPU has AVX-512, else by
// the portable loop (the same sums, in another order).
double prepare6(const ImageView& ref, const Subset& q, double* ft, double* J, double* H, double* sJ, double* sJf) {
  if (!detail::have_avx512()) return prepare6_portable(ref, q, ft, J, H, sJ, sJf);
  const std::size_t n = static_cast<std::size_t>(q.N) * q.N;
  double m[30];
  const double ff =
      detail::prepare_affine_avx512(ref.row(q.y0) + q.x0, ref.stride, q.N, q.dx0, q.dy0, ft, J, J + n, m);
  affine_from_moments(m, H, sJ, sJf);
  return ff;
}
OPTISTRAIN_CLONES double prepare12_portable(const ImageView& ref, const Subset& q, double* ft, double* J, double* H,
                                            double* sJ, double* sJf) {
  return prepare_impl<12>(ref, q, ft, J, H, sJ, sJf);
}

// The lower triangle of the 12 x 12 H, sum J and sum J f~ from detail::prepare_quadratic_avx512's
// moments: J = (gx phi, gy phi), phi_m = c_m dx^p_m dy^q_m.
inline void quadratic_from_moments(const double* m, double* H, double* sJ, double* sJf) {
  static constexpr int px[6] = {0, 1, 0, 2, 1, 0}, qy[6] = {0, 0, 1, 0, 1, 2};
  static constexpr double c[6] = {1.0, 1.0, 1.0, 0.5, 1.0, 0.5};
  using detail::monomial;
  for (int a = 0; a < 12; ++a) {
    const int i = a % 6;
    for (int b = 0; b <= a; ++b) {
      const int j = b % 6;
      const int w = a < 6 ? 0 : (b < 6 ? 1 : 2);  // a >= b: (gx, gx), (gy, gx) or (gy, gy)
      H[a * 12 + b] = c[i] * c[j] * m[detail::kQuadWeights + detail::kMonomials * w + monomial(px[i] + px[j], qy[i] + qy[j])];
    }
    const int g = a < 6 ? 0 : detail::kMonomials2;  // gx or gy
    sJ[a] = c[i] * m[detail::kQuadGx + g + monomial(px[i], qy[i])];
    sJf[a] = c[i] * m[detail::kQuadGxF + g + monomial(px[i], qy[i])];
  }
}

// The quadratic reference pass: by detail::prepare_quadratic_avx512 where the CPU has AVX-512 (J
// then holds only the gx and gy planes), else by the generic loop.
double prepare12(const ImageView& ref, const Subset& q, double* ft, double* J, double* H, double* sJ, double* sJf) {
  if (!detail::have_avx512()) return prepare12_portable(ref, q, ft, J, H, sJ, sJf);
  const std::size_t n = static_cast<std::size_t>(q.N) * q.N;
  double m[detail::kQuadMoments];
  const double ff =
      detail::prepare_quadratic_avx512(ref.row(q.y0) + q.x0, ref.stride, q.N, q.dx0, q.dy0, ft, J, J + n, m);
  quadratic_from_moments(m, H, sJ, sJf);
  return ff;
}
OPTISTRAIN_CLONES bool sample6_portable(const BSplineImage& cur, const Subset& q, const Warp& w, const double* ft,
                                        const double* J, double* sums) {
  const std::size_t n = static_cast<std::size_t>(q.N) * q.N;
  return sample_affine_impl(cur, q, w, ft, J, J + n, sums);
}
// The affine sampling pass: by detail::sample_affine_avx512 where the CPU has AVX-512 (about 4x
// faster: the portable loop is not vectorised), else by the portable loop.
bool sample6(const BSplineImage& cur, const Subset& q, const Warp& w, const double* ft, const double* J,
             double* sums) {
  if (!detail::have_avx512()) return sample6_portable(cur, q, w, ft, J, sums);
  const double e = q.N - 1;  // the warped subset is a parallelogram, inside iff its corners are
  for (int corner = 0; corner < 4; ++corner) {
    const double dx = q.dx0 + (corner & 1) * e, dy = q.dy0 + (corner >> 1) * e;
    if (!cur.inside(q.cx + w.a[0] + w.a[1] * dx + w.a[2] * dy, q.cy + w.b[0] + w.b[1] * dx + w.b[2] * dy))
      return false;
  }
  const std::size_t n = static_cast<std::size_t>(q.N) * q.N;
  const detail::AffinePass pass{cur.coefficients(), cur.width(),   cur.origin_x(), cur.origin_y(), q.N,
                                q.dx0,              q.dy0,         q.cx + w.a[0],  q.cy + w.b[0],  w.a[1],
                                w.a[2],             w.b[1],        w.b[2],         ft,             J,
                                J + n};
  detail::sample_affine_avx512(pass, sums);
  return true;
}
OPTISTRAIN_CLONES bool sample12_portable(const BSplineImage& cur, const Subset& q, const Warp& w, const double* ft,
                                         const double* J, double* sums) {
  return sample_impl<12>(cur, q, w, ft, J, sums);
}
// The quadratic sampling pass: by detail::sample_quadratic_avx512 where the CPU has AVX-512, else
// by the generic loop.
bool sample12(const BSplineImage& cur, const Subset& q, const Warp& w, const double* ft, const double* J,
              double* sums) {
  if (!detail::have_avx512()) return sample12_portable(cur, q, w, ft, J, sums);
  const std::size_t n = static_cast<std::size_t>(q.N) * q.N;
  const detail::QuadraticPass pass{cur.coefficients(), cur.width(), cur.height(), cur.origin_x(), cur.origin_y(),
                                   q.N, q.dx0, q.dy0, q.cx + w.a[0], q.cy + w.b[0],
                                   {w.a[1], w.a[2], w.a[3], w.a[4], w.a[5]}, {w.b[1], w.b[2], w.b[3], w.b[4], w.b[5]},
                                   ft, J, J + n};
  return detail::sample_quadratic_avx512(pass, sums);
}

template <int P>
Outcome refine_one(const ImageView& ref, const BSplineImage& cur, double cx, double cy, const double* seed,
                   const Settings& s, Scratch<P>& w, double* params, std::int32_t* iterations, double* zncc_out) {
  using VecP = Eigen::Matrix<double, P, 1>;
  using MatP = Eigen::Matrix<double, P, P, Eigen::RowMajor>;
  constexpr int half = P / 2;  // shape terms per displacement component
  const int N = s.block, n = N * N;  // validate() keeps N <= 46340, so n fits an int
  *iterations = 0;
  *zncc_out = 0.0;
  // Beyond +-2^30 px no subset is inside any image, and the int conversion below would overflow.
  if (!(std::abs(cx) < 0x1p30 && std::abs(cy) < 0x1p30)) return Outcome::outside;
  Subset q;
  q.N = N, q.cx = cx, q.cy = cy;
  q.x0 = static_cast<int>(std::floor(cx - 0.5 * (N - 1) + 0.5));
  q.y0 = static_cast<int>(std::floor(cy - 0.5 * (N - 1) + 0.5));
  q.dx0 = q.x0 - cx, q.dy0 = q.y0 - cy;
  // ref holds the same rectangle of the reference image as cur's coefficients (the whole image,
  // or a crop of it starting at cur's origin): from here on x0, y0 index ref's pixels.
  q.x0 -= cur.origin_x(), q.y0 -= cur.origin_y();
  if (q.x0 < 2 || q.y0 < 2 || static_cast<std::int64_t>(q.x0) + N + 2 > ref.width ||
      static_cast<std::int64_t>(q.y0) + N + 2 > ref.height)
    return Outcome::outside;

  MatP H;
  VecP sum_J, sum_Jf;
  const double ff = P == 6 ? prepare6(ref, q, w.ft.data(), w.J.data(), H.data(), sum_J.data(), sum_Jf.data())
                           : prepare12(ref, q, w.ft.data(), w.J.data(), H.data(), sum_J.data(), sum_Jf.data());
  if (!(ff > 0.0) || !std::isfinite(ff) || ff <= n * s.min_std * s.min_std) return Outcome::low_texture;
  const double df = std::sqrt(ff);
  // prepare filled the lower triangle of the row-major H
  const Eigen::LDLT<MatP, Eigen::Lower> solver(H);
  if (solver.info() != Eigen::Success || !solver.isPositive() ||
      !(solver.vectorD().minCoeff() > 1e-12 * solver.vectorD().maxCoeff()))
    return Outcome::low_texture;

  double p[kParams];
  std::copy(seed, seed + kParams, p);
  if (P == 6) std::fill(p + 6, p + kParams, 0.0);
  Warp warp = warp_from_params(p);
  const double h = 0.5 * (N - 1);  // farthest subset pixel from the centre, per axis
  bool converged = false;
  double sums[3 + P];
  const double min_gg = n * (s.min_std * cur.scale()) * (s.min_std * cur.scale());  // cur's sums carry its scale
  for (int it = 1; it <= s.max_iterations; ++it) {
    *iterations = it;
    const bool in = P == 6 ? sample6(cur, q, warp, w.ft.data(), w.J.data(), sums)
                           : sample12(cur, q, warp, w.ft.data(), w.J.data(), sums);
    if (!in) return Outcome::outside;
    // Non-finite sums (grey levels near the float32 limit in the warped subset): no usable step.
    if (!std::all_of(sums, sums + 3 + P, [](double v) { return std::isfinite(v); })) return Outcome::diverged;
    const double gm = sums[0] / n, gg = sums[1] - n * gm * gm;
    if (!(gg > 0.0) || gg <= min_gg) return Outcome::low_texture;
    const double dg = std::sqrt(gg);
    *zncc_out = sums[2] / (df * dg);
    const double scale = df / dg;
    const VecP b = sum_Jf - scale * (Eigen::Map<const VecP>(sums + 3) - gm * sum_J);
    const VecP dq = -solver.solve(b);
    if (!dq.allFinite()) return Outcome::diverged;
    // dq in the Jacobian's order: (u, ux, uy[, uxx, uxy, uyy], v, vx, vy[, ...]).
    double dp[kParams] = {dq[0], dq[half], dq[1], dq[2], dq[half + 1], dq[half + 2], 0, 0, 0, 0, 0, 0};
    if (P == 12) {
      dp[6] = dq[3], dp[7] = dq[4], dp[8] = dq[5], dp[9] = dq[half + 3], dp[10] = dq[half + 4], dp[11] = dq[half + 5];
    }
    const Mat6 inc = lifted(warp_from_params(dp));
    warp = from_lifted(lifted(warp) * inc.inverse());
    double norm2 = dp[0] * dp[0] + dp[1] * dp[1];
    for (int m = 2; m < 6; ++m) norm2 += h * h * dp[m] * dp[m];
    for (int m = 6; m < 12; ++m) norm2 += 0.25 * h * h * h * h * dp[m] * dp[m];
    if (!(norm2 < 1e6)) return Outcome::diverged;
    if (norm2 < s.tolerance * s.tolerance) {
      converged = true;
      break;
    }
  }
  double result[kParams];
  params_from_warp(warp, result);
  if (P == 6) std::fill(result + 6, result + kParams, 0.0);
  if (!converged || !std::all_of(result, result + kParams, [](double v) { return std::isfinite(v); }) ||
      std::hypot(result[0] - seed[0], result[1] - seed[1]) > s.max_shift || *zncc_out < s.min_zncc)
    return Outcome::diverged;
  for (int m = 2; m < 6; ++m)
    if (std::abs(result[m]) > s.max_gradient) return Outcome::diverged;
  std::copy(result, result + kParams, params);
  return Outcome::converged;
}

template <int P>
void refine_all(const ImageView& ref, const BSplineImage& cur, const double* centres, const double* seeds,
                const std::uint8_t* active, std::size_t n, const Settings& s, Results out) {
  const int threads = thread_count(s.threads);
#pragma omp parallel num_threads(threads)
  {
    Scratch<P> scratch(static_cast<std::size_t>(s.block) * s.block);
#pragma omp for schedule(dynamic, 16)
    for (std::ptrdiff_t i = 0; i < static_cast<std::ptrdiff_t>(n); ++i) {
      const double* seed = seeds + i * kParams;
      double* params = out.params + i * kParams;
      std::copy(seed, seed + kParams, params);
      if (P == 6) std::fill(params + 6, params + kParams, 0.0);
      if (active && !active[i]) {
        out.iterations[i] = 0, out.zncc[i] = 0.0, out.outcome[i] = static_cast<std::uint8_t>(Outcome::skipped);
        continue;
      }
      const Outcome o = refine_one<P>(ref, cur, centres[2 * i], centres[2 * i + 1], seed, s, scratch, params,
                                      &out.iterations[i], &out.zncc[i]);
      out.outcome[i] = static_cast<std::uint8_t>(o);
    }
  }
}

}  // namespace

void validate(const Settings& s) {
  auto require = [](bool ok, const char* what, double got) {
    if (!ok) throw std::invalid_argument(std::string("refine settings: ") + what + ", got " + std::to_string(got));
  };
  require(s.block >= 3 && s.block <= kMaxBlock, "block must be >= 3 and <= 46340", s.block);
  require(s.shape == Shape::affine || s.shape == Shape::quadratic, "shape must be affine or quadratic",
          static_cast<int>(s.shape));
  require(std::isfinite(s.tolerance) && s.tolerance >= 0.0, "tolerance must be finite and >= 0", s.tolerance);
  require(s.max_iterations >= 1, "max_iterations must be >= 1", s.max_iterations);
  require(std::isfinite(s.min_std) && s.min_std >= 0.0, "min_std must be finite and >= 0", s.min_std);
  require(!std::isnan(s.max_shift) && s.max_shift >= 0.0, "max_shift must be >= 0", s.max_shift);
  require(!std::isnan(s.max_gradient) && s.max_gradient >= 0.0, "max_gradient must be >= 0", s.max_gradient);
  require(!std::isnan(s.min_zncc), "min_zncc must be a number", s.min_zncc);
  require(s.threads >= 0, "threads must be >= 0 (0: OpenMP default)", s.threads);
}

void refine_points(const ImageView& ref, const BSplineImage& cur, const double* centres, const double* seeds,
                   const std::uint8_t* active, std::size_t n, const Settings& s, Results out) {
  validate(s);
  if (s.shape == Shape::quadratic)
    refine_all<12>(ref, cur, centres, seeds, active, n, s, out);
  else
    refine_all<6>(ref, cur, centres, seeds, active, n, s, out);
}

}  // namespace optistrain::refine
