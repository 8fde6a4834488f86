// Bindings of the vector filters (outlier replacement, smoothing): in place on numpy arrays.
#include "common.hpp"
#include "optistrain/filter/fill.hpp"
#include "optistrain/filter/outliers.hpp"
#include "optistrain/filter/smooth.hpp"

namespace optistrain::bindings {
namespace {

void check_field(const carray<double>& u, const carray<std::uint8_t>& status, int rows, int cols) {
  const py::ssize_t n = static_cast<py::ssize_t>(rows) * cols;
  require(rows > 0 && cols > 0, "grid shape must be positive");
  require(u.ndim() == 2 && u.shape(0) == n && u.shape(1) == 2, "u must be a (rows * cols, 2) float64 array");
  require(status.ndim() == 1 && status.shape(0) == n, "status must be a (rows * cols,) uint8 array");
}

}  // namespace

void register_filter(py::module_& m) {
  m.def(
      "replace_anomalous_rms",
      [](carray<double> u, carray<std::uint8_t> status, int rows, int cols, double factor, double floor, int min_nb) {
        check_field(u, status, rows, cols);
        py::gil_scoped_release release;
        return filter::replace_anomalous_rms(u.mutable_data(), status.mutable_data(), rows, cols, factor, floor, min_nb);
      },
      py::arg("u").noconvert(), py::arg("status").noconvert(), py::arg("rows"), py::arg("cols"), py::arg("factor"),
      py::arg("floor"), py::arg("min_neighbours"), "In place; returns the number of vectors replaced.");
  m.def(
      "replace_normalized_median",
      [](carray<double> u, carray<std::uint8_t> status, int rows, int cols, double threshold, double eps, int min_nb) {
        check_field(u, status, rows, cols);
        py::gil_scoped_release release;
        return filter::replace_normalized_median(u.mutable_data(), status.mutable_data(), rows, cols, threshold, eps,
                                                 min_nb);
      },
      py::arg("u").noconvert(), py::arg("status").noconvert(), py::arg("rows"), py::arg("cols"),
      py::arg("threshold"), py::arg("eps"), py::arg("min_neighbours"), "In place; returns the number replaced.");
  m.def(
      "gaussian_smooth",
      [](carray<double> u, carray<std::uint8_t> status, int rows, int cols, double sigma, int threads) {
        check_field(u, status, rows, cols);
        require(threads >= 0, "threads must be >= 0");
        py::gil_scoped_release release;
        filter::gaussian_smooth(u.mutable_data(), status.data(), rows, cols, sigma, threads);
      },
      py::arg("u").noconvert(), py::arg("status").noconvert(), py::arg("rows"), py::arg("cols"), py::arg("sigma"),
      py::arg("threads") = 0,
      "In place Gaussian smoothing of the valid points (sigma in grid units).");
  m.def(
      "fill_lost",
      [](carray<double> u, carray<std::uint8_t> valid, int rows, int cols, int threads, int max_radius) {
        check_field(u, valid, rows, cols);
        require(threads >= 0 && max_radius >= 0, "threads and max_radius must be >= 0");
        py::gil_scoped_release release;
        filter::fill_lost(u.mutable_data(), valid.data(), rows, cols, threads, max_radius);
      },
      py::arg("u").noconvert(), py::arg("valid").noconvert(), py::arg("rows"), py::arg("cols"), py::arg("threads") = 0,
      py::arg("max_radius") = 0,
      "In place: every invalid point gets a plane fit of its valid neighbours (growing windows).");
}

}  // namespace optistrain::bindings
