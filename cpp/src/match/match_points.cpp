// One point's match (integer CSM search, then sub-pixel fit), and the parallel loop over points.
#include "optistrain/match/match_points.hpp"

#include <omp.h>

#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#include "optistrain/match/csm.hpp"
#include "clones.hpp"
#include "optistrain/match/subpixel.hpp"
#include "threads.hpp"
#include "vectors.hpp"

namespace optistrain::match {

void block_origin(double cx, double cy, int n, int* x0, int* y0) {
  const double half = 0.5 * (n - 1);
  const double fx = cx - half, fy = cy - half;
  // Any int origin is safe downstream (64-bit rectangle tests); beyond that the conversion itself
  // would be undefined.
  constexpr double kLimit = 2147483647.0;
  if (!(std::abs(fx) < kLimit && std::abs(fy) < kLimit))
    throw std::invalid_argument("block centre (" + std::to_string(cx) + ", " + std::to_string(cy) +
                                ") is not a finite pixel position within +-2^31");
  *x0 = static_cast<int>(std::lround(fx));
  *y0 = static_cast<int>(std::lround(fy));
  if (std::abs(fx - *x0) > 1e-6 || std::abs(fy - *y0) > 1e-6)
    throw std::invalid_argument("block centre (" + std::to_string(cx) + ", " + std::to_string(cy) +
                                ") is not on the pixel lattice of " + std::to_string(n) +
                                "-pixel blocks (x0 + (n-1)/2)");
}

namespace {

// Keys' cubic convolution kernel (a = -0.5): weights of the four samples at floor(p) - 1 .. + 2
// for a position p with fractional part t.
void keys_weights(double t, float w[4]) {
  constexpr double a = -0.5;
  auto near = [](double s) { return ((a + 2.0) * s - (a + 3.0)) * s * s + 1.0; };        // |s| <= 1
  auto far = [](double s) { return ((a * s - 5.0 * a) * s + 8.0 * a) * s - 4.0 * a; };  // 1 < |s| < 2
  w[0] = static_cast<float>(far(1.0 + t)), w[1] = static_cast<float>(near(t));
  w[2] = static_cast<float>(near(1.0 - t)), w[3] = static_cast<float>(far(2.0 - t));
}

// The separable 4-tap resampling of resample(): rows first (m + 3 rows of m samples from `src`,
// into `tmp`), then columns (m x m, into `dst`); tmp and dst rows are `len` floats apart (a whole
// number of vectors, at least m). Along the rows whole vectors are read from `src` as far as they
// stay in its m + 3 columns, the rest sample by sample; tmp's columns from m on are never written,
// so they stay as the caller zeroed them and the column pass reads whole vectors. Vectorised per
// CPU (AVX-512/AVX2 clones); this file is compiled with -ffp-contract=off, so every clone rounds
// each product and sum as the baseline code does: the same samples, bit for bit, whichever clone
// runs.
using vectors::load16;
using vectors::store16;
using v16 = vectors::v16f;
constexpr int kLanes = 16;

inline int resample_row_length(int m) { return (m + kLanes - 1) / kLanes * kLanes; }

// A column-pass sample: ((wy0 a + wy1 b) + wy2 c) + wy3 d, the order of the vector code below.
inline float column_sample(const float* col, std::ptrdiff_t len, const float wy[4]) {
  return wy[0] * col[0] + wy[1] * col[len] + wy[2] * col[2 * len] + wy[3] * col[3 * len];
}

OPTISTRAIN_CLONES
void resample_rows(const float* src, std::ptrdiff_t stride, int m, int len, const float wx[4], float* tmp) {
  const int whole = m / kLanes * kLanes;
  // The weights in registers (the stores below could alias them for all the compiler knows).
  const float x0 = wx[0], x1 = wx[1], x2 = wx[2], x3 = wx[3];
  const v16 vx0 = v16{} + x0, vx1 = v16{} + x1, vx2 = v16{} + x2, vx3 = v16{} + x3;
  for (int j = 0; j < m + 3; ++j) {
    const float* s = src + j * stride;
    float* d = tmp + static_cast<std::size_t>(j) * len;
    for (int i = 0; i < whole; i += kLanes)
      store16(d + i, vx0 * load16(s + i) + vx1 * load16(s + i + 1) + vx2 * load16(s + i + 2) + vx3 * load16(s + i + 3));
    for (int i = whole; i < m; ++i) d[i] = x0 * s[i] + x1 * s[i + 1] + x2 * s[i + 2] + x3 * s[i + 3];
  }
}

// The column pass, each sample then mapped to fgain * v + fshift (CsmSurface::AreaMap; in float, a
// product then a sum in every clone) and the columns from m on set to 0: the area
// search_neighbourhood_mapped() reads.
// With fgain 1 and fshift 0 the plain samples (the columns from m on are 0 either way).
OPTISTRAIN_CLONES
void resample_columns(const float* tmp, int m, int len, const float wy[4], float fgain, float fshift, float* dst) {
  const float y0 = wy[0], y1 = wy[1], y2 = wy[2], y3 = wy[3];
  const v16 vy0 = v16{} + y0, vy1 = v16{} + y1, vy2 = v16{} + y2, vy3 = v16{} + y3;
  const v16 vgain = v16{} + fgain, vshift = v16{} + fshift;
  // Lane l of the vector at column i is kept where i + l < m.
  typedef int v16i __attribute__((vector_size(64)));
  v16i lane;
  for (int l = 0; l < kLanes; ++l) lane[l] = l;
  for (int j = 0; j < m; ++j)
    for (int i = 0; i < len; i += kLanes) {
      const float* col = tmp + static_cast<std::size_t>(j) * len + i;
      const v16 v = vgain * (vy0 * load16(col) + vy1 * load16(col + len) + vy2 * load16(col + 2 * len) +
                             vy3 * load16(col + 3 * len)) + vshift;
      store16(dst + static_cast<std::size_t>(j) * len + i, i + kLanes <= m ? v : (lane + i < m) ? v : v16{});
    }
}

}  // namespace

struct PointMatcher::Impl {
  Settings settings;
  CsmSurface surface;
  GaussianFitter fitter;
  double patch[25];
  std::vector<float> shifted, rows_tmp;
  bool edge_at_border = false;  // see PointMatcher::peak_at_image_border

