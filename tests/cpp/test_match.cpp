// Two-image matching (match_points, match_propagate; method.md §2-§4) on synthetic pairs whose
// displacement is known exactly: cur is the same analytic pattern as ref, evaluated at x - u.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <stdexcept>
#include <vector>

#include "optistrain/image_view.hpp"
#include "optistrain/match/match_points.hpp"
#include "optistrain/match/propagate.hpp"
#include "optistrain/match/settings.hpp"
#include "optistrain/status.hpp"

namespace {

using optistrain::ImageView;
using optistrain::Status;
using namespace optistrain::match;

// A smooth speckle-like pattern: 128 + a sum of random Gaussian blobs (sigma 1.5-3.5 px),
// rendered analytically at (x - ux, y - uy), so a pair rendered with two shifts differs by an
// exact sub-pixel translation (no interpolation anywhere). Blobs are truncated at 5 sigma
// (exp(-12.5) ~ 4e-6 of the amplitude, below float32 resolution of the image).
struct Pattern {
  struct Blob { double x, y, s, a; };
  std::vector<Blob> blobs;
  Pattern(int w, int h, unsigned seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> px(-40.0, w + 40.0), py(-40.0, h + 40.0), ps(1.5, 3.5), pa(-60.0, 60.0);
    const int count = (w + 80) * (h + 80) / 12;
    for (int i = 0; i < count; ++i) blobs.push_back({px(rng), py(rng), ps(rng), pa(rng)});
  }
  std::vector<float> render(int w, int h, double ux, double uy) const {
    std::vector<double> img(static_cast<std::size_t>(w) * h, 128.0);
    for (const Blob& b : blobs) {
      const double bx = b.x + ux, by = b.y + uy, r = 5.0 * b.s;
      const int x0 = std::max(0, int(std::ceil(bx - r))), x1 = std::min(w - 1, int(std::floor(bx + r)));
      const int y0 = std::max(0, int(std::ceil(by - r))), y1 = std::min(h - 1, int(std::floor(by + r)));
      for (int y = y0; y <= y1; ++y)
        for (int x = x0; x <= x1; ++x) {
          const double d2 = (x - bx) * (x - bx) + (y - by) * (y - by);
          img[static_cast<std::size_t>(y) * w + x] += b.a * std::exp(-d2 / (2 * b.s * b.s));
        }
    }
    return std::vector<float>(img.begin(), img.end());
  }
};

struct SyntheticPair {
  int w, h;
  double ux, uy;
  std::vector<float> ref, cur;
  SyntheticPair(int w_, int h_, double ux_, double uy_, unsigned seed = 1) : w(w_), h(h_), ux(ux_), uy(uy_) {
    const Pattern p(w, h, seed);
    ref = p.render(w, h, 0.0, 0.0);
    cur = p.render(w, h, ux, uy);
  }
  ImageView ref_view() const { return ImageView(ref.data(), w, h); }
  ImageView cur_view() const { return ImageView(cur.data(), w, h); }
};

// Row-major grid of block centres x0..x1 step, y0..y1 step.
std::vector<double> grid(int x0, int x1, int y0, int y1, int step, int* rows, int* cols) {
  std::vector<double> c;
  *rows = 0;
  for (int y = y0; y <= y1; y += step, ++*rows)
    for (int x = x0; x <= x1; x += step) c.push_back(x), c.push_back(y);
  *cols = static_cast<int>(c.size() / 2) / *rows;
  return c;
}

struct Results {
  std::vector<double> u, score;
  std::vector<std::uint8_t> status;
  explicit Results(std::size_t n) : u(2 * n, -999.0), score(n, -999.0), status(n, 255) {}
  PointResults view() { return PointResults{u.data(), score.data(), status.data()}; }
  std::size_t size() const { return score.size(); }
  bool bitwise_equal(const Results& o) const {
    return std::memcmp(u.data(), o.u.data(), u.size() * sizeof(double)) == 0 &&
           std::memcmp(score.data(), o.score.data(), score.size() * sizeof(double)) == 0 && status == o.status;
  }
};

Results run_points(const SyntheticPair& p, const std::vector<double>& centres, const Settings& s,
                   const int* search_centres = nullptr, const std::uint8_t* active = nullptr) {
  Results r(centres.size() / 2);
  match_points(p.ref_view(), p.cur_view(), centres.data(), search_centres, active, r.size(), s, r.view());
  return r;
}

Settings base_settings() {
  Settings s;
  s.block = 21;
  s.search = 6;
  s.k = 0.2;
  s.subpixel = Subpixel::gaussian_lm;
  s.fit_window = 3;
  s.shift_iterations = 0;
  return s;
}

// Largest |u - truth| over the points, asserting each is `ok`.
double max_error_all_ok(const Results& r, double ux, double uy) {
  double worst = 0.0;
  for (std::size_t i = 0; i < r.size(); ++i) {
    EXPECT_EQ(r.status[i], std::uint8_t(Status::ok)) << "point " << i;
    worst = std::max({worst, std::abs(r.u[2 * i] - ux), std::abs(r.u[2 * i + 1] - uy)});
  }
  return worst;
}

// The shared pair of most tests: a 192 x 160 pattern translated by (2.35, -1.6), and a grid of
// interior points (every block and its whole +-6 search window inside both images).
const SyntheticPair& shifted_pair() {
  static const SyntheticPair p(192, 160, 2.35, -1.6, 1);
  return p;
}
std::vector<double> interior_grid(int* rows, int* cols) { return grid(20, 170, 20, 140, 10, rows, cols); }

// ---------------------------------------------------------------------------------------------

// block_origin maps a centre to the top-left pixel x0 = c - (n - 1) / 2 and rejects centres
// that are not on that lattice (odd n: integer centres; even n: half-integer centres).
TEST(BlockOrigin, LatticeAndRejection) {
  int x0 = -1, y0 = -1;
  block_origin(10.0, 25.0, 21, &x0, &y0);
  EXPECT_EQ(x0, 0);
  EXPECT_EQ(y0, 15);
  block_origin(7.5, 20.5, 16, &x0, &y0);
  EXPECT_EQ(x0, 0);
  EXPECT_EQ(y0, 13);
  EXPECT_THROW(block_origin(10.5, 25.0, 21, &x0, &y0), std::invalid_argument);
  EXPECT_THROW(block_origin(10.0, 25.3, 21, &x0, &y0), std::invalid_argument);
  EXPECT_THROW(block_origin(8.0, 20.5, 16, &x0, &y0), std::invalid_argument);
  // match_points validates every centre before matching.
  const SyntheticPair& p = shifted_pair();
  std::vector<double> centres = {50, 50, 60, 60, 70.5, 70};
  Results r(3);
  EXPECT_THROW(match_points(p.ref_view(), p.cur_view(), centres.data(), nullptr, nullptr, 3, base_settings(), r.view()),
               std::invalid_argument);
}

// The integer search alone (Subpixel::none) lands on the nearest integer shift, (2, -2).
TEST(MatchPoints, IntegerPeakWithoutSubpixel) {
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  Settings s = base_settings();
  s.subpixel = Subpixel::none;
  const Results r = run_points(shifted_pair(), centres, s);
  for (std::size_t i = 0; i < r.size(); ++i) {
    EXPECT_EQ(r.status[i], std::uint8_t(Status::ok));
    EXPECT_EQ(r.u[2 * i], 2.0);
    EXPECT_EQ(r.u[2 * i + 1], -2.0);
    EXPECT_GT(r.score[i], 0.5);
  }
}

// Sub-pixel accuracy on an exact translation: the LM Gaussian fit (3x3 and 5x5) alone is within
// 0.05 px; two image-shift refinements bring it within 0.02 px. The 3-point estimator is also
// checked against the 0.05 px bound.
TEST(MatchPoints, SubpixelAccuracyOnExactTranslation) {
  const SyntheticPair& p = shifted_pair();
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  Settings s = base_settings();
  for (int K : {3, 5}) {
    s.fit_window = K;
    s.shift_iterations = 0;
    EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.05) << "K=" << K;
    s.shift_iterations = 2;
    EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.02) << "K=" << K << ", 2 shift iterations";
  }
  s = base_settings();
  s.subpixel = Subpixel::gaussian_3point;
  EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.05) << "3-point";
}

