// Test helpers shared by the CSM and grid-search tests: random images, and the CSM of one
// candidate computed straight from its definition (method.md §3) in double.
#pragma once

#include <cmath>
#include <cstddef>
#include <random>
#include <vector>

#include "optistrain/image_view.hpp"

namespace optistrain::testing_helpers {

inline std::vector<float> random_floats(std::size_t count, unsigned seed, float lo = -1.0f, float hi = 1.0f) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> dist(lo, hi);
  std::vector<float> v(count);
  for (float& x : v) x = dist(rng);
  return v;
}

// The CSM of candidate (dx, dy) of the n x n block at (x0, y0), cur's grey levels mapped
// b -> gain b + offset: R = sum(ta tb) / sqrt(sum ta^2 sum tb^2), NMSE = sum (a-b)^2 / sum (a-ma)^2,
// CSM = R / (1 + k NMSE); 0 for a constant candidate (R undefined, reported as no correlation).
inline double direct_csm(const ImageView& ref, const ImageView& cur, int x0, int y0, int n, int dx, int dy, double k,
                         double gain = 1.0, double offset = 0.0) {
  const double nn = double(n) * n;
  double ma = 0.0, mb = 0.0;
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c)
      ma += ref.at(x0 + c, y0 + r), mb += gain * cur.at(x0 + dx + c, y0 + dy + r) + offset;
  ma /= nn, mb /= nn;
  double sab = 0.0, saa = 0.0, sbb = 0.0, sdd = 0.0;
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) {
      const double a = ref.at(x0 + c, y0 + r), b = gain * cur.at(x0 + dx + c, y0 + dy + r) + offset;
      sab += (a - ma) * (b - mb), saa += (a - ma) * (a - ma), sbb += (b - mb) * (b - mb);
      sdd += (a - b) * (a - b);
    }
  if (sbb <= 1e-12 * saa) return 0.0;
  const double R = sab / std::sqrt(saa * sbb);
  const double nmse = sdd / saa;
  return R / (1.0 + k * nmse);
}

}  // namespace optistrain::testing_helpers
