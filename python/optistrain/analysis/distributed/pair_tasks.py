"""The task a cluster worker runs for :func:`optistrain.match` (submitted by :mod:`.pair`): the CSM
full search of one tile of the point grid, on crops of the two images."""

from __future__ import annotations

from ...native import core, struct_from_fields

__all__ = ["csm_tile"]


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

