// Two-image matching (match_points, match_propagate; method.md §2-§4) on synthetic pairs whose
// displacement is known exactly: cur is the same analytic pattern as ref, evaluated at x - u.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <random>
#include <stdexcept>
#include <vector>

#include "optistrain/image_view.hpp"
#include "optistrain/match/match_grid.hpp"
#include "optistrain/match/match_points.hpp"
#include "optistrain/match/propagate.hpp"
#include "optistrain/match/settings.hpp"
#include "optistrain/status.hpp"

namespace {

using optistrain::ImageView;
using optistrain::Status;
using namespace optistrain::match;

// A smooth speckle-like pattern: 128 + a sum of random Gaussian blobs (sigma s0..s1 px, one per
// `area_per_blob` px^2), rendered analytically at (x - ux, y - uy), so a pair rendered with two
// shifts differs by an exact sub-pixel translation (no interpolation anywhere). Blobs are
// truncated at 5 sigma (exp(-12.5) ~ 4e-6 of the amplitude, below the float32 resolution).
struct Pattern {
  struct Blob { double x, y, s, a; };
  std::vector<Blob> blobs;
  Pattern(int w, int h, unsigned seed, double s0, double s1, double area_per_blob) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> px(-40.0, w + 40.0), py(-40.0, h + 40.0), ps(s0, s1), pa(-60.0, 60.0);
    const int count = static_cast<int>((w + 80) * (h + 80) / area_per_blob);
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
  SyntheticPair(int w_, int h_, double ux_, double uy_, unsigned seed = 1, double s0 = 1.2, double s1 = 2.5,
                double area_per_blob = 8.0)
      : w(w_), h(h_), ux(ux_), uy(uy_) {
    const Pattern p(w, h, seed, s0, s1, area_per_blob);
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

// Block 61, +-6 search, k = 0.2, 3x3 LM fit, no image-shift refinement. (The accuracy of
// peak fitting on a CSM surface is limited by the block: the surface of a finite block is not
// exactly symmetric around the true shift, ~0.01 px here, and a rotated/anisotropic peak biases
// the axis-aligned Gaussian; 61 px blocks on this pattern keep both well under the bounds.)
Settings base_settings(int block = 61) {
  Settings s;
  s.block = block;
  s.search = 6;
  s.k = 0.2;
  s.subpixel = Subpixel::gaussian_lm;
  s.fit_window = 3;
  s.shift_iterations = 0;
  return s;
}

// Largest |u - truth| component over the points, asserting each is `ok`.
double max_error_all_ok(const Results& r, double ux, double uy) {
  double worst = 0.0;
  for (std::size_t i = 0; i < r.size(); ++i) {
    EXPECT_EQ(r.status[i], std::uint8_t(Status::ok)) << "point " << i;
    worst = std::max({worst, std::abs(r.u[2 * i] - ux), std::abs(r.u[2 * i + 1] - uy)});
  }
  return worst;
}

// The shared pair of most tests: a 240 x 208 pattern translated by (2.3, -1.7), and a 16 x 13
// grid of interior points (every block and its whole +-6 search window inside both images).
const SyntheticPair& shifted_pair() {
  static const SyntheticPair p(240, 208, 2.3, -1.7, 1);
  return p;
}
std::vector<double> interior_grid(int* rows, int* cols) { return grid(40, 190, 40, 160, 10, rows, cols); }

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

// Search centres at the int extremes (a window whose centre +- half overflowed an int before:
// the hostile-user SIGSEGV) give `outside` with no undefined behaviour; a half-width of 2^31 - 1
// searches exactly what the image allows (the window is clipped), and finds the true shift.
TEST(MatchPoints, ExtremeSearchCentresAndWindows) {
  const SyntheticPair p(240, 208, 3.0, -2.0, 4);
  int rows, cols;
  const std::vector<double> centres = grid(60, 180, 60, 150, 40, &rows, &cols);
  const std::size_t n = centres.size() / 2;
  Settings s = base_settings();
  s.subpixel = Subpixel::none;
  s.search = 4;
  constexpr int kMax = 2147483647, kMin = -2147483647 - 1;
  for (int c : {kMax, kMin, 2147483000, -2147483000, 300000}) {
    SCOPED_TRACE(testing::Message() << "search centre " << c);
    const std::vector<int> sc(2 * n, c);
    const Results r = run_points(p, centres, s, sc.data());
    for (std::size_t i = 0; i < n; ++i) {
      EXPECT_EQ(r.status[i], std::uint8_t(Status::outside));
      EXPECT_EQ(r.score[i], 0.0);
    }
  }
  // Centre and half-width at the limits: the window kMin +- kMax is exactly -2^32 + 1 .. -1, so
  // every peak found has dx, dy <= -1 (a wrapped int window would have been anything).
  s.search = kMax;
  const std::vector<int> sc(2 * n, kMin);
  Results r = run_points(p, centres, s, sc.data());
  for (std::size_t i = 0; i < n; ++i) {
    EXPECT_LE(r.u[2 * i], -1.0) << "point " << i;
    EXPECT_LE(r.u[2 * i + 1], -1.0) << "point " << i;
  }
  r = run_points(p, centres, s);
  for (std::size_t i = 0; i < n; ++i) {
    EXPECT_EQ(r.status[i], std::uint8_t(Status::ok)) << "point " << i;
    EXPECT_EQ(r.u[2 * i], 3.0);
    EXPECT_EQ(r.u[2 * i + 1], -2.0);
  }
}

// Settings outside their ranges are refused (std::invalid_argument, one line naming the field)
// before any work, by every entry point; so are centres that are not finite pixel positions.
TEST(MatchPoints, RefusesSettingsOutOfRange) {
  const SyntheticPair& p = shifted_pair();
  std::vector<double> centres = {50, 50};
  Results r(1);
  auto run = [&](const Settings& s) {
    match_points(p.ref_view(), p.cur_view(), centres.data(), nullptr, nullptr, 1, s, r.view());
  };
  Settings s = base_settings();
  EXPECT_NO_THROW(run(s));
  const auto nan = std::nan("");
  for (auto broken : std::vector<void (*)(Settings&)>{
           [](Settings& t) { t.block = 0; }, [](Settings& t) { t.search = -1; }, [](Settings& t) { t.fit_window = 4; },
           [](Settings& t) { t.threads = -2; }, [](Settings& t) { t.shift_iterations = -1; },
           [](Settings& t) { t.k = std::nan(""); }, [](Settings& t) { t.gain = INFINITY; },
           [](Settings& t) { t.min_std = -1.0; }, [](Settings& t) { t.min_score = std::nan(""); }}) {
    Settings t = base_settings();
    broken(t);
    EXPECT_THROW(run(t), std::invalid_argument);
  }
  int x0, y0;
  EXPECT_THROW(block_origin(nan, 10.0, 21, &x0, &y0), std::invalid_argument);
  EXPECT_THROW(block_origin(10.0, 3e9, 21, &x0, &y0), std::invalid_argument);
  EXPECT_THROW(block_origin(-INFINITY, 10.0, 21, &x0, &y0), std::invalid_argument);
  // A valid but absurd thread count is capped, not obeyed: results are the same.
  s.threads = 1 << 30;
  const Results before = r;
  EXPECT_NO_THROW(run(s));
  EXPECT_TRUE(r.bitwise_equal(before));
}

// An exact integer translation (3, -2): the integer search alone (Subpixel::none) returns it
// exactly, with the perfect score CSM = R / (1 + k NMSE) = 1 / (1 + 0) = 1.
TEST(MatchPoints, ExactIntegerShiftWithoutSubpixel) {
  const SyntheticPair p(240, 208, 3.0, -2.0, 4);
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  Settings s = base_settings();
  s.subpixel = Subpixel::none;
  const Results r = run_points(p, centres, s);
  for (std::size_t i = 0; i < r.size(); ++i) {
    EXPECT_EQ(r.status[i], std::uint8_t(Status::ok));
    EXPECT_EQ(r.u[2 * i], 3.0);
    EXPECT_EQ(r.u[2 * i + 1], -2.0);
    EXPECT_NEAR(r.score[i], 1.0, 1e-5);  // float32 correlation sums
  }
}

// Sub-pixel accuracy on an exact translation, worst point of 208: the Gaussian fit alone (LM on
// 3x3 or 5x5, or the 3-point estimator) is within 0.05 px, and two image-shift refinements bring
// it within 0.02 px. (Measured worst: LM 3x3 0.036, 5x5 0.043, 3-point 0.044, with shifts 0.015.)
TEST(MatchPoints, SubpixelAccuracyOnExactTranslation) {
  const SyntheticPair& p = shifted_pair();
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  Settings s = base_settings();
  EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.05) << "LM 3x3";
  s.shift_iterations = 2;
  EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.02) << "LM 3x3 + 2 shifts";
  s.fit_window = 5;
  EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.02) << "LM 5x5 + 2 shifts";
  s.shift_iterations = 0;
  EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.05) << "LM 5x5";
  s = base_settings();
  s.subpixel = Subpixel::gaussian_3point;
  EXPECT_LT(max_error_all_ok(run_points(p, centres, s), p.ux, p.uy), 0.05) << "3-point";
}

