// Seeded propagation for two-image matching on a grid of points: full search at a few seeds,
// then each point searched in a small window around the displacement of its best-scoring
// matched neighbour, with a full search where the score collapses.
#pragma once

#include <cstddef>
#include <cstdint>

#include "optistrain/image_view.hpp"
#include "optistrain/match/match_points.hpp"
#include "optistrain/match/settings.hpp"

namespace optistrain::match {

struct PropagationSettings {
  int seeds = 9;            // seeds spread over the grid (a sqrt(seeds) x sqrt(seeds) pattern)
  int local_search = 2;     // half-width of the window around a neighbour's displacement
  double collapse = 0.75;   // fall back to full search when score < collapse * neighbour's score
};

// Throws std::invalid_argument unless seeds >= 1, local_search >= 0 and collapse is finite >= 0
// (match_propagate calls it, with validate(Settings), before any work).
void validate(const PropagationSettings& p);

// `centres` is a rows x cols grid (row-major) of block centres. Propagation runs in waves:
// every wave matches, in parallel, all unmatched points that touch (8-neighbourhood) a point
// matched in earlier waves, each predicted from those: the plane through the matched points of its
// 5 x 5 neighbourhood for the image-shift steps, its best-scoring matched neighbour (ties: lowest
// index) for the local search. So the order of work, and every result, is independent of the
// thread count.
// Returns the number of points that needed a full search (seeds and fallbacks).
std::size_t match_propagate(const ImageView& ref, const ImageView& cur, const double* centres,
                            int rows, int cols, const std::uint8_t* active,
                            const Settings& settings, const PropagationSettings& prop,
                            PointResults out);

}  // namespace optistrain::match
