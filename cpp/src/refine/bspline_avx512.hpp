// AVX-512 building blocks shared by the IC-GN sampling passes (affine_avx512.cpp,
// quadratic_avx512.cpp): B-spline weights and the 16-sample kernel in single precision. The
// samples of a chunk take the taps of each coefficient row from two contiguous loads and four
// lane permutes. The samples' rows iy_k may differ by one or two along a sheared, rotated or
// curved subset row: each loaded row is then weighted per lane by wy[row - iy_k + 1] (zero outside
// the lane's four rows), which adds exact zeros and leaves each lane's sum the same 4 x 4 kernel.
// Internal to cpp/src/refine. Defines OPTISTRAIN_HAVE_AVX512_PASS where the target has them.
#pragma once

#include <cmath>
#include <cstddef>

// GCC and clang on x86-64 (not clang-cl: __builtin_cpu_supports needs compiler-rt there).
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(_MSC_VER)
// GCC 12 warns inside its own headers that the _mm512_undefined_* placeholders of some
// intrinsics "may be" or "are used uninitialized" (they are never read): not this code's.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>
#define OPTISTRAIN_HAVE_AVX512_PASS 1
#define OPTISTRAIN_AVX512 __attribute__((target("avx512f,avx512dq,avx512bw,avx512vl,avx2,fma")))

namespace optistrain::refine::detail::avx512 {

// Internal linkage: each pass's file gets its own copy, inlined or called directly (with external
// linkage the shared library would call the non-inlined ones through its PLT).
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

// sample16 at 16 positions given as two halves of 8 doubles each (x: xl then xh; y likewise).
OPTISTRAIN_AVX512 inline __m512 sample16_at(const float* c, std::ptrdiff_t cw, int ox, int oy, __mmask16 lanes,
                                            __m512d xl, __m512d xh, __m512d yl, __m512d yh) {
  __m256i ixl, ixh, iyl, iyh;
  __m256 txl, txh, tyl, tyh;
  split(xl, ixl, txl), split(xh, ixh, txh), split(yl, iyl, tyl), split(yh, iyh, tyh);
  return sample16(c, cw, ox, oy, lanes, _mm512_inserti64x4(_mm512_castsi256_si512(ixl), ixh, 1),
                  _mm512_inserti64x4(_mm512_castsi256_si512(iyl), iyh, 1),
                  _mm512_insertf32x8(_mm512_castps256_ps512(txl), txh, 1),
                  _mm512_insertf32x8(_mm512_castps256_ps512(tyl), tyh, 1));
}

// 8 floats (lanes outside `k` zero) as doubles.
OPTISTRAIN_AVX512 inline __m512d load8(const float* p, __mmask8 k) {
  return _mm512_cvtps_pd(_mm256_maskz_loadu_ps(k, p));
}

// Mean grey level of the N x N reference subset at r (row stride `stride` floats), summed in
// double eight pixels at a time: the same order in the affine and the quadratic passes.
OPTISTRAIN_AVX512 inline double subset_mean(const float* r, std::ptrdiff_t stride, int N) {
  __m512d acc = _mm512_setzero_pd();
  for (int i = 0; i < N; ++i)
    for (int j = 0; j < N; j += 8) {
      const __mmask8 k = N - j >= 8 ? __mmask8(0xFF) : __mmask8((1u << (N - j)) - 1);
      acc = _mm512_add_pd(acc, _mm512_cvtps_pd(_mm256_maskz_loadu_ps(k, r + i * stride + j)));
    }
  return _mm512_reduce_add_pd(acc) / (static_cast<double>(N) * N);
}

}  // namespace

}  // namespace optistrain::refine::detail::avx512

#endif
