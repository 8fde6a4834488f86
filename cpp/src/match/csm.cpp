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
#include <cstring>
#include <limits>
#include <vector>

#include "clones.hpp"
#include "match/grey_scale.hpp"
#include "match/csm_sums.hpp"
#include "match/neighbourhood_sums.hpp"
#include "optistrain/match/correlate.hpp"
#include "vectors.hpp"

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
  const double floor_b = 1e-12 * s_tt, inv_n = 1.0 / n, inv_stt = 1.0 / s_tt, ssd0 = s_tt + n * e * e;
  for (std::size_t i = 0; i < cells; ++i) {
    const double s_tb = x[i] + alpha - M * s1[i];
    const double v_b = q1[i] - s1[i] * s1[i] * inv_n;
    const double nmse = std::max(0.0, (ssd0 - 2.0 * s_tb + q1[i] + 2.0 * e * s1[i]) * inv_stt);
    // The sums need double (they cancel); the final sqrt and division are safe in float and
    // twice as fast: CSM = S_tb / (sqrt(S_tt V_b) (1 + k NMSE)). The scaling keeps S_tt near
    // n^2, so the float product only overflows where V_b is astronomically larger, i.e. where
    // the true CSM is 0 to float precision anyway.
    const float den = std::sqrt(static_cast<float>(std::max(v_b, floor_b) * s_tt)) * static_cast<float>(1.0 + k * nmse);
    const float csm = static_cast<float>(s_tb) / den;
    // A constant candidate correlates with nothing; NaN and inf fail the second test. (Bitwise &:
    // no branch, so the loop still vectorises.)
    const bool usable = (v_b > floor_b) & (std::fabs(csm) <= std::numeric_limits<float>::max());
    out[i] = usable ? csm : 0.0;
  }
}

}  // namespace

double csm_from_candidate_sums(double x, double s1, double q1, double M, double e, double s_tt, double n, double k) {
  double value;
  csm_from_sums(&x, &s1, &q1, 1, M, 0.0, e, s_tt, n, k, &value);
  return value;
}

