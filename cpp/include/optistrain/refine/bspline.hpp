// Cubic B-spline interpolation of an image (Unser, "Splines: a perfect fit for signal and image
// processing", IEEE Signal Processing Magazine 1999; Unser, Aldroubi & Eden 1993): the samples are
// turned once into B-spline coefficients by the separable recursive prefilter (pole sqrt(3) - 2,
// mirror boundaries), after which the interpolant is sampled with a 4x4 kernel. The interpolant
// passes through every pixel value and is C2, which keeps IC-GN free of the position-dependent
// bias of bilinear or Keys interpolation. Coordinates as in method.md: x = column, y = row,
// origin at the centre of the top-left pixel.
#pragma once

#include <cmath>
#include <cstddef>
#include <vector>

#include "optistrain/image_view.hpp"

namespace optistrain::refine {

// Weights of the four B-spline nodes floor(x) - 1 .. floor(x) + 2 at fraction t = x - floor(x),
// in double or (for the vectorised sampling loops) single precision.
template <class T>
inline void bspline_weights(T t, T w[4]) {
  const T s = T(1) - t, t2 = t * t, s2 = s * s;
  w[0] = s2 * s / T(6);
  w[1] = T(2) / T(3) - t2 + T(0.5) * t2 * t;
  w[2] = T(2) / T(3) - s2 + T(0.5) * s2 * s;
  w[3] = t2 * t / T(6);
}

// The 4 x 4 kernel sum_i wy[i] sum_j wx[j] c[i][j] over coefficients c starting at `p` (the node
// floor(x) - 1, floor(y) - 1), rows `stride` floats apart.
template <class T>
inline T bspline_kernel(const float* p, std::ptrdiff_t stride, const T wx[4], const T wy[4]) {
  T r[4];
  for (int i = 0; i < 4; ++i, p += stride) r[i] = wx[0] * p[0] + wx[1] * p[1] + wx[2] * p[2] + wx[3] * p[3];
  return wy[0] * r[0] + wy[1] * r[1] + wy[2] * r[2] + wy[3] * r[3];
}

// Derivatives of the four weights with respect to x.
inline void bspline_derivative_weights(double t, double d[4]) {
  const double s = 1.0 - t;
  d[0] = -0.5 * s * s;
  d[1] = -2.0 * t + 1.5 * t * t;
  d[2] = 2.0 * s - 1.5 * s * s;
  d[3] = 0.5 * t * t;
}

// Whole-image cubic B-spline coefficients (float32: one extra image of memory), computed once
// per image by prepare(); sampling is then read-only and safe from many threads.
// The coefficients are those of the image times scale(), a power of two: 1 unless the largest
// |grey level| is beyond 2^100 (then brought to 2^100, so that no coefficient overflows float32:
// they reach ~3x the grey levels) or below 2^-60 (then brought to [1, 2), away from underflow).
// value() and value_gradient() undo it (exactly); the raw coefficients() carry it.
// Grey levels more than 1000 times the image's 0.1-99.9 % range beyond it (hot pixels; none in an
// ordinary image) are clamped to that bound first: the interpolant is not local, and one value of
// 1e30 would otherwise ring through every subset within ~50 px.
//
// A BSplineImage may also hold a rectangle of another one's coefficients (crop()), e.g. the part of
// a huge image that one cluster task needs: positions stay those of the whole image, the
// rectangle's top-left coefficient being node (origin_x(), origin_y()), and every value sampled
// inside the rectangle is the whole image's, bit for bit (the same coefficients, weights and sums).
class BSplineImage {
 public:
  BSplineImage() = default;
  // Prefilters `image` (rows, then columns, in double on one line at a time). threads <= 0:
  // OpenMP default.
  void prepare(const ImageView& image, int threads = 0);

  // The coefficients `coefficients` (height x width floats, row-major, those of an image times
  // `scale`) of the rectangle whose top-left node is (origin_x, origin_y) of a whole image.
  // Throws std::invalid_argument unless width, height >= 4, scale is a positive power of two and
  // the origin is >= 0.
  static BSplineImage from_coefficients(const float* coefficients, int width, int height, double scale,
                                        int origin_x, int origin_y);

  int width() const { return width_; }    // of the coefficients held
  int height() const { return height_; }
  int origin_x() const { return origin_x_; }
  int origin_y() const { return origin_y_; }
  const float* coefficients() const { return c_.data(); }  // node (origin_x + j, origin_y + i) at i * width + j
  double scale() const { return scale_; }

  // True when the 4x4 kernel at (x, y) lies inside the coefficients held:
  // origin_x + 1 <= x < origin_x + width - 2, same for y.
  bool inside(double x, double y) const {
    return x >= origin_x_ + 1.0 && y >= origin_y_ + 1.0 && x < origin_x_ + (width_ - 2.0) &&
           y < origin_y_ + (height_ - 2.0);
  }
  // Offset in coefficients() of node (ix, iy) (whole-image indices).
  std::ptrdiff_t offset(std::ptrdiff_t ix, std::ptrdiff_t iy) const {
    return (iy - origin_y_) * width_ + (ix - origin_x_);
  }
  // Interpolated value at (x, y); requires inside(x, y).
  double value(double x, double y) const;
  // Value and gradient (d/dx, d/dy) at (x, y); requires inside(x, y).
  void value_gradient(double x, double y, double* v, double* gx, double* gy) const;

 private:
  int width_ = 0, height_ = 0, origin_x_ = 0, origin_y_ = 0;
  double scale_ = 1.0;
  std::vector<float> c_;
};

}  // namespace optistrain::refine
