// AVX-512 passes of second-order IC-GN (quadratic_avx512.hpp). Like the affine ones, each subset
// row accumulates only its dx moments (dy is constant along it) in vector registers and applies
// the dy powers once per row; the totals stay in vectors until the subset's end. Sums are in
// double, in an order fixed by the build (never by the thread count); the 4 x 4 B-spline taps are
// in single precision (bspline_avx512.hpp), as in the affine pass.
#include "quadratic_avx512.hpp"

#include <algorithm>

#include "bspline_avx512.hpp"

namespace optistrain::refine::detail {

#ifdef OPTISTRAIN_HAVE_AVX512_PASS

using namespace avx512;

namespace {

// Lanes whose position lies in [lo, hi) on both axes (NaN: outside).
OPTISTRAIN_AVX512 inline __mmask8 within(__m512d x, __m512d y, __m512d xlo, __m512d xhi, __m512d ylo, __m512d yhi) {
  return static_cast<__mmask8>(_mm512_cmp_pd_mask(x, xlo, _CMP_GE_OQ) & _mm512_cmp_pd_mask(x, xhi, _CMP_LT_OQ) &
                               _mm512_cmp_pd_mask(y, ylo, _CMP_GE_OQ) & _mm512_cmp_pd_mask(y, yhi, _CMP_LT_OQ));
}

}  // namespace

OPTISTRAIN_AVX512 double prepare_quadratic_avx512(const float* r, std::ptrdiff_t stride, int N, double dx0,
                                                   double dy0, double* ft, double* gx, double* gy,
                                                   double m[kQuadMoments]) {
  const __m512d lane = _mm512_set_pd(7, 6, 5, 4, 3, 2, 1, 0);
  const __m512d fm = _mm512_set1_pd(subset_mean(r, stride, N));
  const __m512d eight = _mm512_set1_pd(8.0), twelfth = _mm512_set1_pd(1.0 / 12.0);
  __m512d M[kQuadMoments + 1];  // the moments, then sum ft^2
  for (auto& v : M) v = _mm512_setzero_pd();
  for (int i = 0; i < N; ++i) {
    const float* row = r + i * stride;
    // this row's dx moments: per weight (gx gx, gx gy, gy gy) dx^0..4, then gx, gy, gx ft, gy ft
    // dx^0..2, then ft^2
    __m512d R[28];
    for (auto& v : R) v = _mm512_setzero_pd();
    for (int j = 0; j < N; j += 8) {
      const __mmask8 k = N - j >= 8 ? __mmask8(0xFF) : __mmask8((1u << (N - j)) - 1);
      const __m512d f = _mm512_maskz_sub_pd(k, load8(row + j, k), fm);
      // (r[j-2] - 8 r[j-1] + 8 r[j+1] - r[j+2]) / 12 along the row, then down the column
      const __m512d gxv = _mm512_mul_pd(
          _mm512_sub_pd(_mm512_fmadd_pd(eight, load8(row + j + 1, k),
                                        _mm512_fnmadd_pd(eight, load8(row + j - 1, k), load8(row + j - 2, k))),
                        load8(row + j + 2, k)),
          twelfth);
      const __m512d gyv = _mm512_mul_pd(
          _mm512_sub_pd(_mm512_fmadd_pd(eight, load8(row + j + stride, k),
                                        _mm512_fnmadd_pd(eight, load8(row + j - stride, k),
                                                         load8(row + j - 2 * stride, k))),
                        load8(row + j + 2 * stride, k)),
          twelfth);
      _mm512_mask_storeu_pd(ft + i * N + j, k, f);
      _mm512_mask_storeu_pd(gx + i * N + j, k, gxv);
      _mm512_mask_storeu_pd(gy + i * N + j, k, gyv);
      const __m512d dx = _mm512_add_pd(_mm512_set1_pd(dx0), _mm512_add_pd(_mm512_set1_pd(j), lane));
      const __m512d dx2 = _mm512_mul_pd(dx, dx), dx3 = _mm512_mul_pd(dx2, dx), dx4 = _mm512_mul_pd(dx2, dx2);
      const __m512d w[3] = {_mm512_mul_pd(gxv, gxv), _mm512_mul_pd(gxv, gyv), _mm512_mul_pd(gyv, gyv)};
      for (int a = 0; a < 3; ++a) {
        __m512d* o = R + 5 * a;
        o[0] = _mm512_add_pd(o[0], w[a]);
        o[1] = _mm512_fmadd_pd(w[a], dx, o[1]);
        o[2] = _mm512_fmadd_pd(w[a], dx2, o[2]);
        o[3] = _mm512_fmadd_pd(w[a], dx3, o[3]);
        o[4] = _mm512_fmadd_pd(w[a], dx4, o[4]);
      }
      const __m512d v[4] = {gxv, gyv, _mm512_mul_pd(gxv, f), _mm512_mul_pd(gyv, f)};
      for (int b = 0; b < 4; ++b) {
        __m512d* o = R + 15 + 3 * b;
        o[0] = _mm512_add_pd(o[0], v[b]);
        o[1] = _mm512_fmadd_pd(v[b], dx, o[1]);
        o[2] = _mm512_fmadd_pd(v[b], dx2, o[2]);
      }
      R[27] = _mm512_fmadd_pd(f, f, R[27]);
    }
    // the row's dx moments into the subset's, times the powers of its dy
    const double dy = dy0 + i;
    const __m512d dyq[5] = {_mm512_set1_pd(1.0), _mm512_set1_pd(dy), _mm512_set1_pd(dy * dy),
                            _mm512_set1_pd(dy * dy * dy), _mm512_set1_pd(dy * dy * dy * dy)};
    for (int a = 0; a < 3; ++a)
      for (int p = 0; p <= 4; ++p)
        for (int q = 0; p + q <= 4; ++q) {
          __m512d& o = M[kQuadWeights + kMonomials * a + monomial(p, q)];
          o = _mm512_fmadd_pd(dyq[q], R[5 * a + p], o);
        }
    for (int b = 0; b < 4; ++b)
      for (int p = 0; p <= 2; ++p)
        for (int q = 0; p + q <= 2; ++q) {
          __m512d& o = M[kQuadGx + kMonomials2 * b + monomial(p, q)];
          o = _mm512_fmadd_pd(dyq[q], R[15 + 3 * b + p], o);
        }
    M[kQuadMoments] = _mm512_add_pd(M[kQuadMoments], R[27]);
  }
  for (int q = 0; q < kQuadMoments; ++q) m[q] = _mm512_reduce_add_pd(M[q]);
  return _mm512_reduce_add_pd(M[kQuadMoments]);
}

OPTISTRAIN_AVX512 bool sample_quadratic_avx512(const QuadraticPass& p, double sums[15]) {
  const int N = p.N;
  const __m512d lane = _mm512_set_pd(7, 6, 5, 4, 3, 2, 1, 0);
  // BSplineImage::inside: origin + 1 <= x < origin + width - 2, the same for y
  const __m512d xlo = _mm512_set1_pd(p.ox + 1.0), xhi = _mm512_set1_pd(p.ox + (p.cw - 2.0));
  const __m512d ylo = _mm512_set1_pd(p.oy + 1.0), yhi = _mm512_set1_pd(p.oy + (p.ch - 2.0));
  __m512d sg = _mm512_setzero_pd(), sgg = sg, sfg = sg, jx[6], jy[6];
  for (int m = 0; m < 6; ++m) jx[m] = jy[m] = sg;
  const __m512d dx0 = _mm512_set1_pd(p.dx0), ax2 = _mm512_set1_pd(p.a[2]), by2 = _mm512_set1_pd(p.b[2]);
  for (int i = 0; i < N; ++i) {
    // along the row: x' = xr + (a0 + a3 dy) dx + a2 dx^2, y' likewise
    const double dy = p.dy0 + i;
    const __m512d xr = _mm512_set1_pd(p.x0 + p.a[1] * dy + p.a[4] * dy * dy);
    const __m512d yr = _mm512_set1_pd(p.y0 + p.b[1] * dy + p.b[4] * dy * dy);
    const __m512d ax = _mm512_set1_pd(p.a[0] + p.a[3] * dy), by = _mm512_set1_pd(p.b[0] + p.b[3] * dy);
    const std::ptrdiff_t k0 = static_cast<std::ptrdiff_t>(i) * N;
    __m512d rg = _mm512_setzero_pd(), rgg = rg, rfg = rg, x0 = rg, x1 = rg, x2 = rg, y0 = rg, y1 = rg, y2 = rg;
    for (int j0 = 0; j0 < N; j0 += 16) {
      const int m = std::min(16, N - j0);
      const __mmask16 lanes = m == 16 ? __mmask16(0xFFFF) : __mmask16((1u << m) - 1);
      const __mmask8 klo = static_cast<__mmask8>(lanes), khi = static_cast<__mmask8>(lanes >> 8);
      const __m512d jl = _mm512_add_pd(_mm512_set1_pd(j0), lane);
      const __m512d dxl = _mm512_add_pd(dx0, jl), dxh = _mm512_add_pd(dx0, _mm512_add_pd(jl, _mm512_set1_pd(8)));
      const __m512d xl = _mm512_fmadd_pd(_mm512_fmadd_pd(ax2, dxl, ax), dxl, xr);
      const __m512d xh = _mm512_fmadd_pd(_mm512_fmadd_pd(ax2, dxh, ax), dxh, xr);
      const __m512d yl = _mm512_fmadd_pd(_mm512_fmadd_pd(by2, dxl, by), dxl, yr);
      const __m512d yh = _mm512_fmadd_pd(_mm512_fmadd_pd(by2, dxh, by), dxh, yr);
      // a curved subset is not bounded by its corners: every sample is checked, before any read
      if ((within(xl, yl, xlo, xhi, ylo, yhi) & klo) != klo || (within(xh, yh, xlo, xhi, ylo, yhi) & khi) != khi)
        return false;
      const __m512 g = sample16_at(p.c, p.cw, p.ox, p.oy, lanes, xl, xh, yl, yh);
      const __m512d gl = _mm512_cvtps_pd(_mm512_castps512_ps256(g)), gh = _mm512_cvtps_pd(_mm512_extractf32x8_ps(g, 1));
      const double *ft = p.ft + k0 + j0, *gx = p.gx + k0 + j0, *gy = p.gy + k0 + j0;
      for (int half = 0; half < 2; ++half) {
        const __mmask8 k = half ? khi : klo;
        if (!k) break;
        const __m512d gv = half ? gh : gl, dx = half ? dxh : dxl, dx2 = _mm512_mul_pd(dx, dx);
        const __m512d f = _mm512_maskz_loadu_pd(k, ft + 8 * half);
        const __m512d gxg = _mm512_mul_pd(_mm512_maskz_loadu_pd(k, gx + 8 * half), gv);
        const __m512d gyg = _mm512_mul_pd(_mm512_maskz_loadu_pd(k, gy + 8 * half), gv);
        rg = _mm512_add_pd(rg, gv);
        rgg = _mm512_fmadd_pd(gv, gv, rgg);
        rfg = _mm512_fmadd_pd(f, gv, rfg);
        x0 = _mm512_add_pd(x0, gxg), x1 = _mm512_fmadd_pd(gxg, dx, x1), x2 = _mm512_fmadd_pd(gxg, dx2, x2);
        y0 = _mm512_add_pd(y0, gyg), y1 = _mm512_fmadd_pd(gyg, dx, y1), y2 = _mm512_fmadd_pd(gyg, dx2, y2);
      }
    }
    // the row's dx moments into the subset's: monomials 1, dx, dy, dx^2, dx dy, dy^2
    const __m512d vdy = _mm512_set1_pd(dy), vdy2 = _mm512_set1_pd(dy * dy);
    sg = _mm512_add_pd(sg, rg), sgg = _mm512_add_pd(sgg, rgg), sfg = _mm512_add_pd(sfg, rfg);
    jx[0] = _mm512_add_pd(jx[0], x0), jx[1] = _mm512_add_pd(jx[1], x1), jx[2] = _mm512_fmadd_pd(vdy, x0, jx[2]);
    jx[3] = _mm512_add_pd(jx[3], x2), jx[4] = _mm512_fmadd_pd(vdy, x1, jx[4]), jx[5] = _mm512_fmadd_pd(vdy2, x0, jx[5]);
    jy[0] = _mm512_add_pd(jy[0], y0), jy[1] = _mm512_add_pd(jy[1], y1), jy[2] = _mm512_fmadd_pd(vdy, y0, jy[2]);
    jy[3] = _mm512_add_pd(jy[3], y2), jy[4] = _mm512_fmadd_pd(vdy, y1, jy[4]), jy[5] = _mm512_fmadd_pd(vdy2, y0, jy[5]);
  }
  sums[0] = _mm512_reduce_add_pd(sg), sums[1] = _mm512_reduce_add_pd(sgg), sums[2] = _mm512_reduce_add_pd(sfg);
  // phi = (1, dx, dy, dx^2 / 2, dx dy, dy^2 / 2)
  static constexpr double half_of[6] = {1.0, 1.0, 1.0, 0.5, 1.0, 0.5};
  for (int m = 0; m < 6; ++m) {
    sums[3 + m] = half_of[m] * _mm512_reduce_add_pd(jx[m]);
    sums[9 + m] = half_of[m] * _mm512_reduce_add_pd(jy[m]);
  }
  return true;
}

#else  // no AVX-512 passes on this target: icgn.cpp's portable loops run

double prepare_quadratic_avx512(const float*, std::ptrdiff_t, int, double, double, double*, double*, double*,
                                double*) {
  return 0.0;
}
bool sample_quadratic_avx512(const QuadraticPass&, double*) { return false; }

#endif

}  // namespace optistrain::refine::detail