  // Samples cur over (n + 2) x (n + 2) pixels at (x0 - 1 + i + ux, y0 - 1 + j + uy), separably
  // (a uniform shift has the same weights everywhere), into `shifted` (rows shifted_stride()
  // apart). With `map`, the samples are mapped as search_neighbourhood() maps its area (the level
  // from 25 of them, taken from the row pass as the column pass would give them), ready for
  // search_neighbourhood_mapped() with `*map`: one pass instead of resampling and then mapping.
  // False when the taps leave the image.
  bool resample(const ImageView& cur, int x0, int y0, int n, double ux, double uy, CsmSurface::AreaMap* map = nullptr) {
    const int ix = static_cast<int>(std::floor(ux)), iy = static_cast<int>(std::floor(uy));
    const int m = n + 2, left = x0 - 1 + ix - 1, top = y0 - 1 + iy - 1;
    if (!cur.contains_rect(left, top, m + 3, m + 3)) return false;
    float wx[4], wy[4];
    keys_weights(ux - ix, wx), keys_weights(uy - iy, wy);
    const int len = static_cast<int>(shifted_stride());
    // Zeroed once: the columns from m on are never written (see resample_rows).
    if (rows_tmp.size() != static_cast<std::size_t>(m + 3) * len) rows_tmp.assign(static_cast<std::size_t>(m + 3) * len, 0.0f);
    shifted.resize(static_cast<std::size_t>(m) * len);
    resample_rows(cur.row(top) + left, cur.stride, m, len, wx, rows_tmp.data());
    CsmSurface::AreaMap identity;
    if (map) {
      float samples[25];
      for (int i = 0; i < 5; ++i)
        for (int j = 0; j < 5; ++j) {
          const int r = 1 + i * (n - 1) / 4, c = 1 + j * (n - 1) / 4;
          samples[5 * i + j] = column_sample(rows_tmp.data() + static_cast<std::size_t>(r) * len + c, len, wy);
        }
      *map = surface.area_map(samples, settings.gain, settings.offset);
    }
    const CsmSurface::AreaMap& use = map ? *map : identity;
    resample_columns(rows_tmp.data(), m, len, wy, use.fgain, use.fshift, shifted.data());
    return true;
  }
  // The rows of `shifted`: search_neighbourhood_mapped()'s layout (at least whole vectors of n + 2).
  std::ptrdiff_t shifted_stride() const {
    const int n = settings.block;
    return n >= 3 ? CsmSurface::mapped_row_length(n) : resample_row_length(n + 2);
  }

