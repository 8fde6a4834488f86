"""The built-in demo: a synthetic tensile test with an exactly known field, run through the whole
pipeline (calibrate -> track -> strain -> gauges -> report) and compared with the truth.

The scene: a speckled dog-bone coupon (gauge section 440 x 140 px, grips 300 px wide) seen by a
camera with mild barrel distortion, pulled along x by a strain ramp to 1.2 % with necking at the
centre over the last third of the test, a slow rigid drift, and a lighting change (gain 1 -> 0.85,
offset +8 grey levels), 8-bit with noise. Nine chessboard views (9 x 6 inner corners, 5 mm squares)
give the calibration; one of them lies on the specimen plane and sets the millimetre scale. The
strain in the coupon follows the cross-section (force / area): the grips strain less than the gauge
section. Everything is rendered in ideal (undistorted) pixel coordinates and then distorted with
the camera model, so the truth is known in ideal pixels and, through the plane view's pose, in mm.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import synthetic
from ..analysis import calibration as calib
from ..analysis.calibration import calibrate
from ..io.grey import read_image as read_grey
from .report import write_report
from .run import load_run, run
from .run_config import read_config, resolve, to_toml

W, H = 800, 400                      # frame size, px
K = np.array([[1000.0, 0.0, 400.8], [0.0, 1000.0, 199.1], [0.0, 0.0, 1.0]])
DIST = np.array([-0.10, 0.03, 0.0, 0.0, 0.0])   # k1, k2, p1, p2, k3: ~3 px at the frame corners
BOARD, SQUARE = (9, 6), 5.0          # inner corners, mm
Z_PLANE = 120.0                      # specimen plane distance, mm (0.12 mm/px)
PLANE_T = np.array([-20.0, -12.5, Z_PLANE])    # board on the specimen plane, centred on the axis
XC, YC = 400.0, 200.0                # coupon centre, ideal px
HALF_GAUGE, HALF_GRIP = 70.0, 150.0  # coupon half-heights, px
NU = 0.35                            # lateral contraction ratio
FPS = 2.0
THICKNESS = 3.0                      # mm (for the stress-strain curve)


def half_height(X: np.ndarray) -> np.ndarray:
    """Coupon half-height at reference abscissa X (px): gauge section, smooth shoulders, grips."""
    d = np.abs(X - XC)
    t = np.clip((d - 220.0) / 80.0, 0.0, 1.0)
    return HALF_GAUGE + (HALF_GRIP - HALF_GAUGE) * t * t * (3 - 2 * t)


_XS = np.linspace(-200.0, W + 200.0, 4001)
_S = np.concatenate([[0.0], np.cumsum(0.5 * (HALF_GAUGE / half_height(_XS[1:]) + HALF_GAUGE / half_height(_XS[:-1]))
                                      * np.diff(_XS))])
_S -= np.interp(XC, _XS, _S)
NECK_W = 60.0


def loading(frames: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: nominal gauge-section strain, necking amplitude (extra peak strain), drift (px)."""
    s = np.linspace(0.0, 1.0, frames)
    nominal = 0.012 * s
    neck = 0.008 * np.clip((s - 0.65) / 0.35, 0.0, 1.0) ** 2
    drift = np.column_stack([0.06 * np.arange(frames), 0.03 * np.arange(frames)])
    return nominal, neck, drift


@dataclass
class TensileField(synthetic.DisplacementField):
    """Exact displacement of the coupon at one frame (ideal px), Lagrangian."""

    nominal: float
    neck: float
    drift: tuple

    def exx(self, X: np.ndarray) -> np.ndarray:
        return self.nominal * HALF_GAUGE / half_height(X) + self.neck * np.exp(-0.5 * ((X - XC) / NECK_W) ** 2)

    def _displacement(self, X):
        x, y = X[:, 0], X[:, 1]
        from scipy.special import erf

        ux = self.nominal * np.interp(x, _XS, _S) + self.neck * NECK_W * math.sqrt(math.pi / 2) * erf(
            (x - XC) / (math.sqrt(2) * NECK_W))
        uy = -NU * self.exx(x) * (y - YC)
        return np.column_stack([ux + self.drift[0], uy + self.drift[1]])

    def _gradient(self, X):
        e = 1e-3
        g = np.empty((len(X), 2, 2))
        for j in range(2):
            d = np.zeros(2)
            d[j] = e
            g[:, :, j] = (self._displacement(X + d) - self._displacement(X - d)) / (2 * e)
        return g


