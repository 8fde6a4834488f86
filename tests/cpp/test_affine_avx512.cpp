// The AVX-512 passes of affine IC-GN (cpp/src/refine/affine_avx512.hpp) against the literal sums:
// the reference moments from per-pixel gradients, the sampling sums from BSplineImage::value() in
// double, over subset sizes with and without a tail of lanes and warps that take every path
// (samples sharing their rows, spread over two or more rows, too spread out for the permutes).
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "optistrain/refine/bspline.hpp"
#include "refine/affine_avx512.hpp"

namespace {

using namespace optistrain;
using refine::detail::AffinePass;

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
void expect_close(double got, double want, double scale, const char* what) {
  EXPECT_NEAR(got, want, 1e-6 * scale) << what;
}

TEST(AffineAvx512, ReferenceMomentsMatchTheLiteralSums) {
  if (!refine::detail::have_avx512()) GTEST_SKIP() << "no AVX-512 on this CPU";
  const auto img = image(1);
  for (const int N : {3, 5, 8, 21, 32, 33}) {
    const int x0 = 37, y0 = 41;
    const double cx = x0 + 0.5 * (N - 1) + 0.3, cy = y0 + 0.5 * (N - 1) - 0.2;  // off the lattice
    const double dx0 = x0 - cx, dy0 = y0 - cy;
    std::vector<double> ft(N * N), gx(N * N), gy(N * N);
    double m[30];
    const double ff = refine::detail::prepare_affine_avx512(img.data() + y0 * kW + x0, kW, N, dx0, dy0, ft.data(),
                                                            gx.data(), gy.data(), m);
    double mean = 0.0;
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < N; ++j) mean += img[(y0 + i) * kW + x0 + j];
    mean /= N * N;
    double want[30] = {}, want_ff = 0.0, scale[30] = {};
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
        const double dx = dx0 + j, dy = dy0 + i, phi[6] = {1, dx, dy, dx * dx, dx * dy, dy * dy};
        const double w[3] = {g[0] * g[0], g[0] * g[1], g[1] * g[1]};
        for (int a = 0; a < 3; ++a)
          for (int q = 0; q < 6; ++q) want[6 * a + q] += w[a] * phi[q], scale[6 * a + q] += std::abs(w[a] * phi[q]);
        for (int q = 0; q < 3; ++q) {
          const double t[4] = {g[0] * phi[q], g[1] * phi[q], g[0] * f * phi[q], g[1] * f * phi[q]};
          for (int b = 0; b < 4; ++b) want[18 + 3 * b + q] += t[b], scale[18 + 3 * b + q] += std::abs(t[b]);
        }
        want_ff += f * f;
      }
    for (int q = 0; q < 30; ++q) expect_close(m[q], want[q], scale[q], "moment");
    expect_close(ff, want_ff, want_ff, "sum ft^2");
  }
}

TEST(AffineAvx512, SamplingSumsMatchTheInterpolant) {
  if (!refine::detail::have_avx512()) GTEST_SKIP() << "no AVX-512 on this CPU";
  const auto img = image(2);
  refine::BSplineImage b;
  b.prepare(ImageView(img.data(), kW, kH), 1);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> weight(-50.0, 50.0);
  // (a1 - 1, a2, b1, b2 - 1): translation only; shear and rotation (rows differ within a chunk);
  // |du/dx| = 0.9 (columns beyond the permutes' reach); dv/dx = 0.5 (rows beyond it)
  const double warps[][4] = {{0, 0, 0, 0}, {0.02, -0.03, 0.035, -0.01}, {-0.1, 0.2, -0.12, 0.05},
                             {0.9, 0.0, 0.0, 0.0}, {0.0, 0.0, 0.5, 0.0}, {-0.4, 0.1, 0.3, 0.4}};
  for (const int N : {3, 5, 16, 21, 32, 33})
    for (const auto& wp : warps) {
      const double cx = 90.4, cy = 85.7, dx0 = -0.5 * (N - 1) + 0.1, dy0 = -0.5 * (N - 1) - 0.3;
      std::vector<double> ft(N * N), gx(N * N), gy(N * N);
      for (int k = 0; k < N * N; ++k) ft[k] = weight(rng), gx[k] = weight(rng), gy[k] = weight(rng);
      const AffinePass p{b.coefficients(), b.width(), 0, 0, N, dx0, dy0, cx + 2.37, cy - 1.61,
                         1.0 + wp[0], wp[1], wp[2], 1.0 + wp[3], ft.data(), gx.data(), gy.data()};
      double got[9];
      refine::detail::sample_affine_avx512(p, got);
      double want[9] = {}, scale[9] = {};
      for (int i = 0; i < N; ++i)
        for (int j = 0; j < N; ++j) {
          const double dx = dx0 + j, dy = dy0 + i;
          const double g = b.value(p.x0 + p.a1 * dx + p.a2 * dy, p.y0 + p.b1 * dx + p.b2 * dy);
          const int k = i * N + j;
          const double t[9] = {g, g * g, ft[k] * g, gx[k] * g, gx[k] * g * dx, gx[k] * g * dy,
                               gy[k] * g, gy[k] * g * dx, gy[k] * g * dy};
          for (int q = 0; q < 9; ++q) want[q] += t[q], scale[q] += std::abs(t[q]);
        }
      // the taps are in single precision: ~1e-7 of each term
      for (int q = 0; q < 9; ++q) expect_close(got[q], want[q], scale[q], "sampling sum");
    }
}

}  // namespace
