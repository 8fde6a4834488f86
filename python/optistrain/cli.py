"""Command line: ``optistrain demo`` and ``optistrain match``.

User errors (missing files, bad options) print one line and exit with status 2; ``--verbose``
shows the traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


class UserError(Exception):
    """An error in what the user asked for, reported as one line."""


def read_grey(path: str) -> np.ndarray:
    """Read an 8/16-bit image file as a 2-D grey array (colour: OpenCV's BGR-to-grey weights)."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise UserError(f"no such image file: {path}")
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise UserError(f"cannot read {path} as an image")
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    return img


def cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(out=args.out, size=args.size)
    return 0


def cmd_match(args) -> int:
    from .matching import match

    ref, cur = read_grey(args.ref), read_grey(args.cur)
    try:
        f = match(ref, cur, block=args.block, step=args.step, search=args.search, strategy=args.strategy)
    except (ValueError, TypeError) as exc:
        raise UserError(str(exc)) from exc
    header = "x_px,y_px,ux_px,uy_px,score,status"
    table = np.column_stack([f.points, f.u, f.score, f.status])
    if args.out:
        np.savetxt(args.out, table, delimiter=",", header=header, comments="", fmt="%.6f")
        print(f"{len(f.u)} points ({int(f.valid.sum())} valid) written to {args.out}")
    else:
        np.savetxt(sys.stdout, table, delimiter=",", header=header, comments="", fmt="%.6f")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="optistrain", description=__doc__.splitlines()[0])
    parser.add_argument("--verbose", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="match a synthetic pair with a known field and report the error")
    demo.add_argument("--out", help="folder for the rendered images and the measured field")
    demo.add_argument("--size", type=int, default=1024, help="image side in pixels (default 1024)")
    demo.set_defaults(run=cmd_demo)

    m = sub.add_parser("match", help="displacement field between two images, as CSV")
    m.add_argument("ref", help="reference image file")
    m.add_argument("cur", help="current (deformed) image file")
    m.add_argument("--block", type=int, help="block side, px (default by image size)")
    m.add_argument("--step", type=int, help="grid step, px (default block/2)")
    m.add_argument("--search", type=int, default=16, help="search half-width, px (default 16)")
    m.add_argument("--strategy", choices=("full", "propagate"), default="full")
    m.add_argument("--out", help="CSV file to write (default: standard output)")
    m.set_defaults(run=cmd_match)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except UserError as exc:
        if args.verbose:
            raise
        print(f"optistrain: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