// A 20 px displacement with a +-3 search: found when each point's window is centred on the
// prediction (20, 1); without it the true peak is out of reach, so no point may come back
// near the truth (the window's best lies on its edge: search_edge, or is a spurious peak).
TEST(MatchPoints, SearchCentresMoveTheWindow) {
  const SyntheticPair p(256, 170, 20.3, 0.6, 2);
  int rows, cols;
  const std::vector<double> centres = grid(40, 180, 40, 130, 14, &rows, &cols);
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
}

// Sub-pixel starts (PointMatcher::match_started): a start within a few tenths of a pixel of the
// truth is kept without the integer search (started, ok, as accurate as the search with the same
// image-shift steps); a start 2 px off, a NaN start, and any start without image-shift steps take
// the search, with exactly the search's results.
TEST(MatchPoints, StartsSkipTheSearchWhereTheyHold) {
  const SyntheticPair& p = shifted_pair();
  int rows, cols;
  const std::vector<double> centres = interior_grid(&rows, &cols);
  const std::size_t n = centres.size() / 2;
  Settings s = base_settings();
  s.shift_iterations = 2;
  const Results searched = run_points(p, centres, s);
  std::vector<double> starts;
  for (std::size_t i = 0; i < n; ++i) {
    const int kind = static_cast<int>(i % 3);  // 0: near the truth, 1: 2 px off, 2: NaN
    starts.push_back(kind == 0 ? p.ux + 0.2 : kind == 1 ? p.ux + 2.0 : std::nan(""));
    starts.push_back(kind == 0 ? p.uy - 0.3 : p.uy);
  }
  Results r(n);
  std::vector<std::uint8_t> started(n, 255);
  match_points(p.ref_view(), p.cur_view(), centres.data(), nullptr, nullptr, n, s, r.view(), starts.data(),
               started.data());
  for (std::size_t i = 0; i < n; ++i) {
    if (i % 3 == 0) {
      EXPECT_EQ(started[i], 1) << "point " << i;
      EXPECT_EQ(r.status[i], std::uint8_t(Status::ok));
      EXPECT_LT(std::abs(r.u[2 * i] - p.ux), 0.02);
      EXPECT_LT(std::abs(r.u[2 * i + 1] - p.uy), 0.02);
    } else {
      EXPECT_EQ(started[i], 0) << "point " << i;
      EXPECT_EQ(r.u[2 * i], searched.u[2 * i]);
      EXPECT_EQ(r.u[2 * i + 1], searched.u[2 * i + 1]);
      EXPECT_EQ(r.score[i], searched.score[i]);
      EXPECT_EQ(r.status[i], searched.status[i]);
    }
  }
  s.shift_iterations = 0;  // the paper's method: no predicted path
  const Results plain = run_points(p, centres, s);
  Results none(n);
  match_points(p.ref_view(), p.cur_view(), centres.data(), nullptr, nullptr, n, s, none.view(), starts.data(),
               started.data());
  EXPECT_TRUE(none.bitwise_equal(plain));
  EXPECT_EQ(std::count(started.begin(), started.end(), 1), 0);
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
  SyntheticPair p(192, 160, 1.7, 0.45, 3, 1.5, 3.5, 12.0);
  std::mt19937 rng(5);
  std::normal_distribution<float> noise(0.0f, 3.0f);
  for (float& v : p.cur) v += noise(rng);
  for (int y = 60; y < 110; ++y)
    for (int x = 60; x < 110; ++x) p.ref[y * p.w + x] = p.cur[y * p.w + x] = 100.0f;
  return p;
}

