// CSM surface of one block over a window of integer displacements (method.md §3).
// The three sums per candidate come from one cross-correlation of the zero-mean template with
// the search area plus sliding box sums of b and b^2, so every value equals the direct sum:
//   R    = S_tb / sqrt(S_tt * V_b),             t = a - mean(a), V_b = sum (b - mean b)^2
//   NMSE = sum (a - b)^2 / S_tt = (S_tt - 2 S_tb + sum b'^2) / S_tt,   b' = b - mean(a)
// (sum t = 0 makes S_tb = sum t b = sum t b'). Shifting b by mean(a) before the float32
// correlation keeps the products small, so the float sums lose no significant digits.
#include "optistrain/match/csm.hpp"

#include <algorithm>
#include <cmath>

#include "clones.hpp"
#include "optistrain/match/correlate.hpp"

namespace optistrain::match {
namespace {

// CSM of every candidate from its sums, in one branch-free pass (vectorised; run-time dispatch
// to AVX-512/AVX2 clones in a portable build). With m = mean(a) - c0:
//   S_tb = raw - m sum b'',  V_b = sum b''^2 - (sum b'')^2 / n,
//   sum (a - b)^2 = sum (a - c0 - b'')^2 = S_tt + n m^2 - 2 raw + sum b''^2   (= a_sq - 2 raw + q).
OPTISTRAIN_CLONES
void csm_from_sums(const double* raw, const double* box_s, const double* box_q, std::size_t cells, double m,
                   double a_sq, double s_tt, double inv_nn, double k, double* out) {
  const double floor_b = 1e-12 * s_tt;
  for (std::size_t i = 0; i < cells; ++i) {
    const double q = box_q[i];
    const double s_tb = raw[i] - m * box_s[i];
    const double v_b = q - box_s[i] * box_s[i] * inv_nn;
    const double nmse = std::max(0.0, (a_sq - 2.0 * raw[i] + q) / s_tt);
    // The sums need double (they cancel); the final sqrt and division are safe in float and
    // twice as fast: CSM = S_tb / (sqrt(S_tt V_b) (1 + k NMSE)).
    const float den = std::sqrt(static_cast<float>(std::max(v_b, floor_b) * s_tt)) * static_cast<float>(1.0 + k * nmse);
    const float csm = static_cast<float>(s_tb) / den;
    out[i] = v_b > floor_b ? csm : 0.0;  // a constant candidate correlates with nothing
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

  // Mean and variance in double, zero-mean template in float.
  const std::size_t nn = static_cast<std::size_t>(n) * n;
  tmpl_.resize(nn);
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
      tmpl_[r * n + c] = static_cast<float>(t);
      s_tt += t * t;
    }
  }
  if (!(s_tt > 0.0) || std::sqrt(s_tt / static_cast<double>(nn)) <= min_std) return Status::low_texture;
  n_ = n, mean_ = mean, s_tt_ = s_tt;
  return Status::ok;
}

Status CsmSurface::search(const ImageView& cur, int x0, int y0, const Window& wanted, double k, double gain,
                          double offset, const RawCorrelation* raw) {
  window_ = Window{};
  values_.clear();
  if (n_ <= 0) return Status::low_texture;
  const int n = n_;
  const double mean = mean_, s_tt = s_tt_;
  const double c0 = raw ? raw->c0 : mean;  // grey level subtracted from both images
  const std::size_t nn = static_cast<std::size_t>(n) * n;

  // Keep only candidates whose block lies inside the current image.
  Window w = wanted;
  w.dx_min = std::max(w.dx_min, -x0);
  w.dy_min = std::max(w.dy_min, -y0);
  w.dx_max = std::min(w.dx_max, cur.width - n - x0);
  w.dy_max = std::min(w.dy_max, cur.height - n - y0);
  if (w.empty()) return Status::outside;
  window_ = w;
  const int nx = w.width(), ny = w.height();

  // Search area b'' = gain * b + offset - c0, zero-padded to whole lane groups.
  const int area_rows = n + ny - 1, area_cols = n + nx - 1;
  const int row_len = correlate_row_length(n, nx);
  area_.resize(static_cast<std::size_t>(area_rows) * row_len);
  const float fgain = static_cast<float>(gain), fshift = static_cast<float>(offset - c0);
  for (int r = 0; r < area_rows; ++r) {
    const float* src = cur.row(y0 + w.dy_min + r) + x0 + w.dx_min;
    float* dst = area_.data() + static_cast<std::size_t>(r) * row_len;
    for (int c = 0; c < area_cols; ++c) dst[c] = fgain * src[c] + fshift;
    std::fill(dst + area_cols, dst + row_len, 0.0f);
  }

  // Sliding n x n box sums of b'' and b''^2 for every candidate: rows first, then columns.
  const std::size_t cells = static_cast<std::size_t>(nx) * ny;
  std::vector<double>& hs = box_sum_;  // horizontal sums, area_rows x nx, then reused
  std::vector<double>& hq = box_sq_;
  hs.resize(static_cast<std::size_t>(area_rows) * nx);  // every entry is written below
  hq.resize(static_cast<std::size_t>(area_rows) * nx);
  // Row sums: the sliding updates are dependency chains, so each pass runs over all rows at once
  // (independent chains) instead of along one row.
  row_s_.assign(area_rows, 0.0), row_q_.assign(area_rows, 0.0);
  for (int c = 0; c < n; ++c)
    for (int r = 0; r < area_rows; ++r) {
      const double v = area_[static_cast<std::size_t>(r) * row_len + c];
      row_s_[r] += v, row_q_[r] += v * v;
    }
  for (int dx = 0; dx < nx; ++dx)
    for (int r = 0; r < area_rows; ++r) {
      hs[r * nx + dx] = row_s_[r], hq[r * nx + dx] = row_q_[r];
      if (dx + 1 < nx) {
        const float* a = area_.data() + static_cast<std::size_t>(r) * row_len;
        const double out = a[dx], in = a[dx + n];
        row_s_[r] += in - out, row_q_[r] += in * in - out * out;
      }
    }
  // raw_[i] = sum (a - c0) b'' per candidate: from the kernel (c0 = mean, so a - c0 is the
  // zero-mean template), or from the caller's shared sums.
  raw_.resize(cells);
  if (raw) {
    const Window& rw = raw->window;
    for (int dy = 0; dy < ny; ++dy)
      for (int dx = 0; dx < nx; ++dx)
        raw_[dy * nx + dx] = raw->values[(w.dy_min + dy - rw.dy_min) * rw.width() + (w.dx_min + dx - rw.dx_min)];
  } else {
    corr_.resize(cells);
    cross_correlate(tmpl_.data(), n, area_.data(), row_len, nx, ny, corr_.data());
    std::copy(corr_.begin(), corr_.end(), raw_.begin());
  }

  // Vertical sliding sums turn the row sums into n x n box sums, in place (row dy of hs/hq then
  // holds the box starting at candidate row dy); the loops over dx vectorise.
  box_col_s_.assign(nx, 0.0), box_col_q_.assign(nx, 0.0);
  for (int r = 0; r < n; ++r)
    for (int dx = 0; dx < nx; ++dx) box_col_s_[dx] += hs[r * nx + dx], box_col_q_[dx] += hq[r * nx + dx];
  for (int dy = 0; dy < ny; ++dy) {
    double* row_s = hs.data() + static_cast<std::size_t>(dy) * nx;
    double* row_q = hq.data() + static_cast<std::size_t>(dy) * nx;
    const double* in_s = row_s + static_cast<std::size_t>(n) * nx;
    const double* in_q = row_q + static_cast<std::size_t>(n) * nx;
    const bool last = dy + 1 >= ny;
    for (int dx = 0; dx < nx; ++dx) {
      const double out_s = row_s[dx], out_q = row_q[dx];
      row_s[dx] = box_col_s_[dx], row_q[dx] = box_col_q_[dx];
      if (!last) box_col_s_[dx] += in_s[dx] - out_s, box_col_q_[dx] += in_q[dx] - out_q;
    }
  }

  values_.resize(cells);
  const double m = mean - c0;
  csm_from_sums(raw_.data(), hs.data(), hq.data(), cells, m, s_tt + static_cast<double>(nn) * m * m, s_tt,
                1.0 / static_cast<double>(nn), k, values_.data());
  return Status::ok;
}

void CsmSurface::argmax(int* dx, int* dy, double* value) const {
  const auto it = std::max_element(values_.begin(), values_.end());
  const int i = static_cast<int>(it - values_.begin());
  *dx = window_.dx_min + i % window_.width();
  *dy = window_.dy_min + i / window_.width();
  *value = *it;
}

}  // namespace optistrain::match
