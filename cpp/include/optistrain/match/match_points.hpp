// Two-image block matching at a list of points: CSM integer search + sub-pixel fit
// (method.md §2-§4). Each point may have its own integer search centre (a prediction).
#pragma once

#include <cstddef>
#include <cstdint>

#include "optistrain/image_view.hpp"
#include "optistrain/match/csm.hpp"
#include "optistrain/match/settings.hpp"
#include "optistrain/status.hpp"

namespace optistrain::match {

// Caller-owned outputs for n points.
struct PointResults {
  double* u = nullptr;           // n x 2: (ux, uy), current - reference position, pixels
  double* score = nullptr;       // n: CSM at the (integer) peak (see PointMatcher::match_predicted)
  std::uint8_t* status = nullptr;// n: optistrain::Status
};

// Block centre (x, y) -> integer top-left pixel. Centres of n-pixel blocks sit at
// x0 + (n - 1) / 2; throws std::invalid_argument when a centre is not on that lattice.
void block_origin(double cx, double cy, int n, int* x0, int* y0);

// Matches one point; `search_centre` is the integer displacement the window is centred on.
// Used by every strategy (full search, propagation, tracking) so they share one code path.
class PointMatcher {
 public:
  explicit PointMatcher(const Settings& s);
  ~PointMatcher();
  PointMatcher(const PointMatcher&) = delete;
  PointMatcher& operator=(const PointMatcher&) = delete;

  // Writes u (2 values), score and status for the block with top-left (x0, y0). With `raw`,
  // the integer search uses those precomputed correlation sums (see RawCorrelation).
  void match(const ImageView& ref, const ImageView& cur, int x0, int y0, int cx, int cy, int half,
             double* u, double* score, std::uint8_t* status, const RawCorrelation* raw = nullptr);

  // After a match() that ended search_edge: whether its peak lies on a side of the window that
  // was clipped to the current image (the candidates beyond it would leave the image, so no wider
  // window can find a peak there either).
  bool peak_at_image_border() const;

  // Matches from a sub-pixel prediction (e.g. extrapolated from matched neighbours) with no
  // integer search and no Gaussian LM fit: the first image-shift step is taken at the prediction
  // (the block's 3 x 3 CSM against cur resampled there must peak at the centre, above min_score:
  // the prediction is within about half a pixel), and the refinement goes on from its closed-form
  // estimate, `shift_iterations` steps in all. Writes u, score (the CSM at the last resampled
  // position, not at an integer peak) and status ok, and returns true; returns false, writing
  // nothing, where any step fails, and always without image-shift refinement (shift_iterations = 0
  // or subpixel none, e.g. the paper's method): then match() is the way.
  bool match_predicted(const ImageView& ref, const ImageView& cur, int x0, int y0, const double* prediction,
                       double* u, double* score, std::uint8_t* status);

  // Tracking from a sub-pixel start (the tracker's prediction): match_predicted() at `start`, kept
  // only where the result's nearest integer lies strictly inside the search window (cx, cy) +- half
  // (a search's peak on its edge is search_edge). Score: match_predicted's (the CSM at the last
  // resampled position, at or a little above the integer peak's CSM a search reports). Returns
  // false, writing nothing, otherwise: then match() with the same window is the way.
  bool match_started(const ImageView& ref, const ImageView& cur, int x0, int y0, const double* start, int cx, int cy,
                     int half, double* u, double* score, std::uint8_t* status);

 private:
  struct Impl;
  Impl* impl_;
};

// Matches `n` points with centres `centres` (n x 2, x then y). `search_centres` (n x 2 ints,
// may be null = all zero) centres each point's window. `active` (n bytes, may be null = all)
// marks the points to measure; the others get status `outside`. `starts` (n x 2, may be null =
// none): a sub-pixel start per point, NaN = none; a point with one is matched by
// PointMatcher::match_started, and by the search where that fails. `started` (n bytes, may be
// null): 1 where a point kept the result from its start. Results do not depend on the number of
// threads.
void match_points(const ImageView& ref, const ImageView& cur, const double* centres,
                  const int* search_centres, const std::uint8_t* active, std::size_t n,
                  const Settings& settings, PointResults out, const double* starts = nullptr,
                  std::uint8_t* started = nullptr);

}  // namespace optistrain::match
