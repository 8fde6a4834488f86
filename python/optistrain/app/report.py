"""The HTML report of a run, laid out like a lab report: the results first (gauge readings and
curves, the stress-strain curve, strain maps at chosen frames, displacement), then the quality of
the measurement, the calibration, and the run's settings at the end. One self-contained page
(every figure embedded as a PNG data URI; the animation beside it); the figures are also written
as PNG files beside the page. Figures come from :mod:`optistrain.app.plots`."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..data.status import Status
from . import plots
from .run import read_load
from .run_config import to_toml

__all__ = ["default_frames", "quality_stats", "write_report"]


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


def default_frames(T: int) -> list[int]:
    """Frames shown in the maps by default: a third, two thirds and the end of the test."""
    if T <= 1:
        return [0]
    return sorted({max(1, round(T / 3)), max(1, round(2 * T / 3)), T - 1})


def _gauge_rows(data) -> list[tuple]:
    x = data.time if data.time is not None else np.arange(len(data.track))
    at = "s" if data.time is not None else "frame"
    rows = []
    for g in data.cfg.get("gauges", []):
        r, ok = data.gauges[g["name"]], data.gauge_valid[g["name"]]
        geometry = {k: v for k, v in g.items() if k not in ("name", "type")}
        if ok.any():
            k = int(np.flatnonzero(ok)[np.argmax(np.abs(r[ok]))])
            peak = f"{r[k] * 1e6:.0f} at {x[k]:g} s" if at == "s" else f"{r[k] * 1e6:.0f} at frame {k}"
        else:
            peak = "none valid"
        last = f"{r[-1] * 1e6:.0f}" if ok[-1] else "invalid"
        rows.append((g["name"], g["type"], last, peak, f"{int(ok.sum())}/{len(ok)}", json.dumps(geometry)))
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
    rows.append(("map coordinates", plots.coordinate_note(data).removeprefix("Coordinates: ")))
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


CSS = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222;line-height:1.4}
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}
figure{margin:1.5em 0}img{max-width:100%}figcaption{color:#555}pre{background:#f4f4f4;padding:0.8em;overflow:auto}
.summary{background:#f6f8fa;padding:0.6em 1em;border-left:4px solid #4a7}"""


def _frames_arg(frames, T: int) -> list[int]:
    if frames is None:
        return default_frames(T)
    chosen = [int(frames)] if np.isscalar(frames) else [int(f) for f in frames]
    bad = [f for f in chosen if not 0 <= f < T]
    if not chosen or bad:
        given = frames if np.isscalar(frames) else list(frames)
        raise ValueError(f"--frame must be frames in 0..{T - 1}, got {given}")
    return sorted(set(chosen))


