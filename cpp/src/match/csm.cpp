// CSM surface of one block over a window of integer displacements (method.md §3).
// The three sums per candidate come from one cross-correlation of the zero-mean template with
// the search area plus n x n box sums of b and b^2, so every value equals the direct sum:
//   R    = S_tb / sqrt(S_tt * V_b),             t = a - mean(a), V_b = sum (b - mean b)^2
//   NMSE = sum (a - b)^2 / S_tt = (S_tt - 2 S_tb + sum b'^2) / S_tt,   b' = b - mean(a)
// (sum t = 0 makes S_tb = sum t b = sum t b'). The float32 correlation takes b relative to a
// level c1 of its own (b1 = b - c1, c1 near cur's grey levels), which keeps the products small so
// that the float sums lose no significant digits, and both images are scaled by a power of two
// near 1 / std(a) (exact), which keeps them inside float32's range for any grey levels.
#include "optistrain/match/csm.hpp"

#include <algorithm>
#include <cmath>

#include "clones.hpp"
#include "match/grey_scale.hpp"
#include "optistrain/match/correlate.hpp"

namespace optistrain::match {
namespace {

// CSM of every candidate from its sums, in one branch-free pass (vectorised; run-time dispatch
// to AVX-512/AVX2 clones in a portable build). Per candidate: x = sum t b1 (the kernel, M = 0) or
// sum (a - c0) b1 (shared sums), s1 = sum b1, q1 = sum b1^2 over the candidate block, b1 = b - c1;
// with M = mean(a) - c0 and e = c1 - mean(a) (all scaled):
//   S_tb = x + alpha - M s1,   V_b = q1 - s1^2 / n,
//   sum (a - b)^2 = sum (t - b1 - e)^2 = S_tt - 2 S_tb + q1 + 2 e s1 + n e^2,
// alpha being the constant that turns x into sum t (b - mean(a)) (see search()).
// A candidate whose sums are not finite (grey levels near the float32 limit in it) gets 0.
OPTISTRAIN_CLONES
void csm_from_sums(const double* x, const double* s1, const double* q1, std::size_t cells, double M, double alpha,
                   double e, double s_tt, double n, double k, double* out) {
  const double floor_b = 1e-12 * s_tt, inv_n = 1.0 / n, ssd0 = s_tt + n * e * e;
  for (std::size_t i = 0; i < cells; ++i) {
    const double s_tb = x[i] + alpha - M * s1[i];
    const double v_b = q1[i] - s1[i] * s1[i] * inv_n;
    const double nmse = std::max(0.0, (ssd0 - 2.0 * s_tb + q1[i] + 2.0 * e * s1[i]) / s_tt);
    // The sums need double (they cancel); the final sqrt and division are safe in float and
    // twice as fast: CSM = S_tb / (sqrt(S_tt V_b) (1 + k NMSE)). The scaling keeps S_tt near
    // n^2, so the float product only overflows where V_b is astronomically larger, i.e. where
    // the true CSM is 0 to float precision anyway.
    const float den = std::sqrt(static_cast<float>(std::max(v_b, floor_b) * s_tt)) * static_cast<float>(1.0 + k * nmse);
    const float csm = static_cast<float>(s_tb) / den;
    out[i] = (v_b > floor_b && std::isfinite(csm)) ? csm : 0.0;  // a constant candidate correlates with nothing
  }
}

// The median of `count` values (reordered).
double median(double* v, int count) {
  std::nth_element(v, v + count / 2, v + count);
  return v[count / 2];
}

// out[i] = sum_{j < n} x[i + j] for 0 <= i < count; x holds count + n - 1 values and is
// overwritten. By doubling: after the pass for `span`, x[i] is the sum of the 2 span values from
// i, and out adds the levels of n's binary digits. No value is ever subtracted (a sliding sum
// would subtract it again, and a huge one would wipe out every later sum), so each sum holds
// exactly its own n values, with about log2(n) roundings.
inline void window_sums(double* x, int n, int count, double* out) {
  std::fill(out, out + count, 0.0);
  int offset = 0, valid = count + n - 1;  // entries of x that hold a whole sum of `span` values
  for (int span = 1;; span *= 2) {
    if (n & span) {
      for (int i = 0; i < count; ++i) out[i] += x[i + offset];
      offset += span;
    }
    if (2 * span > n) break;
    valid -= span;
    for (int i = 0; i < valid; ++i) x[i] += x[i + span];
  }
}

// The same along the rows of a row-major array of `width` columns: row i of `out` (count rows)
// is the sum of rows i .. i + n - 1 of x (count + n - 1 rows, overwritten). The inner loops run
// along the rows and vectorise.
inline void window_sums_rows(double* x, std::size_t width, int n, int count, double* out) {
  std::fill(out, out + static_cast<std::size_t>(count) * width, 0.0);
  int offset = 0, valid = count + n - 1;
  for (int span = 1;; span *= 2) {
    if (n & span) {
      for (int i = 0; i < count; ++i) {
        double* o = out + static_cast<std::size_t>(i) * width;
        const double* a = x + static_cast<std::size_t>(i + offset) * width;
        for (std::size_t c = 0; c < width; ++c) o[c] += a[c];
      }
      offset += span;
    }
    if (2 * span > n) break;
    valid -= span;
    for (int i = 0; i < valid; ++i) {
      double* o = x + static_cast<std::size_t>(i) * width;
      const double* a = x + static_cast<std::size_t>(i + span) * width;
      for (std::size_t c = 0; c < width; ++c) o[c] += a[c];
    }
  }
}

}  // namespace

Status CsmSurface::evaluate(const ImageView& ref, const ImageView& cur, int x0, int y0, int n,
                            const Window& wanted, double k, double min_std, double gain, double offset) {
  const Status st = set_block(ref, x0, y0, n, min_std);
  return st == Status::ok ? search(cur, x0, y0, wanted, k, gain, offset) : st;
}

Status CsmSurface::set_block(const ImageView& ref, int x0, int y0, int n, double min_std) {
  window_ = Window{};
  values_.clear();
  n_ = 0;
  if (n <= 0 || !ref.contains_rect(x0, y0, n, n)) return Status::outside;

  // Mean and variance in double (exact enough for any float32 grey levels: no overflow below
  // 1e150), then the zero-mean template, scaled, in float.
  const std::size_t nn = static_cast<std::size_t>(n) * n;
  double sum = 0.0;
  for (int r = 0; r < n; ++r) {
    const float* row = ref.row(y0 + r) + x0;
    for (int c = 0; c < n; ++c) sum += row[c];
  }
  const double mean = sum / static_cast<double>(nn);
  double s_tt = 0.0;
  for (int r = 0; r < n; ++r) {
    const float* row = ref.row(y0 + r) + x0;
    for (int c = 0; c < n; ++c) {
      const double t = row[c] - mean;
      s_tt += t * t;
    }
  }
  const double std_a = std::sqrt(s_tt / static_cast<double>(nn));
  if (!(s_tt > 0.0) || !std::isfinite(s_tt) || std_a <= min_std) return Status::low_texture;
  const double scale = grey_scale(std_a);  // the scaled template's std is in [1, 2)
  tmpl_.resize(nn);
  double tmpl_sum = 0.0;
  for (int r = 0; r < n; ++r) {
    const float* row = ref.row(y0 + r) + x0;
    for (int c = 0; c < n; ++c) {
      const float t = static_cast<float>((row[c] - mean) * scale);
      tmpl_[static_cast<std::size_t>(r) * n + c] = t;
      tmpl_sum += t;
    }
  }
  n_ = n, mean_ = mean, s_tt_ = s_tt, scale_ = scale, tmpl_sum_ = tmpl_sum;
  return Status::ok;
}

Status CsmSurface::search(const ImageView& cur, int x0, int y0, const Window& wanted, double k, double gain,
                          double offset, const RawCorrelation* raw) {
  window_ = Window{};
  values_.clear();
  if (n_ <= 0) return Status::low_texture;
  const int n = n_;
  const double scale = scale_;
  const std::size_t nn = static_cast<std::size_t>(n) * n;

  // Keep only candidates whose block lies inside the current image (64-bit: any request is
  // safe), and that the precomputed sums cover. The clipped window is at most the image.
  Window w = wanted;
  w.dx_min = std::max<std::int64_t>(w.dx_min, -static_cast<std::int64_t>(x0));
  w.dy_min = std::max<std::int64_t>(w.dy_min, -static_cast<std::int64_t>(y0));
  w.dx_max = std::min<std::int64_t>(w.dx_max, static_cast<std::int64_t>(cur.width) - n - x0);
  w.dy_max = std::min<std::int64_t>(w.dy_max, static_cast<std::int64_t>(cur.height) - n - y0);
  if (raw) {
    w.dx_min = std::max(w.dx_min, raw->window.dx_min), w.dx_max = std::min(w.dx_max, raw->window.dx_max);
    w.dy_min = std::max(w.dy_min, raw->window.dy_min), w.dy_max = std::min(w.dy_max, raw->window.dy_max);
  }
  if (w.empty()) return Status::outside;
  window_ = w;
  const int nx = static_cast<int>(w.width()), ny = static_cast<int>(w.height());

  // cur's own grey-level origin c1: the median of 5 x 5 (mapped) samples of cur over the block's
  // own position, which one hot pixel cannot move far and which does not depend on the window (a
  // candidate's CSM is the same whichever window it is evaluated in); over the search area where
  // that position is outside cur.
  const int area_rows = n + ny - 1, area_cols = n + nx - 1;
  const int ax = x0 + static_cast<int>(w.dx_min), ay = y0 + static_cast<int>(w.dy_min);
  const bool own = cur.contains_rect(x0, y0, n, n);
  const int sx = own ? x0 : ax, sy = own ? y0 : ay, sw = own ? n : area_cols, sh = own ? n : area_rows;
  double samples[25];
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) samples[5 * i + j] = gain * cur.at(sx + j * (sw - 1) / 4, sy + i * (sh - 1) / 4) + offset;

