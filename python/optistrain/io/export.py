"""Export a run to files other programs read: CSV tables (one per frame, plus the gauges) and VTK
unstructured grids for ParaView (one ``.vtu`` per frame and a ``.pvd`` time series, via meshio).

Values are those of :func:`optistrain.config.load_run`: positions and displacements in the run's
unit (mm with a calibration scale, else px), strain dimensionless in VTK and in µε in the CSV
(the column names carry the units).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

__all__ = ["export_csv", "export_vtk", "frame_table"]


def frame_table(data, t: int) -> tuple[list[str], np.ndarray]:
    """Column names and the (n, k) table of frame t: position, displacement, score, status, validity
    and strain (µε), and for IC-GN runs the shape-function displacement gradient (dimensionless)."""
    unit = data.units
    sf, tr = data.strain, data.track
    cols = [f"x ({unit})", f"y ({unit})", f"ux ({unit})", f"uy ({unit})", "score", "status", "valid",
            "exx (µε)", "eyy (µε)", "exy (µε)", "e1 (µε)", "e2 (µε)", "von_mises (µε)", "strain_valid"]
    table = np.column_stack([data.result.points, data.result.u[t], tr.score[t], tr.status[t],
                             tr.valid[t].astype(int), sf.exx[t] * 1e6, sf.eyy[t] * 1e6, sf.exy[t] * 1e6,
                             sf.e1[t] * 1e6, sf.e2[t] * 1e6, sf.von_mises[t] * 1e6, sf.valid[t].astype(int)])
    gradient = getattr(data.result, "gradient", None)
    if gradient is not None:  # IC-GN runs: the shape-function displacement gradient (dimensionless)
        cols += ["dux_dX", "dux_dY", "duy_dX", "duy_dY"]
        table = np.column_stack([table, gradient[t].reshape(-1, 4)])
    return cols, table


def export_csv(data, out) -> list[Path]:
    """``frame_0000.csv`` ... (one row per point) and ``gauges.csv`` (one row per frame, µε)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for t in range(len(data.track)):
        cols, table = frame_table(data, t)
        path = out / f"frame_{t:04d}.csv"
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for row in table:
                w.writerow([repr(float(v)) for v in row])
        files.append(path)
    if data.gauges:
        path = out / "gauges.csv"
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["frame"] + (["time (s)"] if data.time is not None else [])
                       + [f"{n} (µε)" for n in data.gauges] + [f"{n} valid" for n in data.gauges])
            for t in range(len(data.track)):
                w.writerow([t] + ([repr(float(data.time[t]))] if data.time is not None else [])
                           + [repr(float(r[t] * 1e6)) for r in data.gauges.values()]
                           + [int(v[t]) for v in data.gauge_valid.values()])
        files.append(path)
    return files


def _quads(rows: int, cols: int) -> np.ndarray:
    i = np.arange(rows * cols).reshape(rows, cols)
    return np.column_stack([i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()])


def export_vtk(data, out) -> list[Path]:
    """One VTK unstructured grid (``.vtu``, quads between grid points, reference positions) per frame
    with point data ``u`` (3-vector, z = 0), ``score``, ``status``, ``valid``, the strain components
    (dimensionless) and ``strain_valid``; plus ``run.pvd`` listing them with their times for ParaView."""
    import meshio

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows, cols = data.track.grid_shape
    pts = np.column_stack([data.result.points, np.zeros(len(data.result.points))])
    cells = [("quad", _quads(rows, cols))]
    sf, tr = data.strain, data.track
    files, entries = [], []
    for t in range(len(tr)):
        u = np.column_stack([data.result.u[t], np.zeros(len(pts))])
        point_data = {"u": u, "score": tr.score[t], "status": tr.status[t].astype(np.int32),
                      "valid": tr.valid[t].astype(np.int32), "exx": sf.exx[t], "eyy": sf.eyy[t], "exy": sf.exy[t],
                      "e1": sf.e1[t], "e2": sf.e2[t], "von_mises": sf.von_mises[t],
                      "strain_valid": sf.valid[t].astype(np.int32)}
        if getattr(data.result, "gradient", None) is not None:  # [dux/dX, dux/dY, duy/dX, duy/dY]
            point_data["displacement_gradient"] = data.result.gradient[t].reshape(-1, 4)
        path = out / f"frame_{t:04d}.vtu"
        meshio.write(str(path), meshio.Mesh(pts, cells, point_data=point_data), binary=True, compression=None)
        files.append(path)
        stamp = float(data.time[t]) if data.time is not None else float(t)
        entries.append(f'    <DataSet timestep="{stamp!r}" part="0" file="{path.name}"/>')
    pvd = out / "run.pvd"
    pvd.write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                   + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n", encoding="utf-8")
    files.append(pvd)
    return files