namespace {

// The index of the first largest of `count` >= 1 values, none NaN (the CSM is never NaN): the
// largest by a lane-wise maximum (exact: a maximum rounds nothing), then the first equal to it.
// std::max_element's answer (its scalar scan was 4.5 % of match_grid's profile, this about 1 %).
OPTISTRAIN_CLONES
std::size_t first_max(const double* v, std::size_t count) {
  double lanes[8];
  for (int l = 0; l < 8; ++l) lanes[l] = v[0];
  std::size_t i = 0;
  for (; i + 8 <= count; i += 8)
    for (int l = 0; l < 8; ++l) lanes[l] = v[i + l] > lanes[l] ? v[i + l] : lanes[l];
  double best = lanes[0];
  for (int l = 1; l < 8; ++l) best = lanes[l] > best ? lanes[l] : best;
  for (; i < count; ++i) best = v[i] > best ? v[i] : best;
  std::size_t at = 0;
  while (at + 1 < count && !(v[at] == best)) ++at;
  return at;
}

// The median of `count` values (reordered).
double median(double* v, int count) {
  std::nth_element(v, v + count / 2, v + count);
  return v[count / 2];
}

// The median of 25 values, the one with at most 12 below it and at most 12 above: counted for
// each in turn (branch-free, vectorised; with nth_element's partitioning a grey level took 0.29 µs
// in the profile of an image-shift step, now 0.16). The same value as median(v, 25) always; that
// one where NaNs leave no such value.
OPTISTRAIN_CLONES
double median25(double* v) {
  double padded[32];  // whole vectors; NaN compares false, so the padding is never counted
  std::copy_n(v, 25, padded);
  std::fill(padded + 25, padded + 32, std::numeric_limits<double>::quiet_NaN());
  for (int i = 0; i < 25; ++i) {
    int below = 0, equal = 0;
    for (int j = 0; j < 32; ++j) below += padded[j] < v[i], equal += padded[j] == v[i];
    if (below <= 12 && 12 < below + equal) return v[i];
  }
  return median(v, 25);
}

// The 5 x 5 grey levels spread over the w x h rectangle at (x, y) of `cur` that its level is
// taken from: samples[5 i + j] at (x + j (w - 1) / 4, y + i (h - 1) / 4).
void level_samples(const ImageView& cur, int x, int y, int w, int h, float samples[25]) {
  for (int i = 0; i < 5; ++i)
    for (int j = 0; j < 5; ++j) samples[5 * i + j] = cur.at(x + j * (w - 1) / 4, y + i * (h - 1) / 4);
}

// The median of the mapped samples gain * b + offset (in double): a level near cur's that one hot
// pixel cannot move far.
double level_of(const float samples[25], double gain, double offset) {
  double mapped[25];
  for (int i = 0; i < 25; ++i) mapped[i] = gain * samples[i] + offset;
  return median25(mapped);
}

// The level of the w x h rectangle at (x, y) of `cur` (level_samples, level_of).
double grey_level(const ImageView& cur, int x, int y, int w, int h, double gain, double offset) {
  float samples[25];
  level_samples(cur, x, y, w, h, samples);
  return level_of(samples, gain, offset);
}

// Sums of n consecutive values along the rows of two row-major arrays x, y of `rows` rows of
// `cols` (overwritten): out_x[r][i] = sum_{j < n} x[r][i + j] for i < cols - n + 1, same for y.
// By doubling: after the pass for `span`, x[k] is the sum of the 2 span values from k, and acc adds
// the levels of n's binary digits, so how a sum is grouped depends on n alone. The passes run over
// the whole arrays at once (entries whose span crosses a row end are never read), so the loops
// are long and vectorise; `acc` holds 2 rows x cols doubles.
inline void window_sums_along_rows(double* x, double* y, int rows, int cols, int n, double* acc, double* out_x,
                                   double* out_y) {
  const std::size_t len = static_cast<std::size_t>(rows) * cols;
  double *ax = acc, *ay = acc + len;
  std::size_t offset = 0;
  for (std::size_t span = 1;; span *= 2) {
    if ((n & span) && offset == 0) {  // the lowest digit: acc starts as that level (0 + v is v)
      std::copy(x, x + len, ax), std::copy(y, y + len, ay);
      offset = span;
    } else if (n & span) {
      for (std::size_t k = 0; k + offset < len; ++k) ax[k] += x[k + offset], ay[k] += y[k + offset];
      offset += span;
    }
    if (2 * span > static_cast<std::size_t>(n)) break;
    for (std::size_t k = 0; k + span < len; ++k) x[k] += x[k + span], y[k] += y[k + span];
  }
  const int nx = cols - n + 1;
  for (int r = 0; r < rows; ++r)
    for (int i = 0; i < nx; ++i) {
      out_x[static_cast<std::size_t>(r) * nx + i] = ax[static_cast<std::size_t>(r) * cols + i];
      out_y[static_cast<std::size_t>(r) * nx + i] = ay[static_cast<std::size_t>(r) * cols + i];
    }
}

// n x n box sums of v and v^2 over a rows x cols float array (rows `stride` apart) whose first
// row is image row y0, for the (rows - n + 1) x (cols - n + 1) candidates: out_s/out_q, row-major.
// In double and without any subtraction (a sliding sum subtracts each value again, so a huge one,
// a hot pixel, would wipe out every later sum), so each sum holds exactly its own n^2 values:
//   along the columns by van Herk / Gil-Werman: image rows are cut into segments [k n, k n + n),
//   and the window from row y is the suffix of y's segment plus the prefix of the next one;
//   along the rows by doubling (window_sums_along_rows).
// Segments are anchored at image rows, so a candidate's sums (and their rounding) do not depend on
// the window it is evaluated in. `scratch` holds 2 (rows + ny + 1) cols doubles.
OPTISTRAIN_CLONES
void box_sums(const float* v, std::size_t stride, int rows, int cols, int n, int y0, double* scratch, double* out_s,
              double* out_q) {
  const int ny = rows - n + 1;
  const std::size_t w = static_cast<std::size_t>(cols);
  double* pre_s = scratch;                                 // rows x cols: prefix within a segment
  double* pre_q = pre_s + static_cast<std::size_t>(rows) * w;
  double* col_s = pre_q + static_cast<std::size_t>(rows) * w;  // ny x cols: column sums, then row levels
  double* col_q = col_s + static_cast<std::size_t>(ny) * w;
  double* suf_s = col_q + static_cast<std::size_t>(ny) * w;  // one row: the running suffix
  double* suf_q = suf_s + w;
  auto starts_segment = [&](int r) { return (y0 + r) % n == 0; };  // y0 + r >= 0
  // Prefixes are read only in segments that start after row 0 (a window from a row inside the
  // first segment ends in the next one; one from a segment's first row is that segment): from
  // the first such start on. (This skips up to n rows of work and changes no value.)
  const int first_start = (n - y0 % n) % n == 0 ? n : (n - y0 % n) % n;
  for (int r = first_start; r < rows; ++r) {
    const float* a = v + static_cast<std::size_t>(r) * stride;
    double *ps = pre_s + r * w, *pq = pre_q + r * w;
    if (starts_segment(r)) {
      for (std::size_t c = 0; c < w; ++c) {
        const double x = a[c];
        ps[c] = x, pq[c] = x * x;
      }
    } else {
      const double *ps0 = ps - w, *pq0 = pq - w;
      for (std::size_t c = 0; c < w; ++c) {
        const double x = a[c];
        ps[c] = ps0[c] + x, pq[c] = pq0[c] + x * x;
      }
    }
  }
  // Suffixes from the last row whose segment is whole in the array (the window of row ny - 1 ends
  // at rows - 1, so every suffix needed ends at a segment's last row, inside the array).
  for (int r = ny - 1; r >= 0; --r) {
    const float* a = v + static_cast<std::size_t>(r) * stride;
    const bool last = r == ny - 1 ? true : starts_segment(r + 1);
    if (last) {
      // The suffix of row r runs to the end of its segment, row e = r + n - 1 - (y0 + r) % n.
      const int e = r + n - 1 - (y0 + r) % n;
      for (std::size_t c = 0; c < w; ++c) suf_s[c] = 0.0, suf_q[c] = 0.0;
      for (int rr = e; rr > r; --rr) {
        const float* b = v + static_cast<std::size_t>(rr) * stride;
        for (std::size_t c = 0; c < w; ++c) {
          const double x = b[c];
          suf_s[c] += x, suf_q[c] += x * x;
        }
      }
    }
    for (std::size_t c = 0; c < w; ++c) {
      const double x = a[c];
      suf_s[c] += x, suf_q[c] += x * x;
    }
    double *cs = col_s + r * w, *cq = col_q + r * w;
    if (starts_segment(r)) {  // the window is the whole segment
      for (std::size_t c = 0; c < w; ++c) cs[c] = suf_s[c], cq[c] = suf_q[c];
    } else {
      const double *ps = pre_s + (r + n - 1) * w, *pq = pre_q + (r + n - 1) * w;
      for (std::size_t c = 0; c < w; ++c) cs[c] = suf_s[c] + ps[c], cq[c] = suf_q[c] + pq[c];
    }
  }
  window_sums_along_rows(col_s, col_q, ny, cols, n, pre_s, out_s, out_q);  // the prefixes are spent
}

// The block's statistics and its zero-mean template, scaled by grey_scale(std), in float.
struct BlockStats {
  double mean = 0.0, s_tt = 0.0, scale = 1.0, tmpl_sum = 0.0;
  bool textured = false;  // std > min_std (and finite)
};

// Mean and variance in double (exact enough for any float32 grey levels: no overflow below
// 1e150). Each sum runs down the columns first (8 columns at a time in registers; `col`: n doubles
// of scratch) and then across them: a fixed order, never changed by the thread count. The
// template is written twice: rows of n floats (`tmpl`) and rows of `padded_len` floats, zero
// beyond n (`padded`, for the nine-shift kernel).
using vectors::v8d;
using vectors::v8f;

OPTISTRAIN_CLONES
BlockStats block_template(const float* block, std::ptrdiff_t stride, int n, double min_std, float* tmpl, float* padded,
                          int padded_len, double* col) {
  BlockStats st;
  const double nn = static_cast<double>(n) * n;
  const int whole = n / 8 * 8;
  auto total = [&] {
    double sum = 0.0;
    for (int c = 0; c < n; ++c) sum += col[c];
    return sum;
  };
  // col[c] = sum over the rows of f(row[c], r, c) (a double), in row order for each column. Four
  // groups of 8 columns at a time where there are four (independent sums: their additions overlap).
  auto column_sums = [&](auto f_vec, auto f_one) {
    auto at = [&](int r, int c) { return vectors::load8_as_double(block + r * stride + c); };
    int c = 0;
    for (; c + 32 <= whole; c += 32) {
      v8d acc[4] = {};
      for (int r = 0; r < n; ++r)
        for (int g = 0; g < 4; ++g) acc[g] += f_vec(at(r, c + 8 * g), r, c + 8 * g);
      std::memcpy(col + c, acc, sizeof acc);
    }
    for (; c < whole; c += 8) {
      v8d acc = {};
      for (int r = 0; r < n; ++r) acc += f_vec(at(r, c), r, c);
      std::memcpy(col + c, &acc, sizeof acc);
    }
    for (int c = whole; c < n; ++c) {
      double acc = 0.0;
      for (int r = 0; r < n; ++r) acc += f_one(static_cast<double>(block[r * stride + c]), r, c);
      col[c] = acc;
    }
  };
  column_sums([](v8d v, int, int) { return v; }, [](double v, int, int) { return v; });
  const double mean = total() / nn;
  column_sums([&](v8d v, int, int) { const v8d t = v - mean; return t * t; },
              [&](double v, int, int) { const double t = v - mean; return t * t; });
  const double s_tt = total();
  const double std_a = std::sqrt(s_tt / nn);
  st.mean = mean, st.s_tt = s_tt;
  st.textured = s_tt > 0.0 && std::isfinite(s_tt) && std_a > min_std;
  if (!st.textured) return st;
  const double scale = grey_scale(std_a);  // the scaled template's std is in [1, 2)
  for (int r = 0; r < n; ++r) std::fill(padded + r * padded_len + n, padded + (r + 1) * padded_len, 0.0f);
  // The template value, stored in both layouts; the column sums add it as stored (a float).
  column_sums(
      [&](v8d v, int r, int c) {
        const v8f t = __builtin_convertvector((v - mean) * scale, v8f);
        std::memcpy(tmpl + static_cast<std::size_t>(r) * n + c, &t, sizeof t);
        std::memcpy(padded + static_cast<std::size_t>(r) * padded_len + c, &t, sizeof t);
        return __builtin_convertvector(t, v8d);
      },
      [&](double v, int r, int c) {
        const float t = static_cast<float>((v - mean) * scale);
        tmpl[static_cast<std::size_t>(r) * n + c] = padded[static_cast<std::size_t>(r) * padded_len + c] = t;
        return static_cast<double>(t);
      });
  st.scale = scale, st.tmpl_sum = total();
  return st;
}

// dst = gain * src + shift over `rows` rows of `cols` floats, each row zero-padded to `row_len`.
OPTISTRAIN_CLONES
void fill_area(const float* src, std::ptrdiff_t src_stride, int rows, int cols, float gain, float shift, float* dst,
               int row_len) {
  for (int r = 0; r < rows; ++r) {
    const float* s = src + r * src_stride;
    float* d = dst + static_cast<std::size_t>(r) * row_len;
    for (int c = 0; c < cols; ++c) d[c] = gain * s[c] + shift;
    for (int c = cols; c < row_len; ++c) d[c] = 0.0f;
  }
}

}  // namespace