  // One image-shift step: the 3 x 3 CSM of the block against `cur` resampled at (ux, uy) and its
  // closed-form peak offset (dx, dy); `centre`: the CSM at (ux, uy) itself. With `at_peak`, false
  // unless that centre is the largest of the nine and above min_score (the estimate is within
  // about half a pixel). False when it could not be applied or the fit failed.
  // Uses the template that match() set on `surface`.
  bool shift_step(const ImageView& cur, int x0, int y0, double ux, double uy, bool at_peak, double* dx, double* dy,
                  double* centre) {
    const Settings& s = settings;
    const int n = s.block;
    // In the resampled area the block sits at (1, 1): candidates -1..1 around the current estimate
    // (the nine-shift kernels from a 3 px block on, on the area resampled and mapped in one pass;
    // search() is the same CSM but for rounding).
    CsmSurface::AreaMap map;
    if (!resample(cur, x0, y0, n, ux, uy, n >= 3 ? &map : nullptr)) return false;  // near the border
    const Status st = n >= 3 ? surface.search_neighbourhood_mapped(shifted.data(), map, s.k)
                             : surface.search(ImageView(shifted.data(), n + 2, n + 2, shifted_stride()), 1, 1,
                                              Window{-1, 1, -1, 1}, s.k, s.gain, s.offset);
    if (st != Status::ok) return false;
    for (int i = 0; i < 9; ++i) patch[i] = surface.values()[i];
    *centre = patch[4];
    if (at_peak) {
      if (!(patch[4] > s.min_score)) return false;
      for (int i = 0; i < 9; ++i)
        if (patch[i] > patch[4]) return false;
    }
    // Near zero offset the closed form is unbiased and less noisy than the 5-parameter fit.
    const SubpixelEstimate e = gaussian_3point(patch);
    if (!e.converged) return false;
    *dx = e.dx, *dy = e.dy;
    return true;
  }

  // Image-shift refinement of the estimate u; false when it could not be applied or diverged
  // (u is then left as it was). `centre`, when given: the CSM at the last resampled position.
  bool refine_by_shifting(const ImageView& cur, int x0, int y0, int iterations, double* u, double* centre = nullptr) {
    const Settings& s = settings;
    double ux = u[0], uy = u[1];
    for (int it = 0; it < iterations; ++it) {
      double dx, dy, c;
      if (!resample_fits(cur, x0, y0, ux, uy)) break;  // near the border: keep what we have
      if (!shift_step(cur, x0, y0, ux, uy, false, &dx, &dy, &c)) return false;
      if (centre) *centre = c;
      ux += dx, uy += dy;
      if (std::abs(ux - u[0]) > 1.0 || std::abs(uy - u[1]) > 1.0) return false;
      if (std::hypot(dx, dy) < s.shift_tolerance) break;
    }
    u[0] = ux, u[1] = uy;
    return true;
  }

  // Whether resample() can sample cur at (ux, uy) for the block at (x0, y0).
  bool resample_fits(const ImageView& cur, int x0, int y0, double ux, double uy) const {
    const int ix = static_cast<int>(std::floor(ux)), iy = static_cast<int>(std::floor(uy));
    const int m = settings.block + 2;
    return cur.contains_rect(x0 - 1 + ix - 1, y0 - 1 + iy - 1, m + 3, m + 3);
  }

