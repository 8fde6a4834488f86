// Inverse-compositional Gauss-Newton (IC-GN) sub-pixel refinement of subset matches with a
// first-order (affine) or second-order shape function, on the zero-normalised sum of squared
// differences (ZNSSD = 2 (1 - ZNCC), so a brightness gain and offset leave it unchanged).
// Pan, Li & Tong, "Fast, robust and accurate digital image correlation calculation without
// redundant computations", Experimental Mechanics 53 (2013); the second-order inverse composition
// uses the 6x6 warp matrix of Gao, Cheng, Su & Li, Optics and Lasers in Engineering 65 (2015).
// The reference subset's gradients and Hessian are computed once per point; the current image is
// sampled through its cubic B-spline coefficients (bspline.hpp), prepared once per image.
#pragma once

#include <cstddef>
#include <cstdint>

#include "optistrain/image_view.hpp"
#include "optistrain/refine/bspline.hpp"

namespace optistrain::refine {

enum class Shape : int {
  affine = 1,     // u(dx, dy) = u + ux dx + uy dy (6 parameters)
  quadratic = 2,  // + uxx dx^2 / 2 + uxy dx dy + uyy dy^2 / 2 (12 parameters)
};

// Why a point's refinement ended. Only `converged` results are written over the seed.
enum class Outcome : std::uint8_t {
  converged = 0,    // update norm below the tolerance, result accepted
  low_texture = 1,  // reference subset (near-)constant, singular Hessian, or current subset flat
  outside = 2,      // the warped subset (or the gradient stencil) leaves an image
  diverged = 3,     // no convergence within the iteration cap, moved too far from the seed,
                    // an implausible shape, final ZNCC below min_zncc, or sums that are not
                    // finite (grey levels near the float32 limit in the warped subset)
  skipped = 4,      // not active
};

// Number of shape parameters per point in the seed/result arrays, whatever the shape order:
// (u, v, ux, uy, vx, vy, uxx, uxy, uyy, vxx, vxy, vyy); the second-order ones are 0 for affine.
constexpr int kParams = 12;

struct Settings {
  int block = 32;               // subset side N, pixels (N x N pixels around each centre)
  Shape shape = Shape::affine;
  double tolerance = 1e-3;      // px: stop when the update moves no subset corner by more than this
  int max_iterations = 50;
  double min_std = 0.0;         // reference subsets with grey-level std <= this are low_texture
  double max_shift = 1.0;       // px: a result farther than this from the seed displacement diverged
  double max_gradient = 0.5;    // |du_i/dX_j| above this diverged
  double min_zncc = 0.5;        // final ZNCC below this diverged
  int threads = 0;              // OpenMP threads; 0 = OpenMP default (more than 256 are capped). Results do not depend on it.
};

// Largest subset side: N^2 must fit an int.
constexpr int kMaxBlock = 46340;

// Throws std::invalid_argument (one line naming the field) unless 3 <= block <= kMaxBlock,
// max_iterations >= 1, threads >= 0, tolerance and min_std are finite >= 0, max_shift and
// max_gradient >= 0 and min_zncc is a number. refine_points calls it before any work.
void validate(const Settings& s);

// Caller-owned outputs for n points.
struct Results {
  double* params = nullptr;            // n x kParams; the seed where the outcome is not converged
  std::int32_t* iterations = nullptr;  // n: Gauss-Newton iterations done
  double* zncc = nullptr;              // n: ZNCC of the last evaluated warp (0 when none)
  std::uint8_t* outcome = nullptr;     // n: Outcome
};

// Refines n points. `centres` (n x 2, x then y, px) are positions in `ref`: the subset is the
// N x N pixel block nearest to each centre, and shape coordinates are relative to the centre
// itself, which need not lie on the pixel lattice. `seeds` (n x kParams) are the initial shape
// parameters (displacement at the centre and its derivatives). `active` (n bytes, may be null =
// all) selects the points to refine. Reference gradients: Barron's 4-point central differences.
// `cur` may hold a rectangle of the current image's coefficients (BSplineImage::from_coefficients),
// `ref` then being the same rectangle of the reference image; centres stay image coordinates. A
// point whose subset or warped samples reach beyond the rectangle is `outside`; every other one
// gets the result of the whole images, bit for bit.
void refine_points(const ImageView& ref, const BSplineImage& cur, const double* centres, const double* seeds,
                   const std::uint8_t* active, std::size_t n, const Settings& settings, Results out);

}  // namespace optistrain::refine
