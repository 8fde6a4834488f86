// The power-of-two grey-level scale that makes the float32 correlation sums scale-free.
#pragma once

#include <algorithm>
#include <cmath>

namespace optistrain::match {

// 2^-e for spread = f 2^e, f in [1, 2): grey levels times this have a spread in [1, 2), and the
// multiplication is exact (no rounding at all while the results stay normal floats). e is clamped
// to +-120 so that the scale itself is a normal float32; 1 for a zero or non-finite spread.
inline double grey_scale(double spread) {
  if (!(spread > 0.0) || !std::isfinite(spread)) return 1.0;
  return std::ldexp(1.0, -std::clamp(std::ilogb(spread), -120, 120));
}

}  // namespace optistrain::match