  // Copies the K x K neighbourhood of the peak; false when it does not fit in the window.
  bool gather(int px, int py, int K) {
    const Window& w = surface.window();
    const int h = K / 2;
    if (px - h < w.dx_min || px + h > w.dx_max || py - h < w.dy_min || py + h > w.dy_max) return false;
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < K; ++j) patch[i * K + j] = surface.at(px - h + j, py - h + i);
    return true;
  }
};

PointMatcher::PointMatcher(const Settings& s) : impl_(new Impl) { impl_->settings = s; }
PointMatcher::~PointMatcher() { delete impl_; }

void PointMatcher::match(const ImageView& ref, const ImageView& cur, int x0, int y0, int cx, int cy,
                         int half, double* u, double* score, std::uint8_t* status, const RawCorrelation* raw) {
  const Settings& s = impl_->settings;
  u[0] = cx, u[1] = cy, *score = 0.0;
  const Window wanted = Window::around(cx, cy, half);  // 64-bit: any centre and half-width
  impl_->edge_at_border = false;
  Status st = impl_->surface.set_block(ref, x0, y0, s.block, s.min_std);
  if (st == Status::ok) st = impl_->surface.search(cur, x0, y0, wanted, s.k, s.gain, s.offset, raw);
  if (st != Status::ok) {
    *status = static_cast<std::uint8_t>(st);
    return;
  }
  int px, py;
  double best;
  impl_->surface.argmax(&px, &py, &best);
  u[0] = px, u[1] = py, *score = best;
  if (!(best > s.min_score)) {
    *status = static_cast<std::uint8_t>(Status::low_score);
    return;
  }
  // A peak on the edge of what was searched may be the slope of a peak outside it.
  if (!impl_->gather(px, py, 3)) {
    const Window& w = impl_->surface.window();  // clipped to cur: beyond a clipped side is outside it
    impl_->edge_at_border = (px == w.dx_min && w.dx_min > wanted.dx_min) || (px == w.dx_max && w.dx_max < wanted.dx_max) ||
                            (py == w.dy_min && w.dy_min > wanted.dy_min) || (py == w.dy_max && w.dy_max < wanted.dy_max);
    *status = static_cast<std::uint8_t>(Status::search_edge);
    return;
  }
  SubpixelEstimate e;
  switch (s.subpixel) {
    case Subpixel::none: e.converged = true; break;
    case Subpixel::gaussian_3point: e = gaussian_3point(impl_->patch); break;
    case Subpixel::gaussian_lm: {
      const int K = (s.fit_window == 5 && impl_->gather(px, py, 5)) ? 5 : 3;
      if (K == 3) impl_->gather(px, py, 3);
      e = impl_->fitter.fit(impl_->patch, K);
      if (!e.converged) {  // fall back to the closed form, and say so
        impl_->gather(px, py, 3);
        e = gaussian_3point(impl_->patch);
        st = Status::fit_failed;
      }
      break;
    }
  }
  if (!e.converged) {
    e.dx = e.dy = 0.0;
    st = Status::fit_failed;
  }
  u[0] = px + e.dx, u[1] = py + e.dy;
  if (st == Status::ok && s.subpixel != Subpixel::none && s.shift_iterations > 0 &&
      !impl_->refine_by_shifting(cur, x0, y0, s.shift_iterations, u))
    st = Status::fit_failed;
  *status = static_cast<std::uint8_t>(st);
}

bool PointMatcher::peak_at_image_border() const { return impl_->edge_at_border; }

