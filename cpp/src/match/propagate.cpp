// Seeded propagation (two-image matching): see propagate.hpp for the order of work.
#include "optistrain/match/propagate.hpp"

#include <omp.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "blocking_barrier.hpp"
#include "threads.hpp"

namespace optistrain::match {
namespace {

enum : std::uint8_t { kPending = 0, kDone = 1 };

struct Grid {
  int rows, cols;
  template <typename Fn>
  void for_neighbours(std::ptrdiff_t i, Fn fn) const {
    const int r = static_cast<int>(i / cols), c = static_cast<int>(i % cols);
    for (int dr = -1; dr <= 1; ++dr)
      for (int dc = -1; dc <= 1; ++dc) {
        const int rr = r + dr, cc = c + dc;
        if ((dr || dc) && rr >= 0 && rr < rows && cc >= 0 && cc < cols)
          fn(static_cast<std::ptrdiff_t>(rr) * cols + cc);
      }
  }
};

// The pending point nearest (Euclidean, in grid units; the lowest index among equals) to the grid
// position (r, c) that is not already taken, found by rings of growing Chebyshev radius around it:
// a ring of radius R holds no point closer than R - 0.5, so the search stops as soon as that
// exceeds the best distance found. -1 when no point is pending.
std::ptrdiff_t nearest_pending(const Grid& g, const std::vector<std::uint8_t>& state,
                               const std::vector<std::uint8_t>& taken, double r, double c) {
  const int r0 = static_cast<int>(std::lround(r)), c0 = static_cast<int>(std::lround(c));
  std::ptrdiff_t best = -1;
  double best_d = 0.0;
  const int max_ring = std::max(g.rows, g.cols) + 1;
  for (int ring = 0; ring <= max_ring; ++ring) {
    if (best >= 0 && ring - 0.5 > std::sqrt(best_d)) break;
    for (int rr = r0 - ring; rr <= r0 + ring; ++rr) {
      if (rr < 0 || rr >= g.rows) continue;
      const bool edge_row = rr == r0 - ring || rr == r0 + ring;
      for (int cc = c0 - ring; cc <= c0 + ring; cc += edge_row ? 1 : 2 * ring) {
        if (cc >= 0 && cc < g.cols) {
          const std::ptrdiff_t k = static_cast<std::ptrdiff_t>(rr) * g.cols + cc;
          if (state[k] == kPending && !taken[k]) {
            const double dr = rr - r, dc = cc - c, d = dr * dr + dc * dc;
            if (best < 0 || d < best_d || (d == best_d && k < best)) best = k, best_d = d;
          }
        }
        if (ring == 0) break;
      }
    }
  }
  return best;
}

// Seed positions spread evenly over the grid, each moved to the nearest pending point. The cost
// grows with the distance to the nearest pending point, not with the grid size.
std::vector<std::ptrdiff_t> spread_seeds(const Grid& g, const std::vector<std::uint8_t>& state, int wanted) {
  std::vector<std::ptrdiff_t> seeds;
  std::vector<std::uint8_t> taken(state.size(), 0);
  // A side of ceil(sqrt(points)) already places a seed on every pending point, so a larger one
  // (seeds = 2^31) gives the same seeds and would only cost side^2 x points.
  const int fill = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(state.size()))));
  const int side = std::min(std::max(1, static_cast<int>(std::lround(std::sqrt(std::max(1, wanted))))), std::max(1, fill));
  for (int i = 0; i < side; ++i)
    for (int j = 0; j < side; ++j) {
      const double r = (2.0 * i + 1.0) * g.rows / (2.0 * side) - 0.5;
      const double c = (2.0 * j + 1.0) * g.cols / (2.0 * side) - 0.5;
      const std::ptrdiff_t best = nearest_pending(g, state, taken, r, c);
      if (best >= 0) seeds.push_back(best), taken[best] = 1;
    }
  std::sort(seeds.begin(), seeds.end());
  return seeds;
}

