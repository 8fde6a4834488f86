// Range checks of the matching settings, shared by every entry point (and so by the bindings).
#include "optistrain/match/settings.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

namespace optistrain::match {
namespace {

void require(bool ok, const char* field, const char* allowed, double got) {
  if (!ok)
    throw std::invalid_argument(std::string("match settings: ") + field + " must be " + allowed + ", got " +
                                std::to_string(got));
}

}  // namespace

void validate(const Settings& s) {
  require(s.block >= 1, "block", ">= 1", s.block);
  require(s.search >= 0, "search", ">= 0", s.search);
  require(s.fit_window == 3 || s.fit_window == 5, "fit_window", "3 or 5", s.fit_window);
  require(s.shift_iterations >= 0, "shift_iterations", ">= 0", s.shift_iterations);
  require(s.threads >= 0, "threads", ">= 0 (0: OpenMP default)", s.threads);
  require(std::isfinite(s.k) && s.k >= 0.0, "k", "finite and >= 0", s.k);
  require(std::isfinite(s.shift_tolerance) && s.shift_tolerance >= 0.0, "shift_tolerance", "finite and >= 0",
          s.shift_tolerance);
  require(std::isfinite(s.gain), "gain", "finite", s.gain);
  require(std::isfinite(s.offset), "offset", "finite", s.offset);
  require(std::isfinite(s.min_std) && s.min_std >= 0.0, "min_std", "finite and >= 0", s.min_std);
  require(std::isfinite(s.min_score), "min_score", "finite", s.min_score);
  const int subpixel = static_cast<int>(s.subpixel);
  require(subpixel >= 0 && subpixel <= 2, "subpixel", "none, gaussian_lm or gaussian_3point", subpixel);
}

}  // namespace optistrain::match
