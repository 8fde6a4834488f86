// AVX-512 passes of affine IC-GN (affine_avx512.hpp). The sampling pass: 16 samples of a subset
// row at a time through bspline_avx512.hpp's kernel. Both passes keep their sums in vector
// registers across the whole subset and reduce them once at its end; sums are in double, in an
// order fixed by the build (never by the thread count).
#include "affine_avx512.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>

#include "bspline_avx512.hpp"

namespace optistrain::refine::detail {

#ifdef OPTISTRAIN_HAVE_AVX512_PASS

using namespace avx512;

bool have_avx512() {
  static const bool yes = [] {
    // OPTISTRAIN_PORTABLE_KERNELS=1 runs the portable loops instead (to test them on this CPU).
    const char* portable = std::getenv("OPTISTRAIN_PORTABLE_KERNELS");
    if (portable && *portable && std::strcmp(portable, "0") != 0) return false;
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
           __builtin_cpu_supports("avx512bw") && __builtin_cpu_supports("avx512vl") &&
           __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  }();
  return yes;
}

OPTISTRAIN_AVX512 double prepare_affine_avx512(const float* r, std::ptrdiff_t stride, int N, double dx0, double dy0,
                                                double* ft, double* gx, double* gy, double m[30]) {
  const __m512d lane = _mm512_set_pd(7, 6, 5, 4, 3, 2, 1, 0);
  const __m512d fm = _mm512_set1_pd(subset_mean(r, stride, N));
  const __m512d eight = _mm512_set1_pd(8.0), twelfth = _mm512_set1_pd(1.0 / 12.0);
  __m512d M[31];  // the moments m[0..29], then sum ft^2
  for (auto& v : M) v = _mm512_setzero_pd();
  for (int i = 0; i < N; ++i) {
    const float* row = r + i * stride;
    const __m512d dy = _mm512_set1_pd(dy0 + i), dy2 = _mm512_mul_pd(dy, dy);
    // this row's sums, per weight w in (gx gx, gx gy, gy gy): w {1, dx, dx^2}; then gx, gy {1, dx}
    // and gx ft, gy ft {1, dx}; then ft^2
    __m512d R[18];
    for (auto& v : R) v = _mm512_setzero_pd();
    for (int j = 0; j < N; j += 8) {
      const __mmask8 k = N - j >= 8 ? __mmask8(0xFF) : __mmask8((1u << (N - j)) - 1);
      const __m512d f = _mm512_maskz_sub_pd(k, load8(row + j, k), fm);
      // (r[j-2] - 8 r[j-1] + 8 r[j+1] - r[j+2]) / 12 along the row, then down the column
      const __m512d gxv = _mm512_mul_pd(
          _mm512_sub_pd(_mm512_fmadd_pd(eight, load8(row + j + 1, k), _mm512_fnmadd_pd(eight, load8(row + j - 1, k), load8(row + j - 2, k))), load8(row + j + 2, k)), twelfth);
      const __m512d gyv = _mm512_mul_pd(
          _mm512_sub_pd(_mm512_fmadd_pd(eight, load8(row + j + stride, k), _mm512_fnmadd_pd(eight, load8(row + j - stride, k), load8(row + j - 2 * stride, k))),
                        load8(row + j + 2 * stride, k)),
          twelfth);
      _mm512_mask_storeu_pd(ft + i * N + j, k, f);
      _mm512_mask_storeu_pd(gx + i * N + j, k, gxv);
      _mm512_mask_storeu_pd(gy + i * N + j, k, gyv);
      const __m512d dx = _mm512_add_pd(_mm512_set1_pd(dx0), _mm512_add_pd(_mm512_set1_pd(j), lane));
      const __m512d w[3] = {_mm512_mul_pd(gxv, gxv), _mm512_mul_pd(gxv, gyv), _mm512_mul_pd(gyv, gyv)};
      for (int a = 0; a < 3; ++a) {
        const __m512d wd = _mm512_mul_pd(w[a], dx);
        R[3 * a] = _mm512_add_pd(R[3 * a], w[a]);
        R[3 * a + 1] = _mm512_add_pd(R[3 * a + 1], wd);
        R[3 * a + 2] = _mm512_fmadd_pd(wd, dx, R[3 * a + 2]);
      }
      const __m512d xf = _mm512_mul_pd(gxv, f), yf = _mm512_mul_pd(gyv, f);
      R[9] = _mm512_add_pd(R[9], gxv), R[10] = _mm512_fmadd_pd(gxv, dx, R[10]);
      R[11] = _mm512_add_pd(R[11], gyv), R[12] = _mm512_fmadd_pd(gyv, dx, R[12]);
      R[13] = _mm512_add_pd(R[13], xf), R[14] = _mm512_fmadd_pd(xf, dx, R[14]);
      R[15] = _mm512_add_pd(R[15], yf), R[16] = _mm512_fmadd_pd(yf, dx, R[16]);
      R[17] = _mm512_fmadd_pd(f, f, R[17]);
    }
    // the row's dx moments into the subset's, the dy factors applied once per row
    for (int a = 0; a < 3; ++a) {
      __m512d* o = M + 6 * a;
      const __m512d s0 = R[3 * a], s1 = R[3 * a + 1], s2 = R[3 * a + 2];
      o[0] = _mm512_add_pd(o[0], s0), o[1] = _mm512_add_pd(o[1], s1), o[2] = _mm512_fmadd_pd(dy, s0, o[2]);
      o[3] = _mm512_add_pd(o[3], s2), o[4] = _mm512_fmadd_pd(dy, s1, o[4]), o[5] = _mm512_fmadd_pd(dy2, s0, o[5]);
    }
    for (int b = 0; b < 4; ++b) {  // gx, gy, gx ft, gy ft
      __m512d* o = M + 18 + 3 * b;
      const __m512d s0 = R[9 + 2 * b], s1 = R[10 + 2 * b];
      o[0] = _mm512_add_pd(o[0], s0), o[1] = _mm512_add_pd(o[1], s1), o[2] = _mm512_fmadd_pd(dy, s0, o[2]);
    }
    M[30] = _mm512_add_pd(M[30], R[17]);
  }
  for (int q = 0; q < 30; ++q) m[q] = _mm512_reduce_add_pd(M[q]);
  return _mm512_reduce_add_pd(M[30]);
}

OPTISTRAIN_AVX512 void sample_affine_avx512(const AffinePass& p, double sums[9]) {
  const int N = p.N;
  const __m512d lane = _mm512_set_pd(7, 6, 5, 4, 3, 2, 1, 0);
  __m512d sg = _mm512_setzero_pd(), sgg = sg, sfg = sg, x0 = sg, x1 = sg, x2 = sg, y0 = sg, y1 = sg, y2 = sg;
  const __m512d a1 = _mm512_set1_pd(p.a1), b1 = _mm512_set1_pd(p.b1), dx0 = _mm512_set1_pd(p.dx0);
  for (int i = 0; i < N; ++i) {
    const double dy = p.dy0 + i;
    const __m512d xr = _mm512_set1_pd(p.x0 + p.a2 * dy), yr = _mm512_set1_pd(p.y0 + p.b2 * dy);
    const __m512d vdy = _mm512_set1_pd(dy);
    const std::ptrdiff_t k0 = static_cast<std::ptrdiff_t>(i) * N;
    for (int j0 = 0; j0 < N; j0 += 16) {
      const int m = std::min(16, N - j0);
      const __mmask16 lanes = m == 16 ? __mmask16(0xFFFF) : __mmask16((1u << m) - 1);
      const __mmask8 klo = static_cast<__mmask8>(lanes), khi = static_cast<__mmask8>(lanes >> 8);
      const __m512d jl = _mm512_add_pd(_mm512_set1_pd(j0), lane);
      const __m512d dxl = _mm512_add_pd(dx0, jl), dxh = _mm512_add_pd(dx0, _mm512_add_pd(jl, _mm512_set1_pd(8)));
      const __m512 g = sample16_at(p.c, p.cw, p.ox, p.oy, lanes, _mm512_fmadd_pd(a1, dxl, xr),
                                   _mm512_fmadd_pd(a1, dxh, xr), _mm512_fmadd_pd(b1, dxl, yr),
                                   _mm512_fmadd_pd(b1, dxh, yr));
      const __m512d gl = _mm512_cvtps_pd(_mm512_castps512_ps256(g)), gh = _mm512_cvtps_pd(_mm512_extractf32x8_ps(g, 1));
      const double *ft = p.ft + k0 + j0, *gx = p.gx + k0 + j0, *gy = p.gy + k0 + j0;
      for (int half = 0; half < 2; ++half) {
        const __mmask8 k = half ? khi : klo;
        if (!k) break;
        const __m512d gv = half ? gh : gl, dx = half ? dxh : dxl;
        const __m512d f = _mm512_maskz_loadu_pd(k, ft + 8 * half);
        const __m512d gxg = _mm512_mul_pd(_mm512_maskz_loadu_pd(k, gx + 8 * half), gv);
        const __m512d gyg = _mm512_mul_pd(_mm512_maskz_loadu_pd(k, gy + 8 * half), gv);
        sg = _mm512_add_pd(sg, gv);
        sgg = _mm512_fmadd_pd(gv, gv, sgg);
        sfg = _mm512_fmadd_pd(f, gv, sfg);
        x0 = _mm512_add_pd(x0, gxg), x1 = _mm512_fmadd_pd(gxg, dx, x1), x2 = _mm512_fmadd_pd(gxg, vdy, x2);
        y0 = _mm512_add_pd(y0, gyg), y1 = _mm512_fmadd_pd(gyg, dx, y1), y2 = _mm512_fmadd_pd(gyg, vdy, y2);
      }
    }
  }
  const __m512d all[9] = {sg, sgg, sfg, x0, x1, x2, y0, y1, y2};
  for (int m = 0; m < 9; ++m) sums[m] = _mm512_reduce_add_pd(all[m]);
}

#else  // no AVX-512 passes on this target: icgn.cpp's portable loops run

bool have_avx512() { return false; }
double prepare_affine_avx512(const float*, std::ptrdiff_t, int, double, double, double*, double*, double*, double*) {
  return 0.0;
}
void sample_affine_avx512(const AffinePass&, double*) {}

#endif

}  // namespace optistrain::refine::detail
