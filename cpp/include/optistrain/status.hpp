// Per-point status codes. Every point the core returns carries one; a value that is not `ok`
// (or `replaced`) means the displacement must not be trusted, and the core never emits NaN.
#pragma once

#include <cstdint>

namespace optistrain {

enum class Status : std::uint8_t {
  ok = 0,            // matched, sub-pixel fit converged inside its window
  low_texture = 1,   // reference block (near-)constant: CSM undefined
  search_edge = 2,   // best integer match on the edge of the searched window: true peak may lie outside
  fit_failed = 3,    // sub-pixel fit diverged or left its window; the 3-point estimate was kept
  replaced = 4,      // anomalous vector replaced by its neighbours' value (post-processing)
  outside = 5,       // block leaves the image, or its centre is outside the region of interest
  low_score = 6,     // peak CSM below the acceptance threshold (no reliable match)
  refine_failed = 7, // IC-GN refinement diverged, left the image or lost texture; the CSM estimate was kept
};

inline bool is_valid(Status s) { return s == Status::ok || s == Status::replaced; }

}  // namespace optistrain
