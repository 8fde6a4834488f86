#!/usr/bin/env python3
"""Long-sequence tracking: drift of the base-image policies, and speed with its time split.

1. Drift (exact ground truth from optistrain.synthetic, 256 x 256, noise sigma 1 GL, block 32,
   step 16, search ±4):
   * tensile: 200 frames, uniaxial strain ramp to 2 % (Poisson 0.3) about the centre plus a rigid
     drift of (12, 16) px (20 px);
   * translation: 300 frames at (0.3, 0) px/frame (90 px in all).
   For each policy ("first", "previous", every=10, every=25, displacement 5 px, "auto"): RMS error
   over the valid points at the final frame and its maximum over all frames, and the number of
   base updates.
2. Speed: frames/s at 4 Mpx (2048 x 2048) and 24 Mpx (6000 x 4000) on 8-bit TIFF stacks written
   to a temporary folder (block 32, step 16, search ±4, results written to an HDF5 file), with the
   time split into reading, matching and writing, and the resident memory (VmRSS) sampled after
   every frame: its growth over the run shows whether memory stays flat with sequence length.
3. Pipeline (``--sections pipeline``): a 24 Mpx (6000 x 4000) 8-bit TIFF stack tracked with the
   default settings (the default block for that size), CSM and ``refine="icgn"`` (each with
   ``icgn_start`` "search" and the default "prediction"), with the frame
   read-ahead on and off (``sequence.READ_AHEAD``; results compared bit for bit): frames/s, CPU
   time per frame and the median per-frame split of ``Track.timing["frames"]`` (read, match,
   refine, post-processing, write).
4. Memory (``--sections memory``): VmRSS and VmHWM after frames 10 and 200 of a 200-frame run on a
   folder of files that repeat 3 rendered frames (CSM: 2048 x 2048, IC-GN: 1024 x 1024; with
   ``--memory-24mpx`` both on 6000 x 4000 frames, in a section of its own).

Run ``python bench/bench_track.py [--quick] [--sections drift,speed,pipeline,memory]``; results go to
bench/results/track.md (a run of some sections replaces only those sections there).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tifffile

import optistrain
from optistrain import synthetic

SHAPE = (256, 256)
POLICIES = [("first", {"update": "first"}), ("previous", {"update": "previous"}),
            ("every=10", {"update": 10}), ("every=25", {"update": 25}),
            ("displacement 5 px", {"update": "displacement", "max_displacement": 5.0}),
            ("auto", {"update": "auto"})]


def tensile(frames: int):
    c = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    return [synthetic.uniaxial(0.02 * k / (frames - 1), 0.3, center=c,
                               translation=(12.0 * k / (frames - 1), 16.0 * k / (frames - 1)))
            for k in range(frames)]


def translation(frames: int):
    return [synthetic.Translation(0.3 * k, 0.0) for k in range(frames)]


def rss_mib(field: str = "VmRSS") -> float:
    """A memory figure of this process from /proc/self/status (VmRSS: resident now; VmHWM: its peak), MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def drift(name: str, fields, extra=None) -> list[str]:
    frames = list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3))
    lines = [f"### {name}: {len(frames)} frames\n", "| policy | final RMS (px) | max RMS over frames (px) | "
             "final mean error (x, y) px | valid at end | base updates | s |", "|---|---|---|---|---|---|---|"]
    for label, options in POLICIES + (extra or []):
        t0 = time.perf_counter()
        t = optistrain.track(frames, block=32, step=16, search=4, progress=False, **options)
        secs = time.perf_counter() - t0
        truth = np.stack([synthetic.truth(f, t.points) for f in fields])
        err = t.u - truth
        per_frame = [float(np.sqrt(np.mean(np.sum(err[k][t.valid[k]] ** 2, axis=1)))) for k in range(1, len(t))]
        bias = err[-1][t.valid[-1]].mean(axis=0)
        lines.append(f"| {label} | {per_frame[-1]:.4f} | {max(per_frame):.4f} | ({bias[0]:+.4f}, {bias[1]:+.4f}) | "
                     f"{int(t.valid[-1].sum())}/{t.valid.shape[1]} | {int(t.updated.sum())} | {secs:.1f} |")
        print(lines[-1], flush=True)
    return lines + [""]


