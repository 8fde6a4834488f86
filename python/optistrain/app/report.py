"""The HTML report of a run: one self-contained page (every figure embedded as a PNG data URI,
the animation beside it) with the run's settings, the calibration summary, quality statistics,
the gauge table and all figures of :mod:`optistrain.plots`. Figures are also written as PNG files
beside the page."""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np

from ..data.status import Status
from . import plots
from .run import read_load
from .run_config import to_toml

__all__ = ["write_report", "quality_stats"]


def quality_stats(data) -> list[tuple[str, str]]:
    """Rows (label, value) summarising the matching quality of the run."""
    tr = data.track
    act = tr.active
    valid = tr.valid[:, act] if act.any() else tr.valid
    score = tr.score[:, act] if act.any() else tr.score
    frac = valid.mean(axis=1)
    vs = score[valid]
    codes = tr.status[:, act] if act.any() else tr.status
    counts = {s.name: int(np.count_nonzero(codes == int(s))) for s in Status}
    rows = [("frames", f"{len(tr)} ({'complete' if tr.complete else 'incomplete'})"),
            ("grid", f"{tr.grid_shape[0]} x {tr.grid_shape[1]} points, {int(act.sum())} in the region of interest"),
            ("valid points per frame", f"min {100 * frac.min():.1f} %, mean {100 * frac.mean():.1f} %"),
            ("CSM of valid points", f"median {np.median(vs):.4f}, 5th percentile {np.percentile(vs, 5):.4f}"
             if vs.size else "none valid"),
            ("base updates", f"{int(tr.updated.sum())} (frames {np.flatnonzero(tr.updated).tolist()[:20]})"),
            ("status counts (all frames)", ", ".join(f"{k} {v}" for k, v in counts.items() if v)),
            ("valid strain points, last frame", f"{int(data.strain.valid[-1][act].sum())}")]
    return rows


def _calibration_rows(data) -> list[tuple[str, str]]:
    cal = data.calibration
    if cal is None:
        return [("calibration", "none: pixels, images used as recorded")]
    rows = []
    if cal.camera_matrix is not None:
        K = cal.camera_matrix
        rows += [("intrinsics", f"fx = {K[0, 0]:.2f}, fy = {K[1, 1]:.2f}, cx = {K[0, 2]:.2f}, cy = {K[1, 2]:.2f} px"),
                 ("distortion (k1, k2, p1, p2, k3)", ", ".join(f"{v:+.5f}" for v in np.ravel(cal.dist_coeffs))),
                 ("RMS reprojection error", f"{cal.rms:.3f} px over {len(cal.per_view_errors)} views"
                  + (f" (worst {np.max(cal.per_view_errors):.3f} px)" if len(cal.per_view_errors) else ""))]
    if cal.homography is not None:
        rows.append(("scale on the specimen plane", f"{data.track.scale:.5f} mm/px at the image centre"
                     if data.track.scale else "plane homography"))
    rows.append(("units", data.units))
    return rows


def _table(rows, head=None) -> str:
    out = ["<table>"]
    if head:
        out.append("<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _embed(fig, path: Path) -> str:
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode("ascii")


CSS = """body{font-family:sans-serif;max-width:1000px;margin:2em auto;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}
figure{margin:1.5em 0}img{max-width:100%}figcaption{color:#555}pre{background:#f4f4f4;padding:0.8em;overflow:auto}"""


def write_report(data, out, frame: int | None = None, animate: str = "gif") -> Path:
    """Write ``index.html`` and the figures (PNG) into the folder `out`; returns the page's path.

    Parameters
    ----------
    data : optistrain.config.RunData
        A run read back by :func:`optistrain.config.load_run`.
    frame : int, optional
        Frame shown in the maps (default: the last).
    animate : {"gif", "mp4", "none"}
        Animation of the von Mises map over the sequence, written beside the page.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = len(data.track)
    t = T - 1 if frame is None else frame
    if not 0 <= t < T:
        raise ValueError(f"--frame must be in 0..{T - 1}, got {frame}")
    figures = []

    def add(name, fig, caption):
        figures.append((caption, _embed(fig, out / f"{name}.png")))

    add("vectors", plots.vectors(data, t), "Displacement vectors over the (undistorted) frame.")
    add("deformed_grid", plots.deformed_grid(data, t), "Virtual grid through the points, deformed (amplified).")
    for name in plots.MAPS:
        add(f"map_{name}", plots.field_map(data, name, t), f"{plots.MAPS[name][0]}.")
    add("quality", plots.quality_map(data, t), "Matching quality: CSM at the correlation peak.")
    if data.gauges:
        add("gauges", plots.gauge_curves(data), "Virtual gauge readings over the test.")
    cfg = data.cfg
    if data.gauges and cfg.get("load") and cfg.get("area"):
        force = read_load(cfg["load"], T, data.time)
        add("stress_strain", plots.stress_strain(data, force, cfg["area"]), "Stress-strain curve per gauge.")
    animation = None
    if animate in ("gif", "mp4") and T > 1:
        try:
            animation = Path(plots.animate(data, out / f"von_mises.{animate}")).name
        except (RuntimeError, FileNotFoundError, ValueError) as exc:  # e.g. no ffmpeg for mp4
            animation = None
            figures.append((f"(animation not written: {exc})", None))

    gauge_rows = []
    for g in cfg.get("gauges", []):
        r, ok = data.gauges[g["name"]], data.gauge_valid[g["name"]]
        geometry = {k: v for k, v in g.items() if k not in ("name", "type")}
        gauge_rows.append((g["name"], g["type"], json.dumps(geometry), f"{r[-1] * 1e6:.0f}",
                           f"{int(ok.sum())}/{len(ok)}"))
    title = f"optistrain report: {Path(data.path).name}"
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             f"<p>Results file <code>{html.escape(str(Path(data.path).resolve()))}</code>, optistrain "
             f"{html.escape(data.track.version)}; maps show frame {t}. Positions in {data.units}, strain in µε "
             f"(measure: {html.escape(data.strain.measure)}, window {data.strain.window}).</p>",
             "<h2>Run settings</h2>", f"<pre>{html.escape(to_toml(cfg))}</pre>",
             "<h2>Calibration</h2>", _table(_calibration_rows(data)),
             "<h2>Quality</h2>", _table(quality_stats(data))]
    if gauge_rows:
        parts += ["<h2>Gauges</h2>",
                  _table(gauge_rows, ("name", "type", f"geometry ({data.units}, degrees)", "last frame (µε)",
                                      "valid frames"))]
    parts.append("<h2>Figures</h2>")
    for caption, uri in figures:
        if uri is None:
            parts.append(f"<p>{html.escape(caption)}</p>")
        else:
            parts.append(f"<figure><img src='{uri}' alt='{html.escape(caption)}'>"
                         f"<figcaption>{html.escape(caption)}</figcaption></figure>")
    if animation:
        parts.append(f"<figure><img src='{animation}' alt='von Mises strain over the sequence'>"
                     "<figcaption>von Mises strain over the sequence (animation beside this page).</figcaption>"
                     "</figure>")
    parts.append("</body></html>")
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page
