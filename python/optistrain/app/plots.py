"""Figures of a run (matplotlib, no display needed): colour maps of strain (µε), displacement and
matching quality over the frame, displacement vectors and a virtual deformed grid, gauge curves
against frame or time, stress-strain curves, quality over the test, and an animation of a map over
the sequence.

Every function takes a :class:`optistrain.app.run.RunData` (see :func:`optistrain.app.run.load_run`)
and returns a matplotlib Figure. Maps are drawn the way the image runs: x to the right, y down,
in the run's unit (mm on the specimen plane with a calibration scale, else pixels); the origin is
stated by :func:`coordinate_note`, printed under every map. Colour maps are perceptually uniform by
default (:data:`DEFAULT_COLORMAPS`): viridis for magnitudes, cividis for the matching quality and
Moreland's cool-warm diverging map, centred on zero, for signed quantities; ``colormap="jet"`` (or
any matplotlib colour map name) uses that map for every map, over the data's range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..io.frames import read_frames

__all__ = ["DEFAULT_COLORMAPS", "MAPS", "STRAIN_MAPS", "animate", "check_colormap", "coordinate_note",
           "deformed_grid", "field_map", "frame_image", "frame_label", "gauge_curves", "map_panel", "quality_map",
           "quality_over_time", "stress_strain", "vectors"]

# kind of quantity -> colour map used by default (all three perceptually uniform)
DEFAULT_COLORMAPS = {"magnitude": "viridis", "quality": "cividis", "signed": "coolwarm"}


@dataclass(frozen=True)
class MapSpec:
    """One mapped quantity: its title, unit kind ("length" or "strain"), colour kind ("signed" or
    "magnitude"), and getters of its values and validity at frame t."""

    title: str
    unit: str
    kind: str
    values: Callable
    valid: Callable


MAPS = {
    "ux": MapSpec("displacement ux", "length", "signed", lambda d, t: d.result.u[t, :, 0],
                  lambda d, t: d.track.valid[t]),
    "uy": MapSpec("displacement uy", "length", "signed", lambda d, t: d.result.u[t, :, 1],
                  lambda d, t: d.track.valid[t]),
    "exx": MapSpec("strain εxx", "strain", "signed", lambda d, t: d.strain.exx[t], lambda d, t: d.strain.valid[t]),
    "eyy": MapSpec("strain εyy", "strain", "signed", lambda d, t: d.strain.eyy[t], lambda d, t: d.strain.valid[t]),
    "exy": MapSpec("shear strain εxy (tensor)", "strain", "signed", lambda d, t: d.strain.exy[t],
                   lambda d, t: d.strain.valid[t]),
    "von_mises": MapSpec("von Mises equivalent strain", "strain", "magnitude", lambda d, t: d.strain.von_mises[t],
                         lambda d, t: d.strain.valid[t]),
}
STRAIN_MAPS = ("exx", "eyy", "exy", "von_mises")
_FIGSIZE = (8, 4.8)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def check_colormap(colormap: str | None) -> str | None:
    """`colormap` validated: None or "uniform" for the defaults, else a matplotlib colour map name.

    Raises
    ------
    ValueError
        Naming the option and what is allowed.
    """
    if colormap in (None, "uniform"):
        return None
    import matplotlib

    if colormap not in matplotlib.colormaps:
        raise ValueError(f"colormap: {colormap!r} is not a matplotlib colour map; use 'uniform' (the default: "
                         "viridis, cividis and cool-warm) or a name such as 'jet', 'viridis', 'turbo'")
    return colormap


def _cmap(kind: str, colormap: str | None) -> tuple[str, bool]:
    """(colour map name, symmetric limits) for a kind of quantity."""
    if colormap is None:
        return DEFAULT_COLORMAPS[kind], kind == "signed"
    return colormap, False


def coordinate_note(data) -> str:
    """Where the map coordinates come from: unit, origin and directions."""
    cal = data.calibration
    if data.units != "mm" or cal is None or cal.homography is None:
        return "Coordinates: image pixels, origin at the centre of the top-left pixel, x to the right, y down."
    H = np.asarray(cal.homography, dtype=np.float64)
    if np.allclose(H[[0, 1, 2, 2], [1, 0, 0, 1]], 0) and np.allclose(H[:2, 2], 0) and np.isclose(H[0, 0], H[1, 1]):
        return (f"Coordinates: mm at a uniform {H[0, 0]:.5g} mm/px, origin at the centre of the top-left pixel, "
                "x to the right, y down.")
    return ("Coordinates: mm on the specimen plane, origin at the calibration board's top-left inner corner, "
            "x to the right, y down (lens distortion removed).")


def frame_image(data, t: int):
    """Frame t as matched (undistorted with the run's calibration), or None if it cannot be read."""
    images = data.cfg.get("images")
    if not images:
        return None
    try:
        src = read_frames(images, data.cfg.get("pattern"))
        img = src.read(t) if src.seekable else next(f for i, _, _, f in src.iter_from(t) if i == t)
    except Exception:  # noqa: BLE001 - the frames may have moved since the run: plot without them
        return None
    return _undistorted(data, img)


def _undistorted(data, img):
    cal = data.calibration
    if cal is not None and cal.camera_matrix is not None:
        img = cal.undistort(img)
    return np.asarray(img)


def _extent(data):
    """imshow extent of the frame in the result's unit: corners of the pixel grid mapped to the plane."""
    rows, cols = data.track.image_shape
    corners = np.array([[-0.5, -0.5], [cols - 0.5, rows - 0.5]])
    if data.units == "mm":
        corners = data.calibration.to_plane(corners)
    return [corners[0, 0], corners[1, 0], corners[1, 1], corners[0, 1]]


def _background(ax, data, t, image=None):
    """The frame in grey under the map (`image`: frame t already read, else read here)."""
    img = frame_image(data, t) if image is None else image
    if img is not None:
        ax.imshow(img, cmap="gray", extent=_extent(data), origin="upper", interpolation="nearest")
    ax.set_xlabel(f"x ({data.units})")
    ax.set_ylabel(f"y ({data.units})")
    ax.set_aspect("equal")


def _orient(ax):
    """Axes the way the image runs: x increasing to the right, y increasing downwards."""
    x0, x1 = sorted(ax.get_xlim())
    y0, y1 = sorted(ax.get_ylim())
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)


