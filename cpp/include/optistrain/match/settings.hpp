// Settings of two-image block matching (method.md §2-§4), one plain struct shared by every
// matching entry point. From Python every field is filled from the settings model
// (python/optistrain/settings, through optistrain/native.py); the defaults here are the paper's
// method for users of the C++ library, and tests/test_settings.py checks they agree with
// Settings.paper().
#pragma once

namespace optistrain::match {

enum class Subpixel : int {
  none = 0,             // integer peak only
  gaussian_lm = 1,      // 2-D Gaussian fitted by Levenberg-Marquardt (method.md §4), the paper's method
  gaussian_3point = 2,  // closed-form separable 3-point Gaussian estimator (fast option)
};

struct Settings {
  int block = 32;          // block side N, pixels
  int search = 16;         // half-width S of the integer search window: displacements -S..S around the centre
  double k = 0.2;          // CSM = R / (1 + k NMSE); k = 0 gives plain ZNCC
  Subpixel subpixel = Subpixel::gaussian_lm;
  int fit_window = 3;      // 3 or 5: side of the CSM neighbourhood the Gaussian is fitted to
  // Iterative image-shift refinement after the fit: the current block is resampled (Keys
  // bicubic) at the estimated sub-pixel position and the 3x3 CSM fit is repeated on the
  // residual, up to this many times or until the correction is below `shift_tolerance` px.
  // A Gaussian fit is most accurate near zero offset, so this removes most of its bias.
  int shift_iterations = 0;
  double shift_tolerance = 0.05;  // px (the model's default; unused by the paper's method)
  // Linear map of the current image's grey levels, b -> gain * b + offset, applied as blocks
  // are read (no image copy): used to undo a global lighting change.
  double gain = 1.0, offset = 0.0;
  double min_std = 0.0;    // reference blocks whose grey-level std is <= this are `low_texture`
  double min_score = -1.0; // peaks with CSM at or below this are `low_score` (-1: accept every peak, the paper)
  int threads = 0;         // OpenMP threads; 0 = OpenMP default (more than 256 are capped: results do not depend on it)
};

// Throws std::invalid_argument (one line naming the field and what is allowed) unless every
// field is in range: block >= 1, search >= 0, fit_window 3 or 5, shift_iterations >= 0,
// threads >= 0, and finite k >= 0, shift_tolerance >= 0, gain, offset, min_std >= 0, min_score.
// Every matching entry point calls it before any work.
void validate(const Settings& s);

}  // namespace optistrain::match