bool PointMatcher::match_predicted(const ImageView& ref, const ImageView& cur, int x0, int y0,
                                   const double* prediction, double* u, double* score, std::uint8_t* status) {
  const Settings& s = impl_->settings;
  if (s.subpixel == Subpixel::none || s.shift_iterations <= 0) return false;
  if (!(std::abs(prediction[0]) < 1e9 && std::abs(prediction[1]) < 1e9)) return false;  // floor() to int below
  if (impl_->surface.set_block(ref, x0, y0, s.block, s.min_std) != Status::ok) return false;
  // The first step stands in for the integer search and its fit: at the prediction the peak must
  // be the centre of the 3 x 3 (the prediction within about half a pixel), else match() decides.
  double v[2] = {prediction[0], prediction[1]}, dx, dy, centre;
  if (!impl_->shift_step(cur, x0, y0, v[0], v[1], true, &dx, &dy, &centre)) return false;
  v[0] += dx, v[1] += dy;
  // It is the first of the shift_iterations steps.
  if (std::hypot(dx, dy) >= s.shift_tolerance &&
      !impl_->refine_by_shifting(cur, x0, y0, s.shift_iterations - 1, v, &centre))
    return false;
  u[0] = v[0], u[1] = v[1], *score = centre;
  *status = static_cast<std::uint8_t>(Status::ok);
  return true;
}

bool PointMatcher::match_started(const ImageView& ref, const ImageView& cur, int x0, int y0, const double* start,
                                 int cx, int cy, int half, double* u, double* score, std::uint8_t* status) {
  double v[2], c;
  std::uint8_t st;
  if (!match_predicted(ref, cur, x0, y0, start, v, &c, &st)) return false;
  // Strictly inside the window a search would have had (64-bit: any centre and half-width): a
  // search whose peak is on the window's edge reports search_edge.
  const Window w = Window::around(cx, cy, half);
  const double px = std::round(v[0]), py = std::round(v[1]);
  if (!(px > w.dx_min && px < w.dx_max && py > w.dy_min && py < w.dy_max)) return false;
  // The score is match_predicted's (the CSM at the last resampled position), not a CSM at the
  // integer peak: a one-candidate search for that would cost a third of this match.
  u[0] = v[0], u[1] = v[1], *score = c, *status = st;
  return true;
}

void match_points(const ImageView& ref, const ImageView& cur, const double* centres,
                  const int* search_centres, const std::uint8_t* active, std::size_t n,
                  const Settings& settings, PointResults out, const double* starts, std::uint8_t* started) {
  // Validate the settings and every centre before any work, so a bad one is reported, not
  // half-processed (and nothing throws inside the parallel region).
  validate(settings);
  std::vector<int> origin(2 * n);
  for (std::size_t i = 0; i < n; ++i)
    block_origin(centres[2 * i], centres[2 * i + 1], settings.block, &origin[2 * i], &origin[2 * i + 1]);

  const std::ptrdiff_t count = static_cast<std::ptrdiff_t>(n);
#pragma omp parallel num_threads(thread_count(settings.threads))
  {
    PointMatcher matcher(settings);
#pragma omp for schedule(dynamic, 16)
    for (std::ptrdiff_t i = 0; i < count; ++i) {
      if (active && !active[i]) {
        out.u[2 * i] = out.u[2 * i + 1] = 0.0;
        out.score[i] = 0.0;
        out.status[i] = static_cast<std::uint8_t>(Status::outside);
        if (started) started[i] = 0;
        continue;
      }
      const int cx = search_centres ? search_centres[2 * i] : 0;
      const int cy = search_centres ? search_centres[2 * i + 1] : 0;
      if (started) started[i] = 0;
      if (starts && std::isfinite(starts[2 * i]) && std::isfinite(starts[2 * i + 1]) &&
          matcher.match_started(ref, cur, origin[2 * i], origin[2 * i + 1], starts + 2 * i, cx, cy, settings.search,
                                out.u + 2 * i, out.score + i, out.status + i)) {
        if (started) started[i] = 1;
        continue;
      }
      matcher.match(ref, cur, origin[2 * i], origin[2 * i + 1], cx, cy, settings.search, out.u + 2 * i,
                    out.score + i, out.status + i);
    }
  }
}

}  // namespace optistrain::match
