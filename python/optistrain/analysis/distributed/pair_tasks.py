"""The tasks a cluster worker runs for :func:`optistrain.match`: the CSM full search of one tile of
the point grid, on crops of the two images (submitted by :mod:`.pair`), and the IC-GN refinement of
one tile's points on crops of the reference image and the current image's B-spline coefficients
(submitted by :mod:`.pair_refine`)."""

from __future__ import annotations

from ...native import core, struct_from_fields

__all__ = ["csm_tile", "icgn_tile"]


def csm_tile(images: list, geometry: dict, match_fields: dict, grey_levels: tuple | None):
    """``core.match_grid`` (``geometry["kind"] == "grid"``: x0, y0, step, rows, cols) or
    ``core.match_points`` ("points": centres, search_centres) of one tile, in the crops' pixel
    coordinates; `images` is the (ref, cur) crop pair. Returns (u, score, status)."""
    ref, cur = images
    settings = struct_from_fields("match", match_fields, threads=1)
    active = geometry["active"]
    if geometry["kind"] == "grid":
        g = geometry
        return core.match_grid(ref, cur, g["x0"], g["y0"], g["step"], g["rows"], g["cols"], active, settings,
                               grey_levels=grey_levels)
    return core.match_points(ref, cur, geometry["centres"], geometry["search_centres"], active, settings)



def icgn_tile(images: tuple, origin: tuple[int, int], scale: float, centres, seeds, active, refine_fields: dict):
    """``core.refine_points`` of one tile's points on crops: `images` = (the reference image's crop,
    the current image's B-spline coefficients over the same rectangle), whose top-left pixel is
    `origin` (x, y) of the whole images; `centres` in whole-image coordinates, px. Returns
    (params, iterations, zncc, outcome)."""
    ref, coefficients = images
    spline = core.BSplineImage.from_coefficients(coefficients, scale, tuple(origin))
    settings = struct_from_fields("refine", refine_fields, threads=1)
    return core.refine_points(ref, spline, centres, seeds, active, settings)
