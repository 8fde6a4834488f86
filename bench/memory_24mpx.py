#!/usr/bin/env python3
"""Peak memory of optistrain.match on a 24 Mpx pair (4000 x 6000 px by default).

The pair (8-bit speckle, noise 1 GL, translation (5.3, -2.7) px) is rendered in a child process and
saved as .npy files; the measurement runs in a fresh child process per strategy, so the rendering
is excluded: the child imports optistrain, loads both images (np.load, no memory map), resets the
kernel's high-water mark to the current RSS (``/proc/self/clear_refs``, so that transient peaks of
the imports do not hide part of the increase), takes the resident-set high-water mark (getrusage
ru_maxrss) as its baseline, runs match() and reports the high-water mark's increase (and the same
from VmHWM in /proc/self/status). That increase is compared with a budget of three times the two
images' float32 size plus the result arrays.

The parent itself stays small (it never holds the images): a child started by vfork/exec
inherits its parent's high-water mark into ru_maxrss.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
SHIFT = (5.3, -2.7)
MIB = 1024.0 * 1024.0


def peak_rss_bytes() -> int:
    """Resident-set high-water mark of this process (ru_maxrss is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def current_rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def vm_hwm_bytes() -> int:
    """VmHWM of /proc/self/status: this address space's RSS high-water mark."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def reset_high_water_mark() -> bool:
    """Reset VmHWM (and so ru_maxrss) to the current RSS; False where the kernel refuses."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


# --------------------------------------------------------------------------
# Child: load, match, measure
# --------------------------------------------------------------------------


def child(folder: Path, strategy: str, block: int, step: int, search: int, threads: int | None) -> dict:
    import optistrain
    from optistrain import synthetic

    ref = np.load(folder / "ref.npy", mmap_mode=None)
    cur = np.load(folder / "cur.npy", mmap_mode=None)
    was_reset = reset_high_water_mark()
    baseline, baseline_now, baseline_hwm = peak_rss_bytes(), current_rss_bytes(), vm_hwm_bytes()
    t0 = time.perf_counter()
    base, _, refine = strategy.partition("+")  # e.g. "propagate+icgn": with IC-GN refinement
    f = optistrain.match(ref, cur, block=block, step=step, search=search, strategy=base, threads=threads,
                         refine=refine or None)
    seconds = time.perf_counter() - t0
    peak, peak_hwm = peak_rss_bytes(), vm_hwm_bytes()

    results = f.points.nbytes + f.u.nbytes + f.score.nbytes + f.status.nbytes
    budget = 3 * 2 * ref.size * 4 + results
    error = np.linalg.norm(f.u - synthetic.truth(synthetic.Translation(*SHIFT), f.points), axis=1)[f.valid]
    return dict(strategy=strategy, shape=list(ref.shape), dtype=str(ref.dtype), block=f.settings["block"],
                step=f.settings["step"], search=search, points=len(f.points), valid=int(f.valid.sum()),
                rms_px=float(np.sqrt(np.mean(error**2))), time_s=seconds,
                hwm_reset=was_reset, baseline_maxrss_mib=baseline / MIB, baseline_rss_mib=baseline_now / MIB,
                peak_maxrss_mib=peak / MIB, match_peak_mib=(peak - baseline) / MIB,
                match_peak_vmhwm_mib=(peak_hwm - baseline_hwm) / MIB, budget_mib=budget / MIB, results_mib=results / MIB,
                images_float32_mib=2 * ref.size * 4 / MIB, fraction_of_budget=(peak - baseline) / budget)


# --------------------------------------------------------------------------
# Parent: render, save, spawn one child per strategy
# --------------------------------------------------------------------------


def render(folder: Path, shape) -> None:
    """Render the pair in a child process (keeps this one small), save it to `folder`."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--render", str(folder), "--shape", *map(str, shape)]
    print(subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout.strip(), flush=True)


def render_here(folder: Path, shape) -> None:
    from optistrain import synthetic

    t0 = time.perf_counter()
    ref, cur = synthetic.pair(shape, field=synthetic.Translation(*SHIFT), noise=1.0, seed=4)
    np.save(folder / "ref.npy", ref)
    np.save(folder / "cur.npy", cur)
    print(f"rendered {shape[0]}x{shape[1]} {ref.dtype} pair in {time.perf_counter() - t0:.1f} s", flush=True)


def measure(folder: Path, strategy: str, args) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(folder), "--strategy", strategy,
           "--block", str(args.block), "--step", str(args.step), "--search", str(args.search)]
    if args.threads:
        cmd += ["--threads", str(args.threads)]
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout  # stderr: shown
    return json.loads(out.strip().splitlines()[-1])


def print_report(rows) -> None:
    r0 = rows[0]
    print(f"\n{r0['shape'][0]}x{r0['shape'][1]} px ({r0['shape'][0] * r0['shape'][1] / 1e6:.0f} Mpx) {r0['dtype']}, "
          f"block {r0['block']} step {r0['step']} search ±{r0['search']}, {r0['points']} points; "
          f"two images as float32: {r0['images_float32_mib']:.0f} MiB")
    head = (f"{'strategy':<15s} {'time s':>7s} {'baseline MiB':>12s} {'peak MiB':>9s} {'match MiB':>10s} "
            f"{'(VmHWM)':>8s} {'budget MiB':>10s} {'of budget':>9s} {'RMS px':>7s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['strategy']:<15s} {r['time_s']:7.2f} {r['baseline_maxrss_mib']:12.0f} {r['peak_maxrss_mib']:9.0f} "
              f"{r['match_peak_mib']:10.0f} {r['match_peak_vmhwm_mib']:8.0f} {r['budget_mib']:10.0f} "
              f"{r['fraction_of_budget']:9.2f} {r['rms_px']:7.4f}")
    reset = "reset to the current RSS" if all(r["hwm_reset"] for r in rows) else "NOT reset (clear_refs refused)"
    print(f"baseline: ru_maxrss after import + np.load, high-water mark {reset}; match MiB: its increase\n"
          "during match() (VmHWM: the same from /proc/self/status); budget: 3 x the two images' float32\n"
          "size + the result arrays.")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--shape", type=int, nargs=2, default=(4000, 6000), metavar=("ROWS", "COLS"))
    p.add_argument("--block", type=int, default=64)
    p.add_argument("--step", type=int, default=32)
    p.add_argument("--search", type=int, default=16)
    p.add_argument("--threads", type=int)
    p.add_argument("--strategies", default="full,propagate,propagate+icgn",
                   help="comma-separated; a '+icgn' suffix adds the IC-GN refinement")
    p.add_argument("--quick", action="store_true", help="CI smoke run: 600x900 px, nothing written")
    p.add_argument("--json", type=Path, help="default bench/results/memory_24mpx.json (not with --quick)")
    p.add_argument("--child", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--render", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--strategy", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        args.shape = (600, 900)
    elif args.json is None:
        args.json = RESULTS / "memory_24mpx.json"
    return args


def main(argv=None):
    args = parse_args(argv)
    if args.render:
        render_here(args.render, tuple(args.shape))
        return 0
    if args.child:
        print(json.dumps(child(args.child, args.strategy, args.block, args.step, args.search, args.threads)))
        return 0
    with tempfile.TemporaryDirectory(prefix="optistrain-mem-") as tmp:
        folder = Path(tmp)
        render(folder, tuple(args.shape))
        rows = [measure(folder, s.strip(), args) for s in args.strategies.split(",") if s.strip()]
    print_report(rows)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
