// IC-GN refinement and B-spline interpolation (optistrain::refine) on analytic images.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <vector>

#include "optistrain/refine/bspline.hpp"
#include "optistrain/refine/icgn.hpp"

namespace {

using namespace optistrain;

// A smooth, well-textured analytic pattern, sampled at (x - sx, y - sy): the image of a pattern
// moved by (sx, sy) under displacement u = current - reference.
std::vector<float> pattern(int w, int h, double sx, double sy) {
  std::vector<float> img(static_cast<std::size_t>(w) * h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const double X = x - sx, Y = y - sy;
      img[y * w + x] = static_cast<float>(128 + 40 * std::sin(0.41 * X + 0.13 * Y) * std::cos(0.37 * Y - 0.05 * X) +
                                          30 * std::sin(0.23 * X - 0.29 * Y + 1.0));
    }
  return img;
}

TEST(BSpline, InterpolatesSamples) {
  const int w = 40, h = 30;
  const auto img = pattern(w, h, 0, 0);
  refine::BSplineImage b;
  b.prepare(ImageView(img.data(), w, h), 1);
  for (int y = 2; y < h - 3; y += 5)
    for (int x = 2; x < w - 3; x += 7) EXPECT_NEAR(b.value(x, y), img[y * w + x], 1e-3);
}

struct RefineRun {
  std::vector<double> params;
  std::vector<std::int32_t> iterations;
  std::vector<double> zncc;
  std::vector<std::uint8_t> outcome;
};

RefineRun refine_run(const std::vector<double>& centres, const std::vector<double>& seeds, int threads,
               refine::Shape shape = refine::Shape::affine) {
  const int w = 160, h = 160;
  static const auto ref = pattern(w, h, 0, 0);
  static const auto cur = pattern(w, h, 0.37, -0.21);
  refine::BSplineImage b;
  b.prepare(ImageView(cur.data(), w, h), threads);
  const std::size_t n = centres.size() / 2;
  RefineRun r{std::vector<double>(n * refine::kParams), std::vector<std::int32_t>(n), std::vector<double>(n),
        std::vector<std::uint8_t>(n)};
  refine::Settings s;
  s.block = 21;
  s.shape = shape;
  s.threads = threads;
  refine::refine_points(ImageView(ref.data(), w, h), b, centres.data(), seeds.data(), nullptr, n, s,
                        refine::Results{r.params.data(), r.iterations.data(), r.zncc.data(), r.outcome.data()});
  return r;
}

TEST(Icgn, RecoversSubpixelShiftAndIsThreadInvariant) {
  std::vector<double> centres, seeds;
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) {
      centres.push_back(30 + 25 * j), centres.push_back(30 + 25 * i);
      std::vector<double> p(refine::kParams, 0.0);
      p[0] = 0.2, p[1] = 0.0;  // a rough seed, as from the integer search
      seeds.insert(seeds.end(), p.begin(), p.end());
    }
  for (auto shape : {refine::Shape::affine, refine::Shape::quadratic}) {
    const RefineRun one = refine_run(centres, seeds, 1, shape), two = refine_run(centres, seeds, 2, shape);
    for (std::size_t k = 0; k < one.outcome.size(); ++k) {
      ASSERT_EQ(one.outcome[k], static_cast<std::uint8_t>(refine::Outcome::converged));
      EXPECT_NEAR(one.params[k * refine::kParams], 0.37, 2e-3);
      EXPECT_NEAR(one.params[k * refine::kParams + 1], -0.21, 2e-3);
      EXPECT_GT(one.zncc[k], 0.999);
    }
    EXPECT_EQ(one.params, two.params);
    EXPECT_EQ(one.iterations, two.iterations);
  }
}

TEST(Icgn, SubsetLeavingTheImageKeepsTheSeed) {
  std::vector<double> centres = {30, 30};
  std::vector<double> seeds(refine::kParams, 0.0);
  seeds[0] = -25.0;  // warped subset far off the left edge
  const RefineRun r = refine_run(centres, seeds, 1);
  EXPECT_EQ(r.outcome[0], static_cast<std::uint8_t>(refine::Outcome::outside));
  EXPECT_EQ(r.params[0], -25.0);
}

}  // namespace
