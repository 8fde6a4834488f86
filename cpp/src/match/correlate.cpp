// Direct cross-correlation kernel. Candidate columns run innermost in groups of lanes held in
// explicit vector registers (GCC vector extensions): 16 lanes (512-bit) on the AVX-512 path where
// the window is wider than 8 candidates, else 8 (256-bit). Register blocking: R candidate rows
// share each loaded area vector (every load feeds R FMAs), so the loop is bound by the FMA units
// rather than by the loads. Every candidate's sum runs over the template in the same order (rows,
// then columns, one multiply-add each) whatever the path, lane width or blocking, and no sum is
// reassociated (no -ffast-math): the AVX-512 and AVX2 paths give the same sums bit for bit.
// In a GCC x86-64 build the path is picked at run time from the CPU (the portable path is the
// x86-64 baseline); elsewhere the portable code compiles to the target's own vectors.
#include "optistrain/match/correlate.hpp"

#include <cstring>
#include <initializer_list>
#include <utility>

#include "clones.hpp"

namespace optistrain::match {
namespace {

#define OPTISTRAIN_INLINE inline __attribute__((always_inline))
#pragma GCC diagnostic ignored "-Wpsabi"  // vectors never cross a non-inlined call boundary

typedef float v8 __attribute__((vector_size(32)));
typedef float v16 __attribute__((vector_size(64)));
static_assert(kCorrelateLanes == 16, "area rows must be padded to whole groups of the widest vector");

template <class V>
constexpr int kLanes = static_cast<int>(sizeof(V) / sizeof(float));

template <class V>
OPTISTRAIN_INLINE V load(const float* p) {
  V v;
  std::memcpy(&v, p, sizeof v);  // unaligned load
  return v;
}
// *p in every lane. On the AVX paths one broadcast load, written out: GCC's own ways to it
// either keep an add (V{} + x: 0 + -0 is +0) and a shuffle per broadcast, or build the vector
// lane by lane, which made the kernel up to 5 times slower. The sums are the same either way.
template <class V, bool kAvx>
OPTISTRAIN_INLINE V splat(const float* p) {
  if constexpr (kAvx) {
    V v;
    if constexpr (kLanes<V> == 16)
      asm("vbroadcastss %1, %0" : "=v"(v) : "m"(*p));
    else
      asm("vbroadcastss %1, %0" : "=x"(v) : "m"(*p));
    return v;
  } else {
    return V{} + *p;
  }
}

// Area row y of a pass (counted from its first candidate row) against template row y - j, for
// the pass's candidate rows j = J0..J1: acc[j][k] += t[y - j][c] * area[y][c + lanes k].
template <class V, bool A, int G, int R, int J0, int J1>
OPTISTRAIN_INLINE void area_row(const float* tmpl, int n, const float* s, int y, V (&acc)[R][G]) {
  for (int c = 0; c < n; ++c) {
    V x[G];
#pragma GCC unroll 8
    for (int k = 0; k < G; ++k) x[k] = load<V>(s + c + kLanes<V> * k);
#pragma GCC unroll 8
    for (int j = J0; j <= J1; ++j) {
      const V b = splat<V, A>(tmpl + (y - j) * n + c);
#pragma GCC unroll 8
      for (int k = 0; k < G; ++k) acc[j][k] += b * x[k];
    }
  }
}

// Area rows 0 .. R - 2 reach only the pass's first candidate rows (Y + 1 of them) ...
template <class V, bool A, int G, int R, int Y>
OPTISTRAIN_INLINE void head_rows(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, V (&acc)[R][G]) {
  if constexpr (Y < R - 1) {
    area_row<V, A, G, R, 0, Y>(tmpl, n, area + Y * stride, Y, acc);
    head_rows<V, A, G, R, Y + 1>(tmpl, n, area, stride, acc);
  }
}
// ... and rows n .. n + R - 2 only its last ones.
template <class V, bool A, int G, int R, int I>
OPTISTRAIN_INLINE void tail_rows(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, V (&acc)[R][G]) {
  if constexpr (I < R - 1) {
    area_row<V, A, G, R, I + 1, R - 1>(tmpl, n, area + (n + I) * stride, n + I, acc);
    tail_rows<V, A, G, R, I + 1>(tmpl, n, area, stride, acc);
  }
}

// R candidate rows (R <= n) x G lane groups starting at `area`; writes the first `width` values
// of each row to out + j * out_stride. Candidate row j sums area rows j .. j + n - 1 in order.
template <class V, bool A, int G, int R>
OPTISTRAIN_INLINE void pass(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, float* out,
                            std::ptrdiff_t out_stride, int width) {
  V acc[R][G];
#pragma GCC unroll 8
  for (int j = 0; j < R; ++j)
#pragma GCC unroll 8
    for (int k = 0; k < G; ++k) acc[j][k] = V{};
  head_rows<V, A, G, R, 0>(tmpl, n, area, stride, acc);
  for (int y = R - 1; y < n; ++y) area_row<V, A, G, R, 0, R - 1>(tmpl, n, area + y * stride, y, acc);
  tail_rows<V, A, G, R, 0>(tmpl, n, area, stride, acc);
  float row[G * kLanes<V>];
#pragma GCC unroll 8
  for (int j = 0; j < R; ++j) {
    std::memcpy(row, acc[j], sizeof row);
    std::memcpy(out + j * out_stride, row, sizeof(float) * width);
  }
}

// Register budget: accumulators R x G plus G area vectors and a broadcast (16 lanes, 3 groups:
// 24 + 3 + 1 of 32). 16-lane vectors exist
// only on the AVX-512 path, which has 32 vector registers; 8-lane code must fit in 16.
template <class V>
constexpr int kMaxGroups = kLanes<V> == 16 ? 4 : 3;
template <class V, int G>
constexpr int kRows = kLanes<V> == 16 ? (G <= 3 ? 8 : 5) : (G == 1 ? 6 : G == 2 ? 4 : 3);

// All candidate rows for G lane groups from column d0: as few passes of at most kRows rows as
// possible, of balanced sizes (33 rows: 7 + 7 + 7 + 6 + 6, not 8 + 8 + 8 + 8 + 1).
template <class V, bool A, int G>
OPTISTRAIN_INLINE void column_block(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, int dx_count,
                                    int dy_count, int d0, float* out) {
  constexpr int R = kRows<V, G>;
  const int width = d0 + G * kLanes<V> <= dx_count ? G * kLanes<V> : dx_count - d0;
  const int passes = (dy_count + R - 1) / R;
  for (int dy = 0, p = 0; dy < dy_count; ++p) {
    int rows = p < passes ? (dy_count - dy + (passes - p) - 1) / (passes - p) : dy_count - dy;
    if (rows > R) rows = R;
    if (rows > n) rows = n;  // a pass needs R <= n (then more passes follow)
    const float* a = area + dy * stride + d0;
    float* o = out + static_cast<std::ptrdiff_t>(dy) * dx_count + d0;
    switch (rows) {
#define OPTISTRAIN_CASE(K)                                                     \
  case K:                                                                      \
    if constexpr (K <= R) pass<V, A, G, K>(tmpl, n, a, stride, o, dx_count, width); \
    break;
      OPTISTRAIN_CASE(1) OPTISTRAIN_CASE(2) OPTISTRAIN_CASE(3) OPTISTRAIN_CASE(4) OPTISTRAIN_CASE(5)
      OPTISTRAIN_CASE(6) OPTISTRAIN_CASE(7) OPTISTRAIN_CASE(8)
#undef OPTISTRAIN_CASE
    }
    dy += rows;
  }
}

// The whole window with V vectors: the lane groups split into as few column blocks of at most
// kMaxGroups groups as possible, of equal size (each block's passes then fill the registers).
template <class V, bool A>
OPTISTRAIN_INLINE void correlate_with(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, int dx_count,
                                      int dy_count, float* out) {
  const int groups = (dx_count + kLanes<V> - 1) / kLanes<V>;
  const int blocks = (groups + kMaxGroups<V> - 1) / kMaxGroups<V>;
  for (int b = 0, g = 0; b < blocks; ++b) {
    const int left = groups - g, size = (left + (blocks - b) - 1) / (blocks - b);
    const int d0 = g * kLanes<V>;
    switch (size) {
      case 1: column_block<V, A, 1>(tmpl, n, area, stride, dx_count, dy_count, d0, out); break;
      case 2: column_block<V, A, 2>(tmpl, n, area, stride, dx_count, dy_count, d0, out); break;
      case 3: column_block<V, A, 3>(tmpl, n, area, stride, dx_count, dy_count, d0, out); break;
      default:
        if constexpr (kMaxGroups<V> >= 4) column_block<V, A, 4>(tmpl, n, area, stride, dx_count, dy_count, d0, out);
        break;
    }
    g += size;
  }
}

void correlate_portable(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, int dx_count,
                        int dy_count, float* out) {
  correlate_with<v8, false>(tmpl, n, area, stride, dx_count, dy_count, out);
}

#if OPTISTRAIN_HAS_CLONES
__attribute__((target("arch=x86-64-v3"))) void correlate_avx2(const float* tmpl, int n, const float* area,
                                                               std::ptrdiff_t stride, int dx_count, int dy_count,
                                                               float* out) {
  correlate_with<v8, true>(tmpl, n, area, stride, dx_count, dy_count, out);
}

__attribute__((target("arch=x86-64-v4"))) void correlate_avx512(const float* tmpl, int n, const float* area,
                                                                 std::ptrdiff_t stride, int dx_count, int dy_count,
                                                                 float* out) {
  // Up to 8 candidates per row, 16 lanes would be half empty.
  if (dx_count <= 8)
    correlate_with<v8, true>(tmpl, n, area, stride, dx_count, dy_count, out);
  else
    correlate_with<v16, true>(tmpl, n, area, stride, dx_count, dy_count, out);
}
#endif

using Kernel = void (*)(const float*, int, const float*, std::ptrdiff_t, int, int, float*);

Kernel kernel_of(CorrelatePath path) {
  switch (path) {
#if OPTISTRAIN_HAS_CLONES
    case CorrelatePath::avx512: return correlate_avx512;
    case CorrelatePath::avx2: return correlate_avx2;
#endif
    default: return correlate_portable;
  }
}

}  // namespace

bool correlate_path_supported(CorrelatePath path) {
  switch (path) {
    case CorrelatePath::portable: return true;
#if OPTISTRAIN_HAS_CLONES
    // (__builtin_cpu_init: needed when this runs before libgcc's own constructor.)
    case CorrelatePath::avx2: return __builtin_cpu_init(), __builtin_cpu_supports("x86-64-v3");
    case CorrelatePath::avx512: return __builtin_cpu_init(), __builtin_cpu_supports("x86-64-v4");
#endif
    default: return false;
  }
}

CorrelatePath best_correlate_path() {
  for (CorrelatePath p : {CorrelatePath::avx512, CorrelatePath::avx2})
    if (correlate_path_supported(p)) return p;
  return CorrelatePath::portable;
}

void cross_correlate(const float* tmpl, int n, const float* area, std::ptrdiff_t stride, int dx_count,
                     int dy_count, float* out) {
  static const Kernel best = kernel_of(best_correlate_path());  // chosen once
  best(tmpl, n, area, stride, dx_count, dy_count, out);
}

void cross_correlate(CorrelatePath path, const float* tmpl, int n, const float* area, std::ptrdiff_t stride,
                     int dx_count, int dy_count, float* out) {
  if (!correlate_path_supported(path)) path = CorrelatePath::portable;
  kernel_of(path)(tmpl, n, area, stride, dx_count, dy_count, out);
}

}  // namespace optistrain::match