// match_points with 1, 2 and 3 threads (5x5 LM fit + 2 image-shift refinements: every code path
// that keeps per-thread state) gives the same u, score and status bit for bit.
TEST(ThreadInvariance, MatchPointsBitwiseIdentical) {
  const SyntheticPair p = mixed_pair();
  int rows, cols;
  const std::vector<double> centres = grid(10, 180, 10, 149, 7, &rows, &cols);
  Settings s = base_settings(21);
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

// match_propagate's waves fix the order of work, so 1, 2 and 3 threads give bitwise identical
// results and the same number of full searches (the flat patch also makes it re-seed).
TEST(ThreadInvariance, MatchPropagateBitwiseIdentical) {
  const SyntheticPair p = mixed_pair();
  int rows, cols;
  const std::vector<double> centres = grid(10, 180, 10, 149, 7, &rows, &cols);
  Settings s = base_settings(21);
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
    double err_full = 0.0, err_prop = 0.0;
    for (std::size_t i = 0; i < full.size(); ++i) {
      ASSERT_EQ(prop.status[i], std::uint8_t(Status::ok)) << "point " << i;
      if (iters == 0) {  // the local search finds the full search's peak and fit
        EXPECT_NEAR(prop.u[2 * i], full.u[2 * i], 1e-9) << "point " << i;
        EXPECT_NEAR(prop.u[2 * i + 1], full.u[2 * i + 1], 1e-9) << "point " << i;
        EXPECT_NEAR(prop.score[i], full.score[i], 1e-12) << "point " << i;
      } else {
        // Matched from the neighbours' prediction (PointMatcher::match_predicted): other image-shift
        // steps to the same estimate, and the CSM at the resampled position, not below the integer
        // peak's.
        EXPECT_NEAR(prop.u[2 * i], full.u[2 * i], 0.01) << "point " << i;
        EXPECT_NEAR(prop.u[2 * i + 1], full.u[2 * i + 1], 0.01) << "point " << i;
        EXPECT_GE(prop.score[i], full.score[i] - 1e-6) << "point " << i;
      }
      err_full += std::hypot(full.u[2 * i] - p.ux, full.u[2 * i + 1] - p.uy);
      err_prop += std::hypot(prop.u[2 * i] - p.ux, prop.u[2 * i + 1] - p.uy);
    }
    if (iters == 0)
      EXPECT_LE(err_prop, err_full * 1.1 + 1e-9) << "mean error " << err_prop / full.size() << " px against "
                                                 << err_full / full.size();
    else
      EXPECT_LE(err_prop, err_full * 1.2 + 1e-9) << "mean error " << err_prop / full.size() << " px against "
                                                 << err_full / full.size();
    if (iters > 0) {
      // Both against the full search run to convergence (every point takes both steps): the same
      // accuracy. At the default tolerance most full-search points stop after the step from the
      // Gaussian fit's estimate, which here (and on bench/peak_locking_propagate.py's sweep) leaves
      // less bias than the steps' fixed point that the propagated points start near.
      Settings converged = s;
      converged.shift_tolerance = 1e-3;
      const Results tight = run_points(p, centres, converged);
      double err_tight = 0.0;
      for (std::size_t i = 0; i < tight.size(); ++i) err_tight += std::hypot(tight.u[2 * i] - p.ux, tight.u[2 * i + 1] - p.uy);
      EXPECT_LE(err_prop, err_tight * 1.1 + 1e-9) << "mean error " << err_prop / full.size() << " px against "
                                                  << err_tight / full.size();
      EXPECT_LE(err_full, err_tight * 1.05 + 1e-9);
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

// A tile of a block grid, matched on crops of the images that cover its blocks and search windows
// (+ 8 px for the image-shift resampling) with the whole grid's grey offset, gives the whole
// grid's results bit for bit (tiles on several machines, optistrain.match(client=)). The image
// edge falls inside the search windows of the corner tile, so clipping is exercised too.
TEST(MatchGrid, TileOnCropsWithTheWholeGridsGreyLevelsIsBitwiseIdentical) {
  const SyntheticPair& p = shifted_pair();
  Settings s = base_settings(20);
  s.shift_iterations = 2;
  const BlockGrid whole{2, 3, 10, 19, 22};
  const int n = whole.rows * whole.cols;
  Results all(n);
  match_grid(p.ref_view(), p.cur_view(), whole, nullptr, s, all.view());
  const GreyLevels levels = grid_grey_levels(p.ref_view(), p.cur_view(), whole, s.block, s.gain, s.offset);
  for (const int corner : {0, 1}) {
    const int r0 = corner ? 0 : 5, r1 = corner ? 7 : 12, c0i = corner ? 0 : 6, c1 = corner ? 9 : 17;
    const int margin = s.search + 8;
    const int bx0 = whole.x0 + c0i * whole.step, by0 = whole.y0 + r0 * whole.step;
    const int ax0 = std::max(0, bx0 - margin), ay0 = std::max(0, by0 - margin);
    const int ax1 = std::min(p.w, whole.x0 + (c1 - 1) * whole.step + s.block + margin);
    const int ay1 = std::min(p.h, whole.y0 + (r1 - 1) * whole.step + s.block + margin);
    const ImageView ref(p.ref.data() + ay0 * p.w + ax0, ax1 - ax0, ay1 - ay0, p.w);
    const ImageView cur(p.cur.data() + ay0 * p.w + ax0, ax1 - ax0, ay1 - ay0, p.w);
    const BlockGrid tile{bx0 - ax0, by0 - ay0, whole.step, r1 - r0, c1 - c0i};
    Results part(static_cast<std::size_t>(tile.rows) * tile.cols);
    match_grid(ref, cur, tile, nullptr, s, part.view(), levels);
    Results expected(part.size());
    for (int i = 0; i < tile.rows; ++i)
      for (int j = 0; j < tile.cols; ++j) {
        const std::size_t k = static_cast<std::size_t>(i) * tile.cols + j;
        const std::size_t w = static_cast<std::size_t>(r0 + i) * whole.cols + c0i + j;
        expected.u[2 * k] = all.u[2 * w], expected.u[2 * k + 1] = all.u[2 * w + 1];
        expected.score[k] = all.score[w], expected.status[k] = all.status[w];
      }
    EXPECT_TRUE(part.bitwise_equal(expected)) << (corner ? "corner tile" : "inner tile");
  }
}