// A 20 px displacement with a +-3 search: found when each point's window is centred on the
// prediction (20, 1); without it the true peak is out of reach, so no point may come back
// `ok` anywhere near the truth (the window's best is on its edge, or a spurious peak).
TEST(MatchPoints, SearchCentresMoveTheWindow) {
  const SyntheticPair p(200, 120, 20.3, 0.6, 2);
  int rows, cols;
  const std::vector<double> centres = grid(20, 150, 20, 95, 13, &rows, &cols);
  Settings s = base_settings();
  s.search = 3;
  std::vector<int> pred;
  for (int i = 0; i < rows * cols; ++i) pred.push_back(20), pred.push_back(1);
  EXPECT_LT(max_error_all_ok(run_points(p, centres, s, pred.data()), p.ux, p.uy), 0.05);

  const Results r = run_points(p, centres, s);
  int edge = 0;
  for (std::size_t i = 0; i < r.size(); ++i) {
    EXPECT_GT(std::abs(r.u[2 * i] - p.ux), 10.0) << "point " << i;
    EXPECT_LE(std::abs(r.u[2 * i]), 4.0);  // results stay in the searched window (+ sub-pixel)
    edge += r.status[i] == std::uint8_t(Status::search_edge);
  }
  EXPECT_GT(edge, 0);
  RecordProperty("search_edge_without_centres", edge);
}

