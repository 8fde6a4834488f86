// The AVX-512 passes of second-order IC-GN (cpp/src/refine/quadratic_avx512.hpp) against the
// literal sums of the portable loops' definitions: the reference moments from per-pixel gradients,
// the sampling sums from BSplineImage::value() in double at the quadratic warp's positions, over
// subset sizes with and without a tail of lanes, warps from a translation to strong curvature
// (samples of a chunk on two or more rows, or too spread out for the permutes), and the inside
// check (false, before any read, when one sample leaves the coefficients).
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "optistrain/refine/bspline.hpp"
#include "refine/affine_avx512.hpp"
#include "refine/quadratic_avx512.hpp"

namespace {

using namespace optistrain;
using refine::detail::kMonomials;
using refine::detail::kMonomials2;
using refine::detail::monomial;
using refine::detail::QuadraticPass;

constexpr int kW = 200, kH = 180;

// Speckle-like 8-bit-range values with some smooth structure.
std::vector<float> image(unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> noise(0.0f, 60.0f);
  std::vector<float> img(static_cast<std::size_t>(kW) * kH);
  for (int y = 0; y < kH; ++y)
    for (int x = 0; x < kW; ++x)
      img[y * kW + x] = static_cast<float>(100 + 50 * std::sin(0.31 * x + 0.17 * y) + noise(rng));
  return img;
}

// Relative agreement of two sums whose terms have magnitude `scale`.
void expect_close(double got, double want, double scale, double tol, const char* what, int q) {
  EXPECT_NEAR(got, want, tol * scale) << what << " " << q;
}

TEST(QuadraticAvx512, ReferenceMomentsMatchTheLiteralSums) {
  if (!refine::detail::have_avx512()) GTEST_SKIP() << "no AVX-512 on this CPU";
  const auto img = image(1);
  for (const int N : {3, 5, 8, 21, 32, 33, 64}) {
    const int x0 = 37, y0 = 41;
    const double cx = x0 + 0.5 * (N - 1) + 0.3, cy = y0 + 0.5 * (N - 1) - 0.2;  // off the lattice
    const double dx0 = x0 - cx, dy0 = y0 - cy;
    std::vector<double> ft(N * N), gx(N * N), gy(N * N);
    double m[refine::detail::kQuadMoments];
    const double ff = refine::detail::prepare_quadratic_avx512(img.data() + y0 * kW + x0, kW, N, dx0, dy0,
                                                               ft.data(), gx.data(), gy.data(), m);
    double mean = 0.0;
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < N; ++j) mean += img[(y0 + i) * kW + x0 + j];
    mean /= N * N;
    double want[refine::detail::kQuadMoments] = {}, scale[refine::detail::kQuadMoments] = {}, want_ff = 0.0;
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < N; ++j) {
        auto at = [&](int di, int dj) { return static_cast<double>(img[(y0 + i + di) * kW + x0 + j + dj]); };
        const double f = at(0, 0) - mean;
        const double g[2] = {(at(0, -2) - 8 * at(0, -1) + 8 * at(0, 1) - at(0, 2)) / 12.0,
                             (at(-2, 0) - 8 * at(-1, 0) + 8 * at(1, 0) - at(2, 0)) / 12.0};
        const int k = i * N + j;
        EXPECT_NEAR(ft[k], f, 1e-9);
        EXPECT_NEAR(gx[k], g[0], 1e-9);
        EXPECT_NEAR(gy[k], g[1], 1e-9);
        const double dx = dx0 + j, dy = dy0 + i;
        const double w[3] = {g[0] * g[0], g[0] * g[1], g[1] * g[1]};
        const double v[4] = {g[0], g[1], g[0] * f, g[1] * f};
        for (int p = 0; p <= 4; ++p)
          for (int q = 0; p + q <= 4; ++q) {
            const double mono = std::pow(dx, p) * std::pow(dy, q);
            for (int a = 0; a < 3; ++a) {
              const int at_m = kMonomials * a + monomial(p, q);
              want[at_m] += w[a] * mono, scale[at_m] += std::abs(w[a] * mono);
            }
            if (p + q > 2) continue;
            for (int b = 0; b < 4; ++b) {
              const int at_m = refine::detail::kQuadGx + kMonomials2 * b + monomial(p, q);
              want[at_m] += v[b] * mono, scale[at_m] += std::abs(v[b] * mono);
            }
          }
        want_ff += f * f;
      }
    for (int q = 0; q < refine::detail::kQuadMoments; ++q) expect_close(m[q], want[q], scale[q], 1e-12, "moment", q);
    expect_close(ff, want_ff, want_ff, 1e-12, "sum ft^2", 0);
  }
}