def speed(shape, frames: int, folder: Path) -> list[str]:
    rows, cols = shape
    pad = 2 * frames + 8
    pattern = synthetic.speckle_pattern((rows + pad, cols + pad), seed=1)
    t0 = time.perf_counter()
    big = synthetic.render(pattern, (rows + pad, cols + pad), noise=1.0, seed=2)
    render_s = time.perf_counter() - t0
    stack = folder / f"stack_{rows}x{cols}.tif"
    with tifffile.TiffWriter(stack) as tif:
        for k in range(frames):   # a rigid motion of (1, 1) px/frame: integer crops of one render
            tif.write(np.ascontiguousarray(big[pad - k - 4: pad - k - 4 + rows, pad - k - 4: pad - k - 4 + cols]))
    del big
    rss = []
    out = folder / f"run_{rows}x{cols}.h5"
    t0 = time.perf_counter()
    t = optistrain.track(stack, block=32, step=16, search=4, update="auto", out=out, overwrite=True, progress=False,
                         callback=lambda i, f: rss.append(rss_mib()))
    wall = time.perf_counter() - t0
    tm = t.timing
    err = t.u[-1] - (frames - 1)
    ok = t.valid[-1]
    mpx = rows * cols / 1e6
    return [f"| {cols} x {rows} ({mpx:.0f} Mpx) | {len(t.points)} | {frames} | {frames / wall:.2f} | "
            f"{tm['read']:.1f} / {tm['match']:.1f} / {tm['post']:.1f} / {tm['write']:.2f} | {rss[1]:.0f} -> {rss[-1]:.0f} | "
            f"{np.sqrt(np.mean(np.sum(err[ok] ** 2, 1))):.4f} | (render {render_s:.0f} s, untimed) |"]


def rendered_frames(shape, shifts, seed=1):
    """8-bit frames of one speckle render under integer rigid shifts (px, both axes)."""
    rows, cols = shape
    pad = max(shifts) + 8
    big = synthetic.render(synthetic.speckle_pattern((rows + pad, cols + pad), seed=seed), (rows + pad, cols + pad),
                           noise=1.0, seed=seed + 1)
    for k in shifts:
        yield np.ascontiguousarray(big[pad - k - 4: pad - k - 4 + rows, pad - k - 4: pad - k - 4 + cols])


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def timed_track(frames, **options):
    """track() with wall and CPU (process) seconds."""
    w0, c0 = time.perf_counter(), time.process_time()
    t = optistrain.track(frames, progress=False, **options)
    return t, time.perf_counter() - w0, time.process_time() - c0


