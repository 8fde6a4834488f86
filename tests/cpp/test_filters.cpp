// Vector-field post-processing (method.md §5): anomalous-vector replacement (neighbour RMS test,
// normalised median test) and Gaussian smoothing, on fields whose correct output is known.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <random>
#include <vector>

#include "optistrain/filter/fill.hpp"
#include "optistrain/filter/outliers.hpp"
#include "optistrain/filter/smooth.hpp"
#include "optistrain/status.hpp"

namespace {

using optistrain::Status;
using optistrain::is_valid;

constexpr std::uint8_t kOk = std::uint8_t(Status::ok);
constexpr std::uint8_t kLowTexture = std::uint8_t(Status::low_texture);
constexpr std::uint8_t kReplaced = std::uint8_t(Status::replaced);

struct Field {
  int rows, cols;
  std::vector<double> u;
  std::vector<std::uint8_t> status;
  Field(int r, int c) : rows(r), cols(c), u(2 * r * c, 0.0), status(r * c, kOk) {}
  int idx(int r, int c) const { return r * cols + c; }
};

// u = (a + b c + e r, ...): a uniform-strain field (uniform when the slopes are 0).
Field linear_field(int rows, int cols, double sx, double sy) {
  Field f(rows, cols);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      f.u[2 * f.idx(r, c)] = 0.3 + sx * (0.05 * c + 0.02 * r);
      f.u[2 * f.idx(r, c) + 1] = -0.2 + sy * (0.01 * c - 0.04 * r);
    }
  return f;
}

// Valid 8-neighbours of (r, c), component d, computed here independently of the filters.
std::vector<double> valid_neighbours(const Field& f, int r, int c, int d) {
  std::vector<double> v;
  for (int dr = -1; dr <= 1; ++dr)
    for (int dc = -1; dc <= 1; ++dc) {
      const int rr = r + dr, cc = c + dc;
      if ((dr || dc) && rr >= 0 && rr < f.rows && cc >= 0 && cc < f.cols &&
          is_valid(Status(f.status[f.idx(rr, cc)])))
        v.push_back(f.u[2 * f.idx(rr, cc) + d]);
    }
  return v;
}
double mean_of(const std::vector<double>& v) {
  double s = 0.0;
  for (double x : v) s += x;
  return s / v.size();
}
double median_of(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t m = v.size() / 2;
  return v.size() % 2 ? v[m] : 0.5 * (v[m - 1] + v[m]);
}

struct Planted { int r, c, d; double delta; };

// Plants outliers (+-5 px in one component inside, +-4 px on the border) into `f`, one of them
// next to an invalid point
// holding a wild value (100, 100) that must neither be used as a neighbour nor be touched.
// Then checks that exactly the planted points are replaced, each by `expected(original, r, c, d)`
// (the neighbours' mean or median computed from the original field), and nothing else moves.
template <typename Filter, typename Expected>
void check_outlier_filter(Field f, Filter filter, Expected expected) {
  // Border points have only 5 (corner: 3) neighbours, so a border outlier pulls its border
  // neighbours' mean by delta / 5: 4 px keeps that pull (0.8 px) under the RMS test's 1 px floor,
  // as a planted outlier must not flag its sound neighbours.
  const Planted planted[] = {{2, 3, 0, 5.0}, {6, 7, 1, -5.0}, {0, 10, 0, -4.0}, {8, 0, 1, 4.0}, {4, 10, 0, 4.0}};
  for (const Planted& p : planted) f.u[2 * f.idx(p.r, p.c) + p.d] += p.delta;
  const int bad = f.idx(2, 4);  // next to the (2, 3) outlier
  f.status[bad] = kLowTexture;
  f.u[2 * bad] = f.u[2 * bad + 1] = 100.0;
  const Field before = f;

  const std::size_t replaced = filter(f);
  EXPECT_EQ(replaced, std::size(planted));
  for (int r = 0; r < f.rows; ++r)
    for (int c = 0; c < f.cols; ++c) {
      SCOPED_TRACE(testing::Message() << "r=" << r << " c=" << c);
      const int i = f.idx(r, c);
      const bool is_planted = std::any_of(std::begin(planted), std::end(planted),
                                          [&](const Planted& p) { return p.r == r && p.c == c; });
      if (is_planted) {
        EXPECT_EQ(f.status[i], kReplaced);
        for (int d = 0; d < 2; ++d) EXPECT_NEAR(f.u[2 * i + d], expected(before, r, c, d), 1e-12);
      } else {  // untouched, bit for bit (including the invalid point)
        EXPECT_EQ(f.status[i], before.status[i]);
        EXPECT_EQ(f.u[2 * i], before.u[2 * i]);
        EXPECT_EQ(f.u[2 * i + 1], before.u[2 * i + 1]);
      }
    }
}

