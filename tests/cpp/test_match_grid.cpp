// match_grid (the full search with correlations shared between overlapping blocks' cells)
// against a brute-force full search written here: every candidate's CSM from its definition,
// in double (direct_csm.hpp), over the window clipped to the image.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <initializer_list>
#include <stdexcept>
#include <vector>

#include "direct_csm.hpp"
#include "match/cell_sums.hpp"
#include "match/strip_correlate.hpp"
#include "optistrain/image_view.hpp"
#include "optistrain/match/csm.hpp"
#include "optistrain/match/match_grid.hpp"
#include "optistrain/match/match_points.hpp"
#include "optistrain/match/settings.hpp"
#include "optistrain/status.hpp"

namespace {

using optistrain::ImageView;
using optistrain::Status;
using namespace optistrain::match;
using optistrain::testing_helpers::direct_csm;
using optistrain::testing_helpers::random_floats;

// ref random in [0, 255]; cur = ref moved by (ux, uy) (integers), times 1.2 plus 7 plus noise.
struct Pair {
  int w, h;
  std::vector<float> ref, cur;
  Pair(int w_, int h_, int ux, int uy, unsigned seed)
      : w(w_), h(h_), ref(random_floats(std::size_t(w_) * h_, seed, 0.f, 255.f)), cur(ref.size()) {
    const std::vector<float> noise = random_floats(ref.size(), seed + 1, -4.f, 4.f);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        const int sx = std::min(std::max(x - ux, 0), w - 1), sy = std::min(std::max(y - uy, 0), h - 1);
        cur[y * w + x] = 1.2f * ref[sy * w + sx] + 7.0f + noise[y * w + x];
      }
  }
  ImageView ref_view() const { return ImageView(ref.data(), w, h); }
  ImageView cur_view() const { return ImageView(cur.data(), w, h); }
};

struct Results {
  std::vector<double> u, score;
  std::vector<std::uint8_t> status;
  explicit Results(std::size_t n) : u(2 * n, -999.0), score(n, -999.0), status(n, 255) {}
  PointResults view() { return PointResults{u.data(), score.data(), status.data()}; }
};

Results run_grid(const ImageView& ref, const ImageView& cur, const BlockGrid& g, const Settings& s,
                 const std::uint8_t* active = nullptr) {
  Results r(static_cast<std::size_t>(g.rows) * g.cols);
  match_grid(ref, cur, g, active, s, r.view());
  return r;
}

// Integer search only (no sub-pixel fit), so that u is the integer peak itself.
Settings integer_settings(int block, int search) {
  Settings s;
  s.block = block;
  s.search = search;
  s.k = 0.2;
  s.subpixel = Subpixel::none;
  s.shift_iterations = 0;
  return s;
}

// The brute-force search of one block: the direct CSM of every candidate of +-S clipped to cur,
// its maximum (first in row-major order on ties) and the status that peak implies.
struct Direct {
  int px = 0, py = 0;
  double best = -2.0;
  Status status = Status::outside;
};

Direct brute_force(const ImageView& ref, const ImageView& cur, int x0, int y0, const Settings& s) {
  const int n = s.block;
  const long long dx0 = std::max<long long>(-s.search, -x0), dx1 = std::min<long long>(s.search, cur.width - n - x0);
  const long long dy0 = std::max<long long>(-s.search, -y0), dy1 = std::min<long long>(s.search, cur.height - n - y0);
  Direct d;
  if (dx0 > dx1 || dy0 > dy1) return d;
  for (long long dy = dy0; dy <= dy1; ++dy)
    for (long long dx = dx0; dx <= dx1; ++dx) {
      const double v = direct_csm(ref, cur, x0, y0, n, int(dx), int(dy), s.k, s.gain, s.offset);
      if (v > d.best) d.best = v, d.px = int(dx), d.py = int(dy);
    }
  const bool edge = d.px == dx0 || d.px == dx1 || d.py == dy0 || d.py == dy1;
  d.status = !(d.best > s.min_score) ? Status::low_score : edge ? Status::search_edge : Status::ok;
  return d;
}

