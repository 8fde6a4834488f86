"""Command line: ``optistrain demo | run | report | export | calibrate | match`` (also
``python -m optistrain``).

The flags of ``run`` come from the option table :data:`optistrain.config.OPTIONS` (the same names
as the TOML configuration keys). User errors (missing files, bad options, invalid configuration)
print one line and exit with status 2; ``--verbose`` shows the traceback.
"""

from __future__ import annotations

import argparse
import sys
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from ..analysis.calibration import calibrate
from ..analysis.matching import MATCH_EXTRA, MATCH_SECTIONS, match
from ..io.export import export_csv, export_vtk
from ..io.frames import FrameError
from ..io.grey import IMAGE_EXTENSIONS, ImageReadError, read_image
from ..settings import OPTION, OPTIONS, SECTIONS
from ..version import __version__
from .cluster import connect
from .demo import run_demo
from .report import write_report
from .run import load_run, roi_mask, run, load_calibration
from .run_many import run_many
from .run_config import GAUGE_KEY, GAUGE_KEYS, PRESETS, ConfigError, read_config, resolve


class UserError(Exception):
    """An error in what the user asked for, reported as one line."""


def read_grey(path: str) -> np.ndarray:
    """An image file as a 2-D grey array (:func:`optistrain.io.grey.read_image`), or a UserError."""
    try:
        return read_image(path)
    except ImageReadError as exc:
        raise UserError(str(exc)) from None


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------

def cmd_demo(args) -> int:
    run_demo(out=args.out, frames=args.frames, progress=not args.quiet)
    return 0


def cmd_match(args) -> int:
    ref, cur = read_grey(args.ref), read_grey(args.cur)
    keys = [o.key for name in MATCH_SECTIONS for o in OPTIONS[name]] + list(MATCH_EXTRA)
    given = {k: getattr(args, k) for k in keys if getattr(args, k, None) is not None}
    calibration = load_calibration({"calibration": args.calibration, "scale": None}) if args.calibration else None
    roi = roi_mask(args.roi, ref.shape) if args.roi is not None else None
    with _client(args) as client:
        f = match(ref, cur, PRESETS[args.preset or "default"](), roi=roi, calibration=calibration, client=client,
                  tiles=args.tiles, **given)
    refine = f.settings["refine"]
    header = "x_px,y_px,ux_px,uy_px,score,status"
    table = np.column_stack([f.points, f.u, f.score, f.status])
    if refine is not None:  # the shape-function gradient and the IC-GN diagnostics per point
        header += ",dux_dx,dux_dy,duy_dx,duy_dy,iterations,zncc"
        table = np.column_stack([table, f.gradient.reshape(-1, 4), f.iterations, f.zncc])
    if args.out:
        np.savetxt(args.out, table, delimiter=",", header=header, comments="", fmt="%.6f")
        print(f"{len(f.u)} points ({int(f.valid.sum())} valid) written to {args.out}")
    else:
        np.savetxt(sys.stdout, table, delimiter=",", header=header, comments="", fmt="%.6f")
    return 0


def _board(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"board must be COLSxROWS inner corners, e.g. 9x6, got {text!r}") from None
    if cols < 3 or rows < 3:
        raise argparse.ArgumentTypeError(f"board needs at least 3x3 inner corners (OpenCV's limit), got {text!r}")
    return cols, rows


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return v


def cmd_calibrate(args) -> int:
    files = []
    for item in args.images:
        p = Path(item)
        if p.is_dir():
            files += sorted(str(f) for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS)
        else:
            files.append(item)
    if not files:
        raise UserError("no calibration images given")
    images = [read_grey(f) for f in files]
    cal = calibrate(images, board=args.board, square=args.square)
    if args.plane:
        cal.set_plane(read_grey(args.plane), args.board, args.square)
    elif args.scale:
        cal.set_scale(args.scale)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise UserError(f"{out} exists; pass --overwrite to replace it")
    cal.save(out)
    fx, fy = cal.camera_matrix[0, 0], cal.camera_matrix[1, 1]
    print(f"{len(cal.per_view_errors)} views, RMS reprojection error {cal.rms:.3f} px "
          f"(worst view {cal.per_view_errors.max():.3f} px); fx = {fx:.1f}, fy = {fy:.1f} px; "
          f"distortion {np.round(cal.dist_coeffs, 5).tolist()}; units {cal.units}")
    print(f"calibration written to {out}")
    return 0