void candidate_box_sums(const ImageView& cur, int x, int y, int cols, int rows, int n, double gain, double offset,
                        double c1, double scale, double* s_out, double* q_out, std::ptrdiff_t out_stride) {
  // The area search() fills for a window of these candidates, with its grey-level map (the same
  // float factors: fgain, fshift), and the same box sums anchored at image rows.
  const int area_rows = rows + n - 1, area_cols = cols + n - 1;
  std::vector<float> area(static_cast<std::size_t>(area_rows) * area_cols);
  const float fgain = static_cast<float>(gain * scale);
  const float fshift = static_cast<float>((offset - c1) * scale);
  fill_area(cur.row(y) + x, cur.stride, area_rows, area_cols, fgain, fshift, area.data(), area_cols);
  std::vector<double> scratch(2 * (static_cast<std::size_t>(area_rows) + rows + 1) * area_cols);
  std::vector<double> bs(static_cast<std::size_t>(rows) * cols), bq(bs.size());
  box_sums(area.data(), area_cols, area_rows, area_cols, n, y, scratch.data(), bs.data(), bq.data());
  for (int r = 0; r < rows; ++r) {
    std::copy_n(bs.data() + static_cast<std::size_t>(r) * cols, cols, s_out + r * out_stride);
    std::copy_n(bq.data() + static_cast<std::size_t>(r) * cols, cols, q_out + r * out_stride);
  }
}