def px_to_mm(p) -> np.ndarray:
    """Exact ideal pixel -> specimen-plane mm (board on the plane: origin at its first inner corner)."""
    p = np.asarray(p, dtype=np.float64)
    return (p - K[:2, 2]) * Z_PLANE / K[0, 0] - PLANE_T[:2]


def mm_to_px(p) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return (p + PLANE_T[:2]) * K[0, 0] / Z_PLANE + K[:2, 2]


# Gauges in ideal px (converted to mm for the configuration).
GAUGES_PX = (
    dict(name="E1", type="extensometer", a=(XC - 170.0, YC), b=(XC + 170.0, YC)),
    dict(name="SG_neck", type="strain_gauge", center=(XC, YC), length=64.0, width=32.0, angle_deg=0.0),
    dict(name="SG_side", type="strain_gauge", center=(XC - 140.0, YC), length=96.0, width=32.0, angle_deg=0.0),
    dict(name="SG_trans", type="strain_gauge", center=(XC - 140.0, YC), length=96.0, width=32.0, angle_deg=90.0),
)


def gauges_mm() -> list[dict]:
    """The demo's gauges in specimen-plane mm, as configuration tables."""
    scale = Z_PLANE / K[0, 0]
    out = []
    for g in GAUGES_PX:
        d = {"name": g["name"], "type": g["type"]}
        if g["type"] == "extensometer":
            d["a"] = [round(float(v), 4) for v in px_to_mm(g["a"])]
            d["b"] = [round(float(v), 4) for v in px_to_mm(g["b"])]
        else:
            d["center"] = [round(float(v), 4) for v in px_to_mm(g["center"])]
            d["length"], d["width"] = round(g["length"] * scale, 4), round(g["width"] * scale, 4)
            d["angle_deg"] = g["angle_deg"]
        d["fit"] = "quadratic"  # the neck and shoulders are strain gradients (see optistrain.gauges)
        out.append(d)
    return out


def exact_gauges(fields) -> dict[str, np.ndarray]:
    """Exact readings (dimensionless) of the demo's gauges, per frame, from the true field; the
    same fibre geometry as :func:`optistrain.strain_gauge` (5 fibres edge to edge)."""
    out = {}
    for g in GAUGES_PX:
        if g["type"] == "extensometer":
            starts, ends = np.array([g["a"]]), np.array([g["b"]])
        else:
            a = math.radians(g["angle_deg"])
            d, p = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
            mids = np.array(g["center"]) + np.linspace(-0.5, 0.5, 5)[:, None] * g["width"] * p
            starts, ends = mids - 0.5 * g["length"] * d, mids + 0.5 * g["length"] * d
        L0 = np.linalg.norm(ends - starts, axis=1)
        out[g["name"]] = np.array([np.mean(np.linalg.norm(ends + f(ends) - starts - f(starts), axis=1) / L0 - 1.0)
                                   for f in fields])
    return out


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------

def _ideal_grid_of_distorted_pixels() -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of the (distorted) camera image, the ideal pixel it sees (float32 maps)."""
    import cv2

    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    pix = np.column_stack([xs.ravel(), ys.ravel()]).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    q = cv2.undistortPoints(pix, K, DIST, None, K, criteria=crit).reshape(H, W, 2)
    return q[..., 0].astype(np.float32), q[..., 1].astype(np.float32)


def _material_points(field, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference position X of the material point at current position x (fixed-point inversion)."""
    x = np.column_stack([xs.ravel(), ys.ravel()])
    X = x.copy()
    for _ in range(6):
        X = x - field(X)
    return X[:, 0].reshape(xs.shape), X[:, 1].reshape(xs.shape)