// The displacement predicted at point i from its matched neighbours: the least-squares plane
// u = a + b dr + c dc through the usable points of its 5 x 5 neighbourhood (grid offsets dr, dc),
// evaluated at i (a; exact for uniform strain). A plane over up to 24 points averages the noise
// that a single linear extrapolation 2 u_k - u_k2 multiplies (five times a point's variance:
// under 1 % strain half the points then needed a second image-shift step). Where those points do
// not fix a plane (fewer than 3, or all on one line), nb's displacement. Only points of earlier
// waves are read, so the prediction does not depend on the order of work.
template <typename Usable>
void predict_from(const Grid& g, std::ptrdiff_t i, std::ptrdiff_t nb, const Usable& usable, const double* u,
                  double* pred) {
  pred[0] = u[2 * nb], pred[1] = u[2 * nb + 1];
  const int r = static_cast<int>(i / g.cols), c = static_cast<int>(i % g.cols);
  // Normal equations of the fit, in the offsets (1, dr, dc): symmetric 3 x 3, two right-hand sides.
  double m00 = 0, m01 = 0, m02 = 0, m11 = 0, m12 = 0, m22 = 0, bx[3] = {}, by[3] = {};
  for (int dr = -2; dr <= 2; ++dr)
    for (int dc = -2; dc <= 2; ++dc) {
      const int rr = r + dr, cc = c + dc;
      if ((dr == 0 && dc == 0) || rr < 0 || rr >= g.rows || cc < 0 || cc >= g.cols) continue;
      const std::ptrdiff_t k = static_cast<std::ptrdiff_t>(rr) * g.cols + cc;
      if (!usable(k)) continue;
      const double x = u[2 * k], y = u[2 * k + 1];
      m00 += 1, m01 += dr, m02 += dc, m11 += dr * dr, m12 += dr * dc, m22 += dc * dc;
      bx[0] += x, bx[1] += dr * x, bx[2] += dc * x;
      by[0] += y, by[1] += dr * y, by[2] += dc * y;
    }
  // a = first component of M^-1 b, by cofactors (M is integer-valued: its determinant is exact).
  const double c00 = m11 * m22 - m12 * m12, c01 = m02 * m12 - m01 * m22, c02 = m01 * m12 - m02 * m11;
  const double det = m00 * c00 + m01 * c01 + m02 * c02;
  if (!(det > 0.5)) return;  // fewer than 3 points, or collinear: no plane
  pred[0] = (c00 * bx[0] + c01 * bx[1] + c02 * bx[2]) / det;
  pred[1] = (c00 * by[0] + c01 * by[1] + c02 * by[2]) / det;
}

}  // namespace

void validate(const PropagationSettings& p) {
  auto require = [](bool ok, const char* what, double got) {
    if (!ok) throw std::invalid_argument(std::string("propagation settings: ") + what + ", got " + std::to_string(got));
  };
  require(p.seeds >= 1, "seeds must be >= 1", p.seeds);
  require(p.local_search >= 0, "local_search must be >= 0", p.local_search);
  require(std::isfinite(p.collapse) && p.collapse >= 0.0, "collapse must be finite and >= 0", p.collapse);
}

