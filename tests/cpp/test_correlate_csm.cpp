// cross_correlate (the integer-search kernel) and CsmSurface (method.md §3) against direct,
// double-precision spatial-domain implementations written here from the definitions.
#include <gtest/gtest.h>

#include <cmath>
#include <cstddef>
#include <random>
#include <vector>

#include "optistrain/image_view.hpp"
#include "optistrain/match/correlate.hpp"
#include "optistrain/match/csm.hpp"
#include "optistrain/status.hpp"

namespace {

using optistrain::ImageView;
using optistrain::Status;
using optistrain::match::CsmSurface;
using optistrain::match::Window;

std::vector<float> random_floats(std::size_t count, unsigned seed, float lo = -1.0f, float hi = 1.0f) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> dist(lo, hi);
  std::vector<float> v(count);
  for (float& x : v) x = dist(rng);
  return v;
}

// ---------------------------------------------------------------------------------------------
// cross_correlate

// Checks the kernel against the plain triple loop in double for every output, for block sides
// 8/16/32/33 and horizontal candidate counts that hit each register-group path (1..6 groups in
// one pass, then passes of 4 + a remainder), with odd and even row counts (paired and single
// candidate rows). The area rows are longer than required and the padding past the readable
// length holds random values, so a kernel that used them, or ignored the stride, would fail.
// The output buffer has guard values after the last element, which must stay untouched.
TEST(CrossCorrelate, MatchesNaiveTripleLoop) {
  const int ns[] = {8, 16, 32, 33};
  const int dx_counts[] = {1, 3, 17, 33, 41, 47, 49, 57, 65};
  const int dy_counts[] = {1, 2, 3, 6};
  unsigned seed = 1;
  for (int n : ns)
    for (int dxc : dx_counts)
      for (int dyc : dy_counts) {
        SCOPED_TRACE(testing::Message() << "n=" << n << " dx_count=" << dxc << " dy_count=" << dyc);
        const int rows = n + dyc - 1;
        const std::ptrdiff_t stride = optistrain::match::correlate_row_length(n, dxc) + 5;
        const std::vector<float> tmpl = random_floats(static_cast<std::size_t>(n) * n, seed++);
        const std::vector<float> area = random_floats(static_cast<std::size_t>(rows) * stride, seed++);
        const float guard = 12345.0f;
        std::vector<float> out(static_cast<std::size_t>(dxc) * dyc + 16, guard);
        optistrain::match::cross_correlate(tmpl.data(), n, area.data(), stride, dxc, dyc, out.data());
        for (int dy = 0; dy < dyc; ++dy)
          for (int dx = 0; dx < dxc; ++dx) {
            double sum = 0.0, abs_sum = 0.0;
            for (int r = 0; r < n; ++r)
              for (int c = 0; c < n; ++c) {
                const double p = double(tmpl[r * n + c]) * double(area[(r + dy) * stride + c + dx]);
                sum += p, abs_sum += std::abs(p);
              }
            ASSERT_NEAR(out[dy * dxc + dx], sum, 1e-5 * abs_sum) << "at dx=" << dx << " dy=" << dy;
          }
        for (std::size_t i = static_cast<std::size_t>(dxc) * dyc; i < out.size(); ++i)
          ASSERT_EQ(out[i], guard) << "wrote past the output at " << i;
      }
}

// ---------------------------------------------------------------------------------------------
// CsmSurface

// The CSM of one candidate straight from method.md §3, in double:
// R = sum(ta tb) / sqrt(sum ta^2 sum tb^2), NMSE = sum (a-b)^2 / sum (a-ma)^2, CSM = R/(1+k NMSE);
// 0 for a constant candidate (R undefined, reported as no correlation).
double direct_csm(const ImageView& ref, const ImageView& cur, int x0, int y0, int n, int dx, int dy, double k) {
  const double nn = double(n) * n;
  double ma = 0.0, mb = 0.0;
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) ma += ref.at(x0 + c, y0 + r), mb += cur.at(x0 + dx + c, y0 + dy + r);
  ma /= nn, mb /= nn;
  double sab = 0.0, saa = 0.0, sbb = 0.0, sdd = 0.0;
  for (int r = 0; r < n; ++r)
    for (int c = 0; c < n; ++c) {
      const double a = ref.at(x0 + c, y0 + r), b = cur.at(x0 + dx + c, y0 + dy + r);
      sab += (a - ma) * (b - mb), saa += (a - ma) * (a - ma), sbb += (b - mb) * (b - mb);
      sdd += (a - b) * (a - b);
    }
  if (sbb <= 1e-12 * saa) return 0.0;
  const double R = sab / std::sqrt(saa * sbb);
  const double nmse = sdd / saa;
  return R / (1.0 + k * nmse);
}