def _note(fig, data):
    """The coordinate note under the figure, in a strip the constrained layout leaves free."""
    height = 0.16 / fig.get_figheight()   # inches -> figure fraction
    engine = fig.get_layout_engine()
    if engine is not None and hasattr(engine, "set"):
        engine.set(rect=(0, height, 1, 1 - height))
    fig.text(0.01, 0.25 * height, coordinate_note(data), fontsize=7, color="0.35", ha="left", va="bottom")


def _frame(data, t):
    T = len(data.track)
    return T - 1 if t is None else int(np.clip(t, 0, T - 1))


def frame_label(data, t) -> str:
    s = f"frame {t}"
    if data.time is not None:
        s += f", t = {data.time[t]:.2f} s"
    return s


def _grid_values(data, name, t):
    spec = MAPS[name]
    rows, cols = data.track.grid_shape
    v = np.asarray(spec.values(data, t), dtype=np.float64) * (1e6 if spec.unit == "strain" else 1.0)
    ok = np.asarray(spec.valid(data, t)) & data.track.active
    return spec, np.ma.masked_array(v, ~ok).reshape(rows, cols)


def _limits(v, symmetric=False):
    vals = v.compressed() if np.ma.isMaskedArray(v) else np.ravel(v)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        return -1.0, 1.0
    lo, hi = np.percentile(vals, [1, 99])
    if symmetric:
        m = max(abs(lo), abs(hi), 1e-12)
        return -m, m
    return (lo, hi) if hi > lo else (lo - 1, hi + 1)