Status CsmSurface::evaluate(const ImageView& ref, const ImageView& cur, int x0, int y0, int n,
                            const Window& wanted, double k, double min_std, double gain, double offset) {
  const Status st = set_block(ref, x0, y0, n, min_std);
  return st == Status::ok ? search(cur, x0, y0, wanted, k, gain, offset) : st;
}

Status CsmSurface::set_block(const ImageView& ref, int x0, int y0, int n, double min_std) {
  window_ = Window{};
  n_ = 0;
  if (n <= 0 || !ref.contains_rect(x0, y0, n, n)) return Status::outside;

  const std::size_t nn = static_cast<std::size_t>(n) * n;
  const int padded = detail::neighbourhood_row_length(n);
  tmpl_.resize(nn);
  tmpl_padded_.resize(static_cast<std::size_t>(n) * padded);
  col_.resize(n);
  const BlockStats st =
      block_template(ref.row(y0) + x0, ref.stride, n, min_std, tmpl_.data(), tmpl_padded_.data(), padded, col_.data());
  if (!st.textured) return Status::low_texture;
  const double mean = st.mean, s_tt = st.s_tt, scale = st.scale, tmpl_sum = st.tmpl_sum;
  n_ = n, mean_ = mean, s_tt_ = s_tt, scale_ = scale, tmpl_sum_ = tmpl_sum;
  return Status::ok;
}