def pipeline(folder: Path, frames: int, repeats: int) -> list[str]:
    """24 Mpx, default settings: speed and split, read-ahead on and off, CSM and IC-GN."""
    from optistrain.analysis.tracking import sequence

    stack = folder / "stack_24mpx.tif"
    with tifffile.TiffWriter(stack) as tif:
        for frame in rendered_frames((4000, 6000), list(range(frames))):
            tif.write(frame)
    lines = [f"Run {time.strftime('%Y-%m-%d %H:%M')}: {frames} frames of 6000 x 4000 px (8-bit TIFF stack, rigid motion 1 px/frame), default settings, "
             f"results to HDF5; medians of {repeats} runs, taken in turn. Split: median seconds per frame over "
             "frames 1.. of `Track.timing[\"frames\"]`; *read* runs in the read-ahead thread (overlapping the "
             "matching) when read-ahead is on, *wait* is the part the loop waited for. Load before: "
             f"`{uptime()}`.", "",
             "| refine | read-ahead | points | s/frame (wall) | frames/s | CPU s/frame | read | wait | match | refine | "
             "post | write |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for refine, extra in ((None, {"icgn_start": "search"}), (None, {}), ("icgn", {"icgn_start": "search"}), ("icgn", {})):
        runs, first = {True: [], False: []}, None
        label = refine or "none (CSM)"
        if extra:
            label += f" (icgn_start {extra['icgn_start']})"
        for _ in range(repeats):
            for ahead in (True, False):
                sequence.READ_AHEAD = ahead
                t, wall, cpu = timed_track(stack, refine=refine, out=folder / "run.h5", overwrite=True, **extra)
                u = np.asarray(t.u)
                if first is None:
                    first = u
                elif not np.array_equal(u, first):
                    raise AssertionError(f"refine={refine}, read-ahead {ahead}: displacements differ between runs")
                runs[ahead].append((wall, cpu, t.timing))
        sequence.READ_AHEAD = None   # back to the default
        for ahead in (True, False):
            rs = runs[ahead]
            wall = float(np.median([r[0] for r in rs])) / frames
            cpu = float(np.median([r[1] for r in rs])) / frames
            split = np.median(np.stack([r[2]["frames"][1:] for r in rs]), axis=(0, 1))
            wait = float(np.median([r[2]["read_wait"] for r in rs])) / (frames - 1)
            read, match, ref, post, write = split
            lines.append(f"| {label} | {'on' if ahead else 'off'} | {len(t.points)} | {wall:.2f} | "
                         f"{1 / wall:.2f} | {cpu:.2f} | {read:.3f} | {wait:.3f} | {match:.3f} | {ref:.3f} | "
                         f"{post:.3f} | {write:.3f} |")
            print(lines[-1], flush=True)
    lines += ["", f"Load after: `{uptime()}`. All runs of each row pair gave identical displacements.", ""]
    return lines


MEMORY_CASES = (((2048, 2048), None), ((1024, 1024), "icgn"))
MEMORY_CASES_24MPX = (((4000, 6000), None), ((4000, 6000), "icgn"))


def memory(folder: Path, frames: int, cases=MEMORY_CASES) -> list[str]:
    """VmRSS / VmHWM after frames 10 and `frames` of a long run (files repeating 3 rendered frames)
    for each (shape, refine) of `cases`: by default CSM on 2048 x 2048 frames, IC-GN on 1024 x 1024
    ones (its frames take longer); MEMORY_CASES_24MPX: both on 6000 x 4000 frames."""
    lines = [f"Run {time.strftime('%Y-%m-%d %H:%M')}: {frames} frames (a folder of files repeating 3 rendered frames, rigid shifts 0 1 2 1 0 ... px), "
             "default settings, results to HDF5, read-ahead as by default (`sequence.READ_AHEAD`: off where the "
             "matching takes every core); memory of the whole process (MiB), the peak "
             "(VmHWM) reset before each run (`/proc/self/clear_refs`). Load before: " f"`{uptime()}`.", "",
             "| frame | refine | points | VmRSS after frame 10 | after frame {0} | growth | VmHWM after frame 10 | "
             "after frame {0} | growth | s/frame |".format(frames), "|---|---|---|---|---|---|---|---|---|---|"]
    for shape, refine in cases:
        distinct = [folder / f"distinct_{shape[0]}_{k}.tif" for k in range(3)]
        if not distinct[0].exists():  # rendered once per shape
            for path, frame in zip(distinct, rendered_frames(shape, [0, 1, 2], seed=7)):
                tifffile.imwrite(path, frame)
        seq = folder / f"long_{shape[0]}_{refine}"
        seq.mkdir(exist_ok=True)
        for k in range(frames):  # shifts 0 1 2 1 0 1 2 1 ...: small frame-to-frame motion
            os.symlink(distinct[(0, 1, 2, 1)[k % 4]], seq / f"frame_{k:05d}.tif")
        samples = {}

        def sample(i, f):
            if i + 1 in (10, frames):
                samples[i + 1] = (rss_mib("VmRSS"), rss_mib("VmHWM"))
        Path("/proc/self/clear_refs").write_text("5")  # VmHWM := VmRSS now
        t, wall, cpu = timed_track(seq, refine=refine, out=folder / "long.h5", overwrite=True, callback=sample)
        (r10, h10), (r_end, h_end) = samples[10], samples[frames]
        lines.append(f"| {shape[1]} x {shape[0]} | {refine or 'none (CSM)'} | {len(t.points)} | {r10:.0f} | "
                     f"{r_end:.0f} | {100 * (r_end / r10 - 1):+.1f} % | {h10:.0f} | {h_end:.0f} | "
                     f"{100 * (h_end / h10 - 1):+.1f} % | {wall / frames:.2f} |")
        print(lines[-1], flush=True)
    return lines + ["", f"Load after: `{uptime()}`.", ""]


def merged(path: Path, text: str, partial: bool) -> str:
    """`text`'s sections ("## " headings) in place of the same sections of the file at `path`; with
    `partial` (some sections run) the file keeps its heading (machine and date of its full run)."""
    if not path.exists():
        return text

    def sections(t):
        head, *rest = t.split("\n## ")
        return head, {s.split("\n", 1)[0]: "## " + s for s in rest}
    old_head, old = sections(path.read_text())
    new_head, new = sections(text)
    keys = list(old) + [k for k in new if k not in old]
    body = [new.get(k, old.get(k)).rstrip("\n") + "\n" for k in keys]
    return (old_head if partial else new_head).rstrip("\n") + "\n\n" + "\n".join(body)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="shorter sequences (for a smoke test)")
    parser.add_argument("--no-speed", action="store_true")
    parser.add_argument("--sections", default="drift,speed,pipeline,memory",
                        help="comma-separated: drift, speed, pipeline, memory (default all)")
    parser.add_argument("--frames", type=int, default=12, help="frames of the 24 Mpx pipeline runs")
    parser.add_argument("--repeats", type=int, default=2, help="runs of each pipeline case")
    parser.add_argument("--long", type=int, default=200, help="frames of the memory run")
    parser.add_argument("--memory-24mpx", action="store_true",
                        help="the memory section on 6000 x 4000 frames (CSM and IC-GN) instead of 2048^2 / 1024^2")
    args = parser.parse_args()
    chosen = set(args.sections.split(","))
    if args.no_speed:
        chosen.discard("speed")
    scale = 4 if args.quick else 1
    lines = ["# Tracking benchmark (bench/bench_track.py)", "",
             f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
             f"{platform.python_version()}, optistrain {optistrain.__version__}; "
             f"{time.strftime('%Y-%m-%d %H:%M')}. Wall times on a shared machine are upper bounds.", "",
             ]
    if "drift" in chosen:
        lines += ["## Drift of the base-image policies (256 x 256, noise 1 GL, block 32, step 16, search ±4)", ""]
        lines += drift("tensile: strain ramp to 2 % + 20 px drift", tensile(200 // scale),
                       [("auto, smooth=1.0", {"update": "auto", "smooth": 1.0})])
        lines += drift("translation: 0.3 px/frame", translation(300 // scale))
    if "pipeline" in chosen:
        with tempfile.TemporaryDirectory() as tmp:
            lines += ["## Pipeline at 24 Mpx: read-ahead and the time split (default settings)", ""]
            lines += pipeline(Path(tmp), max(3, args.frames // scale), max(1, args.repeats // scale))
    if "memory" in chosen:
        with tempfile.TemporaryDirectory() as tmp:
            lines += ["## Memory over a long run" + (" at 24 Mpx" if args.memory_24mpx else ""), ""]
            lines += memory(Path(tmp), max(20, args.long // scale),
                            MEMORY_CASES_24MPX if args.memory_24mpx else MEMORY_CASES)
    if "speed" in chosen:
        lines += ["## Speed (block 32, step 16, search ±4, update auto, 8-bit TIFF stack -> HDF5)", "",
                  "| frame | points | frames | frames/s | read / match / post / write (s) | VmRSS MiB (frame 1 -> last) | "
                  "final RMS (px) | note |", "|---|---|---|---|---|---|---|---|"]
        with tempfile.TemporaryDirectory() as tmp:
            for shape, frames in (((2048, 2048), 24 // scale), ((4000, 6000), 8 // max(1, scale // 2))):
                lines += speed(shape, frames, Path(tmp))
                print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if not args.quick:
        path = Path(__file__).with_name("results").joinpath("track.md")
        partial = chosen != {"drift", "speed", "pipeline", "memory"} or args.memory_24mpx
        path.write_text(merged(path, text, partial=partial))
    print(text)


if __name__ == "__main__":
    sys.exit(main())
