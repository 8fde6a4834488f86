// Anomalous-vector detection and replacement on a grid of displacement vectors (method.md §5.1).
// Fields are rows x cols grids, u interleaved (ux, uy) per point, status per point. Only valid
// points (ok, replaced) are used as neighbours; a replaced point gets status `replaced`.
#pragma once

#include <cstddef>
#include <cstdint>

namespace optistrain::filter {

// The paper's neighbour-RMS test, read per component c in {x, y}: over the valid points of the
// 8-neighbourhood take the mean m_c and the RMS r_c = sqrt(mean(u_c^2)); the vector is anomalous
// when |u_c - m_c| > max(factor * r_c, floor) for either component, and is then replaced by
// (m_x, m_y). Needs at least `min_neighbours` valid neighbours. Decisions are made on the input
// field (one Jacobi pass), so the result does not depend on the visiting order.
// Returns the number of vectors replaced.
std::size_t replace_anomalous_rms(double* u, std::uint8_t* status, int rows, int cols,
                                  double factor = 0.5, double floor = 1.0, int min_neighbours = 3);

// Normalised median test (Westerweel & Scarano 2005), per component:
// |u_c - med_c| / (median_i |u_c,i - med_c| + eps) > threshold marks the vector anomalous;
// it is replaced by the neighbours' component medians. Returns the number replaced.
std::size_t replace_normalized_median(double* u, std::uint8_t* status, int rows, int cols,
                                      double threshold = 2.0, double eps = 0.1,
                                      int min_neighbours = 3);

}  // namespace optistrain::filter