// A test pair: ref random in [0, 255]; cur = 1.3 * ref shifted by (3, -2) + 5 + noise, so the
// surface spans both near-peak values (where the NMSE term matters) and uncorrelated ones.
struct Pair {
  int w, h;
  std::vector<float> ref, cur;
  Pair(int w_, int h_, unsigned seed) : w(w_), h(h_), ref(random_floats(std::size_t(w_) * h_, seed, 0.f, 255.f)) {
    const std::vector<float> noise = random_floats(std::size_t(w) * h, seed + 100, -10.f, 10.f);
    cur.resize(ref.size());
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        const int sx = std::min(std::max(x - 3, 0), w - 1), sy = std::min(std::max(y + 2, 0), h - 1);
        cur[y * w + x] = 1.3f * ref[sy * w + sx] + 5.0f + noise[y * w + x];
      }
  }
  ImageView ref_view() const { return ImageView(ref.data(), w, h); }
  ImageView cur_view() const { return ImageView(cur.data(), w, h); }
};

// Compares every value of an evaluated surface with direct_csm.
void expect_surface_matches_direct(const CsmSurface& s, const ImageView& ref, const ImageView& cur, int x0, int y0,
                                   int n, double k) {
  const Window& w = s.window();
  ASSERT_EQ(s.values().size(), static_cast<std::size_t>(w.width()) * w.height());
  for (int dy = w.dy_min; dy <= w.dy_max; ++dy)
    for (int dx = w.dx_min; dx <= w.dx_max; ++dx) {
      const double v = s.at(dx, dy);
      ASSERT_TRUE(std::isfinite(v));
      ASSERT_NEAR(v, direct_csm(ref, cur, x0, y0, n, dx, dy, k), 1e-5) << "dx=" << dx << " dy=" << dy;
    }
}

// Interior blocks (no clipping), several block sizes, several k: every value equals the
// direct definition, and the evaluated window is exactly the one asked for.
TEST(CsmSurface, MatchesDirectDefinitionInterior) {
  const Pair p(96, 80, 7);
  CsmSurface s;  // one instance reused across calls, as the matchers do
  for (int n : {8, 15, 16, 21})
    for (double k : {0.0, 0.2, 1.0}) {
      SCOPED_TRACE(testing::Message() << "n=" << n << " k=" << k);
      const int x0 = 30, y0 = 28;
      const Window wanted{-6, 7, -5, 4};
      ASSERT_EQ(s.evaluate(p.ref_view(), p.cur_view(), x0, y0, n, wanted, k, 0.0), Status::ok);
      EXPECT_EQ(s.window().dx_min, wanted.dx_min);
      EXPECT_EQ(s.window().dx_max, wanted.dx_max);
      EXPECT_EQ(s.window().dy_min, wanted.dy_min);
      EXPECT_EQ(s.window().dy_max, wanted.dy_max);
      expect_surface_matches_direct(s, p.ref_view(), p.cur_view(), x0, y0, n, k);
    }
}

// Blocks near each border: the window is clipped to the candidates whose block lies inside
// cur (which here is smaller than ref, so clipping uses cur's size), values still match.
TEST(CsmSurface, WindowClippedByImageBorder) {
  const Pair p(64, 56, 11);
  const ImageView ref = p.ref_view();
  const ImageView cur(p.cur.data(), 60, 50, p.w);  // a sub-view of cur: 60 x 50, same stride
  const int n = 16;
  const Window wanted{-8, 8, -8, 8};
  struct Case { int x0, y0; Window expected; };
  const Case cases[] = {
      {3, 2, Window{-3, 8, -2, 8}},                       // top-left: dx >= -x0, dy >= -y0
      {40, 30, Window{-8, 60 - n - 40, -8, 50 - n - 30}},  // bottom-right: x0 + dx + n <= 60 ...
      {0, 0, Window{0, 8, 0, 8}},
      {44, 34, Window{-8, 0, -8, 0}},                     // the block's own position is the last one
  };
  CsmSurface s;
  for (const Case& c : cases) {
    SCOPED_TRACE(testing::Message() << "x0=" << c.x0 << " y0=" << c.y0);
    ASSERT_EQ(s.evaluate(ref, cur, c.x0, c.y0, n, wanted, 0.2, 0.0), Status::ok);
    EXPECT_EQ(s.window().dx_min, c.expected.dx_min);
    EXPECT_EQ(s.window().dx_max, c.expected.dx_max);
    EXPECT_EQ(s.window().dy_min, c.expected.dy_min);
    EXPECT_EQ(s.window().dy_max, c.expected.dy_max);
    expect_surface_matches_direct(s, ref, cur, c.x0, c.y0, n, 0.2);
  }
}

// A reference block leaving ref, or a window whose every candidate leaves cur, is `outside`
// (and leaves an empty surface behind).
TEST(CsmSurface, OutsideStatus) {
  const Pair p(48, 48, 3);
  CsmSurface s;
  const Window wanted{-2, 2, -2, 2};
  EXPECT_EQ(s.evaluate(p.ref_view(), p.cur_view(), -1, 10, 16, wanted, 0.2, 0.0), Status::outside);
  EXPECT_EQ(s.evaluate(p.ref_view(), p.cur_view(), 10, -1, 16, wanted, 0.2, 0.0), Status::outside);
  EXPECT_EQ(s.evaluate(p.ref_view(), p.cur_view(), 33, 10, 16, wanted, 0.2, 0.0), Status::outside);  // 33+16 > 48
  EXPECT_EQ(s.evaluate(p.ref_view(), p.cur_view(), 10, 33, 16, wanted, 0.2, 0.0), Status::outside);
  EXPECT_TRUE(s.values().empty());
  // Block inside, but every candidate (dx >= 30) leaves cur.
  EXPECT_EQ(s.evaluate(p.ref_view(), p.cur_view(), 10, 10, 16, Window{30, 34, 0, 2}, 0.2, 0.0), Status::outside);
  EXPECT_TRUE(s.values().empty());
}