// The paper's neighbour-RMS test with the defaults (factor 0.5, floor 1 px, 3 neighbours), on a
// uniform and on a linear field: only the planted vectors go, replaced by the mean of
// their valid neighbours (for a uniform field exactly the field value, unaffected by the wild
// invalid neighbour); the neighbours of an outlier (shifted mean 5/8 px < floor) stay.
TEST(ReplaceAnomalousRms, ReplacesExactlyThePlantedOutliers) {
  auto filter = [](Field& f) { return optistrain::filter::replace_anomalous_rms(f.u.data(), f.status.data(), f.rows, f.cols); };
  auto expected = [](const Field& f, int r, int c, int d) { return mean_of(valid_neighbours(f, r, c, d)); };
  check_outlier_filter(linear_field(9, 11, 0.0, 0.0), filter, expected);
  check_outlier_filter(linear_field(9, 11, 1.0, 1.0), filter, expected);
  // Uniform field: the replacement is the field value itself.
  Field f = linear_field(9, 11, 0.0, 0.0);
  f.u[2 * f.idx(4, 4)] += 5.0;
  ASSERT_EQ(filter(f), 1u);
  EXPECT_DOUBLE_EQ(f.u[2 * f.idx(4, 4)], 0.3);
  EXPECT_DOUBLE_EQ(f.u[2 * f.idx(4, 4) + 1], -0.2);
}

// Normalised median test (threshold 2, eps 0.1): same planted outliers, replaced by the
// component-wise median of their valid neighbours.
TEST(ReplaceNormalizedMedian, ReplacesExactlyThePlantedOutliers) {
  auto filter = [](Field& f) { return optistrain::filter::replace_normalized_median(f.u.data(), f.status.data(), f.rows, f.cols); };
  auto expected = [](const Field& f, int r, int c, int d) { return median_of(valid_neighbours(f, r, c, d)); };
  check_outlier_filter(linear_field(9, 11, 0.0, 0.0), filter, expected);
  check_outlier_filter(linear_field(9, 11, 1.0, 1.0), filter, expected);
}

// A vector with fewer valid neighbours than min_neighbours is never judged, however wild;
// an invalid point is never replaced even when it is the outlier.
TEST(OutlierFilters, NotEnoughNeighboursOrInvalid) {
  for (int which = 0; which < 2; ++which) {
    Field f = linear_field(5, 5, 0.0, 0.0);
    for (int c = 0; c < 5; ++c) f.status[f.idx(1, c)] = f.status[f.idx(3, c)] = kLowTexture;
    f.status[f.idx(2, 1)] = kLowTexture;  // (2, 2) keeps only 1 valid neighbour, (2, 3)
    f.u[2 * f.idx(2, 2)] += 50.0;
    f.u[2 * f.idx(0, 0)] += 50.0;  // invalid and wild: must stay as it is
    f.status[f.idx(0, 0)] = kLowTexture;
    const Field before = f;
    const std::size_t n = which == 0 ? optistrain::filter::replace_anomalous_rms(f.u.data(), f.status.data(), 5, 5)
                                     : optistrain::filter::replace_normalized_median(f.u.data(), f.status.data(), 5, 5);
    EXPECT_EQ(n, 0u) << "filter " << which;
    EXPECT_EQ(f.u, before.u);
    EXPECT_EQ(f.status, before.status);
  }
}

// gaussian_smooth fits a Gaussian-weighted plane around each point, so a linear field is
// reproduced everywhere: interior, borders, corners and around a hole of invalid points whose
// (wild) values must not leak in. The invalid points themselves are left untouched.
// A sigma far beyond the grid (1e12: its radius would overflow an int) is a plane fit over the whole
// grid, so it too reproduces the linear field.
TEST(GaussianSmooth, LinearFieldUnchanged) {
  for (double sigma : {0.7, 1.5, 3.0, 1e12}) {
    SCOPED_TRACE(testing::Message() << "sigma=" << sigma);
    Field f = linear_field(15, 17, 1.0, 1.0);
    for (int r = 6; r <= 8; ++r)
      for (int c = 7; c <= 9; ++c) f.status[f.idx(r, c)] = kLowTexture;
    f.status[f.idx(0, 3)] = kLowTexture;
    f.status[f.idx(14, 16)] = kLowTexture;
    for (std::size_t i = 0; i < f.status.size(); ++i)
      if (f.status[i] != kOk) f.u[2 * i] = 1e3, f.u[2 * i + 1] = -1e3;
    const Field before = f;
    optistrain::filter::gaussian_smooth(f.u.data(), f.status.data(), f.rows, f.cols, sigma);
    for (std::size_t i = 0; i < f.u.size(); ++i) EXPECT_NEAR(f.u[i], before.u[i], 1e-9) << "element " << i;
    for (std::size_t i = 0; i < f.status.size(); ++i)
      if (f.status[i] != kOk) {
        EXPECT_EQ(f.u[2 * i], 1e3);
        EXPECT_EQ(f.u[2 * i + 1], -1e3);
      }
    EXPECT_EQ(f.status, before.status);  // smoothing never changes a status
  }
}