def _draw_gauges(ax, data, labels: bool):
    """Outlines of the configured gauges (coordinates in the run's unit)."""
    for g in data.cfg.get("gauges", []) or []:
        if g["type"] == "extensometer":
            (xa, ya), (xb, yb) = g["a"], g["b"]
            ax.plot([xa, xb], [ya, yb], color="k", lw=1.0, marker="|", ms=8)
            at = (xb, yb)   # labels at an end, clear of gauges placed at the middle
        else:
            a = np.radians(g.get("angle_deg", 0.0))
            d, p = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
            c = np.asarray(g["center"], dtype=np.float64)
            hl, hw = 0.5 * g["length"], 0.5 * max(g.get("width", 0.0), 0.0)
            box = np.array([c - hl * d - hw * p, c + hl * d - hw * p, c + hl * d + hw * p, c - hl * d + hw * p,
                            c - hl * d - hw * p])
            ax.plot(box[:, 0], box[:, 1], color="k", lw=0.8)
            at = tuple(c + hl * d + hw * p)
        if labels:
            ax.annotate(g["name"], at, xytext=(2, 3), textcoords="offset points", fontsize=7, color="k",
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.7))


def _map_on(ax, data, name, t, image=None, colormap=None, vlim=None, gauges=False, labels=False):
    """One map drawn on `ax`; returns the QuadMesh (for a colour bar)."""
    _background(ax, data, t, image)
    spec, v = _grid_values(data, name, t)
    rows, cols = data.track.grid_shape
    P = data.result.points.reshape(rows, cols, 2)
    cmap, symmetric = _cmap(spec.kind, colormap)
    lo, hi = vlim if vlim is not None else _limits(v, symmetric)
    m = ax.pcolormesh(P[..., 0], P[..., 1], v, shading="nearest", cmap=cmap, vmin=lo, vmax=hi, alpha=0.85)
    if gauges:
        _draw_gauges(ax, data, labels)
    _orient(ax)
    return m


def _unit(data, name):
    return "µε" if MAPS[name].unit == "strain" else data.units


def field_map(data, name: str, t: int | None = None, ax=None, vlim=None, image=None, colormap=None):
    """Colour map of ``ux``, ``uy``, ``exx``, ``eyy``, ``exy`` or ``von_mises`` on the grid, over the
    frame; displacement in the run's unit, strain in µε; the gauges outlined on strain maps."""
    plt = _plt()
    t = _frame(data, t)
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=_FIGSIZE, layout="constrained")
        _note(fig, data)
    m = _map_on(ax, data, name, t, image, colormap, vlim, gauges=MAPS[name].unit == "strain", labels=True)
    unit = _unit(data, name)
    (fig or ax.figure).colorbar(m, ax=ax, label=f"{name} ({unit})", shrink=0.8)
    ax.set_title(f"{MAPS[name].title} ({unit}), {frame_label(data, t)}")
    return fig if fig is not None else ax.figure


def map_panel(data, names=STRAIN_MAPS, t: int | None = None, image=None, colormap=None, title=None):
    """Several maps of frame t in one figure (two per row), each with its colour bar."""
    plt = _plt()
    t = _frame(data, t)
    rows = (len(names) + 1) // 2
    fig, axes = plt.subplots(rows, 2 if len(names) > 1 else 1, figsize=(12, 3.3 * rows + 0.6), layout="constrained",
                             squeeze=False)
    img = frame_image(data, t) if image is None else image
    for k, (ax, name) in enumerate(zip(axes.flat, names)):
        is_strain = MAPS[name].unit == "strain"
        m = _map_on(ax, data, name, t, img, colormap, gauges=is_strain, labels=is_strain and k == 0)
        fig.colorbar(m, ax=ax, label=f"{name} ({_unit(data, name)})", shrink=0.9)
        ax.set_title(MAPS[name].title, fontsize=10)
    for ax in list(axes.flat)[len(names):]:
        ax.set_visible(False)
    fig.suptitle(title or frame_label(data, t))
    _note(fig, data)
    return fig


