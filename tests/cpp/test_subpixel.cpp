// Sub-pixel peak estimators (method.md §4) on samples of an exact, axis-aligned 2-D Gaussian
// f(x, y) = lam exp(-((x - mx)^2 / (2 sx^2) + (y - my)^2 / (2 sy^2))), whose peak is known.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "optistrain/match/subpixel.hpp"

namespace {

using optistrain::match::GaussianFitter;
using optistrain::match::SubpixelEstimate;
using optistrain::match::gaussian_3point;

// K x K samples, row-major, at integer offsets -K/2..K/2 around the integer peak.
std::vector<double> gaussian_samples(int K, double lam, double mx, double my, double sx, double sy) {
  std::vector<double> v(K * K);
  for (int i = 0; i < K; ++i)
    for (int j = 0; j < K; ++j) {
      const double x = j - K / 2, y = i - K / 2;
      v[i * K + j] = lam * std::exp(-((x - mx) * (x - mx) / (2 * sx * sx) + (y - my) * (y - my) / (2 * sy * sy)));
    }
  return v;
}

struct Peak { double mx, my, sx, sy; };
const Peak kPeaks[] = {
    {0.3, -0.2, 1.3, 1.7},
    {-0.45, 0.1, 0.9, 1.1},
    {0.0, 0.0, 2.0, 2.0},  // exactly the LM start
    {0.15, 0.4, 1.6, 1.2},
};

// The separable 3-point estimator takes logs along the centre row and column; log f is an exact
// parabola along each axis for an axis-aligned Gaussian, so the offset is recovered exactly.
TEST(Subpixel, ThreePointExactOnGaussian) {
  for (const Peak& p : kPeaks) {
    SCOPED_TRACE(testing::Message() << "mx=" << p.mx << " my=" << p.my);
    const std::vector<double> v = gaussian_samples(3, 0.9, p.mx, p.my, p.sx, p.sy);
    const SubpixelEstimate e = gaussian_3point(v.data());
    EXPECT_TRUE(e.converged);
    EXPECT_NEAR(e.dx, p.mx, 1e-9);
    EXPECT_NEAR(e.dy, p.my, 1e-9);
  }
}

// Levenberg-Marquardt on the 5-parameter model: the samples are noise-free, so the model fits
// them exactly and the fitted centre is the true one, for both the 3x3 and 5x5 windows.
// One fitter is reused across fits (and across K), as the matcher does.
TEST(Subpixel, LevenbergMarquardtRecoversPeak) {
  GaussianFitter fitter;
  for (int K : {3, 5})
    for (const Peak& p : kPeaks) {
      SCOPED_TRACE(testing::Message() << "K=" << K << " mx=" << p.mx << " my=" << p.my);
      const std::vector<double> v = gaussian_samples(K, 0.9, p.mx, p.my, p.sx, p.sy);
      const SubpixelEstimate e = fitter.fit(v.data(), K);
      EXPECT_TRUE(e.converged);
      EXPECT_NEAR(e.dx, p.mx, 1e-6);
      EXPECT_NEAR(e.dy, p.my, 1e-6);
    }
}

// Where the 3-point log is undefined (a non-positive value) the estimator falls back to a
// parabola through the three values: check it against the parabola's closed-form vertex.
TEST(Subpixel, ThreePointParabolaWhereLogUndefined) {
  // Centre row: l = -0.1 (non-positive), c = 0.8, r = 0.5; column: u = 0.4, d = 0.6.
  const double v[9] = {0.0, 0.4, 0.0, -0.1, 0.8, 0.5, 0.0, 0.6, 0.0};
  const SubpixelEstimate e = gaussian_3point(v);
  const double dx = (-0.1 - 0.5) / (2 * (-0.1 - 2 * 0.8 + 0.5));  // (l - r) / (2 (l - 2c + r))
  const double dy = (std::log(0.4) - std::log(0.6)) / (2 * (std::log(0.4) - 2 * std::log(0.8) + std::log(0.6)));
  EXPECT_NEAR(e.dx, dx, 1e-12);
  EXPECT_NEAR(e.dy, dy, 1e-12);
  EXPECT_TRUE(e.converged);
}

// Degenerate inputs (all zeros, flat, a saddle, a minimum instead of a maximum) have no peak:
// an estimator may say converged = false, but whatever it reports as converged must be finite
// and inside the window, and the 3-point estimate is always finite.
TEST(Subpixel, DegenerateInputsNeverYieldNaNOrLeaveWindow) {
  std::vector<std::vector<double>> cases3, cases5;
  for (int K : {3, 5}) {
    auto& cases = K == 3 ? cases3 : cases5;
    cases.push_back(std::vector<double>(K * K, 0.0));   // all zeros
    cases.push_back(std::vector<double>(K * K, 0.5));   // flat
    std::vector<double> saddle(K * K), bowl(K * K), ridge(K * K);
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < K; ++j) {
        const double x = j - K / 2, y = i - K / 2;
        saddle[i * K + j] = 0.5 + 0.1 * x * x - 0.1 * y * y;
        bowl[i * K + j] = 0.2 + 0.1 * (x * x + y * y);
        ridge[i * K + j] = 0.5 + 0.2 * x;  // monotone: the maximum is on the window edge
      }
    cases.push_back(saddle), cases.push_back(bowl), cases.push_back(ridge);
  }
  GaussianFitter fitter;
  for (int K : {3, 5})
    for (const std::vector<double>& v : K == 3 ? cases3 : cases5) {
      SCOPED_TRACE(testing::Message() << "K=" << K << " v[0]=" << v[0] << " v[1]=" << v[1] << " v[K]=" << v[K]);
      const SubpixelEstimate e = fitter.fit(v.data(), K);
      if (e.converged) {
        EXPECT_TRUE(std::isfinite(e.dx) && std::isfinite(e.dy));
        EXPECT_LE(std::abs(e.dx), K / 2);
        EXPECT_LE(std::abs(e.dy), K / 2);
      }
      if (K == 3) {
        const SubpixelEstimate t = gaussian_3point(v.data());
        EXPECT_TRUE(std::isfinite(t.dx) && std::isfinite(t.dy));
        if (t.converged) {
          EXPECT_TRUE(std::abs(t.dx) <= 1.0 && std::abs(t.dy) <= 1.0);
        }
      }
    }
  // The all-zero window has no positive peak at all: the fit must not claim success.
  EXPECT_FALSE(fitter.fit(cases3[0].data(), 3).converged);
  EXPECT_FALSE(fitter.fit(cases5[0].data(), 5).converged);
}

// After a degenerate input the reused fitter still solves a good one (no state leaks).
TEST(Subpixel, FitterReusableAfterFailure) {
  GaussianFitter fitter;
  const std::vector<double> zeros(9, 0.0);
  fitter.fit(zeros.data(), 3);
  const std::vector<double> v = gaussian_samples(3, 0.7, 0.3, -0.2, 1.3, 1.7);
  const SubpixelEstimate e = fitter.fit(v.data(), 3);
  EXPECT_TRUE(e.converged);
  EXPECT_NEAR(e.dx, 0.3, 1e-6);
  EXPECT_NEAR(e.dy, -0.2, 1e-6);
}

}  // namespace
