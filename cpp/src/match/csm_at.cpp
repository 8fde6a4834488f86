// One candidate's CSM in one pass (see csm_at.hpp). The sums are those of csm_from_sums' shared-sums
// form (csm.cpp) with the reference level c0 and the current level c1 taken at the blocks' centre
// pixels: x = sum (a - c0)(b' - c1), s1 = sum (b' - c1), q1 = sum (b' - c1)^2, b' = gain b + offset,
// and S_tt from sum (a - c0) and sum (a - c0)^2. Levels inside the blocks keep the one-pass
// variances accurate (the cancellation is that of the block's own spread, not of its pedestal).
#include "optistrain/match/csm_at.hpp"

#include <omp.h>

#include <cmath>
#include <vector>

#include "clones.hpp"
#include "match/csm_sums.hpp"
#include "match/grey_scale.hpp"
#include "optistrain/match/match_points.hpp"
#include "threads.hpp"
#include "vectors.hpp"

namespace optistrain::match {

namespace {

struct Sums {
  double a = 0.0, aa = 0.0, ab = 0.0, b = 0.0, bb = 0.0;
};

using vectors::lane_sum;
using vectors::load8_as_double;
using vectors::v8d;

// The five sums over the n x n blocks at `a` and `b` (rows `as`, `bs` apart), a' = a - c0 and
// b' = gain b + shift: 8 columns at a time in 8 lanes, the rest one by one, in a fixed order.
OPTISTRAIN_CLONES
Sums block_sums(const float* a, std::ptrdiff_t as, const float* b, std::ptrdiff_t bs, int n, double c0, double gain,
                double shift) {
  v8d sa = {}, saa = {}, sab = {}, sb = {}, sbb = {};
  double ta = 0.0, taa = 0.0, tab = 0.0, tb = 0.0, tbb = 0.0;
  const int whole = n / 8 * 8;
  for (int r = 0; r < n; ++r) {
    const float *ar = a + r * as, *br = b + r * bs;
    for (int c = 0; c < whole; c += 8) {
      const v8d x = load8_as_double(ar + c) - c0, y = load8_as_double(br + c) * gain + shift;
      sa += x, saa += x * x, sab += x * y, sb += y, sbb += y * y;
    }
    for (int c = whole; c < n; ++c) {
      const double x = ar[c] - c0, y = br[c] * gain + shift;
      ta += x, taa += x * x, tab += x * y, tb += y, tbb += y * y;
    }
  }
  return Sums{lane_sum(sa) + ta, lane_sum(saa) + taa, lane_sum(sab) + tab, lane_sum(sb) + tb, lane_sum(sbb) + tbb};
}

}  // namespace

Status csm_at(const ImageView& ref, const ImageView& cur, int x0, int y0, int n, std::int64_t dx, std::int64_t dy,
              double k, double min_std, double gain, double offset, double* value) {
  *value = 0.0;
  if (n <= 0 || !ref.contains_rect(x0, y0, n, n) || !cur.contains_rect(x0 + dx, y0 + dy, n, n)) return Status::outside;
  const int cx = static_cast<int>(x0 + dx), cy = static_cast<int>(y0 + dy), h = n / 2;
  const double c0 = ref.at(x0 + h, y0 + h), c1 = gain * cur.at(cx + h, cy + h) + offset;
  const Sums s = block_sums(ref.row(y0) + x0, ref.stride, cur.row(cy) + cx, cur.stride, n, c0, gain, offset - c1);
  const double nn = static_cast<double>(n) * n;
  const double M = s.a / nn;                      // mean(a) - c0
  const double s_tt = std::max(0.0, s.aa - s.a * M);  // sum (a - mean a)^2
  const double std_a = std::sqrt(s_tt / nn);
  if (!(s_tt > 0.0 && std::isfinite(s_tt) && std_a > min_std)) return Status::low_texture;
  // Scaled by the block's power of two (exact), as search() scales its sums: the value is then
  // independent of the grey levels' magnitude.
  const double g = grey_scale(std_a), g2 = g * g;
  *value = csm_from_candidate_sums(s.ab * g2, s.b * g, s.bb * g2, M * g, (c1 - c0 - M) * g, s_tt * g2, nn, k);
  return Status::ok;
}

void csm_at_points(const ImageView& ref, const ImageView& cur, const double* centres, const int* displacements,
                   const std::uint8_t* active, std::size_t n, const Settings& settings, double* score,
                   std::uint8_t* status) {
  validate(settings);
  std::vector<int> origin(2 * n);  // checked before any work: nothing throws in the parallel loop
  for (std::size_t i = 0; i < n; ++i)
    block_origin(centres[2 * i], centres[2 * i + 1], settings.block, &origin[2 * i], &origin[2 * i + 1]);
  const std::ptrdiff_t count = static_cast<std::ptrdiff_t>(n);
#pragma omp parallel for schedule(dynamic, 64) num_threads(thread_count(settings.threads))
  for (std::ptrdiff_t i = 0; i < count; ++i) {
    score[i] = 0.0;
    if (active && !active[i]) {
      status[i] = static_cast<std::uint8_t>(Status::outside);
      continue;
    }
    Status st = csm_at(ref, cur, origin[2 * i], origin[2 * i + 1], settings.block, displacements[2 * i],
                       displacements[2 * i + 1], settings.k, settings.min_std, settings.gain, settings.offset, score + i);
    if (st == Status::ok && !(score[i] > settings.min_score)) st = Status::low_score;
    status[i] = static_cast<std::uint8_t>(st);
  }
}

}  // namespace optistrain::match