def vectors(data, t: int | None = None, scale: float | None = None, image=None, colormap=None):
    """Displacement vectors of frame t over the frame (arrows drawn `scale` times their length)."""
    plt = _plt()
    t = _frame(data, t)
    fig, ax = plt.subplots(figsize=_FIGSIZE, layout="constrained")
    _background(ax, data, t, image)
    p, u, ok = data.result.points, data.result.u[t], data.track.valid[t] & data.track.active
    size = np.ptp(p[:, 0]) if len(p) else 1.0
    mag = np.hypot(u[ok, 0], u[ok, 1])
    if scale is None:
        top = float(np.percentile(mag, 95)) if mag.size else 0.0
        scale = 0.04 * size / top if top > 0 else 1.0
    q = ax.quiver(p[ok, 0], p[ok, 1], u[ok, 0] * scale, u[ok, 1] * scale, mag, angles="xy", scale_units="xy",
                  scale=1.0, cmap=_cmap("magnitude", colormap)[0], width=0.0025)
    _orient(ax)
    fig.colorbar(q, ax=ax, label=f"|u| ({data.units})", shrink=0.8)
    ax.set_title(f"Displacement vectors, {frame_label(data, t)} (arrows x{scale:.3g})")
    _note(fig, data)
    return fig


def deformed_grid(data, t: int | None = None, amplify: float | None = None, image=None):
    """A virtual grid drawn through the points at their deformed positions (displacements amplified)."""
    plt = _plt()
    t = _frame(data, t)
    fig, ax = plt.subplots(figsize=_FIGSIZE, layout="constrained")
    _background(ax, data, t, image)
    rows, cols = data.track.grid_shape
    p, u = data.result.points, data.result.u[t]
    ok = (data.track.valid[t] & data.track.active).reshape(rows, cols)
    if amplify is None:
        span = max(np.ptp(p[:, 0]), 1e-9)
        strain_scale = np.ptp(u[ok.ravel(), 0]) / span if ok.any() else 0.0
        amplify = float(np.clip(0.1 / strain_scale, 1.0, 1000.0)) if strain_scale > 0 else 1.0
    q = (p + amplify * u).reshape(rows, cols, 2)
    X = np.where(ok, q[..., 0], np.nan)
    Y = np.where(ok, q[..., 1], np.nan)
    ax.plot(X, Y, color="tab:orange", lw=0.7)
    ax.plot(X.T, Y.T, color="tab:orange", lw=0.7)
    _orient(ax)
    ax.set_title(f"Deformed grid, {frame_label(data, t)} (displacements x{amplify:.3g})")
    _note(fig, data)
    return fig


def quality_map(data, t: int | None = None, image=None, colormap=None):
    """Matching quality: the CSM at the peak of every point of frame t (invalid points left out)."""
    plt = _plt()
    t = _frame(data, t)
    fig, ax = plt.subplots(figsize=_FIGSIZE, layout="constrained")
    _background(ax, data, t, image)
    rows, cols = data.track.grid_shape
    P = data.result.points.reshape(rows, cols, 2)
    ok = data.track.valid[t] & data.track.active
    v = np.ma.masked_array(data.track.score[t], ~ok).reshape(rows, cols)
    lo = float(v.min()) if v.count() else 0.0
    m = ax.pcolormesh(P[..., 0], P[..., 1], v, shading="nearest", cmap=_cmap("quality", colormap)[0],
                      vmin=max(0.0, min(lo, 0.99)), vmax=1.0)
    _orient(ax)
    fig.colorbar(m, ax=ax, label="CSM (1 = perfect match)", shrink=0.8)
    ax.set_title(f"Matching quality (CSM at the peak), {frame_label(data, t)}")
    _note(fig, data)
    return fig


