// Bindings of IC-GN refinement: the B-spline image (prepared once per image) and the per-point solve.
#include "common.hpp"
#include <pybind11/stl.h>  // std::pair origin
#include "optistrain/refine/bspline.hpp"
#include "optistrain/refine/icgn.hpp"

namespace optistrain::bindings {

namespace {

refine::BSplineImage make_bspline(const carray<float>& img, int threads) {
  const ImageView v = view_of(img, "image");
  require(v.width >= 4 && v.height >= 4, "image must be at least 4 x 4 pixels");
  refine::BSplineImage b;
  {
    py::gil_scoped_release release;
    b.prepare(v, threads);
  }
  return b;
}

refine::BSplineImage bspline_from_coefficients(const carray<float>& coefficients, double scale,
                                               std::pair<int, int> origin) {
  const ImageView v = view_of(coefficients, "coefficients");
  return refine::BSplineImage::from_coefficients(v.data, v.width, v.height, scale, origin.first, origin.second);
}

// A read-only view of the coefficients that keeps the B-spline image alive (no copy).
py::array coefficients_of(const py::object& self) {
  const auto& b = self.cast<const refine::BSplineImage&>();
  py::array a(py::dtype::of<float>(), {py::ssize_t(b.height()), py::ssize_t(b.width())}, b.coefficients(), self);
  py::detail::array_proxy(a.ptr())->flags &= ~py::detail::npy_api::NPY_ARRAY_WRITEABLE_;
  return a;
}

py::tuple refine_points(const carray<float>& ref, const refine::BSplineImage& cur, const carray<double>& centres,
                        const carray<double>& seeds, const py::object& active, const refine::Settings& s) {
  const ImageView r = view_of(ref, "ref");
  require(r.width == cur.width() && r.height == cur.height(), "ref and the B-spline image must have the same shape");
  require(centres.ndim() == 2 && centres.shape(1) == 2, "centres must be a (n, 2) float64 array");
  const std::size_t n = static_cast<std::size_t>(centres.shape(0));
  require(seeds.ndim() == 2 && static_cast<std::size_t>(seeds.shape(0)) == n && seeds.shape(1) == refine::kParams,
          "seeds must be a (n, 12) float64 array");
  refine::validate(s);
  const auto mask = optional_mask(active, n, "active");
  const std::uint8_t* act = data_or_null(mask);
  const auto ns = static_cast<py::ssize_t>(n);
  carray<double> params({ns, py::ssize_t(refine::kParams)});
  carray<std::int32_t> iterations(ns);
  carray<double> zncc(ns);
  carray<std::uint8_t> outcome(ns);
  refine::Results out{params.mutable_data(), iterations.mutable_data(), zncc.mutable_data(), outcome.mutable_data()};
  {
    py::gil_scoped_release release;
    refine::refine_points(r, cur, centres.data(), seeds.data(), act, n, s, out);
  }
  return py::make_tuple(params, iterations, zncc, outcome);
}

}  // namespace

void register_refine(py::module_& m) {
  py::enum_<refine::Shape>(m, "RefineShape")
      .value("affine", refine::Shape::affine)
      .value("quadratic", refine::Shape::quadratic);
  py::enum_<refine::Outcome>(m, "RefineOutcome")
      .value("converged", refine::Outcome::converged)
      .value("low_texture", refine::Outcome::low_texture)
      .value("outside", refine::Outcome::outside)
      .value("diverged", refine::Outcome::diverged)
      .value("skipped", refine::Outcome::skipped);

  py::class_<refine::Settings>(m, "RefineSettings")
      .def(py::init<>())
      .def_readwrite("block", &refine::Settings::block)
      .def_readwrite("shape", &refine::Settings::shape)
      .def_readwrite("tolerance", &refine::Settings::tolerance)
      .def_readwrite("max_iterations", &refine::Settings::max_iterations)
      .def_readwrite("min_std", &refine::Settings::min_std)
      .def_readwrite("max_shift", &refine::Settings::max_shift)
      .def_readwrite("max_gradient", &refine::Settings::max_gradient)
      .def_readwrite("min_zncc", &refine::Settings::min_zncc)
      .def_readwrite("threads", &refine::Settings::threads);

  py::class_<refine::BSplineImage>(m, "BSplineImage",
                                   "Cubic B-spline coefficients of an image (float32), computed once.")
      .def(py::init(&make_bspline), py::arg("image").noconvert(), py::arg("threads") = 0)
      .def_static("from_coefficients", &bspline_from_coefficients, py::arg("coefficients").noconvert(),
                  py::arg("scale"), py::arg("origin") = std::pair<int, int>(0, 0),
                  "The (h, w) float32 `coefficients` of the rectangle of a whole image whose top-left node is "
                  "`origin` (x, y), as `coefficients` and `scale` give them (e.g. a crop of another "
                  "BSplineImage's, with its origin added): values inside are the whole image's, bit for bit.")
      .def_property_readonly("width", &refine::BSplineImage::width)
      .def_property_readonly("height", &refine::BSplineImage::height)
      .def_property_readonly("origin", [](const refine::BSplineImage& b) { return py::make_tuple(b.origin_x(), b.origin_y()); },
                             "Image position (x, y) of the top-left coefficient (0, 0 for a whole image).")
      .def_property_readonly("scale", &refine::BSplineImage::scale,
                             "The power of two the coefficients carry (see from_coefficients).")
      .def_property_readonly("coefficients", &coefficients_of, "Read-only (height, width) float32 view of the coefficients.")
      .def("inside", &refine::BSplineImage::inside, py::arg("x"), py::arg("y"))
      .def(
          "value_gradient",
          [](const refine::BSplineImage& b, double x, double y) {
            require(b.inside(x, y), "(x, y) must satisfy 1 <= x - origin[0] < width - 2 and 1 <= y - origin[1] < height - 2");
            double v, gx, gy;
            b.value_gradient(x, y, &v, &gx, &gy);
            return py::make_tuple(v, gx, gy);
          },
          py::arg("x"), py::arg("y"), "Interpolated value and gradient (d/dx, d/dy) at (x, y).");

  m.def("refine_points", &refine_points, py::arg("ref").noconvert(), py::arg("cur"), py::arg("centres").noconvert(),
        py::arg("seeds").noconvert(), py::arg("active"), py::arg("settings"),
        "IC-GN refinement of (n, 2) centres from (n, 12) seed shape parameters (u, v, ux, uy, vx, vy, uxx, uxy, "
        "uyy, vxx, vxy, vyy); returns (params (n, 12), iterations (n,), zncc (n,), outcome (n,)).");
}

}  // namespace optistrain::bindings
