// Cubic B-spline prefilter and sampling (Unser 1999; the recursive filter and its mirror-boundary
// initialisation follow Unser, Aldroubi & Eden, IEEE Trans. Signal Processing 41, 1993).
#include "optistrain/refine/bspline.hpp"

#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <stdexcept>
#include <string>

#include "threads.hpp"

namespace optistrain::refine {

namespace {

constexpr double kPole = -0.26794919243112270;  // sqrt(3) - 2
constexpr double kGain = 6.0;                    // (1 - z)(1 - 1/z)

// In-place prefilter of L interleaved lines of n samples each (sample k of line l at c[k L + l]),
// mirror boundaries ("whole-sample symmetric"). The recursion is one serial chain per line; L
// lines side by side put independent chains into SIMD lanes. Every line gets exactly the
// arithmetic it would get alone, so the coefficients do not depend on which lines share a pass.
template <int L>
void prefilter_lines(double* c, int n) {
  if (n < 2) return;
  const double z = kPole;
  for (std::ptrdiff_t k = 0; k < static_cast<std::ptrdiff_t>(n) * L; ++k) c[k] *= kGain;
  // Causal initialisation: truncated sum, |z|^horizon < 1e-12.
  const int horizon = std::min(n, 22);
  double zn = z, sum[L];
  for (int l = 0; l < L; ++l) sum[l] = c[l];
  if (horizon < n) {
    for (int k = 1; k < horizon; ++k, zn *= z)
      for (int l = 0; l < L; ++l) sum[l] += zn * c[k * L + l];
  } else {  // short line: exact mirror-symmetric sum
    const double iz = 1.0 / z;
    double z2n = std::pow(z, n - 1);
    for (int l = 0; l < L; ++l) sum[l] = c[l] + z2n * c[(n - 1) * L + l];
    z2n *= z2n * iz;
    for (int k = 1; k < n - 1; ++k) {
      for (int l = 0; l < L; ++l) sum[l] += (zn + z2n) * c[k * L + l];
      zn *= z;
      z2n *= iz;
    }
    for (int l = 0; l < L; ++l) sum[l] /= 1.0 - zn * zn;
  }
  for (int l = 0; l < L; ++l) c[l] = sum[l];
  for (int k = 1; k < n; ++k)
    for (int l = 0; l < L; ++l) c[k * L + l] += z * c[(k - 1) * L + l];
  for (int l = 0; l < L; ++l) c[(n - 1) * L + l] = (z / (z * z - 1.0)) * (z * c[(n - 2) * L + l] + c[(n - 1) * L + l]);
  for (int k = n - 2; k >= 0; --k)
    for (int l = 0; l < L; ++l) c[k * L + l] = z * (c[(k + 1) * L + l] - c[k * L + l]);
}

constexpr int kLanes = 8;  // lines filtered side by side

}  // namespace

BSplineImage BSplineImage::from_coefficients(const float* coefficients, int width, int height, double scale,
                                             int origin_x, int origin_y) {
  if (width < 4 || height < 4)
    throw std::invalid_argument("B-spline coefficients must be at least 4 x 4, got " + std::to_string(width) + " x " +
                                std::to_string(height));
  int exponent = 0;
  if (!(scale > 0.0) || !std::isfinite(scale) || std::frexp(scale, &exponent) != 0.5)
    throw std::invalid_argument("B-spline scale must be a positive power of two, got " + std::to_string(scale));
  if (origin_x < 0 || origin_y < 0)
    throw std::invalid_argument("B-spline origin must be >= 0, got (" + std::to_string(origin_x) + ", " +
                                std::to_string(origin_y) + ")");
  BSplineImage b;
  b.width_ = width, b.height_ = height, b.origin_x_ = origin_x, b.origin_y_ = origin_y, b.scale_ = scale;
  b.c_.assign(coefficients, coefficients + static_cast<std::size_t>(width) * height);
  return b;
}

void BSplineImage::prepare(const ImageView& image, int threads) {
  origin_x_ = origin_y_ = 0;
  width_ = image.width;
  height_ = image.height;
  c_.assign(static_cast<std::size_t>(width_) * height_, 0.0f);
  const int nt = thread_count(threads);
  const std::ptrdiff_t w = width_;
  // Gross outliers (hot pixels) are clamped to 1000 times the 0.1-99.9 % grey-level range (of a
  // sparse sample) beyond it: the interpolant is not local (a sample's weight decays as 0.268^d),
  // so one value of 1e30 would otherwise disturb every subset within ~50 px, where the clamped one
  // fades below 1 % of the range within ~9 px. No pixel of an ordinary image is that far out.
  float lo = -std::numeric_limits<float>::max(), hi = std::numeric_limits<float>::max();
  {
    const std::int64_t k = std::max<std::int64_t>(
        1, static_cast<std::int64_t>(std::ceil(std::sqrt(static_cast<double>(width_) * height_ / 65536.0))));
    std::vector<float> sample;
    for (std::int64_t y = 0; y < height_; y += k)
      for (std::int64_t x = 0; x < width_; x += k) {
        const float v = image.at(static_cast<int>(x), static_cast<int>(y));
        if (std::isfinite(v)) sample.push_back(v);
      }
    if (sample.size() >= 2) {
      const std::size_t i0 = (sample.size() - 1) / 1000, i1 = sample.size() - 1 - i0;
      std::nth_element(sample.begin(), sample.begin() + i0, sample.end());
      const double p_lo = sample[i0];
      std::nth_element(sample.begin(), sample.begin() + i1, sample.end());
      const double p_hi = sample[i1], range = p_hi - p_lo;
      if (range > 0.0) {
        lo = static_cast<float>(std::max<double>(p_lo - 1000.0 * range, lo));
        hi = static_cast<float>(std::min<double>(p_hi + 1000.0 * range, hi));
      }
    }
  }
  float peak = 0.0f;  // the largest |clamped grey level| (a max: the same for any thread count)
#pragma omp parallel for num_threads(nt) reduction(max : peak) schedule(static)
  for (int y = 0; y < height_; ++y) {
    const float* src = image.row(y);
    for (int x = 0; x < width_; ++x) peak = std::max(peak, std::abs(std::min(std::max(src[x], lo), hi)));
  }
  // Down to 2^100 only (not to 1): one hot pixel near the float32 limit must not push the rest of
  // the image into the subnormal range.
  scale_ = 1.0;
  if (peak > 0x1p100f) scale_ = std::ldexp(1.0, 100 - std::ilogb(peak));
  if (peak > 0.0f && peak < 0x1p-60f) scale_ = std::ldexp(1.0, -std::ilogb(peak));
  const double scale = scale_;
#pragma omp parallel num_threads(nt)
  {
    // Rows, kLanes at a time (interleaved; lanes past the last row stay zero and are not kept).
    std::vector<double> lines(static_cast<std::size_t>(std::max(width_, height_)) * kLanes);
#pragma omp for schedule(static)
    for (int y0 = 0; y0 < height_; y0 += kLanes) {
      const int m = std::min(kLanes, height_ - y0);
      if (m < kLanes) std::fill(lines.begin(), lines.end(), 0.0);
      for (int l = 0; l < m; ++l) {
        const float* src = image.row(y0 + l);
        for (int x = 0; x < width_; ++x)
          lines[static_cast<std::size_t>(x) * kLanes + l] = std::min(std::max(src[x], lo), hi) * scale;  // power of two: exact
      }
      prefilter_lines<kLanes>(lines.data(), width_);
      for (int l = 0; l < m; ++l) {
        float* dst = c_.data() + (y0 + l) * w;
        for (int x = 0; x < width_; ++x) dst[x] = static_cast<float>(lines[static_cast<std::size_t>(x) * kLanes + l]);
      }
    }
    // Columns in strips of kLanes, whose samples are contiguous in memory as read.
#pragma omp for schedule(static)
    for (int x0 = 0; x0 < width_; x0 += kLanes) {
      const int m = std::min(kLanes, width_ - x0);
      if (m < kLanes) std::fill(lines.begin(), lines.end(), 0.0);
      for (int y = 0; y < height_; ++y)
        for (int j = 0; j < m; ++j) lines[static_cast<std::size_t>(y) * kLanes + j] = c_[y * w + x0 + j];
      prefilter_lines<kLanes>(lines.data(), height_);
      for (int y = 0; y < height_; ++y)
        for (int j = 0; j < m; ++j) c_[y * w + x0 + j] = static_cast<float>(lines[static_cast<std::size_t>(y) * kLanes + j]);
    }
  }
}

double BSplineImage::value(double x, double y) const {
  const double fx = std::floor(x), fy = std::floor(y);
  double wx[4], wy[4];
  bspline_weights(x - fx, wx);
  bspline_weights(y - fy, wy);
  const float* p = c_.data() + offset(static_cast<std::ptrdiff_t>(fx) - 1, static_cast<std::ptrdiff_t>(fy) - 1);
  return bspline_kernel(p, width_, wx, wy) / scale_;
}

void BSplineImage::value_gradient(double x, double y, double* v, double* gx, double* gy) const {
  const double fx = std::floor(x), fy = std::floor(y);
  double wx[4], wy[4], dx[4], dy[4];
  bspline_weights(x - fx, wx);
  bspline_weights(y - fy, wy);
  bspline_derivative_weights(x - fx, dx);
  bspline_derivative_weights(y - fy, dy);
  const float* p = c_.data() + offset(static_cast<std::ptrdiff_t>(fx) - 1, static_cast<std::ptrdiff_t>(fy) - 1);
  double sv = 0.0, sx = 0.0, sy = 0.0;
  for (int i = 0; i < 4; ++i, p += width_) {
    const double r = wx[0] * p[0] + wx[1] * p[1] + wx[2] * p[2] + wx[3] * p[3];
    const double rd = dx[0] * p[0] + dx[1] * p[1] + dx[2] * p[2] + dx[3] * p[3];
    sv += wy[i] * r;
    sy += dy[i] * r;
    sx += wy[i] * rd;
  }
  *v = sv / scale_, *gx = sx / scale_, *gy = sy / scale_;
}

}  // namespace optistrain::refine