  // Search area b1 = (gain * b + offset - c1) * scale, zero-padded to whole lane groups; c1 is then
  // the level the float shift actually subtracts.
  const int row_len = correlate_row_length(n, nx);
  area_.resize(static_cast<std::size_t>(area_rows) * row_len);
  const float fgain = static_cast<float>(gain * scale);
  const float fshift = static_cast<float>((offset - median(samples, 25)) * scale);
  const double c1 = offset - static_cast<double>(fshift) / scale;
  for (int r = 0; r < area_rows; ++r) {
    const float* src = cur.row(ay + r) + ax;
    float* dst = area_.data() + static_cast<std::size_t>(r) * row_len;
    for (int c = 0; c < area_cols; ++c) dst[c] = fgain * src[c] + fshift;
    std::fill(dst + area_cols, dst + row_len, 0.0f);
  }

  // n x n box sums of b1 and b1^2 for every candidate, in double: along each area row, then
  // along the columns of those row sums (window_sums: no subtraction, so no cancellation).
  const std::size_t cells = static_cast<std::size_t>(nx) * ny;
  const std::size_t rows_x_nx = static_cast<std::size_t>(area_rows) * nx;
  row_s_.resize(area_cols), row_q_.resize(area_cols);
  hs_.resize(rows_x_nx), hq_.resize(rows_x_nx);  // every entry is written below
  for (int r = 0; r < area_rows; ++r) {
    const float* a = area_.data() + static_cast<std::size_t>(r) * row_len;
    for (int c = 0; c < area_cols; ++c) {
      const double v = a[c];
      row_s_[c] = v, row_q_[c] = v * v;
    }
    window_sums(row_s_.data(), n, nx, hs_.data() + static_cast<std::size_t>(r) * nx);
    window_sums(row_q_.data(), n, nx, hq_.data() + static_cast<std::size_t>(r) * nx);
  }
  box_s_.resize(cells), box_q_.resize(cells);
  window_sums_rows(hs_.data(), nx, n, ny, box_s_.data());
  window_sums_rows(hq_.data(), nx, n, ny, box_q_.data());

