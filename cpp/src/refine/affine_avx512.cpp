// AVX-512 passes of affine IC-GN (affine_avx512.hpp). The sampling pass: 16 samples of a subset
// row at a time; the taps of each coefficient row for all 16 from two contiguous loads and four
// lane permutes. The samples' rows iy_k may differ by one or two along a sheared or rotated
// subset: each loaded row is then weighted per lane by wy[row - iy_k + 1] (zero outside the lane's
// four rows), which adds exact zeros and leaves each lane's sum the same 4 x 4 kernel. Both passes
// keep their sums in vector registers across the whole subset and reduce them once at its end;
// sums are in double, in an order fixed by the build (never by the thread count).
#include "affine_avx512.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>

// GCC and clang on x86-64 (not clang-cl: __builtin_cpu_supports needs compiler-rt there).
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(_MSC_VER)
// GCC 12 warns inside its own headers that the _mm512_undefined_* placeholders of some
// intrinsics "may be" or "are used uninitialized" (they are never read): not this file's code.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>
#define OPTISTRAIN_HAVE_AVX512_PASS 1
#define OPTISTRAIN_AVX512 __attribute__((target("avx512f,avx512dq,avx512bw,avx512vl,avx2,fma")))
#endif

namespace optistrain::refine::detail {

#ifdef OPTISTRAIN_HAVE_AVX512_PASS

namespace {

constexpr int kMaxColumnSpan = 28;  // ix_max - ix_min + 4 taps must fit the 32 loaded floats
constexpr int kMaxRowSpan = 4;      // iy_max - iy_min: at most 8 coefficient rows per chunk

// B-spline weights (bspline.hpp's formula, the division by 6 as a product) in single precision.
OPTISTRAIN_AVX512 inline void weights(__m512 t, __m512 w[4]) {
  const __m512 one = _mm512_set1_ps(1.0f), sixth = _mm512_set1_ps(1.0f / 6.0f);
  const __m512 two3 = _mm512_set1_ps(2.0f / 3.0f), half = _mm512_set1_ps(0.5f);
  const __m512 s = _mm512_sub_ps(one, t), t2 = _mm512_mul_ps(t, t), s2 = _mm512_mul_ps(s, s);
  w[0] = _mm512_mul_ps(_mm512_mul_ps(s2, s), sixth);
  w[1] = _mm512_fmadd_ps(_mm512_mul_ps(half, t2), t, _mm512_sub_ps(two3, t2));
  w[2] = _mm512_fmadd_ps(_mm512_mul_ps(half, s2), s, _mm512_sub_ps(two3, s2));
  w[3] = _mm512_mul_ps(_mm512_mul_ps(t2, t), sixth);
}

// The same weights and kernel for one sample, for chunks too spread out for the permutes.
OPTISTRAIN_AVX512 inline void weights1(float t, float w[4]) {
  const float s = 1.0f - t, t2 = t * t, s2 = s * s;
  w[0] = (s2 * s) * (1.0f / 6.0f);
  w[1] = std::fma(0.5f * t2, t, 2.0f / 3.0f - t2);
  w[2] = std::fma(0.5f * s2, s, 2.0f / 3.0f - s2);
  w[3] = (t2 * t) * (1.0f / 6.0f);
}

// (ix, iy): image node indices; the coefficients' top-left node is (ox, oy).
OPTISTRAIN_AVX512 inline float sample1(const float* c, std::ptrdiff_t cw, int ox, int oy, int ix, int iy, float tx,
                                       float ty) {
  float wx[4], wy[4];
  weights1(tx, wx);
  weights1(ty, wy);
  const float* p = c + (static_cast<std::ptrdiff_t>(iy) - oy - 1) * cw + (static_cast<std::ptrdiff_t>(ix) - ox - 1);
  float g = 0.0f;
  for (int r = 0; r < 4; ++r, p += cw) {
    float h = wx[0] * p[0];
    h = std::fma(wx[1], p[1], h);
    h = std::fma(wx[2], p[2], h);
    h = std::fma(wx[3], p[3], h);
    g = std::fma(wy[r], h, g);
  }
  return g;
}

// The horizontal 4-tap sums of one coefficient row for every lane: `q` is the row at column
// ix0 - 1, `lo`/`hi` the loaded columns, `tap` each lane's four columns in the 32 loaded floats.
OPTISTRAIN_AVX512 inline __m512 across(const float* q, __mmask16 lo, __mmask16 hi, const __m512i tap[4],
                                        const __m512 wx[4]) {
  const __m512 a = _mm512_maskz_loadu_ps(lo, q), b = _mm512_maskz_loadu_ps(hi, q + 16);
  __m512 h = _mm512_mul_ps(wx[0], _mm512_permutex2var_ps(a, tap[0], b));
  h = _mm512_fmadd_ps(wx[1], _mm512_permutex2var_ps(a, tap[1], b), h);
  h = _mm512_fmadd_ps(wx[2], _mm512_permutex2var_ps(a, tap[2], b), h);
  return _mm512_fmadd_ps(wx[3], _mm512_permutex2var_ps(a, tap[3], b), h);
}

// 16 samples (lanes beyond `lanes` are zero) at integer (image) nodes ix, iy and fractions tx, ty.
OPTISTRAIN_AVX512 inline __m512 sample16(const float* c, std::ptrdiff_t cw, int ox, int oy, __mmask16 lanes,
                                          __m512i ix, __m512i iy, __m512 tx, __m512 ty) {
  const int ix0 = _mm512_mask_reduce_min_epi32(lanes, ix), ix1 = _mm512_mask_reduce_max_epi32(lanes, ix);
  const int iy0 = _mm512_mask_reduce_min_epi32(lanes, iy), iy1 = _mm512_mask_reduce_max_epi32(lanes, iy);
  if (ix1 - ix0 > kMaxColumnSpan || iy1 - iy0 > kMaxRowSpan) {
    alignas(64) int jx[16], jy[16];
    alignas(64) float fx[16], fy[16], g[16] = {};
    _mm512_store_si512(jx, ix), _mm512_store_si512(jy, iy), _mm512_store_ps(fx, tx), _mm512_store_ps(fy, ty);
    for (int k = 0; k < 16; ++k)
      if (lanes >> k & 1) g[k] = sample1(c, cw, ox, oy, jx[k], jy[k], fx[k], fy[k]);
    return _mm512_load_ps(g);
  }
  __m512 wx[4], wy[4];
  weights(tx, wx);
  weights(ty, wy);
  const int cols = ix1 - ix0 + 4;  // columns ix0 - 1 .. ix1 + 2: all inside the coefficients
  const __mmask16 lo = cols >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << cols) - 1);
  const __mmask16 hi = cols > 16 ? __mmask16((1u << (cols - 16)) - 1) : __mmask16(0);
  const __m512i off = _mm512_sub_epi32(ix, _mm512_set1_epi32(ix0));
  const __m512i tap[4] = {off, _mm512_add_epi32(off, _mm512_set1_epi32(1)),
                          _mm512_add_epi32(off, _mm512_set1_epi32(2)), _mm512_add_epi32(off, _mm512_set1_epi32(3))};
  const __m512i drow = _mm512_sub_epi32(iy, _mm512_set1_epi32(iy0));  // 0 .. iy1 - iy0 per lane
  const float* row = c + (static_cast<std::ptrdiff_t>(iy0) - oy - 1) * cw + (static_cast<std::ptrdiff_t>(ix0) - ox - 1);
  __m512 g = _mm512_setzero_ps();
  if (iy0 == iy1) {  // the common case: the 16 samples share their four rows
    for (int r = 0; r < 4; ++r) g = _mm512_fmadd_ps(wy[r], across(row + r * cw, lo, hi, tap, wx), g);
    return _mm512_maskz_mov_ps(lanes, g);
  }
  for (int r = 0; r < iy1 - iy0 + 4; ++r) {
    const __m512 h = across(row + r * cw, lo, hi, tap, wx);
    // this row is tap d = r - drow of each lane's column of four
    const __m512i d = _mm512_sub_epi32(_mm512_set1_epi32(r), drow);
    __m512 w = _mm512_maskz_mov_ps(_mm512_cmpeq_epi32_mask(d, _mm512_setzero_si512()), wy[0]);
    w = _mm512_mask_mov_ps(w, _mm512_cmpeq_epi32_mask(d, _mm512_set1_epi32(1)), wy[1]);
    w = _mm512_mask_mov_ps(w, _mm512_cmpeq_epi32_mask(d, _mm512_set1_epi32(2)), wy[2]);
    w = _mm512_mask_mov_ps(w, _mm512_cmpeq_epi32_mask(d, _mm512_set1_epi32(3)), wy[3]);
    g = _mm512_fmadd_ps(w, h, g);
  }
  return _mm512_maskz_mov_ps(lanes, g);
}