// Every block of the grid: same status as the brute force, the same integer peak (or, on a
// near tie, a peak whose direct CSM is within 1e-5 of the best), and its score to 1e-5.
void expect_grid_matches_brute_force(const ImageView& ref, const ImageView& cur, const BlockGrid& g, const Settings& s) {
  const Results r = run_grid(ref, cur, g, s);
  for (int i = 0; i < g.rows; ++i)
    for (int j = 0; j < g.cols; ++j) {
      const std::size_t k = static_cast<std::size_t>(i) * g.cols + j;
      const int x0 = g.x0 + j * g.step, y0 = g.y0 + i * g.step;
      SCOPED_TRACE(testing::Message() << "block (" << x0 << ", " << y0 << ")");
      const Direct d = brute_force(ref, cur, x0, y0, s);
      ASSERT_EQ(static_cast<Status>(r.status[k]), d.status);
      const int px = static_cast<int>(r.u[2 * k]), py = static_cast<int>(r.u[2 * k + 1]);
      ASSERT_EQ(r.u[2 * k], px);  // integer search: the peak itself
      if (px != d.px || py != d.py) {
        ASSERT_NEAR(direct_csm(ref, cur, x0, y0, s.block, px, py, s.k, s.gain, s.offset), d.best, 1e-5);
      }
      ASSERT_NEAR(r.score[k], d.best, 1e-5);
    }
}

// Grids with 2 to 16 cells per block side (steps down to 1 px), blocks reaching the image border (clipped
// windows), a brightness map, and a search window larger than the image (+-2^31 - 1: clipped to
// the displacements the image allows, so the cells stay small).
TEST(MatchGrid, EqualsBruteForceDirectSums) {
  const Pair p(96, 80, 3, -2, 5);
  struct Case { int block, step, search, x0, y0, rows, cols; double gain, offset; };
  const Case cases[] = {
      {16, 8, 5, 0, 0, 9, 10, 1.0, 0.0},     // m = 2, from the very corner to the far border
      {24, 8, 4, 4, 3, 6, 8, 1.0, 0.0},      // m = 3
      {16, 4, 3, 10, 12, 12, 16, 1.0, 0.0},  // m = 4: column strips from here on
      {20, 4, 3, 2, 5, 10, 18, 1.0, 0.0},    // m = 5
      {16, 2, 4, 0, 1, 30, 40, 1.0, 0.0},    // m = 8, blocks reaching the right border
      {16, 1, 3, 7, 6, 20, 70, 1 / 1.2, -7 / 1.2},  // m = 16, cols > the strip chunk (32)
      {16, 8, 5, 8, 8, 7, 8, 1 / 1.2, -7 / 1.2},  // cur mapped back onto ref's grey levels
      {16, 8, 2147483647, 0, 0, 9, 10, 1.0, 0.0},  // whole-image search
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(testing::Message() << "block " << c.block << " step " << c.step << " search " << c.search);
    Settings s = integer_settings(c.block, c.search);
    s.gain = c.gain, s.offset = c.offset;
    expect_grid_matches_brute_force(p.ref_view(), p.cur_view(), BlockGrid{c.x0, c.y0, c.step, c.rows, c.cols}, s);
  }
}

// One hot pixel in cur (1e30 or the float32 maximum) is just a grey level to the direct
// definition: the grid search still equals the brute force on every block (the blocks whose
// candidates contain it see their CSM there dragged to ~0; no other block changes).
TEST(MatchGrid, HotPixelInCurEqualsBruteForce) {
  for (float hot : {1e30f, 3.4028235e38f}) {
    SCOPED_TRACE(testing::Message() << "hot pixel " << hot);
    Pair p(96, 80, 3, -2, 7);
    p.cur[37 * p.w + 45] = hot;
    Settings s = integer_settings(16, 5);
    s.min_score = 1e-3;  // blocks whose every candidate holds the pixel peak at ~1e-30: low_score
    expect_grid_matches_brute_force(p.ref_view(), p.cur_view(), BlockGrid{0, 0, 8, 9, 10}, s);
  }
}

