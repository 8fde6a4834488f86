"""Figures of a run (matplotlib, no display needed): displacement vectors and a virtual deformed
grid over the frame, colour maps of displacement, strain (µε) and matching quality, gauge curves
against frame or time, stress-strain curves, and an animation of a map over the sequence.

Every function takes a :class:`optistrain.config.RunData` (see :func:`optistrain.config.load_run`)
and returns a matplotlib Figure; positions are in the run's unit (mm with a calibration scale,
else px), strain in µε.
"""

from __future__ import annotations

import numpy as np

from ..io.frames import read_frames

__all__ = ["vectors", "deformed_grid", "field_map", "quality_map", "gauge_curves", "stress_strain", "animate",
           "MAPS"]

# name -> (title, unit kind, getter(data, t))
MAPS = {
    "ux": ("displacement ux", "length", lambda d, t: d.result.u[t, :, 0], lambda d, t: d.track.valid[t]),
    "uy": ("displacement uy", "length", lambda d, t: d.result.u[t, :, 1], lambda d, t: d.track.valid[t]),
    "exx": ("strain εxx", "strain", lambda d, t: d.strain.exx[t], lambda d, t: d.strain.valid[t]),
    "eyy": ("strain εyy", "strain", lambda d, t: d.strain.eyy[t], lambda d, t: d.strain.valid[t]),
    "exy": ("shear strain εxy (tensor)", "strain", lambda d, t: d.strain.exy[t], lambda d, t: d.strain.valid[t]),
    "von_mises": ("von Mises equivalent strain", "strain", lambda d, t: d.strain.von_mises[t],
                  lambda d, t: d.strain.valid[t]),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def frame_image(data, t: int):
    """Frame t as matched (undistorted with the run's calibration), or None if it cannot be read."""
    images = data.cfg.get("images")
    if not images:
        return None
    try:
        src = read_frames(images, data.cfg.get("pattern"))
        img = src.read(t) if src.seekable else next(f for i, _, _, f in src.iter_from(0) if i == t)
    except Exception:  # noqa: BLE001 - the frames may have moved since the run: plot without them
        return None
    img = np.asarray(img)
    if img.ndim == 3:
        img = img[..., :3].mean(axis=2)
    cal = data.calibration
    if cal is not None and cal.camera_matrix is not None:
        img = cal.undistort(img)
    return img


def _extent(data):
    """imshow extent of the frame in the result's unit: corners of the pixel grid mapped to the plane."""
    rows, cols = data.track.image_shape
    corners = np.array([[-0.5, -0.5], [cols - 0.5, rows - 0.5]])
    if data.units == "mm":
        corners = data.calibration.to_plane(corners)
    return [corners[0, 0], corners[1, 0], corners[1, 1], corners[0, 1]]


def _background(ax, data, t):
    img = frame_image(data, t)
    if img is not None:
        ax.imshow(img, cmap="gray", extent=_extent(data), origin="upper", interpolation="nearest")
    else:
        ax.invert_yaxis()
    _axes(ax, data)


def _axes(ax, data):
    ax.set_xlabel(f"x ({data.units})")
    ax.set_ylabel(f"y ({data.units})")
    ax.set_aspect("equal")


def _frame(data, t):
    T = len(data.track)
    return T - 1 if t is None else int(np.clip(t, 0, T - 1))


def _label(data, t) -> str:
    s = f"frame {t}"
    if data.time is not None:
        s += f", t = {data.time[t]:.2f} s"
    return s


def vectors(data, t: int | None = None, scale: float | None = None):
    """Displacement vectors of frame t over the frame (arrows drawn `scale` times their length)."""
    plt = _plt()
    t = _frame(data, t)
    fig, ax = plt.subplots(figsize=(8, 4.8), layout="constrained")
    _background(ax, data, t)
    p, u, ok = data.result.points, data.result.u[t], data.track.valid[t] & data.track.active
    size = np.ptp(p[:, 0]) if len(p) else 1.0
    mag = np.hypot(u[ok, 0], u[ok, 1])
    if scale is None:
        top = float(np.percentile(mag, 95)) if mag.size else 0.0
        scale = 0.04 * size / top if top > 0 else 1.0
    q = ax.quiver(p[ok, 0], p[ok, 1], u[ok, 0] * scale, u[ok, 1] * scale, mag, angles="xy", scale_units="xy",
                  scale=1.0, cmap="viridis", width=0.0025)
    fig.colorbar(q, ax=ax, label=f"|u| ({data.units})", shrink=0.8)
    ax.set_title(f"Displacement vectors, {_label(data, t)} (arrows x{scale:.3g})")
    return fig


def deformed_grid(data, t: int | None = None, amplify: float | None = None):
    """A virtual grid drawn through the points at their deformed positions (displacements amplified)."""
    plt = _plt()
    t = _frame(data, t)
    fig, ax = plt.subplots(figsize=(8, 4.8), layout="constrained")
    _background(ax, data, t)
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
    ax.set_title(f"Deformed grid, {_label(data, t)} (displacements x{amplify:.3g})")
    return fig


def _grid_values(data, name, t):
    title, kind, get, valid = MAPS[name]
    rows, cols = data.track.grid_shape
    v = np.asarray(get(data, t), dtype=np.float64) * (1e6 if kind == "strain" else 1.0)
    ok = np.asarray(valid(data, t)) & data.track.active
    return title, kind, np.ma.masked_array(v, ~ok).reshape(rows, cols)


def field_map(data, name: str, t: int | None = None, ax=None, vlim=None):
    """Colour map of ``ux``, ``uy``, ``exx``, ``eyy``, ``exy`` or ``von_mises`` on the grid, over the
    frame; displacement in the run's unit, strain in µε."""
    plt = _plt()
    t = _frame(data, t)
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 4.8), layout="constrained")
    _background(ax, data, t)
    title, kind, v = _grid_values(data, name, t)
    rows, cols = data.track.grid_shape
    P = data.result.points.reshape(rows, cols, 2)
    cmap = "RdBu_r" if name in ("ux", "uy", "exy") else "jet"
    lo, hi = vlim if vlim is not None else (_limits(v, symmetric=name == "exy"))
    m = ax.pcolormesh(P[..., 0], P[..., 1], v, shading="nearest", cmap=cmap, vmin=lo, vmax=hi, alpha=0.85)
    unit = "µε" if kind == "strain" else data.units
    (fig or ax.figure).colorbar(m, ax=ax, label=f"{name} ({unit})", shrink=0.8)
    ax.set_title(f"{title} ({unit}), {_label(data, t)}")
    return fig if fig is not None else ax.figure