  // The correlation term of each candidate, scaled, and the constants that complete S_tb:
  //   kernel:      x = sum t b1,               S_tb = x + (c1 - mean) T          (T = sum t, ~0)
  //   shared sums: x = sum (a - c0)(b - rc1),  S_tb = x - M s1 + n M (rc1 - c1)  (M = mean - c0)
  // (sum t (b - mean) = sum t b1 + (c1 - mean) sum t; sum (a - c0) = n M).
  raw_.resize(cells);
  const double nd = static_cast<double>(nn);
  double M = 0.0, alpha = 0.0;
  if (raw) {
    const Window& rw = raw->window;
    const double scale2 = scale * scale;  // a power of two: exact
    for (int dy = 0; dy < ny; ++dy)
      for (int dx = 0; dx < nx; ++dx)
        raw_[static_cast<std::size_t>(dy) * nx + dx] =
            scale2 * raw->values[(w.dy_min + dy - rw.dy_min) * rw.width() + (w.dx_min + dx - rw.dx_min)];
    M = (mean_ - raw->c0) * scale;
    alpha = nd * M * (raw->c1 - c1) * scale;
  } else {
    corr_.resize(cells);
    cross_correlate(tmpl_.data(), n, area_.data(), row_len, nx, ny, corr_.data());
    std::copy(corr_.begin(), corr_.end(), raw_.begin());
    alpha = (c1 - mean_) * scale * tmpl_sum_;
  }

  values_.resize(cells);
  csm_from_sums(raw_.data(), box_s_.data(), box_q_.data(), cells, M, alpha, (c1 - mean_) * scale,
                s_tt_ * scale * scale, nd, k, values_.data());
  return Status::ok;
}

void CsmSurface::argmax(int* dx, int* dy, double* value) const {
  const auto it = std::max_element(values_.begin(), values_.end());
  const std::int64_t i = it - values_.begin();
  *dx = static_cast<int>(window_.dx_min + i % window_.width());
  *dy = static_cast<int>(window_.dy_min + i / window_.width());
  *value = *it;
}

}  // namespace optistrain::match