// A hot pixel in ref: the blocks that contain it cannot be matched (low_score, never NaN); every
// other block keeps the clean image's status and peak, and its score to float rounding (the grid's
// grey-level origin is a median, which one pixel barely moves).
TEST(MatchGrid, HotPixelInRefChangesOnlyTheBlocksContainingIt) {
  const Pair clean(96, 80, 3, -2, 9);
  const BlockGrid g{0, 0, 8, 9, 10};
  Settings s = integer_settings(16, 5);
  s.min_score = 0.5;  // as in the Python API: a block of a spike and noise has no usable peak
  const Results base = run_grid(clean.ref_view(), clean.cur_view(), g, s);
  for (float hot : {1e30f, -3.4028235e38f}) {
    SCOPED_TRACE(testing::Message() << "hot pixel " << hot);
    Pair p = clean;
    const int hx = 44, hy = 37;
    p.ref[hy * p.w + hx] = hot;
    const Results r = run_grid(p.ref_view(), p.cur_view(), g, s);
    int containing = 0;
    for (int i = 0; i < g.rows; ++i)
      for (int j = 0; j < g.cols; ++j) {
        const std::size_t k = static_cast<std::size_t>(i) * g.cols + j;
        ASSERT_TRUE(std::isfinite(r.score[k]) && std::isfinite(r.u[2 * k]) && std::isfinite(r.u[2 * k + 1]));
        const int x0 = j * g.step, y0 = i * g.step;
        if (hx >= x0 && hx < x0 + s.block && hy >= y0 && hy < y0 + s.block) {
          ++containing;
          EXPECT_EQ(r.status[k], std::uint8_t(Status::low_score)) << "block " << k;
          continue;
        }
        EXPECT_EQ(r.status[k], base.status[k]) << "block " << k;
        EXPECT_EQ(r.u[2 * k], base.u[2 * k]) << "block " << k;
        EXPECT_EQ(r.u[2 * k + 1], base.u[2 * k + 1]) << "block " << k;
        EXPECT_NEAR(r.score[k], base.score[k], 1e-6) << "block " << k;
      }
    EXPECT_EQ(containing, 4);
  }
}

// The shared cells give match_points' integer peaks and their scores to float rounding, and, with
// the sub-pixel fit and the image-shift refinement, the same bits for any thread count.
TEST(MatchGrid, AgreesWithMatchPointsAndIsThreadInvariant) {
  const Pair p(96, 80, 3, -2, 11);
  const BlockGrid g{4, 4, 8, 8, 9};
  Settings s = integer_settings(16, 6);
  std::vector<double> centres;
  for (int i = 0; i < g.rows; ++i)
    for (int j = 0; j < g.cols; ++j) centres.push_back(g.x0 + j * g.step + 7.5), centres.push_back(g.y0 + i * g.step + 7.5);
  Results points(centres.size() / 2);
  match_points(p.ref_view(), p.cur_view(), centres.data(), nullptr, nullptr, centres.size() / 2, s, points.view());
  const Results grid = run_grid(p.ref_view(), p.cur_view(), g, s);
  for (std::size_t k = 0; k < grid.score.size(); ++k) {
    EXPECT_EQ(grid.status[k], points.status[k]) << "block " << k;
    EXPECT_EQ(grid.u[2 * k], points.u[2 * k]) << "block " << k;
    EXPECT_EQ(grid.u[2 * k + 1], points.u[2 * k + 1]) << "block " << k;
    EXPECT_NEAR(grid.score[k], points.score[k], 1e-5) << "block " << k;
  }
  s.subpixel = Subpixel::gaussian_lm;
  s.shift_iterations = 2;
  s.threads = 1;
  const Results one = run_grid(p.ref_view(), p.cur_view(), g, s);
  s.threads = 2;
  const Results two = run_grid(p.ref_view(), p.cur_view(), g, s);
  EXPECT_EQ(std::memcmp(one.u.data(), two.u.data(), one.u.size() * sizeof(double)), 0);
  EXPECT_EQ(std::memcmp(one.score.data(), two.score.data(), one.score.size() * sizeof(double)), 0);
  EXPECT_EQ(one.status, two.status);
}