def _client(args):
    """The Dask client of ``--scheduler`` (a context), or none."""
    return connect(args.scheduler) if args.scheduler else nullcontext(None)


def config_from_args(args, config: str | None = None) -> dict:
    """The resolved configuration of a ``run`` command line: `config` (a TOML file or a results
    file, default the first positional one) with the flags on top."""
    if config is None and getattr(args, "config", None):
        config = args.config[0] if isinstance(args.config, list) else args.config
    given = {key: getattr(args, key) for key in OPTION if getattr(args, key, None) is not None}
    if args.preset is not None:
        given["preset"] = args.preset
    if args.gauge:
        given["gauges"] = [_parse_gauge(text) for text in args.gauge]
    if config:
        cfg = read_config(config)
        if given:
            merged = dict(cfg)
            merged.update(given)
            cfg = resolve(merged)
        return cfg
    if "images" not in given:
        raise ConfigError("give a configuration file (optistrain run CONFIG.toml) or --images")
    return resolve(given)


def _parse_gauge(text: str) -> dict:
    """``--gauge "name=E1 type=extensometer a=10,20 b=60,20"`` -> a gauges table."""
    out = {}
    for item in text.replace(";", " ").split():
        if "=" not in item:
            raise ConfigError(f"--gauge: expected key=value items ({', '.join(GAUGE_KEY)}), got {item!r}")
        key, value = item.split("=", 1)
        opt = GAUGE_KEY.get(key)
        if opt is None:
            out[key] = value  # reported as unknown by the validation
        elif opt.kind == "point":
            try:
                out[key] = [float(v) for v in value.split(",")]
            except ValueError:
                raise ConfigError(f"--gauge {key} must be two numbers x,y, got {value!r}") from None
        elif opt.kind in ("float", "int"):
            try:
                out[key] = int(value) if opt.kind == "int" else float(value)
            except ValueError:
                raise ConfigError(f"--gauge {key} must be {opt.allowed()}, got {value!r}") from None
        else:
            out[key] = value
    return out


def cmd_run(args) -> int:
    if len(args.config) > 1:
        return _run_several(args)
    cfg = config_from_args(args, args.config[0] if args.config else None)
    with _client(args) as client:
        tr = run(cfg, resume=args.resume, overwrite=args.overwrite, progress=not args.quiet, client=client,
                 tiles=args.tiles)
    print(f"{len(tr)} frames tracked ({tr.grid_shape[0]}x{tr.grid_shape[1]} grid, "
          f"{int(tr.valid[-1].sum())}/{int(tr.active.sum())} points valid in the last frame); "
          f"results written to {cfg['out']}")
    if cfg["gauges"]:
        data = load_run(cfg["out"])
        last = ", ".join(f"{k} {v[-1] * 1e6:.0f}" for k, v in data.gauges.items())
        print(f"gauges in the last frame (µε): {last}")
    return 0


def _run_several(args) -> int:
    """Several configurations: one task each on ``--scheduler``'s cluster, else one after the other
    here. Exit status: the number of runs that failed (at most 100)."""
    if args.tiles is not None:
        raise UserError("--tiles splits the frames of one run; with several configurations each run is one task")
    if args.out is not None:
        raise UserError("--out names one results file; with several configurations each writes its own (set out "
                        "in each)")
    configs = [config_from_args(args, path) for path in args.config]
    names = list(args.config)
    if args.scheduler:
        with _client(args) as client:
            outcomes = run_many(configs, client, resume=args.resume, overwrite=args.overwrite, progress=not args.quiet,
                                names=names)
        failed = [(o.name, o.error) for o in outcomes if not o.ok]
    else:
        failed = []
        for name, cfg in zip(names, configs):
            try:
                run(cfg, resume=args.resume, overwrite=args.overwrite, progress=not args.quiet)
                print(f"{name}: results written to {cfg['out']}")
            except (FrameError, ValueError, TypeError, OSError) as exc:
                failed.append((name, str(exc)))
                print(f"{name}: failed: {exc}", file=sys.stderr)
    print(f"{len(configs)} runs, {len(configs) - len(failed)} succeeded, {len(failed)} failed"
          + "".join(f"\n  {name}: {error}" for name, error in failed))
    return min(len(failed), 100)