TEST(QuadraticAvx512, SamplingSumsMatchTheInterpolant) {
  if (!refine::detail::have_avx512()) GTEST_SKIP() << "no AVX-512 on this CPU";
  const auto img = image(2);
  refine::BSplineImage b;
  b.prepare(ImageView(img.data(), kW, kH), 1);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> weight(-50.0, 50.0);
  // (a0 - 1, a1, a2, a3, a4 | b0, b1 - 1, b2, b3, b4): translation only; affine shear and rotation;
  // mild curvature (the chunks' rows differ); strong curvature (spread beyond the permutes);
  // |du/dx| = 0.9 (columns beyond the permutes' reach)
  const double warps[][10] = {{0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
                              {0.02, -0.03, 0, 0, 0, 0.035, -0.01, 0, 0, 0},
                              {0.01, 0.02, 0.002, -0.001, 0.0015, -0.02, 0.01, -0.002, 0.001, 0.002},
                              {0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.0, 0.03, 0.0, -0.02},
                              {0.9, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0}};
  for (const int N : {3, 5, 16, 21, 32, 33})
    for (const auto& wp : warps) {
      const double cx = 90.4, cy = 85.7, dx0 = -0.5 * (N - 1) + 0.1, dy0 = -0.5 * (N - 1) - 0.3;
      std::vector<double> ft(N * N), gx(N * N), gy(N * N);
      for (int k = 0; k < N * N; ++k) ft[k] = weight(rng), gx[k] = weight(rng), gy[k] = weight(rng);
      const QuadraticPass p{b.coefficients(), b.width(), b.height(), 0, 0, N, dx0, dy0, cx + 2.37, cy - 1.61,
                            {1.0 + wp[0], wp[1], wp[2], wp[3], wp[4]}, {wp[5], 1.0 + wp[6], wp[7], wp[8], wp[9]},
                            ft.data(), gx.data(), gy.data()};
      double got[15];
      ASSERT_TRUE(refine::detail::sample_quadratic_avx512(p, got));
      double want[15] = {}, scale[15] = {};
      for (int i = 0; i < N; ++i)
        for (int j = 0; j < N; ++j) {
          const double dx = dx0 + j, dy = dy0 + i;
          const double x = p.x0 + p.a[0] * dx + p.a[1] * dy + p.a[2] * dx * dx + p.a[3] * dx * dy + p.a[4] * dy * dy;
          const double y = p.y0 + p.b[0] * dx + p.b[1] * dy + p.b[2] * dx * dx + p.b[3] * dx * dy + p.b[4] * dy * dy;
          ASSERT_TRUE(b.inside(x, y));
          const double g = b.value(x, y);
          const int k = i * N + j;
          const double phi[6] = {1, dx, dy, 0.5 * dx * dx, dx * dy, 0.5 * dy * dy};
          double t[15] = {g, g * g, ft[k] * g};
          for (int m = 0; m < 6; ++m) t[3 + m] = gx[k] * g * phi[m], t[9 + m] = gy[k] * g * phi[m];
          for (int q = 0; q < 15; ++q) want[q] += t[q], scale[q] += std::abs(t[q]);
        }
      // the taps are in single precision: ~1e-7 of each term
      for (int q = 0; q < 15; ++q) expect_close(got[q], want[q], scale[q], 1e-6, "sampling sum", q);
    }
}

TEST(QuadraticAvx512, ASampleOutsideTheCoefficientsEndsThePass) {
  if (!refine::detail::have_avx512()) GTEST_SKIP() << "no AVX-512 on this CPU";
  const auto img = image(4);
  refine::BSplineImage b;
  b.prepare(ImageView(img.data(), kW, kH), 1);
  const int N = 21;
  std::vector<double> ft(N * N, 1.0), gx(N * N, 1.0), gy(N * N, 1.0);
  // the bottom row (dy = 10) bulges down: its corners (dx = +-10) at y = cy + 9.5, inside
  // (y < kH - 2), its middle at cy + 10, beyond; then the same subset one pixel higher without the
  // bulge, wholly inside; then a position that is NaN
  const double cy = kH - 2 - 10 + 0.2;
  QuadraticPass p{b.coefficients(), b.width(), b.height(), 0, 0, N, -10.0, -10.0, 100.0, cy,
                  {1.0, 0.0, 0.0, 0.0, 0.0}, {0.0, 1.0, -0.005, 0.0, 0.0}, ft.data(), gx.data(), gy.data()};
  double sums[15];
  ASSERT_TRUE(b.inside(90.0, cy + 9.5) && b.inside(110.0, cy + 9.5) && !b.inside(100.0, cy + 10.0));
  EXPECT_FALSE(refine::detail::sample_quadratic_avx512(p, sums));
  p.b[2] = 0.0, p.y0 = cy - 1.0;
  EXPECT_TRUE(refine::detail::sample_quadratic_avx512(p, sums));
  p.a[3] = std::nan("");
  EXPECT_FALSE(refine::detail::sample_quadratic_avx512(p, sums));
}

}  // namespace