// The grid is checked in 64 bits before any work: a grid reaching past the image (even by an
// overflowing int product) or with a zero step is refused with std::invalid_argument.
// The box sums shared by a band of blocks (candidate_box_sums) equal, bit for bit, those a block
// forms from its own search area: CsmSurface::search with and without them gives identical values,
// for blocks whose own grey-level scale differs from the shared one (low- and high-contrast
// blocks), windows clipped at every border, a hot pixel in cur, and tables computed in different
// rectangles (chunks of columns and rows) of the image.
TEST(MatchGrid, SharedBoxSumsEqualEachBlocksOwnBitForBit) {
  const int w = 150, h = 120, n = 16;
  std::vector<float> cur = random_floats(std::size_t(w) * h, 31, 0.f, 255.f);
  std::vector<float> ref = random_floats(cur.size(), 32, 0.f, 255.f);
  for (int y = 0; y < 40; ++y)  // a low-contrast region of ref: those blocks get a larger scale
    for (int x = 0; x < 50; ++x) ref[y * w + x] = 100.0f + 0.01f * ref[y * w + x];
  cur[57 * w + 66] = 3.0e30f;  // a hot pixel
  const ImageView rv(ref.data(), w, h), cv(cur.data(), w, h);
  const double gain = 1.1, offset = -3.0, c1 = 130.25, scale = 1.0 / 64;
  const int bx0 = 0, by0 = 0, bcols = w - n + 1, brows = h - n + 1;  // every candidate of cur
  std::vector<double> ts(std::size_t(bcols) * brows), tq(ts.size());
  // The table in uneven chunks: columns [0, 37), [37, bcols), rows [0, 50), [50, brows).
  for (int cx : {0, 37})
    for (int cy : {0, 50}) {
      const int cw = cx == 0 ? 37 : bcols - 37, ch = cy == 0 ? 50 : brows - 50;
      candidate_box_sums(cv, bx0 + cx, by0 + cy, cw, ch, n, gain, offset, c1, scale, ts.data() + cy * bcols + cx,
                         tq.data() + cy * bcols + cx, bcols);
    }
  const int S = 5;
  const std::vector<double> values(std::size_t(2 * S + 1) * (2 * S + 1), 1.0);
  RawCorrelation plain{values.data(), Window::around(0, 0, S), 120.0, c1, scale};
  RawCorrelation shared = plain;
  shared.box_s = ts.data(), shared.box_q = tq.data(), shared.box_stride = bcols, shared.box_x0 = bx0,
  shared.box_y0 = by0;
  CsmSurface a, b;
  int compared = 0;
  for (int y0 : {0, 3, 20, 57, h - n - 2, h - n})
    for (int x0 : {0, 4, 30, 60, w - n - 1, w - n}) {
      SCOPED_TRACE(testing::Message() << "block at " << x0 << ", " << y0);
      ASSERT_EQ(a.set_block(rv, x0, y0, n, 0.0), Status::ok);
      ASSERT_EQ(b.set_block(rv, x0, y0, n, 0.0), Status::ok);
      const Status sa = a.search(cv, x0, y0, Window::around(0, 0, S), 0.2, gain, offset, &plain);
      const Status sb = b.search(cv, x0, y0, Window::around(0, 0, S), 0.2, gain, offset, &shared);
      ASSERT_EQ(sa, sb);
      ASSERT_EQ(a.values().size(), b.values().size());
      ASSERT_EQ(std::memcmp(a.values().data(), b.values().data(), a.values().size() * sizeof(double)), 0);
      compared += static_cast<int>(a.values().size());
    }
  EXPECT_GT(compared, 1000);
}