// Points outside the `active` mask are reported `outside` with u = 0 and score 0; the active
// ones are exactly what an unmasked run gives.
TEST(MatchPoints, ActiveMask) {
  const SyntheticPair& p = shifted_pair();
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  std::vector<std::uint8_t> active(rows * cols, 1);
  for (std::size_t i = 0; i < active.size(); i += 3) active[i] = 0;
  const Results all = run_points(p, centres, base_settings());
  const Results masked = run_points(p, centres, base_settings(), nullptr, active.data());
  for (std::size_t i = 0; i < masked.size(); ++i) {
    if (!active[i]) {
      EXPECT_EQ(masked.status[i], std::uint8_t(Status::outside));
      EXPECT_EQ(masked.u[2 * i], 0.0);
      EXPECT_EQ(masked.u[2 * i + 1], 0.0);
      EXPECT_EQ(masked.score[i], 0.0);
    } else {
      EXPECT_EQ(masked.status[i], all.status[i]);
      EXPECT_EQ(masked.u[2 * i], all.u[2 * i]);
      EXPECT_EQ(masked.u[2 * i + 1], all.u[2 * i + 1]);
      EXPECT_EQ(masked.score[i], all.score[i]);
    }
  }
}

// A pair with texture, noise, a flat patch (low_texture points) and points near the border
// (clipped windows), so the statuses are mixed: the thread count must not change a single bit.
SyntheticPair mixed_pair() {
  SyntheticPair p(192, 160, 1.7, 0.45, 3);
  std::mt19937 rng(5);
  std::normal_distribution<float> noise(0.0f, 3.0f);
  for (float& v : p.cur) v += noise(rng);
  for (int y = 60; y < 110; ++y)
    for (int x = 60; x < 110; ++x) p.ref[y * p.w + x] = p.cur[y * p.w + x] = 100.0f;
  return p;
}

TEST(ThreadInvariance, MatchPointsBitwiseIdentical) {
  const SyntheticPair p = mixed_pair();
  int rows, cols;
  const std::vector<double> centres = grid(10, 180, 10, 149, 7, &rows, &cols);
  Settings s = base_settings();
  s.shift_iterations = 2;
  s.fit_window = 5;
  s.threads = 1;
  const Results one = run_points(p, centres, s);
  int kinds[8] = {};
  for (std::uint8_t st : one.status) ++kinds[st & 7];
  EXPECT_GT(kinds[int(Status::ok)], 0);
  EXPECT_GT(kinds[int(Status::low_texture)], 0);
  for (int t : {2, 3}) {
    s.threads = t;
    EXPECT_TRUE(one.bitwise_equal(run_points(p, centres, s))) << "threads=" << t;
  }
}