def cmd_report(args) -> int:
    data = load_run(args.results)
    out = Path(args.out) if args.out else Path(args.results).with_suffix("").parent / (
        Path(args.results).stem + "_report")
    page = write_report(data, out, frames=args.frame, animate=args.animate, colormap=args.colormap,
                        progress=not args.quiet)
    print(f"report written to {page}")
    return 0


def cmd_export(args) -> int:
    data = load_run(args.results)
    out = Path(args.out) if args.out else Path(args.results).parent / (Path(args.results).stem + f"_{args.format}")
    files = export_csv(data, out) if args.format == "csv" else export_vtk(data, out)
    print(f"{len(files)} files written to {out}")
    return 0


# ---------------------------------------------------------------------------------------------
# Parser
# ---------------------------------------------------------------------------------------------

def _flag_type(opt):
    return {"int": int, "float": float}.get(opt.kind, str)


def _add_option(group, o, required_ok: bool = True) -> None:
    """The flag of one option of the settings model, with its help, allowed values and default."""
    help_text = f"{o.help}; {o.allowed()}" + (f", {o.unit}" if o.unit else "") + f" (default: {o.describe_default()})"
    help_text = help_text.replace("%", "%%")
    if o.kind == "bool":
        group.add_argument(o.flag, dest=o.key, action=argparse.BooleanOptionalAction, default=None, help=help_text)
    elif o.kind == "roi":
        group.add_argument(o.flag, dest=o.key, type=_roi_arg, metavar="X0,Y0,X1,Y1|MASK", help=help_text)
    else:
        group.add_argument(o.flag, dest=o.key, type=_flag_type(o), metavar=o.kind.upper(), help=help_text)


def _add_settings_options(p: argparse.ArgumentParser, sections, extra=()) -> None:
    """One flag per option of the settings model's `sections` (and the options named in `extra`)."""
    p.add_argument("--preset", choices=tuple(PRESETS), default=None,
                   help="the settings the other options override: 'default' (the best measured choice) or "
                        "'paper' (the paper's method exactly)")
    for name in sections:
        group = p.add_argument_group(f"{name} options ({SECTIONS[name].__doc__.splitlines()[0].rstrip('.')})")
        for o in OPTIONS[name]:
            if o.kind == "gauges":
                keys = ", ".join(g.key for g in GAUGE_KEYS)
                group.add_argument("--gauge", action="append", metavar="'name=E1 type=extensometer a=X,Y b=X,Y'",
                                   help=f"a virtual gauge, as key=value items ({keys}); repeat for more")
                continue
            _add_option(group, o)
    if extra:
        group = p.add_argument_group("execution")
        for key in extra:
            _add_option(group, OPTION[key])


def _add_cluster_options(p: argparse.ArgumentParser, what: str) -> None:
    group = p.add_argument_group("cluster (Dask)")
    group.add_argument("--scheduler", metavar="ADDRESS|local:N",
                       help=f"run on a Dask cluster: a scheduler's address (tcp://host:8786; every machine must see "
                            f"the files at the same paths) or local:N for N worker processes here; {what}; "
                            f"the results are the same as without it")
    group.add_argument("--tiles", type=_positive_int, metavar="N", help="tiles per frame or pair on the cluster "
                                                              "(default: 4 per worker thread)")


