// Sub-pixel peak estimators (method.md §4).
#include "optistrain/match/subpixel.hpp"

#include <ceres/tiny_solver.h>
#include <ceres/tiny_solver_autodiff_function.h>

#include <Eigen/Core>
#include <cmath>

namespace optistrain::match {
namespace {

// One-dimensional 3-point peak offset from values left, centre, right (centre is the maximum).
double three_point(double l, double c, double r) {
  if (l > 0.0 && c > 0.0 && r > 0.0) {
    const double ll = std::log(l), lc = std::log(c), lr = std::log(r);
    const double den = 2.0 * (ll - 2.0 * lc + lr);
    if (den < 0.0) return (ll - lr) / den;
  }
  const double den = 2.0 * (l - 2.0 * c + r);  // parabola where the log is undefined
  return den < 0.0 ? (l - r) / den : 0.0;
}

// Residuals of the paper's eq. 4 model over a K x K window centred on the integer peak.
// p = (lam, mx, my, sx, sy).
template <int K>
struct GaussianResiduals {
  const double* z = nullptr;
  template <typename T>
  bool operator()(const T* p, T* r) const {
    using std::exp;
    const T ax = T(0.5) / (p[3] * p[3]), ay = T(0.5) / (p[4] * p[4]);
    for (int i = 0; i < K; ++i) {
      const T dy = T(double(i - K / 2)) - p[2];
      for (int j = 0; j < K; ++j) {
        const T dx = T(double(j - K / 2)) - p[1];
        r[i * K + j] = p[0] * exp(-(dx * dx * ax + dy * dy * ay)) - T(z[i * K + j]);
      }
    }
    return true;
  }
};

// A functor, its autodiff wrapper (which keeps a reference to the functor, so both live
// together) and the solver: reused across fits, only the data pointer changes.
template <int K>
struct Fit {
  using Function = ceres::TinySolverAutoDiffFunction<GaussianResiduals<K>, K * K, 5>;
  GaussianResiduals<K> residuals;
  Function function{residuals};
  ceres::TinySolver<Function> solver;

  Fit() {
    // The paper starts LM with damping d0 = 1e-7; TinySolver's damping is 1 / radius.
    solver.options.initial_trust_region_radius = 1e7;
    solver.options.max_num_iterations = 50;
    // Ceres 2.1 compares the cost change with this *absolutely*; its default (1e-6) stops the
    // fit of a peak of height ~1 early (errors ~2e-5 px on exact data). Step size decides instead.
    solver.options.function_tolerance = 0.0;
  }

  SubpixelEstimate run(const double* v) {
    residuals.z = v;
    Eigen::Matrix<double, 5, 1> x;
    x << v[(K * K) / 2], 0.0, 0.0, 2.0, 2.0;  // the paper's start: lam = max, mx = my = 0, sx = sy = 2
    const auto& summary = solver.Solve(function, &x);
    SubpixelEstimate e;
    e.dx = x[1];
    e.dy = x[2];
    const double half = (K - 1) / 2;
    e.converged = summary.status != decltype(solver)::HIT_MAX_ITERATIONS && std::isfinite(e.dx) &&
                  std::isfinite(e.dy) && std::abs(e.dx) <= half && std::abs(e.dy) <= half &&
                  x[0] > 0.0;
    return e;
  }
};

}  // namespace

SubpixelEstimate gaussian_3point(const double* v) {
  SubpixelEstimate e;
  e.dx = three_point(v[3], v[4], v[5]);
  e.dy = three_point(v[1], v[4], v[7]);
  e.converged = std::abs(e.dx) <= 1.0 && std::abs(e.dy) <= 1.0;
  return e;
}

struct GaussianFitter::Impl {
  Fit<3> fit3;
  Fit<5> fit5;
};

GaussianFitter::GaussianFitter() : impl_(std::make_unique<Impl>()) {}
GaussianFitter::~GaussianFitter() = default;

SubpixelEstimate GaussianFitter::fit(const double* v, int K) {
  return K == 5 ? impl_->fit5.run(v) : impl_->fit3.run(v);
}

}  // namespace optistrain::match