CsmSurface::AreaMap CsmSurface::area_map(const float samples[25], double gain, double offset) const {
  const double level = level_of(samples, gain, offset);  // grey_level()'s, of the same samples
  AreaMap map;
  map.fgain = static_cast<float>(gain * scale_);
  map.fshift = static_cast<float>((offset - level) * scale_);
  map.c1 = offset - static_cast<double>(map.fshift) / scale_;
  return map;
}

Status CsmSurface::search_neighbourhood(const ImageView& area, double k, double gain, double offset) {
  window_ = Window{};
  if (n_ <= 0) return Status::low_texture;
  const int n = n_, m = n + 2, row_len = detail::neighbourhood_row_length(n);
  // As search() does for the block at (1, 1): cur's level from the block's own position, the
  // area mapped to b1 = (gain * b + offset - c1) * scale and zero-padded.
  float samples[25];
  level_samples(area, 1, 1, n, n, samples);
  const AreaMap map = area_map(samples, gain, offset);
  area_.resize(static_cast<std::size_t>(m) * row_len);
  fill_area(area.row(0), area.stride, m, m, map.fgain, map.fshift, area_.data(), row_len);
  return search_neighbourhood_mapped(area_.data(), map, k);
}

int CsmSurface::mapped_row_length(int n) { return detail::neighbourhood_row_length(n); }

Status CsmSurface::search_neighbourhood_mapped(const float* mapped, const AreaMap& map, double k) {
  window_ = Window{};
  if (n_ <= 0) return Status::low_texture;
  const int n = n_, row_len = detail::neighbourhood_row_length(n);
  double x[9], s1[9], q1[9];
  detail::correlate_neighbourhood(tmpl_padded_.data(), row_len, n, mapped, row_len, x);
  box_scratch_.resize(8 * static_cast<std::size_t>(row_len));
  detail::box_sums_neighbourhood(mapped, row_len, n, box_scratch_.data(), s1, q1);
  window_ = Window{-1, 1, -1, 1};
  values_.resize(9);
  const double alpha = (map.c1 - mean_) * scale_ * tmpl_sum_;
  csm_from_sums(x, s1, q1, 9, 0.0, alpha, (map.c1 - mean_) * scale_, s_tt_ * scale_ * scale_,
                static_cast<double>(n) * n, k, values_.data());
  return Status::ok;
}

