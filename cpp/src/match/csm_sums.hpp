// The CSM from one candidate's sums, for kernels outside csm.cpp that form the sums themselves.
#pragma once

namespace optistrain::match {

// csm.cpp's csm_from_sums for one candidate in its shared-sums form (alpha = 0): x = sum (a - c0) b1,
// s1 = sum b1, q1 = sum b1^2 over the candidate block (b1 = b - c1), M = mean(a) - c0,
// e = c1 - mean(a), s_tt = sum (a - mean a)^2, n the block's pixel count, k the NMSE weight; all
// sums in one grey-level scale. A candidate whose sums are not finite, or a constant one, gives 0.
double csm_from_candidate_sums(double x, double s1, double q1, double M, double e, double s_tt, double n, double k);

}  // namespace optistrain::match
