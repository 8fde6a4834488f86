// Direct cross-correlation kernel. Candidate columns run innermost in fixed-width groups so
// that GCC vectorises them without reassociating sums (no -ffast-math needed), and two candidate
// rows share each loaded area vector (register blocking: every load feeds two FMAs).
// A portable (x86-64 baseline) build dispatches at run time to AVX-512 / AVX2 clones.
#include "optistrain/match/correlate.hpp"

#include <cstring>

namespace optistrain::match {
namespace {

#define OPTISTRAIN_INLINE inline __attribute__((always_inline))

// Adds template rows to W accumulators of one candidate row: acc[k] += sum_c t[c] * s[c + k].
template <int W>
OPTISTRAIN_INLINE void accumulate_row(const float* t, const float* s, int n, float* acc) {
  for (int c = 0; c < n; ++c) {
    const float v = t[c];
    for (int k = 0; k < W; ++k) acc[k] += v * s[c + k];
  }
}

// Two template rows against one area row: acc0 gets t0, acc1 gets t1, from the same loads.
template <int W>
OPTISTRAIN_INLINE void accumulate_row2(const float* t0, const float* t1, const float* s, int n,
                                       float* acc0, float* acc1) {
  for (int c = 0; c < n; ++c) {
    const float v0 = t0[c], v1 = t1[c];
    for (int k = 0; k < W; ++k) {
      const float x = s[c + k];
      acc0[k] += v0 * x;
      acc1[k] += v1 * x;
    }
  }
}

// Candidate rows dy and dy + 1, columns d0 .. d0 + W - 1. Area row y (relative to dy) pairs
// with template row y for dy and template row y - 1 for dy + 1.
template <int W>
OPTISTRAIN_INLINE void correlate_two_rows(const float* tmpl, int n, const float* area,
                                          std::ptrdiff_t stride, int dy, int d0, float* out0,
                                          float* out1) {
  float acc0[W] = {}, acc1[W] = {};
  const float* s = area + static_cast<std::ptrdiff_t>(dy) * stride + d0;
  accumulate_row<W>(tmpl, s, n, acc0);
  for (int y = 1; y < n; ++y)
    accumulate_row2<W>(tmpl + y * n, tmpl + (y - 1) * n, s + y * stride, n, acc0, acc1);
  accumulate_row<W>(tmpl + (n - 1) * n, s + n * stride, n, acc1);
  std::memcpy(out0, acc0, sizeof acc0);
  std::memcpy(out1, acc1, sizeof acc1);
}

template <int W>
OPTISTRAIN_INLINE void correlate_one_row(const float* tmpl, int n, const float* area,
                                         std::ptrdiff_t stride, int dy, int d0, float* out) {
  float acc[W] = {};
  const float* s = area + static_cast<std::ptrdiff_t>(dy) * stride + d0;
  for (int y = 0; y < n; ++y) accumulate_row<W>(tmpl + y * n, s + y * stride, n, acc);
  std::memcpy(out, acc, sizeof acc);
}

// Column groups of 32 where they fit, then of 8 (kCorrelateLanes): wide groups amortise the
// template broadcasts, narrow ones keep the padding waste below 8 columns.
template <typename Fn32, typename Fn8>
OPTISTRAIN_INLINE void for_each_group(int dx_count, Fn32 wide, Fn8 narrow) {
  const int padded = (dx_count + kCorrelateLanes - 1) / kCorrelateLanes * kCorrelateLanes;
  int d0 = 0;
  for (; d0 + 32 <= padded; d0 += 32) wide(d0);
  for (; d0 < padded; d0 += 8) narrow(d0);
}

}  // namespace

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
__attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#endif
void cross_correlate(const float* tmpl, int n, const float* area, std::ptrdiff_t stride,
                     int dx_count, int dy_count, float* out) {
  float row0[32], row1[32];
  auto store = [&](const float* src, int dy, int d0, int w) {
    const int m = (d0 + w <= dx_count) ? w : dx_count - d0;
    std::memcpy(out + static_cast<std::ptrdiff_t>(dy) * dx_count + d0, src, sizeof(float) * m);
  };
  int dy = 0;
  for (; dy + 1 < dy_count; dy += 2) {
    for_each_group(
        dx_count,
        [&](int d0) {
          correlate_two_rows<32>(tmpl, n, area, stride, dy, d0, row0, row1);
          store(row0, dy, d0, 32), store(row1, dy + 1, d0, 32);
        },
        [&](int d0) {
          correlate_two_rows<8>(tmpl, n, area, stride, dy, d0, row0, row1);
          store(row0, dy, d0, 8), store(row1, dy + 1, d0, 8);
        });
  }
  if (dy < dy_count) {
    for_each_group(
        dx_count,
        [&](int d0) { correlate_one_row<32>(tmpl, n, area, stride, dy, d0, row0), store(row0, dy, d0, 32); },
        [&](int d0) { correlate_one_row<8>(tmpl, n, area, stride, dy, d0, row0), store(row0, dy, d0, 8); });
  }
}

}  // namespace optistrain::match