// A block's correlation sums from its m column strips (the dense steps' path: correlate_strip of
// n x step strips, then sum_parts) against the direct sums in double: the same bits when every
// product and partial sum is exact (small integers), and within the float rounding of a strip's
// sum, (n step + m) 2^-24 sum |t a|, for real grey levels.
TEST(CellSums, BlockFromStripsEqualsTheDirectSums) {
  const int n = 16, S = 5, W = 2 * S + 1;
  for (int step : {1, 2, 4, 8}) {
    const int m = n / step;
    for (bool integers : {true, false}) {
      SCOPED_TRACE(testing::Message() << "step " << step << (integers ? ", integers" : ", reals"));
      std::vector<float> tmpl = random_floats(std::size_t(n) * n, 41, -8.f, 8.f);
      std::vector<float> img = random_floats(std::size_t(n + W - 1) * (n + W - 1), 42, -8.f, 8.f);
      for (std::vector<float>* v : {&tmpl, &img})
        for (float& x : *v) x = integers ? std::round(x) : x * 31.7f;
      const int side = n + W - 1;
      std::vector<std::vector<float>> strips(m, std::vector<float>(std::size_t(W) * W));
      std::vector<const float*> parts(m);
      for (int q = 0; q < m; ++q) {
        std::vector<float> t(std::size_t(n) * step);
        for (int r = 0; r < n; ++r)
          for (int c = 0; c < step; ++c) t[r * step + c] = tmpl[r * n + q * step + c];
        const int cols = strip_area_cols(step, W), rows = strip_area_rows(n, W);
        std::vector<float> area(std::size_t(rows) * cols, 0.0f);
        for (int r = 0; r < side; ++r)
          for (int c = 0; c < step + W - 1; ++c) area[r * cols + c] = img[r * side + q * step + c];
        correlate_strip(t.data(), n, step, area.data(), cols, W, W, strips[q].data());
        parts[q] = strips[q].data();
      }
      std::vector<double> sums(std::size_t(W) * W);
      sum_parts(parts.data(), m, sums.size(), sums.data());
      for (int dy = 0; dy < W; ++dy)
        for (int dx = 0; dx < W; ++dx) {
          double direct = 0.0, magnitude = 0.0;
          for (int r = 0; r < n; ++r)
            for (int c = 0; c < n; ++c) {
              const double p = double(tmpl[r * n + c]) * img[(r + dy) * side + c + dx];
              direct += p, magnitude += std::abs(p);
            }
          const double got = sums[dy * W + dx];
          if (integers)
            ASSERT_EQ(got, direct) << "candidate " << dx << ", " << dy;
          else
            ASSERT_LE(std::abs(got - direct), (n * step + m) * std::ldexp(1.0, -24) * magnitude)
                << "candidate " << dx << ", " << dy;
        }
    }
  }
}

// The dense steps (column strips, in tasks of 32 blocks of a row): the same bits for any thread
// count, and a tile of the grid (starting at an odd column, so its tasks split the row elsewhere)
// matched on crops with the whole grid's grey levels gives the whole grid's results bit for bit.
TEST(MatchGrid, DenseStepsAreThreadAndTileInvariant) {
  const Pair p(120, 96, 2, -1, 17);
  for (int step : {1, 2, 4}) {
    SCOPED_TRACE(testing::Message() << "step " << step);
    Settings s = integer_settings(16, 4);
    s.subpixel = Subpixel::gaussian_lm;
    s.shift_iterations = 2;
    const BlockGrid whole{0, 0, step, (96 - 16) / step + 1, (120 - 16) / step + 1};
    s.threads = 1;
    const Results one = run_grid(p.ref_view(), p.cur_view(), whole, s);
    s.threads = 2;
    const Results two = run_grid(p.ref_view(), p.cur_view(), whole, s);
    ASSERT_EQ(std::memcmp(one.u.data(), two.u.data(), one.u.size() * sizeof(double)), 0);
    ASSERT_EQ(std::memcmp(one.score.data(), two.score.data(), one.score.size() * sizeof(double)), 0);
    ASSERT_EQ(one.status, two.status);

    const GreyLevels levels = grid_grey_levels(p.ref_view(), p.cur_view(), whole, s.block, s.gain, s.offset);
    const int r0 = 3, r1 = whole.rows - 2, c0 = 5, c1 = whole.cols - 1;  // rows/cols of the tile
    const int margin = s.search + 8;
    const int bx0 = c0 * step, by0 = r0 * step;
    const int ax0 = std::max(0, bx0 - margin), ay0 = std::max(0, by0 - margin);
    const int ax1 = std::min(p.w, (c1 - 1) * step + s.block + margin);
    const int ay1 = std::min(p.h, (r1 - 1) * step + s.block + margin);
    const ImageView ref(p.ref.data() + ay0 * p.w + ax0, ax1 - ax0, ay1 - ay0, p.w);
    const ImageView cur(p.cur.data() + ay0 * p.w + ax0, ax1 - ax0, ay1 - ay0, p.w);
    const BlockGrid tile{bx0 - ax0, by0 - ay0, step, r1 - r0, c1 - c0};
    Results part(static_cast<std::size_t>(tile.rows) * tile.cols);
    match_grid(ref, cur, tile, nullptr, s, part.view(), levels);
    for (int i = 0; i < tile.rows; ++i)
      for (int j = 0; j < tile.cols; ++j) {
        const std::size_t k = static_cast<std::size_t>(i) * tile.cols + j;
        const std::size_t w = static_cast<std::size_t>(r0 + i) * whole.cols + c0 + j;
        ASSERT_EQ(part.status[k], two.status[w]) << "tile block " << i << ", " << j;
        ASSERT_EQ(part.u[2 * k], two.u[2 * w]) << "tile block " << i << ", " << j;
        ASSERT_EQ(part.u[2 * k + 1], two.u[2 * w + 1]) << "tile block " << i << ", " << j;
        ASSERT_EQ(part.score[k], two.score[w]) << "tile block " << i << ", " << j;
      }
  }
}

