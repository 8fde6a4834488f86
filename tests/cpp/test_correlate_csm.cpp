// cross_correlate (the integer-search kernel) and CsmSurface (method.md §3) against direct,
// double-precision spatial-domain implementations written here from the definitions.
#include <gtest/gtest.h>

#include <cmath>
#include <cstddef>
#include <initializer_list>
#include <random>
#include <utility>
#include <cstdint>
#include <vector>

#include "direct_csm.hpp"
#include "optistrain/image_view.hpp"
#include "optistrain/match/correlate.hpp"
#include "optistrain/match/csm.hpp"
#include "optistrain/match/csm_at.hpp"
#include "optistrain/status.hpp"

namespace {

using optistrain::ImageView;
using optistrain::Status;
using optistrain::match::CsmSurface;
using optistrain::match::Window;

using optistrain::testing_helpers::direct_csm;
using optistrain::testing_helpers::random_floats;

// ---------------------------------------------------------------------------------------------
// cross_correlate

// Checks the kernel against the plain triple loop in double for every output, for block sides
// 8/16/32/33 and horizontal candidate counts that hit each lane width (8 lanes up to 8
// candidates, 16 above on the AVX-512 path) and column-block split (1..4 groups), with row
// counts below and above a pass's rows (remainder passes). The area rows are longer than required and the padding past the readable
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

// Every code path of the kernel (AVX-512, AVX2, portable: those this CPU runs) against the same
// sums written out here, exactly: each candidate's sum in the order r, then c, starting at +0,
// one multiply-add per term. The AVX paths fuse it (fmaf); the portable path fuses it only where
// the build targets FMA hardware, so it must equal one of the two, bit for bit. Shapes cover block
// sides below a pass's rows (n = 1, 2), every column-block split and remainder rows. Whatever
// paths run here, at least the best one for this CPU is checked.
TEST(CrossCorrelate, EveryPathGivesTheDirectSumsBitForBit) {
  using optistrain::match::CorrelatePath;
  const int ns[] = {1, 2, 5, 16, 32, 33};
  const int dx_counts[] = {1, 5, 8, 9, 16, 17, 33, 49, 65, 97};
  const int dy_counts[] = {1, 2, 5, 6, 7, 8, 13, 16, 33};
  int paths_run = 0;
  for (CorrelatePath path : {CorrelatePath::portable, CorrelatePath::avx2, CorrelatePath::avx512}) {
    if (!optistrain::match::correlate_path_supported(path)) continue;
    ++paths_run;
    const bool fused = path != CorrelatePath::portable;
    unsigned seed = 7;
    for (int n : ns)
      for (int dxc : dx_counts)
        for (int dyc : dy_counts) {
          SCOPED_TRACE(testing::Message() << "path=" << static_cast<int>(path) << " n=" << n << " dx_count=" << dxc
                                          << " dy_count=" << dyc);
          const int rows = n + dyc - 1;
          const std::ptrdiff_t stride = optistrain::match::correlate_row_length(n, dxc) + 3;
          const std::vector<float> tmpl = random_floats(static_cast<std::size_t>(n) * n, seed++, -40.f, 40.f);
          const std::vector<float> area = random_floats(static_cast<std::size_t>(rows) * stride, seed++, -90.f, 90.f);
          const float guard = 12345.0f;
          std::vector<float> out(static_cast<std::size_t>(dxc) * dyc + 16, guard);
          optistrain::match::cross_correlate(path, tmpl.data(), n, area.data(), stride, dxc, dyc, out.data());
          for (std::size_t i = static_cast<std::size_t>(dxc) * dyc; i < out.size(); ++i)
            ASSERT_EQ(out[i], guard) << "wrote past the output at " << i;
          for (int dy = 0; dy < dyc; ++dy)
            for (int dx = 0; dx < dxc; ++dx) {
              float with_fma = 0.0f, separate = 0.0f;
              for (int r = 0; r < n; ++r)
                for (int c = 0; c < n; ++c) {
                  const float t = tmpl[r * n + c], a = area[(r + dy) * stride + c + dx];
                  with_fma = std::fma(t, a, with_fma);
                  const volatile float product = t * a;  // rounded on its own: no contraction
                  separate = separate + product;
                }
              const float got = out[dy * dxc + dx];
              if (fused)
                ASSERT_EQ(got, with_fma) << "at dx=" << dx << " dy=" << dy;
              else
                ASSERT_TRUE(got == with_fma || got == separate)
                    << "at dx=" << dx << " dy=" << dy << ": " << got << " vs " << with_fma << " / " << separate;
            }
        }
  }
  EXPECT_GE(paths_run, 1);
  EXPECT_TRUE(optistrain::match::correlate_path_supported(optistrain::match::best_correlate_path()));
}

// ---------------------------------------------------------------------------------------------
// CsmSurface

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

// ---------------------------------------------------------------------------------------------
// Precision and robustness

// 64 px blocks on 16-bit grey levels (0..65535): every value of the surface equals the direct
// double-precision definition to 1e-5, with and without the NMSE term and with a gain/offset
// map, for a full-range pattern and for a low-contrast one on a high pedestal (the float32
// sums are then furthest from their double counterparts).
TEST(CsmSurface, PrecisionAt64PxBlocksAnd16BitGreyLevels) {
  const int w = 112, h = 104, n = 64, x0 = 24, y0 = 20;
  struct Grey { float lo, hi, pedestal_cur; };
  for (const Grey g : {Grey{0.f, 65535.f, 0.f}, Grey{30000.f, 30200.f, 29000.f}}) {
    std::vector<float> ref = random_floats(std::size_t(w) * h, 31, g.lo, g.hi);
    for (float& v : ref) v = std::round(v);  // 16-bit grey levels
    const std::vector<float> noise = random_floats(std::size_t(w) * h, 32, -0.01f * (g.hi - g.lo), 0.01f * (g.hi - g.lo));
    std::vector<float> cur(ref.size());
    for (int y = 0; y < h; ++y)  // cur: ref moved by (-2, 3), 0.9 gain, pedestal, noise; integers, <= 65535
      for (int x = 0; x < w; ++x) {
        const int sx = std::min(std::max(x + 2, 0), w - 1), sy = std::min(std::max(y - 3, 0), h - 1);
        const float v = 0.9f * ref[sy * w + sx] + g.pedestal_cur + noise[y * w + x];
        cur[y * w + x] = std::round(std::min(std::max(v, 0.0f), 65535.0f));
      }
    const ImageView rv(ref.data(), w, h), cv(cur.data(), w, h);
    CsmSurface s;
    for (double k : {0.0, 0.2}) {
      for (double gain : {1.0, 1.1}) {
        const double offset = gain == 1.0 ? 0.0 : -2500.0;
        SCOPED_TRACE(testing::Message() << "grey " << g.lo << ".." << g.hi << " k=" << k << " gain=" << gain);
        ASSERT_EQ(s.evaluate(rv, cv, x0, y0, n, Window{-8, 8, -8, 8}, k, 0.0, gain, offset), Status::ok);
        for (int dy = -8; dy <= 8; ++dy)
          for (int dx = -8; dx <= 8; ++dx)
            ASSERT_NEAR(s.at(dx, dy), direct_csm(rv, cv, x0, y0, n, dx, dy, k, gain, offset), 1e-5)
                << "dx=" << dx << " dy=" << dy;
        int px, py;
        double best;
        s.argmax(&px, &py, &best);
        EXPECT_EQ(px, -2);
        EXPECT_EQ(py, 3);
      }
    }
  }
}

// CSM is scale-free, and so is its evaluation: both images multiplied by 2^e (e = -120..100, grey
// levels from ~1e-34 to ~3e32) give the very same values, bit for bit (the block scale is a power
// of two, so every float operation is the unscaled one times a power of two); a factor 1e10 or
// 1e-30 (not a power of two, so the inputs themselves round differently) agrees to 1e-5.
TEST(CsmSurface, ScaleFreeForAnyFiniteGreyLevels) {
  const Pair p(64, 64, 13);
  const int n = 16, x0 = 24, y0 = 24;
  const Window wanted{-6, 6, -6, 6};
  CsmSurface s;
  ASSERT_EQ(s.evaluate(p.ref_view(), p.cur_view(), x0, y0, n, wanted, 0.2, 0.0), Status::ok);
  const std::vector<double> plain = s.values();
  for (double factor : {0x1p-120, 0x1p-40, 0x1p20, 0x1p100, 1e10, 1e-30}) {
    SCOPED_TRACE(testing::Message() << "factor " << factor);
    std::vector<float> ref(p.ref), cur(p.cur);
    for (float& v : ref) v = static_cast<float>(v * factor);
    for (float& v : cur) v = static_cast<float>(v * factor);
    ASSERT_EQ(s.evaluate(ImageView(ref.data(), p.w, p.h), ImageView(cur.data(), p.w, p.h), x0, y0, n, wanted, 0.2,
                         0.0),
              Status::ok);
    const bool exact = std::ilogb(factor) == std::log2(factor);
    for (std::size_t i = 0; i < plain.size(); ++i) {
      if (exact)
        ASSERT_EQ(s.values()[i], plain[i]) << "candidate " << i;
      else
        ASSERT_NEAR(s.values()[i], plain[i], 1e-5) << "candidate " << i;
    }
  }
}

// One hot pixel in cur (1e30, or the float32 maximum) changes only the candidates whose block
// contains it: every other value is bit-identical to the clean image's (the box sums never
// subtract, so the huge value cannot cancel out of later sums), and none is NaN.
TEST(CsmSurface, HotPixelChangesOnlyTheCandidatesContainingIt) {
  const Pair p(80, 80, 17);
  const int n = 16, x0 = 32, y0 = 30, hx = 33, hy = 46;  // not in the true match (3, -2)
  const Window wanted{-10, 10, -10, 10};
  CsmSurface clean;
  ASSERT_EQ(clean.evaluate(p.ref_view(), p.cur_view(), x0, y0, n, wanted, 0.2, 0.0), Status::ok);
  for (float hot : {1e30f, 3.4028235e38f, -3.4028235e38f}) {
    SCOPED_TRACE(testing::Message() << "hot pixel " << hot);
    std::vector<float> cur(p.cur);
    cur[hy * p.w + hx] = hot;
    CsmSurface s;
    ASSERT_EQ(s.evaluate(p.ref_view(), ImageView(cur.data(), p.w, p.h), x0, y0, n, wanted, 0.2, 0.0), Status::ok);
    int changed = 0;
    for (int dy = -10; dy <= 10; ++dy)
      for (int dx = -10; dx <= 10; ++dx) {
        const double v = s.at(dx, dy);
        ASSERT_TRUE(std::isfinite(v) && std::abs(v) <= 1.0) << "dx=" << dx << " dy=" << dy << " " << v;
        const bool contains = hx >= x0 + dx && hx < x0 + dx + n && hy >= y0 + dy && hy < y0 + dy + n;
        if (!contains)
          ASSERT_EQ(v, clean.at(dx, dy)) << "dx=" << dx << " dy=" << dy;
        else
          changed += v != clean.at(dx, dy);
      }
    EXPECT_GT(changed, 100);  // the hot pixel does drag those candidates' CSM towards 0
    int px, py;
    double best;
    s.argmax(&px, &py, &best);
    EXPECT_EQ(px, 3);  // the pair's shift still wins
    EXPECT_EQ(py, -2);
  }
}

// Windows far beyond any image are exact in 64 bits and clipped to the image: the int extremes as
// centre and half-width give `outside` (nothing to evaluate) or the window the image allows.
TEST(CsmSurface, ExtremeWindowsAreClippedNotOverflowed) {
  const Pair p(48, 40, 19);
  const int n = 16, x0 = 10, y0 = 12;
  constexpr int kMax = 2147483647, kMin = -2147483647 - 1;
  CsmSurface s;
  for (int c : {kMax, kMin, kMax - 5, -2147483000})
    EXPECT_EQ(s.evaluate(p.ref_view(), p.cur_view(), x0, y0, n, Window::around(c, 0, 4), 0.2, 0.0), Status::outside)
        << "centre " << c;
  ASSERT_EQ(s.evaluate(p.ref_view(), p.cur_view(), x0, y0, n, Window::around(0, 0, kMax), 0.2, 0.0), Status::ok);
  EXPECT_EQ(s.window().dx_min, -x0);
  EXPECT_EQ(s.window().dx_max, 48 - n - x0);
  EXPECT_EQ(s.window().dy_min, -y0);
  EXPECT_EQ(s.window().dy_max, 40 - n - y0);
  EXPECT_EQ(s.values().size(), static_cast<std::size_t>(48 - n + 1) * (40 - n + 1));
  // Centre (kMax, kMin), half kMax: exactly dx = 0 .. 2 kMax and dy = -2^32 + 1 .. -1, clipped.
  ASSERT_EQ(s.evaluate(p.ref_view(), p.cur_view(), x0, y0, n, Window::around(kMax, kMin, kMax), 0.2, 0.0), Status::ok);
  EXPECT_EQ(s.window().dx_min, 0);
  EXPECT_EQ(s.window().dx_max, 48 - n - x0);
  EXPECT_EQ(s.window().dy_min, -y0);
  EXPECT_EQ(s.window().dy_max, -1);
  EXPECT_EQ(s.evaluate(p.ref_view(), p.cur_view(), kMax - 3, y0, n, Window::around(0, 0, 4), 0.2, 0.0),
            Status::outside);  // the block itself: x0 + n overflows an int
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// CsmSurface::search_neighbourhood (the image-shift steps' nine candidates)

// The (n + 2) x (n + 2) area of cur around the block at (x0, y0) (candidates -1..1), copied into
// rows of `stride` floats whose padding holds `pad` (which the kernels must never use).
std::vector<float> neighbourhood_area(const ImageView& cur, int x0, int y0, int n, int stride, float pad) {
  std::vector<float> area(static_cast<std::size_t>(n + 2) * stride, pad);
  for (int r = 0; r < n + 2; ++r)
    for (int c = 0; c < n + 2; ++c) area[static_cast<std::size_t>(r) * stride + c] = cur.at(x0 - 1 + c, y0 - 1 + r);
  return area;
}

// Every block side from 3 to 70 (one lane group to five, with every remainder), k with and without
// the NMSE term, a gain/offset map, and padding full of NaN: the nine values equal the direct
// definition to 1e-5 and search()'s over the same window to 5e-6 (the sums only run in another
// order; both float correlations are off the double definition by up to ~2e-6 here); the window
// and the argmax are search()'s.
TEST(CsmSurface, NeighbourhoodMatchesDirectDefinitionAndSearch) {
  const Pair p(100, 100, 23);
  CsmSurface s, generic;
  for (int n = 3; n <= 70; ++n)
    for (double k : {0.0, 0.2})
      for (double gain : {1.0, 0.8}) {
        SCOPED_TRACE(testing::Message() << "n=" << n << " k=" << k << " gain=" << gain);
        const double offset = gain == 1.0 ? 0.0 : 12.0;
        const int x0 = 100 - n - 6, y0 = 4;  // the area is centred on the true shift (3, -2)
        const int stride = n + 2 + (n % 5);
        const auto area = neighbourhood_area(p.cur_view(), x0 + 3, y0 - 2, n, stride, std::nanf(""));
        const ImageView av(area.data(), n + 2, n + 2, stride);
        ASSERT_EQ(s.set_block(p.ref_view(), x0, y0, n, 0.0), Status::ok);
        ASSERT_EQ(s.search_neighbourhood(av, k, gain, offset), Status::ok);
        ASSERT_EQ(generic.set_block(p.ref_view(), x0, y0, n, 0.0), Status::ok);
        ASSERT_EQ(generic.search(av, 1, 1, Window{-1, 1, -1, 1}, k, gain, offset), Status::ok);
        ASSERT_EQ(s.window().dx_min, -1);
        ASSERT_EQ(s.window().dy_max, 1);
        ASSERT_EQ(s.values().size(), 9u);
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            const double v = s.at(dx, dy);
            ASSERT_NEAR(v, direct_csm(p.ref_view(), p.cur_view(), x0, y0, n, 3 + dx, -2 + dy, k, gain, offset), 1e-5)
                << "dx=" << dx << " dy=" << dy;
            ASSERT_NEAR(v, generic.at(dx, dy), 5e-6) << "dx=" << dx << " dy=" << dy;
          }
        int px, py, gx, gy;
        double best, gbest;
        s.argmax(&px, &py, &best), generic.argmax(&gx, &gy, &gbest);
        if (std::abs(best - gbest) > 1e-5) {  // a near tie may fall either way
          EXPECT_EQ(px, gx);
          EXPECT_EQ(py, gy);
        }
      }
}

// The image-shift step's fused path: an area mapped by area_map() (from the 25 samples that
// search_neighbourhood takes its level from) and searched by search_neighbourhood_mapped() gives
// search_neighbourhood()'s nine values (to 1e-6: that one may map with fused multiply-adds), for
// every block side from 3 to 70 and a gain/offset map; without a block, low_texture.
TEST(CsmSurface, NeighbourhoodMappedIsTheSameSearch) {
  const Pair p(100, 100, 31);
  CsmSurface s;
  EXPECT_EQ(s.search_neighbourhood_mapped(nullptr, CsmSurface::AreaMap{}, 0.2), Status::low_texture);
  for (int n = 3; n <= 70; ++n)
    for (double gain : {1.0, 0.8}) {
      SCOPED_TRACE(testing::Message() << "n=" << n << " gain=" << gain);
      const double offset = gain == 1.0 ? 0.0 : 12.0;
      const int x0 = 100 - n - 6, y0 = 4;
      const auto area = neighbourhood_area(p.cur_view(), x0 + 3, y0 - 2, n, n + 2, 0.0f);
      const ImageView av(area.data(), n + 2, n + 2);
      ASSERT_EQ(s.set_block(p.ref_view(), x0, y0, n, 0.0), Status::ok);
      ASSERT_EQ(s.search_neighbourhood(av, 0.2, gain, offset), Status::ok);
      const std::vector<double> want = s.values();
      float samples[25];
      for (int i = 0; i < 5; ++i)
        for (int j = 0; j < 5; ++j) samples[5 * i + j] = av.at(1 + j * (n - 1) / 4, 1 + i * (n - 1) / 4);
      const CsmSurface::AreaMap map = s.area_map(samples, gain, offset);
      const int len = CsmSurface::mapped_row_length(n);
      ASSERT_GE(len, n + 2);
      ASSERT_EQ(len % 16, 0);
      std::vector<float> mapped(static_cast<std::size_t>(n + 2) * len, 0.0f);
      for (int r = 0; r < n + 2; ++r)
        for (int c = 0; c < n + 2; ++c) mapped[static_cast<std::size_t>(r) * len + c] = map.fgain * av.at(c, r) + map.fshift;
      ASSERT_EQ(s.search_neighbourhood_mapped(mapped.data(), map, 0.2), Status::ok);
      ASSERT_EQ(s.window().dx_min, -1);
      ASSERT_EQ(s.window().dy_max, 1);
      for (int i = 0; i < 9; ++i) ASSERT_NEAR(s.values()[i], want[i], 1e-6) << "candidate " << i;
    }
}

// At the true shift the centre wins; with a hot pixel (1e30, the float32 maximum) in the area's
// last column only the candidates whose block contains it change (dx = +1): the others are
// bit-identical to the clean area's (no sum subtracts), and nothing is NaN. Without a block:
// low_texture.
TEST(CsmSurface, NeighbourhoodHotPixelAndStatuses) {
  const Pair p(80, 80, 29);
  const int n = 20, x0 = 30, y0 = 30;
  CsmSurface s;
  const auto clean_area = neighbourhood_area(p.cur_view(), x0 + 3, y0 - 2, n, n + 2, 0.0f);
  const ImageView clean_view(clean_area.data(), n + 2, n + 2);
  EXPECT_EQ(s.search_neighbourhood(clean_view, 0.2), Status::low_texture);
  ASSERT_EQ(s.set_block(p.ref_view(), x0, y0, n, 0.0), Status::ok);
  ASSERT_EQ(s.search_neighbourhood(clean_view, 0.2), Status::ok);
  const std::vector<double> clean = s.values();
  int px, py;
  double best;
  s.argmax(&px, &py, &best);
  EXPECT_EQ(px, 0);
  EXPECT_EQ(py, 0);
  for (float hot : {1e30f, 3.4028235e38f}) {
    SCOPED_TRACE(testing::Message() << "hot pixel " << hot);
    std::vector<float> area(clean_area);
    area[10 * (n + 2) + (n + 1)] = hot;  // row 10, last column: only in the dx = +1 blocks
    ASSERT_EQ(s.search_neighbourhood(ImageView(area.data(), n + 2, n + 2), 0.2), Status::ok);
    for (int i = 0; i < 9; ++i) {
      ASSERT_TRUE(std::isfinite(s.values()[i]));
      if (i % 3 != 2)
        ASSERT_EQ(s.values()[i], clean[i]) << "candidate " << i;
      else
        EXPECT_NE(s.values()[i], clean[i]) << "candidate " << i;
    }
  }
}

// ---------------------------------------------------------------------------------------------
// csm_at / csm_at_points (one candidate, no search)

// Against the double-precision definition to 1e-6 (the sums are double; the final division, as in
// every CSM here, is float: csm_from_sums) for block sides with and
// without an 8-column remainder, candidates at and off the true shift, k with and without the NMSE
// term, a gain/offset map, and 16-bit grey levels on a pedestal (30000-30200, cur 29000 higher);
// against CsmSurface::search's value of the same candidate to 2e-5 (its float correlation is within
// 1e-5 of the definition: CsmSurface.PrecisionAt64PxBlocksAnd16BitGreyLevels).
TEST(CsmAt, MatchesDirectDefinitionAndSearch) {
  const Pair p(110, 100, 37);
  std::vector<float> ped_ref(p.ref), ped_cur(p.cur);
  for (float& v : ped_ref) v = std::round(30000.0f + 200.0f * v / 255.0f);
  for (float& v : ped_cur) v = std::round(59000.0f + 200.0f * v / 340.0f);
  struct Images { ImageView ref, cur; };
  const Images sets[] = {{p.ref_view(), p.cur_view()},
                         {ImageView(ped_ref.data(), p.w, p.h), ImageView(ped_cur.data(), p.w, p.h)}};
  CsmSurface surface;
  for (const Images& im : sets)
    for (int n : {3, 8, 15, 16, 33, 64})
      for (double k : {0.0, 0.2})
        for (double gain : {1.0, 0.9}) {
          const double offset = gain == 1.0 ? 0.0 : 7.0;
          const int x0 = 20, y0 = 16;
          ASSERT_EQ(surface.set_block(im.ref, x0, y0, n, 0.0), Status::ok);
          ASSERT_EQ(surface.search(im.cur, x0, y0, Window{-4, 4, -4, 4}, k, gain, offset), Status::ok);
          for (auto [dx, dy] : {std::pair{3, -2}, std::pair{0, 0}, std::pair{-4, 4}, std::pair{2, -1}}) {
            SCOPED_TRACE(testing::Message() << "n=" << n << " k=" << k << " gain=" << gain << " d=(" << dx << ", " << dy << ")");
            double v = -9.0;
            ASSERT_EQ(optistrain::match::csm_at(im.ref, im.cur, x0, y0, n, dx, dy, k, 0.0, gain, offset, &v), Status::ok);
            EXPECT_NEAR(v, direct_csm(im.ref, im.cur, x0, y0, n, dx, dy, k, gain, offset), 1e-6);
            EXPECT_NEAR(v, surface.at(dx, dy), 2e-5);
          }
        }
}

// Statuses: a block that leaves either image is outside (also for displacements far beyond any
// image), a constant reference block low_texture, a constant candidate scores 0; both images times
// a power of two give the same values bit for bit.
TEST(CsmAt, StatusesAndScaleFree) {
  const Pair p(64, 64, 41);
  double v = 0.0;
  EXPECT_EQ(optistrain::match::csm_at(p.ref_view(), p.cur_view(), 50, 10, 16, 0, 0, 0.2, 0.0, 1.0, 0.0, &v), Status::outside);
  EXPECT_EQ(optistrain::match::csm_at(p.ref_view(), p.cur_view(), 10, 10, 16, 40, 0, 0.2, 0.0, 1.0, 0.0, &v), Status::outside);
  EXPECT_EQ(optistrain::match::csm_at(p.ref_view(), p.cur_view(), 10, 10, 16, INT64_MAX / 2, 0, 0.2, 0.0, 1.0, 0.0, &v),
            Status::outside);
  std::vector<float> flat(p.ref.size(), 17.0f);
  EXPECT_EQ(optistrain::match::csm_at(ImageView(flat.data(), 64, 64), p.cur_view(), 10, 10, 16, 0, 0, 0.2, 0.0, 1.0, 0.0, &v),
            Status::low_texture);
  ASSERT_EQ(optistrain::match::csm_at(p.ref_view(), ImageView(flat.data(), 64, 64), 10, 10, 16, 0, 0, 0.2, 0.0, 1.0, 0.0, &v),
            Status::ok);
  EXPECT_EQ(v, 0.0);
  double plain = 0.0;
  ASSERT_EQ(optistrain::match::csm_at(p.ref_view(), p.cur_view(), 20, 20, 16, 3, -2, 0.2, 0.0, 1.0, 0.0, &plain), Status::ok);
  EXPECT_GT(plain, 0.5);
  for (double factor : {0x1p-100, 0x1p90}) {
    std::vector<float> ref(p.ref), cur(p.cur);
    for (float& x : ref) x = static_cast<float>(x * factor);
    for (float& x : cur) x = static_cast<float>(x * factor);
    ASSERT_EQ(optistrain::match::csm_at(ImageView(ref.data(), 64, 64), ImageView(cur.data(), 64, 64), 20, 20, 16, 3, -2, 0.2,
                                        0.0, 1.0, 0.0, &v),
              Status::ok);
    EXPECT_EQ(v, plain) << "factor " << factor;
  }
}

// csm_at_points: csm_at per point, low_score at or below min_score, inactive points outside, the same
// results bit for bit with 1 and 3 threads.
TEST(CsmAt, PointsStatusesAndThreads) {
  const Pair p(96, 96, 43);
  const int n = 16;
  std::vector<double> centres;
  std::vector<int> d;
  for (int y = 4; y + n <= 92; y += 8)
    for (int x = 4; x + n <= 92; x += 8) {
      centres.push_back(x + 0.5 * (n - 1)), centres.push_back(y + 0.5 * (n - 1));
      const bool right = (x / 8 + y / 8) % 3 != 0;  // the true shift or a wrong one
      d.push_back(right ? 3 : -5), d.push_back(right ? -2 : 6);
    }
  const std::size_t count = centres.size() / 2;
  std::vector<std::uint8_t> active(count, 1);
  active[5] = 0;
  optistrain::match::Settings s;
  s.block = n, s.min_score = 0.5, s.k = 0.2;
  std::vector<double> score1(count), score3(count);
  std::vector<std::uint8_t> status1(count), status3(count);
  s.threads = 1;
  optistrain::match::csm_at_points(p.ref_view(), p.cur_view(), centres.data(), d.data(), active.data(), count, s,
                                   score1.data(), status1.data());
  s.threads = 3;
  optistrain::match::csm_at_points(p.ref_view(), p.cur_view(), centres.data(), d.data(), active.data(), count, s,
                                   score3.data(), status3.data());
  EXPECT_EQ(score1, score3);
  EXPECT_EQ(status1, status3);
  int ok = 0, low = 0;
  for (std::size_t i = 0; i < count; ++i) {
    SCOPED_TRACE(testing::Message() << "point " << i);
    if (i == 5) {
      EXPECT_EQ(status1[i], std::uint8_t(Status::outside));
      continue;
    }
    const int x0 = static_cast<int>(centres[2 * i] - 0.5 * (n - 1)), y0 = static_cast<int>(centres[2 * i + 1] - 0.5 * (n - 1));
    double v = 0.0;
    const Status st = optistrain::match::csm_at(p.ref_view(), p.cur_view(), x0, y0, n, d[2 * i], d[2 * i + 1], 0.2, 0.0, 1.0,
                                                0.0, &v);
    if (st != Status::ok) {
      EXPECT_EQ(status1[i], std::uint8_t(st));
      continue;
    }
    EXPECT_EQ(score1[i], v);
    EXPECT_EQ(status1[i], std::uint8_t(v > 0.5 ? Status::ok : Status::low_score));
    ok += v > 0.5, low += v <= 0.5;
  }
  EXPECT_GT(ok, 10);
  EXPECT_GT(low, 10);
}