std::size_t match_propagate(const ImageView& ref, const ImageView& cur, const double* centres, int rows,
                            int cols, const std::uint8_t* active, const Settings& settings,
                            const PropagationSettings& prop, PointResults out) {
  validate(settings);
  validate(prop);
  if (rows < 0 || cols < 0) throw std::invalid_argument("match_propagate: rows and cols must be >= 0");
  const Grid grid{rows, cols};
  const std::size_t n = static_cast<std::size_t>(rows) * cols;
  std::vector<int> origin(2 * n);
  for (std::size_t i = 0; i < n; ++i)
    block_origin(centres[2 * i], centres[2 * i + 1], settings.block, &origin[2 * i], &origin[2 * i + 1]);

  std::vector<std::uint8_t> state(n, kPending);
  for (std::size_t i = 0; i < n; ++i)
    if (active && !active[i]) {
      state[i] = kDone;
      out.u[2 * i] = out.u[2 * i + 1] = 0.0;
      out.score[i] = 0.0;
      out.status[i] = static_cast<std::uint8_t>(Status::outside);
    }
  auto usable = [&](std::ptrdiff_t k) {
    return state[k] == kDone && is_valid(static_cast<Status>(out.status[k]));
  };

  const int threads = thread_count(settings.threads);
  std::size_t full_searches = 0;
  std::vector<std::ptrdiff_t> batch, next;
  std::vector<std::uint8_t> fell_back, queued(n, 0);
  bool seeding = false, finished = false;
  // The next batch: seeds, or every pending point touching a usable matched one. Points become
  // usable only in the batch just done, so the pending neighbours of that batch's usable points
  // are exactly that set (no scan of the whole grid per wave); sorted, as a scan would give them.
  // Marks the batch just done first: within a wave every point sees the same earlier results.
  auto next_batch = [&] {
    for (std::size_t b = 0; b < batch.size(); ++b) state[batch[b]] = kDone, full_searches += fell_back[b];
    next.clear();
    for (const std::ptrdiff_t b : batch) {
      if (!usable(b)) continue;
      grid.for_neighbours(b, [&](std::ptrdiff_t k) {
        if (state[k] == kPending && !queued[k]) queued[k] = 1, next.push_back(k);
      });
    }
    std::sort(next.begin(), next.end());
    for (const std::ptrdiff_t k : next) queued[k] = 0;
    batch.swap(next);
    seeding = batch.empty();
    if (seeding) batch = spread_seeds(grid, state, prop.seeds);  // start, or regions no wave can reach
    finished = batch.empty();
    fell_back.assign(batch.size(), 0);
  };
  // One team for all the waves, so the threads are started and the matchers built once. The
  // first thread chooses each batch, then all take chunks of it as they come (an atomic counter:
  // which thread matches a point changes nothing in its result). They meet before and after every
  // wave at a blocking barrier (OpenMP's own barriers spin: see blocking_barrier.hpp).
  constexpr std::ptrdiff_t kChunk = 8;
  std::atomic<std::ptrdiff_t> next_chunk{0};
  std::unique_ptr<BlockingBarrier> meet;
#pragma omp parallel num_threads(threads)
  {
#pragma omp single
    meet = std::make_unique<BlockingBarrier>(omp_get_num_threads());  // the team's actual size
    PointMatcher matcher(settings);
    const bool chooser = omp_get_thread_num() == 0;
    while (true) {
      if (chooser) next_batch(), next_chunk.store(0, std::memory_order_relaxed);
      meet->wait();  // every thread sees the new batch and `finished`
      if (finished) break;
      const std::ptrdiff_t m = static_cast<std::ptrdiff_t>(batch.size());
      std::ptrdiff_t b0, b1;
      auto take_chunk = [&] {
        b0 = next_chunk.fetch_add(kChunk, std::memory_order_relaxed), b1 = std::min(m, b0 + kChunk);
        return b0 < m;
      };
      while (take_chunk())
      for (std::ptrdiff_t b = b0; b < b1; ++b) {
        const std::ptrdiff_t i = batch[b];
        double* u = out.u + 2 * i;
        const int x0 = origin[2 * i], y0 = origin[2 * i + 1];
        double nb_score = 0.0;
        std::ptrdiff_t nb = -1;
        if (!seeding)
          grid.for_neighbours(i, [&](std::ptrdiff_t k) {
            if (usable(k) && (nb < 0 || out.score[k] > nb_score)) nb = k, nb_score = out.score[k];
          });
        // Predicted from the neighbour's sub-pixel displacement (no integer search) where that
        // is confident and the score holds; else the local integer search.
        double pred[2];
        if (nb >= 0) predict_from(grid, i, nb, usable, out.u, pred);
        if (nb >= 0 && matcher.match_predicted(ref, cur, x0, y0, pred, u, out.score + i, out.status + i) &&
            !(out.score[i] < prop.collapse * nb_score))
          continue;
        if (nb >= 0) {
          const int px = static_cast<int>(std::lround(out.u[2 * nb])), py = static_cast<int>(std::lround(out.u[2 * nb + 1]));
          matcher.match(ref, cur, x0, y0, px, py, prop.local_search, u, out.score + i, out.status + i);
          // The local result stands unless its peak may lie outside the small window (search_edge,
          // low_score) or its score collapsed against the neighbour's; a full search cannot help
          // a textureless or outside block.
          const Status st = static_cast<Status>(out.status[i]);
          const bool collapsed = st == Status::ok && out.score[i] < prop.collapse * nb_score;
          if (st != Status::search_edge && st != Status::low_score && !collapsed) continue;
          // The local peak is against the image border (the true one lies where the block leaves
          // the image): a full search is clipped there too and could only find another, farther
          // peak, at the cost of ~100 local searches. The point stays search_edge.
          if (st == Status::search_edge && matcher.peak_at_image_border()) continue;
        }
        // Seed, or the local search collapsed: search the whole window, keep the better peak.
        double lu[2] = {u[0], u[1]}, lscore = nb >= 0 ? out.score[i] : -2.0;
        std::uint8_t lstatus = out.status[i];
        matcher.match(ref, cur, x0, y0, 0, 0, settings.search, u, out.score + i, out.status + i);
        fell_back[b] = 1;
        if (lscore > out.score[i] && lstatus == static_cast<std::uint8_t>(Status::ok))
          u[0] = lu[0], u[1] = lu[1], out.score[i] = lscore, out.status[i] = lstatus;
      }
      meet->wait();  // the wave is complete before the next batch is chosen
    }
  }
  return full_searches;
}

}  // namespace optistrain::match