// Integer node (truncation = floor: positions are >= 1 here) and fraction of 8 positions.
OPTISTRAIN_AVX512 inline void split(__m512d x, __m256i& i, __m256& t) {
  i = _mm512_cvttpd_epi32(x);
  t = _mm512_cvtpd_ps(_mm512_sub_pd(x, _mm512_cvtepi32_pd(i)));
}

// 8 floats (lanes outside `k` zero) as doubles.
OPTISTRAIN_AVX512 inline __m512d load8(const float* p, __mmask8 k) {
  return _mm512_cvtps_pd(_mm256_maskz_loadu_ps(k, p));
}

}  // namespace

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
  __m512d acc = _mm512_setzero_pd();
  for (int i = 0; i < N; ++i)
    for (int j = 0; j < N; j += 8) {
      const __mmask8 k = N - j >= 8 ? __mmask8(0xFF) : __mmask8((1u << (N - j)) - 1);
      acc = _mm512_add_pd(acc, _mm512_cvtps_pd(_mm256_maskz_loadu_ps(k, r + i * stride + j)));
    }
  const __m512d fm = _mm512_set1_pd(_mm512_reduce_add_pd(acc) / (static_cast<double>(N) * N));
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
      __m256i ixl, ixh, iyl, iyh;
      __m256 txl, txh, tyl, tyh;
      split(_mm512_fmadd_pd(a1, dxl, xr), ixl, txl);
      split(_mm512_fmadd_pd(a1, dxh, xr), ixh, txh);
      split(_mm512_fmadd_pd(b1, dxl, yr), iyl, tyl);
      split(_mm512_fmadd_pd(b1, dxh, yr), iyh, tyh);
      const __m512 g = sample16(p.c, p.cw, p.ox, p.oy, lanes, _mm512_inserti64x4(_mm512_castsi256_si512(ixl), ixh, 1),
                                _mm512_inserti64x4(_mm512_castsi256_si512(iyl), iyh, 1),
                                _mm512_insertf32x8(_mm512_castps256_ps512(txl), txh, 1),
                                _mm512_insertf32x8(_mm512_castps256_ps512(tyl), tyh, 1));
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