def quality_over_time(data):
    """Per frame: the share of valid points in the region of interest (%) and the median CSM of the
    valid ones; base-image updates marked."""
    plt = _plt()
    tr = data.track
    act = tr.active if tr.active.any() else np.ones(tr.valid.shape[1], bool)
    x = data.time if data.time is not None else np.arange(len(tr))
    valid = tr.valid[:, act]
    share = 100.0 * valid.mean(axis=1)
    median = np.array([np.median(s[v]) if v.any() else np.nan for s, v in zip(tr.score[:, act], valid)])
    fig, ax = plt.subplots(figsize=(8, 3.6), layout="constrained")
    ax.plot(x, share, marker="o", ms=3, color="tab:blue", label="valid points (%)")
    ax.set_ylabel("valid points (%)", color="tab:blue")
    ax.set_ylim(min(90.0, float(np.nanmin(share)) - 5), 100.5)
    ax2 = ax.twinx()
    ax2.plot(x, median, marker="s", ms=3, color="tab:green", label="median CSM")
    ax2.set_ylabel("median CSM of valid points", color="tab:green")
    for k in np.flatnonzero(tr.updated):
        ax.axvline(x[k], color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("time (s)" if data.time is not None else "frame")
    ax.grid(alpha=0.3)
    ax.set_title("Quality over the test" + (" (dashed: base-image updates)" if tr.updated.any() else ""))
    return fig


def gauge_curves(data):
    """Every gauge's reading (µε) against time (s) when known, else frame index."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), layout="constrained")
    x = data.time if data.time is not None else np.arange(len(data.track))
    for name, r in data.gauges.items():
        ok = data.gauge_valid[name]
        ax.plot(x[ok], r[ok] * 1e6, marker="o", ms=3, label=name)
    ax.set_xlabel("time (s)" if data.time is not None else "frame")
    ax.set_ylabel("strain (µε)")
    ax.grid(alpha=0.3)
    if data.gauges:
        ax.legend()
    ax.set_title("Virtual gauges and extensometers")
    return fig


def stress_strain(data, force: np.ndarray, area: float):
    """Stress (MPa = force N / area mm²) against each gauge's strain (µε)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5), layout="constrained")
    stress = np.asarray(force, dtype=np.float64) / float(area)
    for name, r in data.gauges.items():
        ok = data.gauge_valid[name]
        ax.plot(r[ok] * 1e6, stress[ok], marker="o", ms=3, label=name)
    ax.set_xlabel("strain (µε)")
    ax.set_ylabel("stress (MPa)")
    ax.grid(alpha=0.3)
    if data.gauges:
        ax.legend()
    ax.set_title(f"Stress-strain (force / {area:g} mm²)")
    return fig


def _frames_in_order(data):
    """Every frame as matched (undistorted), read once in order; None from the first frame that
    cannot be read on (the frames may have moved or changed since the run: then the maps alone)."""
    images = data.cfg.get("images")
    items = None
    if images:
        try:
            items = read_frames(images, data.cfg.get("pattern")).iter_from(0)
        except Exception:  # noqa: BLE001
            items = None
    for _ in range(len(data.track)):
        img = None
        if items is not None:
            try:
                img = _undistorted(data, next(items)[3])
            except Exception:  # noqa: BLE001
                items = None
        yield img


def animate(data, path, name: str = "von_mises", fps: float = 5.0, colormap=None, progress: bool = False):
    """Animation of a map over the sequence, as a GIF (Pillow) or an MP4 (needs ffmpeg). Colour
    limits are fixed over the sequence (those of the last frame). One drawing per frame; the
    frames are read once, in order. Returns the path written."""
    plt = _plt()
    from matplotlib.animation import FFMpegWriter, PillowWriter
    from tqdm.auto import tqdm

    T = len(data.track)
    spec, last = _grid_values(data, name, T - 1)
    cmap, symmetric = _cmap(spec.kind, colormap)
    vlim = _limits(last, symmetric)
    path = str(path)
    writer = FFMpegWriter(fps=fps) if path.endswith(".mp4") else PillowWriter(fps=fps)
    fig, ax = plt.subplots(figsize=(7, 4.2), layout="constrained")
    frames = _frames_in_order(data)
    first = next(frames)
    mesh = _map_on(ax, data, name, 0, first, colormap, vlim, gauges=spec.unit == "strain")
    fig.colorbar(mesh, ax=ax, label=f"{name} ({_unit(data, name)})", shrink=0.8)
    title = ax.set_title(f"{spec.title}, {frame_label(data, 0)}")
    background = ax.images[0] if ax.images else None
    fig.canvas.draw()
    fig.set_layout_engine("none")   # the layout of frame 0 for all: no layout pass per frame
    with writer.saving(fig, path, dpi=70):
        for t in tqdm(range(T), desc="animation", unit="frame", disable=not progress, leave=False):
            if t:
                img = next(frames)
                if background is not None and img is not None:
                    background.set_data(img)
                mesh.set_array(_grid_values(data, name, t)[1])
                title.set_text(f"{spec.title}, {frame_label(data, t)}")
            writer.grab_frame()
    plt.close(fig)
    return path