// Inactive blocks at dense steps (a checkerboard of ROI holes and whole inactive strip tasks):
// outside, and every active block exactly as in the grid with all blocks active.
TEST(MatchGrid, DenseStepsInactiveBlocksChangeNoOther) {
  const Pair p(100, 80, 1, 2, 19);
  Settings s = integer_settings(16, 3);
  const BlockGrid g{0, 0, 1, 65, 85};
  std::vector<std::uint8_t> active(static_cast<std::size_t>(g.rows) * g.cols, 1);
  for (int i = 0; i < g.rows; ++i)
    for (int j = 0; j < g.cols; ++j)
      if ((i / 7 + j / 5) % 2 == 0 || (j >= 32 && j < 64 && i % 3 == 0)) active[i * g.cols + j] = 0;
  const Results all = run_grid(p.ref_view(), p.cur_view(), g, s);
  const Results some = run_grid(p.ref_view(), p.cur_view(), g, s, active.data());
  for (std::size_t k = 0; k < active.size(); ++k) {
    if (!active[k]) {
      ASSERT_EQ(some.status[k], std::uint8_t(Status::outside)) << "block " << k;
      continue;
    }
    ASSERT_EQ(some.status[k], all.status[k]) << "block " << k;
    ASSERT_EQ(some.u[2 * k], all.u[2 * k]) << "block " << k;
    ASSERT_EQ(some.u[2 * k + 1], all.u[2 * k + 1]) << "block " << k;
    ASSERT_EQ(some.score[k], all.score[k]) << "block " << k;
  }
}

TEST(MatchGrid, RefusesGridsOutsideTheImage) {
  const Pair p(48, 40, 0, 0, 13);
  const Settings s = integer_settings(16, 2);
  Results r(12);
  EXPECT_NO_THROW(match_grid(p.ref_view(), p.cur_view(), BlockGrid{0, 0, 8, 2, 5}, nullptr, s, r.view()));
  EXPECT_THROW(match_grid(p.ref_view(), p.cur_view(), BlockGrid{0, 0, 8, 2, 6}, nullptr, s, r.view()),
               std::invalid_argument);  // 5 * 8 + 16 > 48
  EXPECT_THROW(match_grid(p.ref_view(), p.cur_view(), BlockGrid{0, 0, 0, 2, 2}, nullptr, s, r.view()),
               std::invalid_argument);
  EXPECT_THROW(match_grid(p.ref_view(), p.cur_view(), BlockGrid{0, 0, 1 << 30, 1, 5}, nullptr, s, r.view()),
               std::invalid_argument);  // (cols - 1) * step overflows an int
}

}  // namespace