def render_frame(pattern, field, gain: float, offset: float, maps, noise_seed) -> np.ndarray:
    """One 8-bit camera frame: speckled coupon on a dark background, through the lens."""
    import cv2

    speckle = synthetic.render(pattern, (H, W), field, bits=None, gain=gain, offset=offset)
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    X, Y = _material_points(field, xs, ys)
    alpha = np.clip(half_height(X) - np.abs(Y - YC) + 0.5, 0.0, 1.0)
    ideal = (alpha * speckle + (1 - alpha) * (18.0 * gain + offset)).astype(np.float32)
    img = cv2.remap(ideal, maps[0], maps[1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    img = img + np.random.default_rng(noise_seed).normal(0.0, 1.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render_board(rvec, tvec) -> np.ndarray:
    """A chessboard view through the demo camera (see synthetic.chessboard_view)."""
    return synthetic.chessboard_view(K, DIST, rvec, tvec, (H, W), BOARD, SQUARE, dark=30.0, bright=220.0,
                                     background=90.0, border=220.0)


def board_poses() -> list[tuple[np.ndarray, np.ndarray]]:
    """Eight tilted views of the board, each centred near the optical axis."""
    import cv2

    centre = np.array([0.5 * SQUARE * (BOARD[0] - 1), 0.5 * SQUARE * (BOARD[1] - 1), 0.0])
    rots = [(0.25, -0.3, 0.05), (-0.3, 0.25, -0.1), (0.3, 0.3, 0.15), (-0.2, -0.35, 0.0),
            (0.35, -0.1, -0.15), (0.0, 0.4, 0.1), (-0.3, -0.2, 0.2), (0.15, 0.2, -0.2)]
    poses = []
    for k, r in enumerate(rots):
        R, _ = cv2.Rodrigues(np.array(r, dtype=np.float64))
        t = np.array([(-1) ** k * 4.0, (-1) ** (k // 2) * 2.5, 125.0 + 4 * (k % 3)]) - R @ centre
        poses.append((np.array(r, dtype=np.float64), t))
    return poses


def write_scene(out: Path, frames: int = 32, seed: int = 0, echo=print, progress: bool = False) -> dict:
    """Render the demo's frames, calibration views, ROI mask and load file under `out` (with a
    progress bar over the images when `progress`); returns the exact fields and readings."""
    import cv2
    from tqdm.auto import tqdm

    out.mkdir(parents=True, exist_ok=True)
    (out / "frames").mkdir(exist_ok=True)
    (out / "calibration").mkdir(exist_ok=True)
    poses = board_poses() + [(np.zeros(3), PLANE_T)]   # the last one lies on the specimen plane
    bar = tqdm(total=len(poses) + frames, desc="render", unit="image", disable=not progress)
    for k, (r, t) in enumerate(poses):
        name = "plane.png" if k == len(poses) - 1 else f"view_{k:02d}.png"
        cv2.imwrite(str(out / "calibration" / name), render_board(r, t))
        bar.update()

    child = np.random.SeedSequence(seed)
    pattern = synthetic.speckle_pattern((H, W), radius=2.2, density=0.55, seed=np.random.default_rng(child),
                                        margin=40.0)
    maps = _ideal_grid_of_distorted_pixels()
    nominal, neck, drift = loading(frames)
    gains = np.linspace(1.0, 0.85, frames)
    offsets = np.linspace(0.0, 8.0, frames)
    fields = [TensileField(float(nominal[t]), float(neck[t]), tuple(drift[t])) for t in range(frames)]
    for t, f in enumerate(fields):
        img = render_frame(pattern, f, gains[t], offsets[t], maps, [seed, 1, t])
        cv2.imwrite(str(out / "frames" / f"frame_{t:03d}.png"), img)
        bar.update()
    bar.close()

    # ROI: the coupon in frame 0 (ideal = undistorted pixels), away from the frame's edges.
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    roi = (np.abs(ys - YC) <= half_height(xs)) & (xs > 40) & (xs < W - 41)
    cv2.imwrite(str(out / "roi.png"), roi.astype(np.uint8) * 255)

    # Testing machine: force from an elastic-plastic law of the gauge section's nominal strain.
    E, sy, hard = 70e3, 180.0, 1.5e3   # MPa
    eps = nominal
    stress = np.minimum(E * eps, sy + hard * np.maximum(eps - sy / E, 0)) - 400.0 * neck
    area = 2 * HALF_GAUGE * Z_PLANE / K[0, 0] * THICKNESS
    times = np.arange(frames) / FPS
    np.savetxt(out / "load.csv", np.column_stack([times, stress * area]), delimiter=",",
               header="time (s),force (N)", comments="", fmt="%.6f")
    return {"fields": fields, "exact": exact_gauges(fields), "area": area}


def write_config(out: Path, frames_dir: Path, area: float) -> Path:
    cfg = resolve({"images": str(frames_dir), "roi": "roi.png", "block": 32, "step": 16, "search": 4,
                   "update": "auto", "refine": "icgn", "calibration": "cal.json", "fps": FPS, "load": "load.csv",
                   "area": round(area, 4), "strain_window": 5, "gauges": gauges_mm(), "out": "results.h5"}, out)
    text = "# optistrain run configuration written by 'optistrain demo'\n" + to_toml(cfg)
    path = out / "demo.toml"
    path.write_text(text, encoding="utf-8")
    return path


def run_demo(out: str | Path | None = None, frames: int = 32, seed: int = 0, echo=print,
             report: bool = True, progress: bool = True) -> dict:
    """Render the synthetic tensile test, run calibrate -> track -> strain -> gauges -> report and
    print the measured gauge readings against the exact ones.

    Parameters
    ----------
    out : path, optional
        Folder for everything the demo writes (default ``./optistrain-demo``); it is reused: the
        results file is overwritten.
    frames : int
        Frames of the test.

    Returns
    -------
    dict
        ``exact`` and ``measured`` gauge readings (name -> (T,) dimensionless), ``rms_cal`` (px),
        ``paths`` (results file, report), ``times`` (s per step).
    """
    out = Path("optistrain-demo" if out is None else out).resolve()
    times = {}
    clock = time.perf_counter()
    echo(f"Rendering a synthetic tensile test into {out}:")
    echo(f"  {frames} frames {W}x{H} px of a speckled dog-bone coupon, strain ramp to 1.2 % with necking,")
    echo("  rigid drift, lighting change (gain 1 -> 0.85), lens distortion k1 = -0.10; 8 chessboard views + 1 on the specimen plane.")
    scene = write_scene(out, frames, seed, echo, progress=progress)
    times["render"] = time.perf_counter() - clock

    clock = time.perf_counter()
    views = sorted((out / "calibration").glob("view_*.png"))
    cal = calibrate_files(views, BOARD, SQUARE, plane=out / "calibration" / "plane.png")
    cal.save(out / "cal.json")
    times["calibrate"] = time.perf_counter() - clock
    scale = calib.Calibration.from_dict(cal.to_dict())
    mmpp = float(np.linalg.norm(scale.to_plane([[W / 2 + 1, H / 2]]) - scale.to_plane([[W / 2, H / 2]])))
    echo(f"Calibration: RMS reprojection {cal.rms:.3f} px over {len(views)} views; fx = {cal.camera_matrix[0, 0]:.1f} "
         f"(exact {K[0, 0]:.1f}), k1 = {cal.dist_coeffs[0]:+.4f} (exact {DIST[0]:+.4f}); "
         f"scale {mmpp:.5f} mm/px (exact {Z_PLANE / K[0, 0]:.5f})")

    cfg_path = write_config(out, out / "frames", scene["area"])
    cfg = read_config(cfg_path)
    clock = time.perf_counter()
    tr = run(cfg, overwrite=True, progress=progress)
    times["track"] = time.perf_counter() - clock
    data = load_run(cfg["out"])
    echo(f"Tracked {len(tr)} frames (CSM search + IC-GN refinement): {tr.grid_shape[0]}x{tr.grid_shape[1]} grid, "
         f"{int(tr.valid[-1].sum())}/{int(tr.active.sum())} points valid in the last frame, "
         f"{int(tr.updated.sum())} base updates ({times['track']:.1f} s). Configuration: {cfg_path}")

    report_path = None
    if report:
        clock = time.perf_counter()
        report_path = write_report(data, out / "report", progress=progress)
        times["report"] = time.perf_counter() - clock

    exact, measured = scene["exact"], data.gauges
    picks = sorted({frames // 2, (3 * frames) // 4, frames - 1})
    echo("")
    echo("Gauge readings, measured vs exact (µε):")
    head = f"{'gauge':<10}{'type':<14}" + "".join(f"{f'frame {t}':>22}" for t in picks) + f"{'max |err|':>11}"
    echo(head)
    echo(f"{'':<24}" + "".join(f"{'exact':>8}{'meas.':>8}{'err':>6}" for _ in picks) + f"{'(all)':>11}")
    for g in GAUGES_PX:
        name = g["name"]
        e, m = exact[name] * 1e6, measured[name] * 1e6
        err = np.abs(m - e)[data.gauge_valid[name]]
        cells = "".join(f"{e[t]:>8.0f}{m[t]:>8.0f}{m[t] - e[t]:>6.0f}" for t in picks)
        echo(f"{name:<10}{g['type']:<14}{cells}{err.max():>11.0f}")
    echo("")
    echo(f"Results file: {cfg['out']}")
    if report_path is not None:
        echo(f"Report: {report_path}")
    echo("Steps (s): " + ", ".join(f"{k} {v:.1f}" for k, v in times.items()))
    return {"exact": exact, "measured": measured, "valid": data.gauge_valid, "rms_cal": cal.rms,
            "paths": {"results": cfg["out"], "report": None if report_path is None else str(report_path),
                      "config": str(cfg_path)}, "times": times}


def calibrate_files(paths, board, square, plane=None):
    """Calibration from image files (and the plane scale from one view on the specimen plane)."""
    cal = calibrate([read_grey(str(p)) for p in paths], board=board, square=square)
    if plane is not None:
        cal.set_plane(read_grey(str(plane)), board, square)
    return cal
