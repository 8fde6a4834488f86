// Sub-pixel refinement of an integer CSM peak (method.md §4, the paper's eq. 4-6).
#pragma once

#include <memory>

namespace optistrain::match {

struct SubpixelEstimate {
  double dx = 0.0, dy = 0.0;  // offset of the peak from the integer maximum, pixels
  bool converged = false;     // false: fit diverged or left its window (caller falls back)
};

// Closed-form separable 3-point Gaussian estimator on the 3x3 neighbourhood `v` (row-major,
// peak at v[4]); a parabola where a value is not positive (the log is undefined there).
SubpixelEstimate gaussian_3point(const double* v);

// 2-D Gaussian f = lam exp(-((x-mx)^2/(2 sx^2) + (y-my)^2/(2 sy^2))) fitted by
// Levenberg-Marquardt to a K x K neighbourhood (K = 3 or 5), from the paper's start
// lam = max, mx = my = 0, sx = sy = 2. Uses Ceres' header-only TinySolver: the 5-parameter
// fit costs a few microseconds, ten times less than a full ceres::Solve (toolchain.md §2).
// Holds the solver's state: use one instance per thread.
class GaussianFitter {
 public:
  GaussianFitter();
  ~GaussianFitter();
  GaussianFitter(const GaussianFitter&) = delete;
  GaussianFitter& operator=(const GaussianFitter&) = delete;

  // `v`: K*K values row-major, integer peak at the centre. Converged estimates lie within
  // the window (|dx|, |dy| <= K/2).
  SubpixelEstimate fit(const double* v, int K);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace optistrain::match
