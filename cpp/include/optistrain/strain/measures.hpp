// Strain measures from the displacement gradient (method.md §8, the paper's §3.5): F = I + G,
// small (engineering) strain, Green-Lagrange, logarithmic (Hencky), principal strains and
// directions, equivalent (von Mises) strain.
#pragma once

#include <cstddef>
#include <cstdint>

namespace optistrain::strain {

enum class Measure : int { small = 0, green = 1, log = 2 };

// For each point, from grad (n, 4) = [dux/dx, dux/dy, duy/dx, duy/dy] (dimensionless):
//   tensors (n, 9): small, Green-Lagrange and logarithmic components, each (exx, eyy, exy), exy the
//     tensor (not engineering) shear:
//     small  eps = (G + G^T) / 2;
//     green  E = (F^T F - I) / 2;
//     log    H = ln(U) = (1/2) ln(F^T F), the Lagrangian Hencky strain (by eigen-decomposition);
//   principal (n, 4) of the measure `of`: e1 >= e2, angle of the e1 direction (rad, from +x towards
//     +y, in (-pi/2, pi/2]), and the equivalent strain (2/sqrt(3)) sqrt(e1^2 + e1 e2 + e2^2)
//     (von Mises with incompressibility, e3 = -(e1 + e2): equals e1 in incompressible uniaxial tension).
// out_valid = valid && det F > 0 (a folded element has no strain). Invalid points get zeros.
void measures(const double* grad, const std::uint8_t* valid, std::size_t n, Measure of, double* tensors,
              double* principal, std::uint8_t* out_valid, int threads = 0);

}  // namespace optistrain::strain