def write_report(data, out, frames: int | Iterable[int] | None = None, animate: str = "gif",
                 colormap: str | None = None, progress: bool = True) -> Path:
    """Write ``index.html`` and the figures (PNG) into the folder `out`; returns the page's path.

    Parameters
    ----------
    data : optistrain.app.run.RunData
        A run read back by :func:`optistrain.app.run.load_run`.
    frames : int or list of int, optional
        Frames whose strain maps are shown (default :func:`default_frames`: a third, two thirds
        and the end of the test); displacement, vectors, grid and quality maps show the last.
    animate : {"gif", "mp4", "none"}
        Animation of the von Mises map over the sequence, written beside the page.
    colormap : str, optional
        None or "uniform": perceptually uniform maps (viridis for magnitudes, cividis for the
        quality, cool-warm centred on zero for signed values); "jet" or any matplotlib colour map
        name: that map for every map, over the data's range.
    progress : bool
        Show a progress bar over the figures (and the animation's frames).
    """
    from tqdm.auto import tqdm

    colormap = plots.check_colormap(colormap)
    if animate not in ("gif", "mp4", "none"):
        raise ValueError(f"animate must be 'gif', 'mp4' or 'none', got {animate!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    T = len(data.track)
    chosen = _frames_arg(frames, T)
    last = chosen[-1]
    cfg = data.cfg
    note = plots.coordinate_note(data)
    maps = ("Colour maps: viridis for magnitudes, cividis for the quality, cool-warm centred on zero for signed values "
            "(all perceptually uniform)." if colormap is None else f"Colour map: {colormap}, over the data's range.")
    images: dict[int, object] = {}

    def image(t):
        if t not in images:
            images[t] = plots.frame_image(data, t)
        return images[t]

    # (section, file name, caption, figure maker): the order of the page
    steps = []
    if data.gauges:
        steps.append(("gauges", "gauges", "Virtual gauge readings over the test.", lambda: plots.gauge_curves(data)))
    if data.gauges and cfg.get("load") and cfg.get("area"):
        force = read_load(cfg["load"], T, data.time)
        steps.append(("gauges", "stress_strain", f"Stress (force / {cfg['area']:g} mm²) against each gauge's strain.",
                      lambda: plots.stress_strain(data, force, cfg["area"])))
    for t in chosen:
        steps.append(("strain", f"strain_frame_{t:04d}",
                      f"Strain (µε, measure: {data.strain.measure}) at {plots.frame_label(data, t)}; "
                      "gauges outlined.",
                      lambda t=t: plots.map_panel(data, plots.STRAIN_MAPS, t, image(t), colormap,
                                                  title=f"Strain (µε), {plots.frame_label(data, t)}")))
    steps += [
        ("displacement", "displacement", f"Displacement ux, uy ({data.units}) at {plots.frame_label(data, last)}.",
         lambda: plots.map_panel(data, ("ux", "uy"), last, image(last), colormap,
                                 title=f"Displacement ({data.units}), {plots.frame_label(data, last)}")),
        ("displacement", "vectors", f"Displacement vectors at {plots.frame_label(data, last)} (amplified).",
         lambda: plots.vectors(data, last, image=image(last), colormap=colormap)),
        ("displacement", "deformed_grid", "Virtual grid through the points, deformed (amplified).",
         lambda: plots.deformed_grid(data, last, image=image(last))),
        ("quality", "quality_over_time", "Share of valid points and median CSM per frame.",
         lambda: plots.quality_over_time(data)),
        ("quality", "quality", f"Matching quality: CSM at the correlation peak, {plots.frame_label(data, last)}.",
         lambda: plots.quality_map(data, last, image=image(last), colormap=colormap)),
    ]
    do_animation = animate in ("gif", "mp4") and T > 1
    figures: dict[str, list] = {}
    with tqdm(total=len(steps) + do_animation, desc="report", unit="figure", disable=not progress) as bar:
        for section, name, caption, make in steps:
            figures.setdefault(section, []).append((caption, _embed(make(), out / f"{name}.png")))
            bar.update()
        animation = None
        if do_animation:
            try:
                animation = Path(plots.animate(data, out / f"von_mises.{animate}", colormap=colormap,
                                               progress=progress)).name
            except (RuntimeError, FileNotFoundError, ValueError) as exc:  # e.g. no ffmpeg for mp4
                figures.setdefault("strain", []).append((f"(animation not written: {exc})", None))
            bar.update()

    def figure_html(section):
        parts = []
        for caption, uri in figures.get(section, []):
            if uri is None:
                parts.append(f"<p>{html.escape(caption)}</p>")
            else:
                parts.append(f"<figure><img src='{uri}' alt='{html.escape(caption)}'>"
                             f"<figcaption>{html.escape(caption)}</figcaption></figure>")
        return parts

    title = f"Strain measurement report: {Path(data.path).stem}"
    duration = (f", {data.time[-1] - data.time[0]:.1f} s" if data.time is not None and T > 1 else "")
    parts = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>",
             f"<p class='summary'>{T} frames{duration}; {data.track.grid_shape[0]} x {data.track.grid_shape[1]} "
             f"measurement points; positions in {data.units}, strain in µε (measure: "
             f"{html.escape(data.strain.measure)}, fit window {data.strain.window} points). Strain maps at frames "
             f"{', '.join(map(str, chosen))}. Run settings, calibration and the results file are listed at the end."
             "</p>",
             "<h2>1. Results</h2>"]
    gauge_rows = _gauge_rows(data)
    if gauge_rows:
        parts += ["<h3>1.1 Gauges</h3>",
                  _table(gauge_rows, ("gauge", "type", "last frame (µε)", "peak (µε)", "valid frames",
                                      f"geometry ({data.units}, degrees)"))]
        parts += figure_html("gauges")
    parts += [f"<h3>1.{2 if gauge_rows else 1} Strain maps</h3>",
              f"<p>Maps are drawn over the frame as matched, the way the image runs. {html.escape(note)} "
              f"{html.escape(maps)} Grid points without a valid value are left uncoloured.</p>"]
    parts += figure_html("strain")
    if animation:
        parts.append(f"<figure><img src='{animation}' alt='von Mises strain over the sequence'>"
                     "<figcaption>von Mises equivalent strain over the sequence (animation beside this page; colour "
                     "limits of the last frame).</figcaption></figure>")
    parts.append(f"<h3>1.{3 if gauge_rows else 2} Displacement</h3>")
    parts += figure_html("displacement")
    parts += ["<h2>2. Quality of the measurement</h2>", _table(quality_stats(data))]
    parts += figure_html("quality")
    parts += ["<h2>3. Calibration</h2>", _table(_calibration_rows(data)),
              "<h2>4. Run settings</h2>",
              f"<p>Results file <code>{html.escape(str(Path(data.path).resolve()))}</code>, written by optistrain "
              f"{html.escape(data.track.version)}. The configuration of the run (<code>optistrain run</code> "
              "repeats it from the results file):</p>",
              f"<pre>{html.escape(to_toml(cfg))}</pre>",
              "</body></html>"]
    page = out / "index.html"
    page.write_text("\n".join(parts), encoding="utf-8")
    return page
