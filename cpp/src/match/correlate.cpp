// Direct cross-correlation kernel. Candidate columns run innermost in groups of 8 lanes held in
// explicit vector registers (GCC vector extensions), and two candidate rows share each loaded
// area vector (register blocking: every load feeds two FMAs). No sum is reassociated, so no
// -ffast-math is needed. A portable (x86-64 baseline) build dispatches at run time to AVX-512
// and AVX2 clones of the kernel; elsewhere the same code compiles to the target's vectors.
#include "optistrain/match/correlate.hpp"

#include <cstring>

#include "clones.hpp"

namespace optistrain::match {
namespace {

#define OPTISTRAIN_INLINE inline __attribute__((always_inline))
#pragma GCC diagnostic ignored "-Wpsabi"  // vectors never cross a non-inlined call boundary

typedef float v8 __attribute__((vector_size(32)));  // one group of kCorrelateLanes candidates
static_assert(kCorrelateLanes == 8, "the kernel's vectors hold 8 candidates");

OPTISTRAIN_INLINE v8 load(const float* p) {
  v8 v;
  std::memcpy(&v, p, sizeof v);  // unaligned load
  return v;
}
OPTISTRAIN_INLINE v8 splat(float x) { return v8{} + x; }

// V groups of 8 candidate columns starting at d0, candidate rows dy and dy + 1. Area row y
// (counted from dy) pairs with template row y for dy and template row y - 1 for dy + 1.
template <int V>
OPTISTRAIN_INLINE void correlate_two_rows(const float* tmpl, int n, const float* area, std::ptrdiff_t stride,
                                          float* out0, float* out1) {
  v8 a0[V], a1[V];
#pragma GCC unroll 8
  for (int k = 0; k < V; ++k) a0[k] = v8{}, a1[k] = v8{};
  for (int y = 0; y <= n; ++y) {
    const float* s = area + y * stride;
    const float* t0 = tmpl + y * n;        // valid while y < n
    const float* t1 = tmpl + (y - 1) * n;  // valid from y >= 1
    if (y == 0 || y == n) {
      const float* t = y == 0 ? t0 : t1;
      v8* a = y == 0 ? a0 : a1;
      for (int c = 0; c < n; ++c) {
        const v8 b = splat(t[c]);
#pragma GCC unroll 8
        for (int k = 0; k < V; ++k) a[k] += b * load(s + c + 8 * k);
      }
      continue;
    }
    for (int c = 0; c < n; ++c) {
      const v8 b0 = splat(t0[c]), b1 = splat(t1[c]);
#pragma GCC unroll 8
      for (int k = 0; k < V; ++k) {
        const v8 x = load(s + c + 8 * k);
        a0[k] += b0 * x;
        a1[k] += b1 * x;
      }
    }
  }
  std::memcpy(out0, a0, sizeof a0);
  std::memcpy(out1, a1, sizeof a1);
}

template <int V>
OPTISTRAIN_INLINE void correlate_one_row(const float* tmpl, int n, const float* area, std::ptrdiff_t stride,
                                         float* out) {
  v8 a[V];
#pragma GCC unroll 8
  for (int k = 0; k < V; ++k) a[k] = v8{};
  for (int y = 0; y < n; ++y) {
    const float* s = area + y * stride;
    for (int c = 0; c < n; ++c) {
      const v8 b = splat(tmpl[y * n + c]);
#pragma GCC unroll 8
      for (int k = 0; k < V; ++k) a[k] += b * load(s + c + 8 * k);
    }
  }
  std::memcpy(out, a, sizeof a);
}

}  // namespace

OPTISTRAIN_CLONES
void cross_correlate(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, int dx_count,
                     int dy_count, float* out) {
  const int groups = (dx_count + kCorrelateLanes - 1) / kCorrelateLanes;
  float row0[48], row1[48];
  auto store = [&](const float* src, int dy, int d0, int width) {
    const int m = d0 + width <= dx_count ? width : dx_count - d0;
    std::memcpy(out + static_cast<std::ptrdiff_t>(dy) * dx_count + d0, src, sizeof(float) * m);
  };
  // All groups of a candidate row in one pass where they fit in registers (up to 6 groups,
  // i.e. search windows up to +-23 px), else passes of 4 groups and a remainder.
  for (int dy = 0; dy < dy_count; dy += 2) {
    const float* rows = area + static_cast<std::ptrdiff_t>(dy) * stride;
    const bool pair = dy + 1 < dy_count;
    for (int g = 0; g < groups;) {
      const int left = groups - g;
      const int v = left <= 6 ? left : 4;
      switch (v) {
#define OPTISTRAIN_CASE(V)                                                              \
  case V:                                                                              \
    if (pair)                                                                          \
      correlate_two_rows<V>(tmpl, n, rows + 8 * g, stride, row0, row1);                \
    else                                                                               \
      correlate_one_row<V>(tmpl, n, rows + 8 * g, stride, row0);                       \
    break;
        OPTISTRAIN_CASE(1) OPTISTRAIN_CASE(2) OPTISTRAIN_CASE(3) OPTISTRAIN_CASE(4) OPTISTRAIN_CASE(5)
        OPTISTRAIN_CASE(6)
#undef OPTISTRAIN_CASE
      }
      store(row0, dy, 8 * g, 8 * v);
      if (pair) store(row1, dy + 1, 8 * g, 8 * v);
      g += v;
    }
  }
}

}  // namespace optistrain::match
