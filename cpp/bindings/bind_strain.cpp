// Bindings of the strain core (optistrain/strain): displacement gradients, strain measures and
// plane-fit interpolation on numpy arrays. Validation of user input lives in
// python/optistrain/strain.py; these checks only keep memory access safe.
#include "common.hpp"
#include "optistrain/strain/gradient.hpp"
#include "optistrain/strain/measures.hpp"

namespace optistrain::bindings {

// Every function takes `threads` (OpenMP threads, 0: the default); results do not depend on it.
namespace {

std::size_t check_grid(const carray<double>& points, const carray<double>& u, const carray<std::uint8_t>& valid,
                       int rows, int cols) {
  require(rows > 0 && cols > 0, "grid shape must be positive");
  const py::ssize_t n = static_cast<py::ssize_t>(rows) * cols;
  require(points.ndim() == 2 && points.shape(0) == n && points.shape(1) == 2,
          "points must be a (rows * cols, 2) float64 array");
  require(u.ndim() == 2 && u.shape(0) == n && u.shape(1) == 2, "u must be a (rows * cols, 2) float64 array");
  require(valid.ndim() == 1 && valid.shape(0) == n, "valid must be a (rows * cols,) uint8 array");
  return static_cast<std::size_t>(n);
}

}  // namespace

void register_strain(py::module_& m) {
  py::enum_<strain::Measure>(m, "StrainMeasure", "Strain measure whose principal values are computed.")
      .value("small", strain::Measure::small)
      .value("green", strain::Measure::green)
      .value("log", strain::Measure::log);

  m.def(
      "strain_gradient",
      [](const carray<double>& points, const carray<double>& u, const carray<std::uint8_t>& valid, int rows,
         int cols, int window, bool differences, int threads) {
        const std::size_t n = check_grid(points, u, valid, rows, cols);
        require(differences || (window >= 3 && window % 2 == 1), "window must be odd and >= 3");
        carray<double> grad({static_cast<py::ssize_t>(n), py::ssize_t(2), py::ssize_t(2)});
        carray<std::uint8_t> ok(static_cast<py::ssize_t>(n));
        {
          py::gil_scoped_release release;
          if (differences)
            strain::gradient_differences(points.data(), u.data(), valid.data(), rows, cols, grad.mutable_data(),
                                         ok.mutable_data(), threads);
          else
            strain::gradient_fit(points.data(), u.data(), valid.data(), rows, cols, window, grad.mutable_data(),
                                 ok.mutable_data(), threads);
        }
        return py::make_tuple(grad, ok);
      },
      py::arg("points").noconvert(), py::arg("u").noconvert(), py::arg("valid").noconvert(), py::arg("rows"),
      py::arg("cols"), py::arg("window"), py::arg("differences"), py::arg("threads") = 0,
      "Displacement gradient (n, 2, 2) [[dux/dx, dux/dy], [duy/dx, duy/dy]] and its (n,) validity.");
  m.def(
      "strain_measures",
      [](const carray<double>& grad, const carray<std::uint8_t>& valid, strain::Measure of, int threads) {
        require(grad.ndim() == 3 && grad.shape(1) == 2 && grad.shape(2) == 2, "grad must be (n, 2, 2) float64");
        const py::ssize_t n = grad.shape(0);
        require(valid.ndim() == 1 && valid.shape(0) == n, "valid must be a (n,) uint8 array");
        carray<double> tensors({n, py::ssize_t(3), py::ssize_t(3)});
        carray<double> principal({n, py::ssize_t(4)});
        carray<std::uint8_t> ok(n);
        {
          py::gil_scoped_release release;
          strain::measures(grad.data(), valid.data(), static_cast<std::size_t>(n), of, tensors.mutable_data(),
                           principal.mutable_data(), ok.mutable_data(), threads);
        }
        return py::make_tuple(tensors, principal, ok);
      },
      py::arg("grad").noconvert(), py::arg("valid").noconvert(), py::arg("of"), py::arg("threads") = 0,
      "tensors (n, 3, 3): [small, green, log] x [exx, eyy, exy]; principal (n, 4): e1, e2, angle, "
      "von Mises of measure `of`; validity (n,).");
  m.def(
      "interpolate_displacement",
      [](const carray<double>& points, const carray<double>& u, const carray<std::uint8_t>& valid, int rows,
         int cols, int window, const carray<double>& query, int order, int threads) {
        check_grid(points, u, valid, rows, cols);
        require(window >= 3 && window % 2 == 1, "window must be odd and >= 3");
        require(order == 1 || order == 2, "order must be 1 (plane) or 2 (quadratic)");
        require(query.ndim() == 2 && query.shape(1) == 2, "query must be a (m, 2) float64 array");
        const py::ssize_t nq = query.shape(0);
        require(nq < (py::ssize_t(1) << 31), "query must have fewer than 2^31 points");
        carray<double> out({nq, py::ssize_t(2)});
        carray<std::uint8_t> ok(nq);
        {
          py::gil_scoped_release release;
          strain::interpolate_fit(points.data(), u.data(), valid.data(), rows, cols, window, order, query.data(),
                                  static_cast<int>(nq), out.mutable_data(), ok.mutable_data(), threads);
        }
        return py::make_tuple(out, ok);
      },
      py::arg("points").noconvert(), py::arg("u").noconvert(), py::arg("valid").noconvert(), py::arg("rows"),
      py::arg("cols"), py::arg("window"), py::arg("query").noconvert(), py::arg("order") = 1, py::arg("threads") = 0,
      "Displacement (m, 2) at query points by a local plane (order 1) or quadratic (order 2) fit, and its "
      "(m,) validity.");
}

}  // namespace optistrain::bindings
