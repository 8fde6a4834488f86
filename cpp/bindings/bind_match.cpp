// Bindings of two-image matching: settings, full search, propagation, CSM surfaces.
#include <pybind11/stl.h>  // std::optional arguments
#include <cmath>
#include <tuple>

#include "common.hpp"
#include "optistrain/match/csm.hpp"
#include "optistrain/match/csm_at.hpp"
#include "optistrain/match/match_grid.hpp"
#include "optistrain/match/match_points.hpp"
#include "optistrain/match/propagate.hpp"

namespace optistrain::bindings {

namespace {

py::tuple allocate_results(std::size_t n, match::PointResults* out) {
  carray<double> u({static_cast<py::ssize_t>(n), py::ssize_t(2)});
  carray<double> score(static_cast<py::ssize_t>(n));
  carray<std::uint8_t> status(static_cast<py::ssize_t>(n));
  out->u = u.mutable_data(), out->score = score.mutable_data(), out->status = status.mutable_data();
  return py::make_tuple(u, score, status);
}

py::tuple match_points(const carray<float>& ref, const carray<float>& cur, const carray<double>& centres,
                       const py::object& search_centres, const py::object& active, const match::Settings& s,
                       const py::object& starts) {
  const ImageView r = view_of(ref, "ref"), c = view_of(cur, "cur");
  require(centres.ndim() == 2 && centres.shape(1) == 2, "centres must be a (n, 2) float64 array");
  const std::size_t n = static_cast<std::size_t>(centres.shape(0));
  // Any int32 search centre is safe (the core works in 64 bits and reports `outside` for a window
  // beyond the image); a float array is refused rather than silently truncated.
  const int* sc = nullptr;
  if (!search_centres.is_none()) {
    require(carray<int>::check_(search_centres), "search_centres must be None or a C-contiguous (n, 2) int32 array");
    const auto sc_arr = py::reinterpret_borrow<carray<int>>(search_centres);  // the caller's own memory
    require(sc_arr.ndim() == 2 && static_cast<std::size_t>(sc_arr.shape(0)) == n && sc_arr.shape(1) == 2,
            "search_centres must be a (n, 2) int32 array");
    sc = sc_arr.data();
  }
  match::validate(s);
  const auto mask = optional_mask(active, n, "active");
  const std::uint8_t* act = data_or_null(mask);
  // Sub-pixel starts (NaN rows: the search); with them the result gains the `started` flags.
  const double* st = nullptr;
  if (!starts.is_none()) {
    require(carray<double>::check_(starts), "starts must be None or a C-contiguous (n, 2) float64 array");
    const auto st_arr = py::reinterpret_borrow<carray<double>>(starts);
    require(st_arr.ndim() == 2 && static_cast<std::size_t>(st_arr.shape(0)) == n && st_arr.shape(1) == 2,
            "starts must be a (n, 2) float64 array (NaN rows: search)");
    st = st_arr.data();
  }
  match::PointResults out;
  py::tuple result = allocate_results(n, &out);
  carray<std::uint8_t> started(st ? static_cast<py::ssize_t>(n) : py::ssize_t(0));
  {
    py::gil_scoped_release release;
    match::match_points(r, c, centres.data(), sc, act, n, s, out, st, st ? started.mutable_data() : nullptr);
  }
  if (st) return py::make_tuple(result[0], result[1], result[2], started);
  return result;
}

py::tuple csm_at_points(const carray<float>& ref, const carray<float>& cur, const carray<double>& centres,
                        const carray<int>& displacements, const py::object& active, const match::Settings& s) {
  const ImageView r = view_of(ref, "ref"), c = view_of(cur, "cur");
  require(centres.ndim() == 2 && centres.shape(1) == 2, "centres must be a (n, 2) float64 array");
  const std::size_t n = static_cast<std::size_t>(centres.shape(0));
  require(displacements.ndim() == 2 && static_cast<std::size_t>(displacements.shape(0)) == n &&
              displacements.shape(1) == 2,
          "displacements must be a (n, 2) int32 array");
  match::validate(s);
  const auto mask = optional_mask(active, n, "active");
  carray<double> score(static_cast<py::ssize_t>(n));
  carray<std::uint8_t> status(static_cast<py::ssize_t>(n));
  {
    py::gil_scoped_release release;
    match::csm_at_points(r, c, centres.data(), displacements.data(), data_or_null(mask), n, s, score.mutable_data(),
                         status.mutable_data());
  }
  return py::make_tuple(score, status);
}

py::tuple match_grid(const carray<float>& ref, const carray<float>& cur, int x0, int y0, int step, int rows,
                     int cols, const py::object& active, const match::Settings& s,
                     std::optional<std::tuple<double, double, double>> grey_levels) {
  const ImageView r = view_of(ref, "ref"), c = view_of(cur, "cur");
  match::validate(s);
  match::validate(match::BlockGrid{x0, y0, step, rows, cols}, r, s.block);
  const std::size_t n = static_cast<std::size_t>(rows) * static_cast<std::size_t>(cols);
  const auto mask = optional_mask(active, n, "active");
  const std::uint8_t* act = data_or_null(mask);
  match::PointResults out;
  py::tuple result = allocate_results(n, &out);
  {
    py::gil_scoped_release release;
    std::optional<match::GreyLevels> levels;
    if (grey_levels) levels = match::GreyLevels{std::get<0>(*grey_levels), std::get<1>(*grey_levels), std::get<2>(*grey_levels)};
    match::match_grid(r, c, match::BlockGrid{x0, y0, step, rows, cols}, act, s, out, levels);
  }
  return result;
}

py::tuple match_propagate(const carray<float>& ref, const carray<float>& cur, const carray<double>& centres,
                          int rows, int cols, const py::object& active, const match::Settings& s,
                          const match::PropagationSettings& p) {
  const ImageView r = view_of(ref, "ref"), c = view_of(cur, "cur");
  const std::size_t n = static_cast<std::size_t>(rows) * static_cast<std::size_t>(cols);
  require(rows > 0 && cols > 0 && centres.ndim() == 2 && static_cast<std::size_t>(centres.shape(0)) == n &&
              centres.shape(1) == 2,
          "centres must be a (rows * cols, 2) float64 array");
  match::validate(s);
  match::validate(p);
  const auto mask = optional_mask(active, n, "active");
  const std::uint8_t* act = data_or_null(mask);
  match::PointResults out;
  py::tuple result = allocate_results(n, &out);
  std::size_t full = 0;
  {
    py::gil_scoped_release release;
    full = match::match_propagate(r, c, centres.data(), rows, cols, act, s, p, out);
  }
  return py::make_tuple(result[0], result[1], result[2], full);
}

py::tuple csm_surface(const carray<float>& ref, const carray<float>& cur, int x0, int y0, int block, int dx_min,
                      int dx_max, int dy_min, int dy_max, double k, double min_std) {
  const ImageView r = view_of(ref, "ref"), c = view_of(cur, "cur");
  require(std::isfinite(k) && k >= 0.0, "k must be finite and >= 0");
  require(std::isfinite(min_std) && min_std >= 0.0, "min_std must be finite and >= 0");
  match::CsmSurface surface;
  Status st;
  {
    py::gil_scoped_release release;
    st = surface.evaluate(r, c, x0, y0, block, match::Window{dx_min, dx_max, dy_min, dy_max}, k, min_std);
  }
  const match::Window& w = surface.window();
  carray<double> values({st == Status::ok ? w.height() : 0, st == Status::ok ? w.width() : 0});
  if (st == Status::ok) std::copy(surface.values().begin(), surface.values().end(), values.mutable_data());
  return py::make_tuple(values, py::make_tuple(w.dx_min, w.dx_max, w.dy_min, w.dy_max), static_cast<int>(st));
}

}  // namespace

void register_match(py::module_& m) {
  py::enum_<match::Subpixel>(m, "Subpixel")
      .value("none", match::Subpixel::none)
      .value("gaussian_lm", match::Subpixel::gaussian_lm)
      .value("gaussian_3point", match::Subpixel::gaussian_3point);

  py::class_<match::Settings>(m, "MatchSettings")
      .def(py::init<>())
      .def_readwrite("block", &match::Settings::block)
      .def_readwrite("search", &match::Settings::search)
      .def_readwrite("k", &match::Settings::k)
      .def_readwrite("subpixel", &match::Settings::subpixel)
      .def_readwrite("fit_window", &match::Settings::fit_window)
      .def_readwrite("shift_iterations", &match::Settings::shift_iterations)
      .def_readwrite("shift_tolerance", &match::Settings::shift_tolerance)
      .def_readwrite("gain", &match::Settings::gain)
      .def_readwrite("offset", &match::Settings::offset)
      .def_readwrite("min_std", &match::Settings::min_std)
      .def_readwrite("min_score", &match::Settings::min_score)
      .def_readwrite("threads", &match::Settings::threads);

  py::class_<match::PropagationSettings>(m, "PropagationSettings")
      .def(py::init<>())
      .def_readwrite("seeds", &match::PropagationSettings::seeds)
      .def_readwrite("local_search", &match::PropagationSettings::local_search)
      .def_readwrite("collapse", &match::PropagationSettings::collapse);

  m.def("match_points", &match_points, py::arg("ref").noconvert(), py::arg("cur").noconvert(),
        py::arg("centres").noconvert(), py::arg("search_centres"), py::arg("active"), py::arg("settings"),
        py::arg("starts") = py::none(),
        "Match blocks at (n, 2) centres; returns (u (n, 2), score (n,), status (n,)). starts: (n, 2) float64 "
        "sub-pixel starts (NaN rows: the search) matched without the integer search where the start holds "
        "(PointMatcher::match_started); with them the result is (u, score, status, started (n,) uint8).");
  m.def("csm_at_points", &csm_at_points, py::arg("ref").noconvert(), py::arg("cur").noconvert(),
        py::arg("centres").noconvert(), py::arg("displacements").noconvert(), py::arg("active"), py::arg("settings"),
        "The CSM of each block at one integer displacement (n, 2) int32, no search; returns (score (n,), status "
        "(n,)): ok, low_score (score <= settings.min_score), outside or low_texture.");
  m.def("match_grid", &match_grid, py::arg("ref").noconvert(), py::arg("cur").noconvert(), py::arg("x0"),
        py::arg("y0"), py::arg("step"), py::arg("rows"), py::arg("cols"), py::arg("active"), py::arg("settings"),
        py::arg("grey_levels") = py::none(),
        "Full search on a rows x cols block grid (top-left of block (i, j) at x0 + j step, y0 + i step), sharing "
        "correlations between overlapping blocks; returns (u, score, status). grey_levels: (c0, c1, scale) the "
        "correlation sums are taken relative to (default grid_grey_levels of this grid; give a whole grid's to a "
        "sub-grid of it to get the whole grid's results bit for bit).");
  m.def(
      "grid_grey_levels",
      [](const carray<float>& ref, const carray<float>& cur, int x0, int y0, int step, int rows, int cols,
         const match::Settings& s) {
        const ImageView r = view_of(ref, "ref"), c = view_of(cur, "cur");
        match::validate(match::BlockGrid{x0, y0, step, rows, cols}, r, s.block);
        const match::GreyLevels l =
            match::grid_grey_levels(r, c, match::BlockGrid{x0, y0, step, rows, cols}, s.block, s.gain, s.offset);
        return py::make_tuple(l.c0, l.c1, l.scale);
      },
      py::arg("ref").noconvert(), py::arg("cur").noconvert(), py::arg("x0"), py::arg("y0"), py::arg("step"),
      py::arg("rows"), py::arg("cols"), py::arg("settings"),
      "(c0, c1, scale): the grey-level origins and scale match_grid takes its sums relative to for a block grid.");
  m.def("match_propagate", &match_propagate, py::arg("ref").noconvert(), py::arg("cur").noconvert(),
        py::arg("centres").noconvert(), py::arg("rows"), py::arg("cols"), py::arg("active"), py::arg("settings"),
        py::arg("propagation"),
        "Seeded propagation over a rows x cols grid; returns (u, score, status, full_searches).");
  m.def("csm_surface", &csm_surface, py::arg("ref").noconvert(), py::arg("cur").noconvert(), py::arg("x0"),
        py::arg("y0"), py::arg("block"), py::arg("dx_min"), py::arg("dx_max"), py::arg("dy_min"), py::arg("dy_max"),
        py::arg("k"), py::arg("min_std"),
        "CSM of the block with top-left (x0, y0) for each candidate; returns (values [dy, dx], window, status).");
}

}  // namespace optistrain::bindings
