// Sub-pixel peak estimators (method.md §4) on samples of an exact, axis-aligned 2-D Gaussian
// f(x, y) = lam exp(-((x - mx)^2 / (2 sx^2) + (y - my)^2 / (2 sy^2))), whose peak is known.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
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
// them exactly and the fitted centre is the true one. One fitter is reused across fits and
// across K, as the matcher does.
void expect_lm_recovers_peaks(int K, double tol) {
  GaussianFitter fitter;
  for (const Peak& p : kPeaks) {
    SCOPED_TRACE(testing::Message() << "K=" << K << " mx=" << p.mx << " my=" << p.my);
    const std::vector<double> v = gaussian_samples(K, 0.9, p.mx, p.my, p.sx, p.sy);
    const SubpixelEstimate e = fitter.fit(v.data(), K);
    EXPECT_TRUE(e.converged);
    EXPECT_NEAR(e.dx, p.mx, tol);
    EXPECT_NEAR(e.dy, p.my, tol);
  }
}

// 5x5 window (25 residuals): recovered to 1e-6.
TEST(Subpixel, LevenbergMarquardt5x5RecoversPeak) { expect_lm_recovers_peaks(5, 1e-6); }

// 3x3 window, loose bound: what the fit delivers today (errors up to ~2e-5 px, see below).
TEST(Subpixel, LevenbergMarquardt3x3RecoversPeakTo1e4) { expect_lm_recovers_peaks(3, 1e-4); }

// 3x3 window to 1e-6. Regression test: Ceres 2.1's TinySolver applies function_tolerance as an
// *absolute* cost-change threshold, and its default 1e-6 stopped this fit 2e-5 px off (e.g.
// lam 0.9, (mx, my) = (0.3, -0.2), (sx, sy) = (1.3, 1.7) gave (0.3000169, -0.2000221)).
TEST(Subpixel, LevenbergMarquardt3x3RecoversPeakTo1e6) {
  expect_lm_recovers_peaks(3, 1e-6);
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

// Degenerate inputs (all zeros, flat, saddles, a minimum instead of a maximum, a monotone ramp,
// negative values, random values) have no proper peak: an estimator may report converged = false
// (the matcher then falls back and flags the point), but it never returns NaN/inf, and what it
// reports as converged lies inside the window (|d| <= K/2; 1 for the 3-point estimator).
std::vector<std::vector<double>> degenerate_windows(int K) {
  std::vector<std::vector<double>> cases;
  cases.push_back(std::vector<double>(K * K, 0.0));   // all zeros
  cases.push_back(std::vector<double>(K * K, 0.5));   // flat
  cases.push_back(std::vector<double>(K * K, -0.3));  // flat, negative
  std::vector<double> saddle(K * K), skew_saddle(K * K), bowl(K * K), ramp(K * K), neg_peak(K * K);
  for (int i = 0; i < K; ++i)
    for (int j = 0; j < K; ++j) {
      const double x = j - K / 2, y = i - K / 2;
      saddle[i * K + j] = 0.5 + 0.1 * x * x - 0.1 * y * y;
      skew_saddle[i * K + j] = 0.5 + 0.1 * (x - 0.3) * (x - 0.3) - 0.1 * (y + 0.2) * (y + 0.2);
      bowl[i * K + j] = 0.2 + 0.1 * ((x - 0.2) * (x - 0.2) + y * y);
      ramp[i * K + j] = 0.5 + 0.2 * x;  // monotone: the maximum is on the window edge
      neg_peak[i * K + j] = -0.5 + 0.3 * std::exp(-(x * x + y * y) / 2);  // a peak, all values < 0
    }
  for (auto* c : {&saddle, &skew_saddle, &bowl, &ramp, &neg_peak}) cases.push_back(*c);
  std::mt19937 rng(K);
  std::uniform_real_distribution<double> u(-0.2, 1.0);
  for (int n = 0; n < 20; ++n) {
    std::vector<double> v(K * K);
    for (double& x : v) x = u(rng);
    cases.push_back(v);
  }
  return cases;
}

TEST(Subpixel, DegenerateInputsNeverYieldNaNOrLeaveWindow) {
  GaussianFitter fitter;
  for (int K : {3, 5}) {
    const auto cases = degenerate_windows(K);
    for (std::size_t c = 0; c < cases.size(); ++c) {
      SCOPED_TRACE(testing::Message() << "K=" << K << " case " << c);
      const SubpixelEstimate e = fitter.fit(cases[c].data(), K);
      EXPECT_TRUE(std::isfinite(e.dx) && std::isfinite(e.dy)) << e.dx << ", " << e.dy;
      if (e.converged) {
        EXPECT_LE(std::abs(e.dx), K / 2);
        EXPECT_LE(std::abs(e.dy), K / 2);
      }
      if (K == 3) {
        const SubpixelEstimate t = gaussian_3point(cases[c].data());
        EXPECT_TRUE(std::isfinite(t.dx) && std::isfinite(t.dy)) << t.dx << ", " << t.dy;
        if (t.converged) {
          EXPECT_TRUE(std::abs(t.dx) <= 1.0 && std::abs(t.dy) <= 1.0);
        }
      }
    }
    // No positive value at all: the fit must not claim success.
    EXPECT_FALSE(fitter.fit(cases[0].data(), K).converged) << "all zeros, K=" << K;
    EXPECT_FALSE(fitter.fit(cases[2].data(), K).converged) << "all negative, K=" << K;
    EXPECT_FALSE(fitter.fit(cases[7].data(), K).converged) << "negative peak, K=" << K;
  }
}

// After a degenerate input the reused fitter still solves a good one (no state leaks); the
// bound is the 3x3 fit's present 1e-4 (see LevenbergMarquardt3x3RecoversPeakTo1e6).
TEST(Subpixel, FitterReusableAfterFailure) {
  GaussianFitter fitter;
  for (const std::vector<double>& v : degenerate_windows(3)) fitter.fit(v.data(), 3);
  const std::vector<double> v = gaussian_samples(3, 0.7, 0.3, -0.2, 1.3, 1.7);
  const SubpixelEstimate e = fitter.fit(v.data(), 3);
  EXPECT_TRUE(e.converged);
  EXPECT_NEAR(e.dx, 0.3, 1e-4);
  EXPECT_NEAR(e.dy, -0.2, 1e-4);
}

}  // namespace