// On white noise, a point with its whole neighbourhood (radius ceil(3 sigma)) valid gets exactly
// the Gaussian-weighted mean, computed here directly; the field's std drops by about
// 1 / (2 sqrt(pi) sigma) (0.19 for sigma = 1.5), asserted loosely as < 0.35.
TEST(GaussianSmooth, NoiseIsAveraged) {
  const int rows = 40, cols = 44;
  const double sigma = 1.5;
  const int radius = 5;  // ceil(3 sigma)
  Field f(rows, cols);
  std::mt19937 rng(17);
  std::normal_distribution<double> g(0.0, 1.0);
  for (double& v : f.u) v = g(rng);
  const Field before = f;
  optistrain::filter::gaussian_smooth(f.u.data(), f.status.data(), rows, cols, sigma);
  double s0 = 0.0, s1 = 0.0;
  int count = 0;
  for (int r = radius; r < rows - radius; ++r)
    for (int c = radius; c < cols - radius; ++c)
      for (int d = 0; d < 2; ++d) {
        double sw = 0.0, swu = 0.0;
        for (int dr = -radius; dr <= radius; ++dr)
          for (int dc = -radius; dc <= radius; ++dc) {
            const double w = std::exp(-0.5 * (dr * dr + dc * dc) / (sigma * sigma));
            sw += w, swu += w * before.u[2 * before.idx(r + dr, c + dc) + d];
          }
        const double v = f.u[2 * f.idx(r, c) + d];
        ASSERT_NEAR(v, swu / sw, 1e-9) << "r=" << r << " c=" << c << " d=" << d;
        s0 += before.u[2 * f.idx(r, c) + d] * before.u[2 * f.idx(r, c) + d], s1 += v * v, ++count;
      }
  const double ratio = std::sqrt(s1 / s0);
  EXPECT_LT(ratio, 0.35);
  EXPECT_GT(ratio, 0.08);  // it smooths, it does not zero the field
  for (double v : f.u) EXPECT_TRUE(std::isfinite(v));
}

// sigma <= 0 is a no-op, bit for bit.
TEST(GaussianSmooth, NonPositiveSigmaIsNoOp) {
  Field f(6, 7);
  std::mt19937 rng(3);
  std::normal_distribution<double> g(0.0, 1.0);
  for (double& v : f.u) v = g(rng);
  const Field before = f;
  optistrain::filter::gaussian_smooth(f.u.data(), f.status.data(), f.rows, f.cols, 0.0);
  EXPECT_EQ(f.u, before.u);
  optistrain::filter::gaussian_smooth(f.u.data(), f.status.data(), f.rows, f.cols, -1.0);
  EXPECT_EQ(f.u, before.u);
}

}  // namespace

// fill_lost: exact for an affine field where the first window with valid points spans a plane (a
// small hole, a lost border column: extrapolation), the
// mean where the valid points lie on a line, untouched valid points, independent of threads.
TEST(FillLost, AffineFieldIsRecoveredExactly) {
  const int rows = 23, cols = 31;
  const std::size_t n = static_cast<std::size_t>(rows) * cols;
  std::vector<double> truth(2 * n), u(2 * n);
  std::vector<std::uint8_t> valid(n, 1);
  for (int r = 0; r < rows; ++r)
    for (int c = 0; c < cols; ++c) {
      const std::size_t i = static_cast<std::size_t>(r) * cols + c;
      truth[2 * i] = 0.5 + 0.01 * c - 0.02 * r;
      truth[2 * i + 1] = -1.0 + 0.003 * c + 0.04 * r;
      const bool hole = (r > 5 && r < 9 && c > 8 && c < 12) || c == cols - 1;  // a 3x3 hole, a lost column
      valid[i] = hole ? 0 : 1;
      u[2 * i] = hole ? 99.0 : truth[2 * i];
      u[2 * i + 1] = hole ? -99.0 : truth[2 * i + 1];
    }
  std::vector<double> one = u, two = u;
  optistrain::filter::fill_lost(one.data(), valid.data(), rows, cols, 1);
  optistrain::filter::fill_lost(two.data(), valid.data(), rows, cols, 2);
  for (std::size_t k = 0; k < 2 * n; ++k) {
    EXPECT_NEAR(one[k], truth[k], 1e-9) << k;
    EXPECT_EQ(one[k], two[k]) << k;  // same bits for any thread count
  }
}

TEST(FillLost, CollinearNeighboursGiveTheirMeanAndNoValidPointChangesNothing) {
  const int rows = 5, cols = 5;
  std::vector<double> u(2 * 25, 7.0);
  std::vector<std::uint8_t> valid(25, 0);
  for (int c = 0; c < cols; ++c) valid[2 * cols + c] = 1, u[2 * (2 * cols + c)] = c, u[2 * (2 * cols + c) + 1] = 1.0;
  optistrain::filter::fill_lost(u.data(), valid.data(), rows, cols);
  EXPECT_DOUBLE_EQ(u[0], 1.0);   // (0, 0): the window of half-width 2 holds columns 0-2 of row 2: mean 1
  EXPECT_DOUBLE_EQ(u[1], 1.0);
  std::vector<double> w(2 * 25, 3.0);
  std::vector<std::uint8_t> none(25, 0);
  optistrain::filter::fill_lost(w.data(), none.data(), rows, cols);
  for (double v : w) EXPECT_EQ(v, 3.0);
}