Results run_propagate(const SyntheticPair& p, const std::vector<double>& centres, int rows, int cols,
                      const Settings& s, std::size_t* full = nullptr, const std::uint8_t* active = nullptr) {
  Results r(centres.size() / 2);
  const std::size_t f = match_propagate(p.ref_view(), p.cur_view(), centres.data(), rows, cols, active, s,
                                        PropagationSettings{}, r.view());
  if (full) *full = f;
  return r;
}

TEST(ThreadInvariance, MatchPropagateBitwiseIdentical) {
  const SyntheticPair p = mixed_pair();
  int rows, cols;
  const std::vector<double> centres = grid(10, 180, 10, 149, 7, &rows, &cols);
  Settings s = base_settings();
  s.shift_iterations = 2;
  s.threads = 1;
  std::size_t full1 = 0, full = 0;
  const Results one = run_propagate(p, centres, rows, cols, s, &full1);
  for (int t : {2, 3}) {
    s.threads = t;
    EXPECT_TRUE(one.bitwise_equal(run_propagate(p, centres, rows, cols, s, &full))) << "threads=" << t;
    EXPECT_EQ(full, full1) << "threads=" << t;
  }
}

// On a continuous field, propagating from seeds with +-3 windows around the neighbours'
// displacements finds the same peak as the full +-6 search at every point, so the results are
// equal (up to the last bits of the CSM box sums, which are slid from a different window
// corner), and only the 9 seeds (and at most a couple of fallbacks) need a full search.
TEST(MatchPropagate, EqualsFullSearchOnSmoothField) {
  const SyntheticPair& p = shifted_pair();
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  for (int iters : {0, 2}) {
    SCOPED_TRACE(testing::Message() << "shift_iterations=" << iters);
    Settings s = base_settings();
    s.shift_iterations = iters;
    const Results full = run_points(p, centres, s);
    std::size_t searches = 0;
    const Results prop = run_propagate(p, centres, rows, cols, s, &searches);
    for (std::size_t i = 0; i < full.size(); ++i) {
      ASSERT_EQ(prop.status[i], std::uint8_t(Status::ok)) << "point " << i;
      EXPECT_NEAR(prop.u[2 * i], full.u[2 * i], 1e-9) << "point " << i;
      EXPECT_NEAR(prop.u[2 * i + 1], full.u[2 * i + 1], 1e-9) << "point " << i;
      EXPECT_NEAR(prop.score[i], full.score[i], 1e-12) << "point " << i;
    }
    EXPECT_GE(searches, 9u);
    EXPECT_LE(searches, 11u);
  }
}

// Inactive points are `outside` in propagation too, and do not stop the waves around them.
TEST(MatchPropagate, ActiveMask) {
  const SyntheticPair& p = shifted_pair();
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  std::vector<std::uint8_t> active(rows * cols, 1);
  for (int c = 0; c < cols; ++c) active[5 * cols + c] = 0;  // a whole inactive row splits the grid
  const Results r = run_propagate(p, centres, rows, cols, base_settings(), nullptr, active.data());
  for (std::size_t i = 0; i < r.size(); ++i) {
    if (!active[i]) {
      EXPECT_EQ(r.status[i], std::uint8_t(Status::outside));
      EXPECT_EQ(r.u[2 * i], 0.0);
      EXPECT_EQ(r.u[2 * i + 1], 0.0);
    } else {
      EXPECT_EQ(r.status[i], std::uint8_t(Status::ok));
      EXPECT_NEAR(r.u[2 * i], p.ux, 0.05);
      EXPECT_NEAR(r.u[2 * i + 1], p.uy, 0.05);
    }
  }
}

}  // namespace
