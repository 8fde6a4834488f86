// IC-GN refinement and B-spline interpolation (optistrain::refine) on analytic images.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <stdexcept>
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

constexpr int kSide = 160;

// Refines `centres` from `seeds` on the pattern pair moved by (0.37, -0.21); `edit` may change the
// images first (a grey-level factor, a hot pixel).
RefineRun refine_run(const std::vector<double>& centres, const std::vector<double>& seeds, int threads,
               refine::Shape shape = refine::Shape::affine,
               void (*edit)(std::vector<float>& ref, std::vector<float>& cur) = nullptr) {
  const int w = kSide, h = kSide;
  auto ref = pattern(w, h, 0, 0);
  auto cur = pattern(w, h, 0.37, -0.21);
  if (edit) edit(ref, cur);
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

// The 5 x 5 grid of points of RecoversSubpixelShiftAndIsThreadInvariant, from the same seed.
void grid_points(std::vector<double>* centres, std::vector<double>* seeds) {
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) {
      centres->push_back(30 + 25 * j), centres->push_back(30 + 25 * i);
      std::vector<double> p(refine::kParams, 0.0);
      p[0] = 0.2;
      seeds->insert(seeds->end(), p.begin(), p.end());
    }
}

template <int E>
void scale_both(std::vector<float>& ref, std::vector<float>& cur) {
  for (float& v : ref) v = std::ldexp(v, E);
  for (float& v : cur) v = std::ldexp(v, E);
}

// ZNSSD is scale-free, and so is its evaluation: grey levels times 2^-100 or 2^100 (the B-spline
// coefficients of the latter would overflow float32 unscaled) give the very same iterations,
// ZNCC and shape parameters, bit for bit, for both shape functions.
TEST(Icgn, ScaleFreeForAnyFiniteGreyLevels) {
  std::vector<double> centres, seeds;
  grid_points(&centres, &seeds);
  for (auto shape : {refine::Shape::affine, refine::Shape::quadratic}) {
    const RefineRun plain = refine_run(centres, seeds, 1, shape);
    for (auto edit : {&scale_both<-100>, &scale_both<100>, &scale_both<120>}) {
      const RefineRun scaled = refine_run(centres, seeds, 1, shape, edit);
      EXPECT_EQ(scaled.outcome, plain.outcome);
      EXPECT_EQ(scaled.iterations, plain.iterations);
      EXPECT_EQ(scaled.zncc, plain.zncc);
      EXPECT_EQ(scaled.params, plain.params);
    }
  }
}

template <int Sign>
void hot_pixel(std::vector<float>&, std::vector<float>& cur) {
  cur[67 * kSide + 64] = Sign * std::numeric_limits<float>::max();
}
void hot_1e30(std::vector<float>&, std::vector<float>& cur) { cur[67 * kSide + 64] = 1e30f; }

// One hot pixel in cur (1e30, or +-the float32 maximum, at (64, 67)): no NaN or infinity leaves the
// refinement, every outcome is a defined one, and the points whose subsets (+-10 px) stay more
// than 30 px (L1) away from it refine exactly as on the clean image (to 1e-9 px). The cubic
// B-spline interpolant is not local: unclamped, a 1e30 sample would ring through the whole image.
TEST(Icgn, HotPixelNeverYieldsNaNAndStaysLocal) {
  std::vector<double> centres, seeds;
  grid_points(&centres, &seeds);
  const RefineRun clean = refine_run(centres, seeds, 1);
  for (auto edit : {&hot_1e30, &hot_pixel<1>, &hot_pixel<-1>}) {
    const RefineRun hot = refine_run(centres, seeds, 1, refine::Shape::affine, edit);
    int far = 0;
    for (std::size_t k = 0; k < hot.outcome.size(); ++k) {
      EXPECT_LE(hot.outcome[k], static_cast<std::uint8_t>(refine::Outcome::skipped));
      EXPECT_TRUE(std::isfinite(hot.zncc[k]));
      for (int m = 0; m < refine::kParams; ++m) EXPECT_TRUE(std::isfinite(hot.params[k * refine::kParams + m]));
      const double gap = std::max(0.0, std::abs(centres[2 * k] - 64) - 10) + std::max(0.0, std::abs(centres[2 * k + 1] - 67) - 10);
      if (gap > 30) {
        ++far;
        EXPECT_EQ(hot.outcome[k], clean.outcome[k]) << "point " << k;
        EXPECT_NEAR(hot.params[k * refine::kParams], clean.params[k * refine::kParams], 1e-9) << "point " << k;
        EXPECT_NEAR(hot.params[k * refine::kParams + 1], clean.params[k * refine::kParams + 1], 1e-9) << "point " << k;
      }
    }
    EXPECT_GE(far, 12);
  }
}