def _limits(v, symmetric=False):
    vals = v.compressed() if np.ma.isMaskedArray(v) else np.ravel(v)
    if vals.size == 0:
        return -1.0, 1.0
    lo, hi = np.percentile(vals, [1, 99])
    if symmetric:
        m = max(abs(lo), abs(hi), 1e-12)
        return -m, m
    return (lo, hi) if hi > lo else (lo - 1, hi + 1)


def quality_map(data, t: int | None = None):
    """Matching quality: the CSM at the peak of every point of frame t (invalid points grey)."""
    plt = _plt()
    t = _frame(data, t)
    fig, ax = plt.subplots(figsize=(8, 4.8), layout="constrained")
    _background(ax, data, t)
    rows, cols = data.track.grid_shape
    P = data.result.points.reshape(rows, cols, 2)
    ok = data.track.valid[t] & data.track.active
    v = np.ma.masked_array(data.track.score[t], ~ok).reshape(rows, cols)
    m = ax.pcolormesh(P[..., 0], P[..., 1], v, shading="nearest", cmap="viridis", vmin=max(0.0, float(v.min() or 0)),
                      vmax=1.0)
    fig.colorbar(m, ax=ax, label="CSM (1 = perfect match)", shrink=0.8)
    ax.set_title(f"Matching quality (CSM at the peak), {_label(data, t)}")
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


def animate(data, path, name: str = "von_mises", fps: float = 5.0):
    """Animation of a map over the sequence, as a GIF (Pillow) or an MP4 (needs ffmpeg). Colour
    limits are fixed over the sequence. Returns the path written."""
    plt = _plt()
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    T = len(data.track)
    _, _, last = _grid_values(data, name, T - 1)
    vlim = _limits(last, symmetric=name == "exy")
    fig, ax = plt.subplots(figsize=(7, 4.2), layout="constrained")
    field_map(data, name, 0, ax=ax, vlim=vlim)

    def draw(t):
        for im in list(ax.images) + list(ax.collections):
            im.remove()
        _background(ax, data, t)
        _, _, v = _grid_values(data, name, t)
        rows, cols = data.track.grid_shape
        P = data.result.points.reshape(rows, cols, 2)
        ax.pcolormesh(P[..., 0], P[..., 1], v, shading="nearest", cmap="RdBu_r" if name == "exy" else "jet",
                      vmin=vlim[0], vmax=vlim[1], alpha=0.85)
        ax.set_title(f"{MAPS[name][0]}, {_label(data, t)}")
        return []

    anim = FuncAnimation(fig, draw, frames=range(T), blit=False)
    path = str(path)
    writer = FFMpegWriter(fps=fps) if path.endswith(".mp4") else PillowWriter(fps=fps)
    anim.save(path, writer=writer, dpi=70)
    plt.close(fig)
    return path
