// The nine shifts' correlation and box sums (see neighbourhood_sums.hpp). Vectorised by GCC's
// vector extensions and run-time clones (AVX-512, AVX2, baseline); no multiply-add is fused
// (-ffp-contract=off), so every clone rounds each product and sum alike.
#include "match/neighbourhood_sums.hpp"

#include <cstring>

#include "clones.hpp"
#include "vectors.hpp"

namespace optistrain::match::detail {
namespace {

using vectors::lane_sum;
using vectors::load16;
using vectors::load8;
using vectors::load8_as_double;
using vectors::store8;
using vectors::v16f;
using vectors::v8d;
static_assert(sizeof(v16f) == kNeighbourhoodLanes * sizeof(float), "one vector per lane group");

}  // namespace

OPTISTRAIN_CLONES
void correlate_neighbourhood(const float* t, std::ptrdiff_t t_stride, int n, const float* b,
                             std::ptrdiff_t b_stride, double x[9]) {
  const int groups = (n + kNeighbourhoodLanes - 1) / kNeighbourhoodLanes;
  v16f acc[3][3] = {};
  for (int g = 0; g < groups; ++g) {
    const int c = g * kNeighbourhoodLanes;
    for (int y = 0; y < n + 2; ++y) {
      const float* row = b + y * b_stride + c;
      const v16f a0 = load16(row), a1 = load16(row + 1), a2 = load16(row + 2);
      for (int dy = 0; dy < 3; ++dy) {
        const int j = y - dy;
        if (j < 0 || j >= n) continue;
        const v16f tv = load16(t + j * t_stride + c);
        acc[dy][0] += tv * a0, acc[dy][1] += tv * a1, acc[dy][2] += tv * a2;
      }
    }
  }
  float lanes[9][kNeighbourhoodLanes];
  std::memcpy(lanes, acc, sizeof lanes);
  for (int w = kNeighbourhoodLanes / 2; w >= 1; w /= 2)
    for (int i = 0; i < 9; ++i)
      for (int l = 0; l < w; ++l) lanes[i][l] += lanes[i][l + w];
  for (int i = 0; i < 9; ++i) x[i] = lanes[i][0];
}

OPTISTRAIN_CLONES
void box_sums_neighbourhood(const float* b, std::ptrdiff_t b_stride, int n, double* scratch, double s[9],
                            double q[9]) {
  // Column sums first, 8 columns at a time: over the rows every shift shares (2 .. n - 1), then
  // each shift's own rows added to them (dy = 0: rows 0, 1; 1: rows 1, n; 2: rows n, n + 1). Zero
  // columns (from n + 2 on) add nothing; `cols` covers whole groups of 8.
  const int cols = (n + 2 + 7) / 8 * 8;
  double* col[2][3];  // [s or q][dy]: cols doubles each
  for (int k = 0; k < 2; ++k)
    for (int dy = 0; dy < 3; ++dy) col[k][dy] = scratch + (3 * k + dy) * cols;
  for (int c = 0; c < cols; c += 8) {
    v8d ms = {}, mq = {};
    for (int y = 2; y < n; ++y) {
      const v8d v = load8_as_double(b + y * b_stride + c);
      ms += v, mq += v * v;
    }
    const v8d r0 = load8_as_double(b + c), r1 = load8_as_double(b + b_stride + c);
    const v8d rn = load8_as_double(b + n * b_stride + c), rn1 = load8_as_double(b + (n + 1) * b_stride + c);
    // In row order: dy = 0 adds its rows before the shared ones, 2 after, 1 one on each side.
    store8(col[0][0] + c, (r0 + r1) + ms), store8(col[1][0] + c, (r0 * r0 + r1 * r1) + mq);
    store8(col[0][1] + c, (r1 + ms) + rn), store8(col[1][1] + c, (r1 * r1 + mq) + rn * rn);
    store8(col[0][2] + c, ms + (rn + rn1)), store8(col[1][2] + c, mq + (rn * rn + rn1 * rn1));
  }
  // Along the rows the same: the shared columns 2 .. n - 1 in 8 lanes added pairwise (the others
  // set to 0 for that sum, exact), then each shift's own two columns on the same sides as above.
  for (int k = 0; k < 2; ++k)
    for (int dy = 0; dy < 3; ++dy) {
      double* v = col[k][dy];
      const double v0 = v[0], v1 = v[1], vn = v[n], vn1 = v[n + 1];
      v[0] = v[1] = v[n] = v[n + 1] = 0.0;
      v8d sum = {};
      for (int c = 0; c < cols; c += 8) sum += load8(v + c);
      const double mid = lane_sum(sum);
      double* out = k == 0 ? s : q;
      out[3 * dy + 0] = (v0 + v1) + mid;
      out[3 * dy + 1] = (v1 + mid) + vn;
      out[3 * dy + 2] = mid + (vn + vn1);
    }
}

}  // namespace optistrain::match::detail