// Centres that are not finite pixel positions are `outside` (no int conversion of them), and
// settings out of range are refused before any work.
TEST(Icgn, ExtremeCentresAndSettings) {
  const double inf = std::numeric_limits<double>::infinity();
  std::vector<double> centres = {std::nan(""), 50, 50, inf, -1e300, 50, 3e9, 60, 80, 80};
  std::vector<double> seeds(5 * refine::kParams, 0.0);
  const RefineRun r = refine_run(centres, seeds, 1);
  for (int k = 0; k < 4; ++k) {
    EXPECT_EQ(r.outcome[k], static_cast<std::uint8_t>(refine::Outcome::outside)) << "point " << k;
    EXPECT_EQ(r.zncc[k], 0.0);
  }
  EXPECT_EQ(r.outcome[4], static_cast<std::uint8_t>(refine::Outcome::converged));

  const auto img = pattern(40, 40, 0, 0);
  refine::BSplineImage b;
  b.prepare(ImageView(img.data(), 40, 40), 1);
  std::vector<double> p(2 * refine::kParams);
  std::vector<std::int32_t> it(2);
  std::vector<double> z(2);
  std::vector<std::uint8_t> o(2);
  const refine::Results out{p.data(), it.data(), z.data(), o.data()};
  for (auto broken : std::vector<void (*)(refine::Settings&)>{
           [](refine::Settings& t) { t.block = 2; }, [](refine::Settings& t) { t.block = 50000; },
           [](refine::Settings& t) { t.max_iterations = 0; }, [](refine::Settings& t) { t.threads = -1; },
           [](refine::Settings& t) { t.tolerance = std::nan(""); }, [](refine::Settings& t) { t.min_std = -1; }}) {
    refine::Settings t;
    broken(t);
    EXPECT_THROW(refine::refine_points(ImageView(img.data(), 40, 40), b, centres.data(), seeds.data(), nullptr, 2, t,
                                       out),
                 std::invalid_argument);
  }
}

}  // namespace

namespace {

// Refinement of a crop: a rectangle of the coefficients and of ref, sampled at image positions.
TEST(Refine, CropGivesTheWholeImagesResultsOrOutside) {
  const int w = kSide, h = kSide, x0 = 37, y0 = 41, cw = 70, ch = 64;
  const auto ref = pattern(w, h, 0, 0), cur = pattern(w, h, 0.37, -0.21);
  refine::BSplineImage whole;
  whole.prepare(ImageView(cur.data(), w, h), 1);
  std::vector<float> coeff(static_cast<std::size_t>(cw) * ch), ref_crop(coeff.size());
  for (int y = 0; y < ch; ++y)
    for (int x = 0; x < cw; ++x) {
      coeff[y * cw + x] = whole.coefficients()[(y0 + y) * w + x0 + x];
      ref_crop[y * cw + x] = ref[(y0 + y) * w + x0 + x];
    }
  const auto crop = refine::BSplineImage::from_coefficients(coeff.data(), cw, ch, whole.scale(), x0, y0);
  EXPECT_EQ(crop.value(60.3, 70.8), whole.value(60.3, 70.8));
  EXPECT_TRUE(crop.inside(x0 + 1.0, y0 + 1.0));
  EXPECT_FALSE(crop.inside(x0 + 0.99, y0 + 1.0));
  EXPECT_FALSE(crop.inside(x0 + cw - 2.0, y0 + 5.0));
  // Points inside the crop, across its edges and outside it (the last ones' quadratic passes would
  // read beyond the crop if a position outside were not replaced by a safe one: ASan checks).
  std::vector<double> centres;
  for (double y = 45.5; y < 120; y += 9)
    for (double x = 40.5; x < 120; x += 9) centres.push_back(x), centres.push_back(y);
  const std::size_t n = centres.size() / 2;
  std::vector<double> seeds(n * refine::kParams, 0.0);
  for (std::size_t i = 0; i < n; ++i) seeds[i * refine::kParams] = 0.4, seeds[i * refine::kParams + 1] = -0.3;
  for (const auto shape : {refine::Shape::affine, refine::Shape::quadratic}) {
    refine::Settings s;
    s.block = 15, s.shape = shape, s.threads = 1;
    auto run = [&](const ImageView& r, const refine::BSplineImage& b) {
      RefineRun out{std::vector<double>(n * refine::kParams), std::vector<std::int32_t>(n), std::vector<double>(n),
                    std::vector<std::uint8_t>(n)};
      refine::refine_points(r, b, centres.data(), seeds.data(), nullptr, n, s,
                            refine::Results{out.params.data(), out.iterations.data(), out.zncc.data(), out.outcome.data()});
      return out;
    };
    const RefineRun a = run(ImageView(ref.data(), w, h), whole), b = run(ImageView(ref_crop.data(), cw, ch), crop);
    int same = 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (b.outcome[i] == static_cast<std::uint8_t>(refine::Outcome::outside)) continue;
      ++same;
      EXPECT_EQ(a.outcome[i], b.outcome[i]);
      EXPECT_EQ(a.iterations[i], b.iterations[i]);
      EXPECT_EQ(a.zncc[i], b.zncc[i]);
      for (int k = 0; k < refine::kParams; ++k) EXPECT_EQ(a.params[i * refine::kParams + k], b.params[i * refine::kParams + k]);
    }
    EXPECT_GE(same, 10);
    EXPECT_LT(same, static_cast<int>(n) - 20);
  }
  EXPECT_THROW(refine::BSplineImage::from_coefficients(coeff.data(), cw, ch, 3.0, 0, 0), std::invalid_argument);
  EXPECT_THROW(refine::BSplineImage::from_coefficients(coeff.data(), 3, ch, 1.0, 0, 0), std::invalid_argument);
  EXPECT_THROW(refine::BSplineImage::from_coefficients(coeff.data(), cw, ch, 1.0, -1, 0), std::invalid_argument);
}

}  // namespace
