// The CSM of blocks at one given integer displacement each (no search): the score that a point
// tracked without a search (IC-GN from a prediction) reports, as a search would have at that peak.
#pragma once

#include <cstddef>
#include <cstdint>

#include "optistrain/image_view.hpp"
#include "optistrain/match/settings.hpp"
#include "optistrain/status.hpp"

namespace optistrain::match {

// The CSM (method.md §3) of the n x n block of `ref` with top-left pixel (x0, y0) against the block
// of `cur` at (x0 + dx, y0 + dy), cur's grey levels mapped b -> gain b + offset: one pass over both
// blocks, sums in double relative to each block's centre pixel; the value CsmSurface::search gives
// that candidate but for rounding. Returns ok (value set), outside (a block leaves its image) or
// low_texture (the reference block's grey-level std <= min_std); a constant candidate scores 0.
Status csm_at(const ImageView& ref, const ImageView& cur, int x0, int y0, int n, std::int64_t dx, std::int64_t dy,
              double k, double min_std, double gain, double offset, double* value);

// csm_at for n points: centres (n x 2, x then y, on the block lattice as match_points takes them),
// integer displacements (n x 2), `active` (may be null: all; inactive points get `outside`).
// status: ok, low_score (value <= settings.min_score), outside or low_texture; score: the value (0
// unless ok or low_score). settings.block, k, min_std, min_score, gain, offset and threads are
// used. Results do not depend on the number of threads.
void csm_at_points(const ImageView& ref, const ImageView& cur, const double* centres, const int* displacements,
                   const std::uint8_t* active, std::size_t n, const Settings& settings, double* score,
                   std::uint8_t* status);

}  // namespace optistrain::match