def _roi_arg(text: str):
    parts = text.split(",")
    if len(parts) == 4:
        try:
            return [float(v) for v in parts]
        except ValueError:
            pass
    return text


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="optistrain", description="Displacement and strain fields of strength "
                                     "tests from camera images, by block matching.")
    parser.add_argument("--verbose", action="store_true", help="show tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"optistrain {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser("demo", help="render a synthetic tensile test and run the whole pipeline on it")
    demo.add_argument("--out", help="folder for everything the demo writes (default ./optistrain-demo)")
    demo.add_argument("--frames", type=int, default=32, help="frames of the test (default 32)")
    demo.add_argument("--quiet", action="store_true", help="no progress bars")
    demo.set_defaults(run=cmd_demo)

    cal = sub.add_parser("calibrate", help="camera calibration (Zhang) from chessboard images, as JSON")
    cal.add_argument("images", nargs="+", help="chessboard image files (or folders of them)")
    cal.add_argument("--board", type=_board, default=(9, 6), help="inner corners per row x per column (default 9x6)")
    cal.add_argument("--square", type=_positive, default=5.0, help="square size, mm (default 5)")
    cal.add_argument("--plane", help="a view of the board lying on the specimen plane: sets the mm scale")
    cal.add_argument("--scale", type=_positive, help="known mm per pixel instead of --plane")
    cal.add_argument("--out", default="cal.json", help="calibration file to write (default cal.json)")
    cal.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    cal.set_defaults(run=cmd_calibrate)

    run = sub.add_parser("run", help="track a sequence into a results file (from a TOML configuration or flags)")
    run.add_argument("config", nargs="*", help="TOML configuration file, or a results file to repeat its run; "
                     "several: one run each (exit status: how many failed)")
    _add_settings_options(run, tuple(SECTIONS))
    _add_cluster_options(run, "with one configuration, each frame's points are matched in tiles on the cluster; "
                              "with several, each run is one task")
    run.add_argument("--resume", action="store_true", help="continue the run stored in the results file")
    run.add_argument("--overwrite", action="store_true", help="replace an existing results file")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(run=cmd_run)

    rep = sub.add_parser("report", help="figures and an HTML page from a results file")
    rep.add_argument("results", help="results file (.h5) written by optistrain run")
    rep.add_argument("--out", help="report folder (default RESULTS_report beside the results file)")
    rep.add_argument("--frame", type=int, nargs="+", metavar="FRAME",
                     help="frames whose strain maps are shown (default: a third, two thirds and the end of the test)")
    rep.add_argument("--animate", choices=("none", "gif", "mp4"), default="gif",
                     help="animation of the von Mises strain map over the sequence (default gif)")
    rep.add_argument("--colormap", default="uniform", metavar="NAME",
                     help="'uniform' (default): perceptually uniform maps, viridis for magnitudes, cividis for the "
                          "quality, cool-warm centred on zero for signed values; 'jet' or any matplotlib colour map "
                          "name: that map for every map, over the data's range")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    rep.set_defaults(run=cmd_report)

    exp = sub.add_parser("export", help="export a results file as CSV tables or VTK files (ParaView)")
    exp.add_argument("results", help="results file (.h5) written by optistrain run")
    exp.add_argument("--format", choices=("csv", "vtk"), required=True, help="csv tables or vtk (one .vtu per frame)")
    exp.add_argument("--out", help="output folder (default RESULTS_csv or RESULTS_vtk)")
    exp.set_defaults(run=cmd_export)

    m = sub.add_parser("match", help="displacement field between two images, as CSV")
    m.add_argument("ref", help="reference image file")
    m.add_argument("cur", help="current (deformed) image file")
    m.add_argument("--roi", type=_roi_arg, metavar="X0,Y0,X1,Y1|MASK",
                   help="region of interest: [x0, y0, x1, y1] px or the path of a mask image (non-zero = inside)")
    m.add_argument("--calibration", help="calibration JSON written by 'optistrain calibrate' (undistortion)")
    _add_settings_options(m, MATCH_SECTIONS, MATCH_EXTRA)
    _add_cluster_options(m, "the full search runs in tiles of the point grid on the cluster")
    m.add_argument("--out", help="CSV file to write (default: standard output)")
    m.set_defaults(run=cmd_match)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (UserError, FrameError, ValueError, TypeError, FileNotFoundError, FileExistsError, PermissionError,
            IsADirectoryError, OSError) as exc:
        if args.verbose:
            raise
        print(f"optistrain: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("optistrain: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