// A constant reference block has no CSM: low_texture, not NaN. min_std is the block's
// grey-level std threshold (<= is low_texture): a +-1 checkerboard has std exactly 1.
TEST(CsmSurface, LowTexture) {
  const int w = 40, h = 40, n = 8;
  std::vector<float> ref(w * h, 77.0f);
  const Pair p(w, h, 5);
  CsmSurface s;
  EXPECT_EQ(s.evaluate(ImageView(ref.data(), w, h), p.cur_view(), 10, 10, n, Window{-2, 2, -2, 2}, 0.2, 0.0),
            Status::low_texture);
  for (int y = 10; y < 10 + n; ++y)
    for (int x = 10; x < 10 + n; ++x) ref[y * w + x] = 77.0f + ((x + y) % 2 ? 1.0f : -1.0f);
  EXPECT_EQ(s.evaluate(ImageView(ref.data(), w, h), p.cur_view(), 10, 10, n, Window{-2, 2, -2, 2}, 0.2, 1.0),
            Status::low_texture);
  EXPECT_EQ(s.evaluate(ImageView(ref.data(), w, h), p.cur_view(), 10, 10, n, Window{-2, 2, -2, 2}, 0.2, 0.99),
            Status::ok);
}

// Candidates lying entirely in a constant region of cur have CSM exactly 0 (no correlation),
// never NaN; candidates overlapping textured pixels still match the direct definition.
TEST(CsmSurface, ConstantCandidateRegionGivesZero) {
  Pair p(64, 64, 9);
  for (int y = 20; y < 50; ++y)
    for (int x = 20; x < 50; ++x) p.cur[y * p.w + x] = 42.0f;
  const int n = 10, x0 = 26, y0 = 26;
  CsmSurface s;
  ASSERT_EQ(s.evaluate(p.ref_view(), p.cur_view(), x0, y0, n, Window{-8, 8, -8, 8}, 0.2, 0.0), Status::ok);
  int zeros = 0;
  for (int dy = -8; dy <= 8; ++dy)
    for (int dx = -8; dx <= 8; ++dx) {
      const bool inside_flat = x0 + dx >= 20 && x0 + dx + n <= 50 && y0 + dy >= 20 && y0 + dy + n <= 50;
      if (inside_flat) {
        EXPECT_EQ(s.at(dx, dy), 0.0) << "dx=" << dx << " dy=" << dy;
        ++zeros;
      }
    }
  EXPECT_GT(zeros, 100);
  expect_surface_matches_direct(s, p.ref_view(), p.cur_view(), x0, y0, n, 0.2);
}

// argmax recovers the integer shift the pair was built with (cur(x, y) = ref(x - 3, y + 2):
// u = (+3, -2)); with no noise and unit gain the peak is R = 1, NMSE = 0, CSM = 1.
TEST(CsmSurface, ArgmaxFindsKnownShift) {
  const int w = 64, h = 64;
  const std::vector<float> ref = random_floats(std::size_t(w) * h, 21, 0.f, 255.f);
  std::vector<float> cur(ref.size(), 0.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      if (x - 3 >= 0 && y + 2 < h) cur[y * w + x] = ref[(y + 2) * w + (x - 3)];
  CsmSurface s;
  ASSERT_EQ(s.evaluate(ImageView(ref.data(), w, h), ImageView(cur.data(), w, h), 24, 24, 16, Window{-6, 6, -6, 6},
                       0.2, 0.0),
            Status::ok);
  int dx = 0, dy = 0;
  double v = 0.0;
  s.argmax(&dx, &dy, &v);
  EXPECT_EQ(dx, 3);
  EXPECT_EQ(dy, -2);
  EXPECT_NEAR(v, 1.0, 1e-5);
  EXPECT_EQ(v, s.at(3, -2));

  // Same with the noisy gain/offset pair (R near 1, CSM < 1 through the NMSE term).
  const Pair p(64, 64, 4);
  ASSERT_EQ(s.evaluate(p.ref_view(), p.cur_view(), 24, 24, 16, Window{-6, 6, -6, 6}, 0.2, 0.0), Status::ok);
  s.argmax(&dx, &dy, &v);
  EXPECT_EQ(dx, 3);
  EXPECT_EQ(dy, -2);
  EXPECT_NEAR(v, direct_csm(p.ref_view(), p.cur_view(), 24, 24, 16, 3, -2, 0.2), 1e-5);
}

}  // namespace
