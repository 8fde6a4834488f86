// Direct spatial-domain cross-correlation of a block with a search area: the hot kernel of the
// integer search (method.md §3). No FFT and no wrap-around: every value is the plain sum.
#pragma once

#include <cstddef>

namespace optistrain::match {

// Candidate columns are computed in groups of up to this many; the area must be readable
// (zero-padded) this far to the right of the last candidate.
constexpr int kCorrelateLanes = 16;

// Number of floats a row of the search area must hold for `n`-pixel blocks and `dx_count`
// horizontal candidates (the kernel reads whole lane groups).
inline int correlate_row_length(int n, int dx_count) {
  return n + (dx_count + kCorrelateLanes - 1) / kCorrelateLanes * kCorrelateLanes;
}

// out[dy * dx_count + dx] = sum_{r<n, c<n} tmpl[r*n + c] * area[(r+dy)*area_stride + c + dx]
// for 0 <= dy < dy_count, 0 <= dx < dx_count. `area` needs n + dy_count - 1 rows of
// correlate_row_length(n, dx_count) readable floats. Sums are accumulated in float32, each in
// the order r, then c, one multiply-add per term (fused on the avx2 and avx512 paths).
// Runs on the best path for this CPU (best_correlate_path()).
void cross_correlate(const float* tmpl, int n, const float* area, std::ptrdiff_t area_stride,
                     int dx_count, int dy_count, float* out);

// The kernel's code paths: x86-64 with AVX-512 (16 lanes), with AVX2 + FMA (8 lanes), and the
// portable code (the x86-64 baseline in a GCC x86-64 build, else whatever the target has).
enum class CorrelatePath { portable, avx2, avx512 };

// Whether this build and CPU can run `path` (portable: always).
bool correlate_path_supported(CorrelatePath path);
// The path cross_correlate uses: the widest supported one.
CorrelatePath best_correlate_path();
// cross_correlate on a given path (the portable one where `path` is not supported): for tests
// that compare the paths' sums.
void cross_correlate(CorrelatePath path, const float* tmpl, int n, const float* area, std::ptrdiff_t area_stride,
                     int dx_count, int dy_count, float* out);

}  // namespace optistrain::match
