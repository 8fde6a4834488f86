// GCC vector-extension types and their unaligned loads and stores, shared by the kernels that
// vectorise by hand (each compiled per CPU by OPTISTRAIN_CLONES: one source, AVX-512/AVX2/baseline).
// The operations are element-wise, so every clone computes the same products and sums; only fused
// multiply-adds (where a file allows them) differ between clones with and without FMA.
#pragma once

#include <cstring>

namespace optistrain::vectors {

typedef float v8f __attribute__((vector_size(32)));
typedef float v16f __attribute__((vector_size(64)));
typedef double v8d __attribute__((vector_size(64)));

inline v16f load16(const float* p) {
  v16f v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void store16(float* p, v16f v) { std::memcpy(p, &v, sizeof v); }

// 8 floats from p, widened to double (exact).
inline v8d load8_as_double(const float* p) {
  v8f v;
  std::memcpy(&v, p, sizeof v);
  return __builtin_convertvector(v, v8d);
}
inline v8d load8(const double* p) {
  v8d v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void store8(double* p, v8d v) { std::memcpy(p, &v, sizeof v); }

// The sum of the 8 lanes, pairwise (4 + 4, 2 + 2, 1 + 1): a fixed order.
inline double lane_sum(v8d v) {
  double l[8];
  std::memcpy(l, &v, sizeof l);
  for (int w = 4; w >= 1; w /= 2)
    for (int i = 0; i < w; ++i) l[i] += l[i + w];
  return l[0];
}

}  // namespace optistrain::vectors