Status CsmSurface::search(const ImageView& cur, int x0, int y0, const Window& wanted, double k, double gain,
                          double offset, const RawCorrelation* raw) {
  window_ = Window{};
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

  // cur's own grey-level origin c1: with shared sums, theirs; else the median of 5 x 5 (mapped)
  // samples of cur over the block's own position, which one hot pixel cannot move far and which
  // does not depend on the window (a candidate's CSM is the same whichever window it is evaluated
  // in); over the search area where that position is outside cur.
  const int area_rows = n + ny - 1, area_cols = n + nx - 1;
  const int ax = x0 + static_cast<int>(w.dx_min), ay = y0 + static_cast<int>(w.dy_min);
  double level = raw ? raw->c1 : 0.0;
  if (!raw) {
    const bool own = cur.contains_rect(x0, y0, n, n);
    level = own ? grey_level(cur, x0, y0, n, n, gain, offset) : grey_level(cur, ax, ay, area_cols, area_rows, gain, offset);
  }

  // Search area b1 = (gain * b + offset - c1) * scale, zero-padded to whole lane groups; c1 is then
  // the level the float shift actually subtracts.
  // (Not needed where the box sums come with the shared correlation sums: the area is only read
  // by the kernel and the box sums.)
  const bool shared_boxes = raw && raw->box_s;
  const int row_len = correlate_row_length(n, nx);
  const float fgain = static_cast<float>(gain * scale);
  const float fshift = static_cast<float>((offset - level) * scale);
  const double c1 = offset - static_cast<double>(fshift) / scale;
  if (!shared_boxes) {
    area_.resize(static_cast<std::size_t>(area_rows) * row_len);
    fill_area(cur.row(ay) + ax, cur.stride, area_rows, area_cols, fgain, fshift, area_.data(), row_len);
  }

  // The correlation term of each candidate, scaled, and the constants that complete S_tb:
  //   kernel:      x = sum t b1,               S_tb = x + (c1 - mean) T          (T = sum t, ~0)
  //   shared sums: x = sum (a - c0)(b - rc1),  S_tb = x - M s1 + n M (rc1 - c1)  (M = mean - c0)
  // (sum t (b - mean) = sum t b1 + (c1 - mean) sum t; sum (a - c0) = n M). The kernel runs first,
  // while the area and the template are still in L1.
  const std::size_t cells = static_cast<std::size_t>(nx) * ny;
  raw_.resize(cells);
  const double nd = static_cast<double>(nn);
  double M = 0.0, alpha = 0.0;
  if (raw) {
    const Window& rw = raw->window;
    const double scale2 = (scale / raw->scale) * (scale / raw->scale);  // a power of two: exact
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

  // n x n box sums of b1 and b1^2 for every candidate, in double and without subtraction: shared
  // ones scaled by the power of two between the scales (exact), else from the area.
  box_s_.resize(cells), box_q_.resize(cells);
  if (shared_boxes) {
    const double r1 = scale / raw->scale, r2 = r1 * r1;
    for (int dy = 0; dy < ny; ++dy) {
      const std::ptrdiff_t at = (ay + dy - raw->box_y0) * raw->box_stride + (ax - raw->box_x0);
      double* bs = box_s_.data() + static_cast<std::size_t>(dy) * nx;
      double* bq = box_q_.data() + static_cast<std::size_t>(dy) * nx;
      for (int dx = 0; dx < nx; ++dx) bs[dx] = r1 * raw->box_s[at + dx], bq[dx] = r2 * raw->box_q[at + dx];
    }
  } else {
    box_scratch_.resize(2 * (static_cast<std::size_t>(area_rows) + ny + 1) * area_cols);
    box_sums(area_.data(), row_len, area_rows, area_cols, n, ay, box_scratch_.data(), box_s_.data(), box_q_.data());
  }

  values_.resize(cells);
  csm_from_sums(raw_.data(), box_s_.data(), box_q_.data(), cells, M, alpha, (c1 - mean_) * scale,
                s_tt_ * scale * scale, nd, k, values_.data());
  return Status::ok;
}

const std::vector<double>& CsmSurface::no_values() {
  static const std::vector<double> none;
  return none;
}

void CsmSurface::argmax(int* dx, int* dy, double* value) const {
  const std::int64_t i = first_max(values_.data(), static_cast<std::size_t>(window_.width() * window_.height()));
  *dx = static_cast<int>(window_.dx_min + i % window_.width());
  *dy = static_cast<int>(window_.dy_min + i / window_.width());
  *value = values_[static_cast<std::size_t>(i)];
}

}  // namespace optistrain::match
