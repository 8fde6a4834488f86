#!/usr/bin/env python3
"""Tracking a 24 Mpx sequence on a Dask cluster against a local run (bench/results/cluster.md).

A 10-frame 8-bit speckle sequence of 4000 x 6000 px (uniaxial strain ramp to 0.45 % with a drift
of 7 px, rendered by optistrain.synthetic) is written once as uncompressed TIFFs to a folder
(default /tmp/optistrain-bench-cluster-24mpx, reused when complete). The folder is tracked with
the default settings (64 px blocks, step 32, search +-4: 22 878 points per frame) by

* ``local x1``: optistrain.track(folder, threads=1) on this machine;
* ``local x2``: threads=2;
* ``cluster 1x1``: a LocalCluster of 1 worker process x 1 thread, ``client=`` (default tiles);
* ``cluster 2x1``: 2 worker processes x 1 thread.

The workers read the TIFFs themselves. The four are run in turn, `--repeats` times, so that a
change of the machine's load hits all of them; the table gives medians of the wall time, the
CPU time of the client process and of the worker processes (psutil), and the cluster runs'
split per frame from ``Track.timing``. Every run's displacements are compared with the first
local run's (they must be identical: the check is part of the benchmark).

The raw records of every run go to bench/results/cluster.json.

Usage: ``python bench/bench_cluster.py [--repeats 3] [--frames 10] [--shape 4000 6000]``
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import tifffile
from distributed import Client, LocalCluster

import optistrain
from optistrain import synthetic

RESULTS = Path(__file__).resolve().parent / "results"


def frames_folder(folder: Path, shape: tuple[int, int], count: int) -> Path:
    """The sequence as TIFF files in `folder`, rendered unless already there."""
    names = [folder / f"frame_{k:03d}.tif" for k in range(count)]
    if all(p.is_file() for p in names) and tifffile.imread(names[-1]).shape == shape:
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    centre = ((shape[1] - 1) / 2, (shape[0] - 1) / 2)
    fields = [synthetic.uniaxial(0.0005 * k, 0.3, center=centre, translation=(0.8 * k, -0.5 * k))
              for k in range(count)]
    for path, frame in zip(names, synthetic.sequence(shape, fields, noise=1.0, seed=1)):
        tifffile.imwrite(path, frame)
        print(f"rendered {path}", flush=True)
    return folder


def worker_cpu(client) -> float:
    """CPU seconds (user + system) used so far by the cluster's worker processes."""
    times = client.run(lambda: sum(psutil.Process().cpu_times()[:2]))
    return float(sum(times.values()))


def one_run(folder: Path, client, threads: int | None) -> tuple[dict, np.ndarray]:
    before = worker_cpu(client) if client is not None else 0.0
    cpu, clock = time.process_time(), time.perf_counter()
    t = optistrain.track(folder, threads=threads, client=client, progress=False)
    wall, cpu = time.perf_counter() - clock, time.process_time() - cpu
    record = dict(wall=wall, client_cpu=cpu, worker_cpu=(worker_cpu(client) - before) if client is not None else 0.0,
                  frames=len(t), points=len(t.points), **t.timing)
    return record, t.u


def median(records: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in records)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--shape", type=int, nargs=2, default=(4000, 6000), metavar=("ROWS", "COLS"))
    p.add_argument("--folder", default="/tmp/optistrain-bench-cluster-24mpx")
    p.add_argument("--out", default=str(RESULTS / "cluster.md"))
    args = p.parse_args()
    folder = frames_folder(Path(args.folder), tuple(args.shape), args.frames)
    uptime_before = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()

    kw = dict(threads_per_worker=1, processes=True, dashboard_address=":0")
    with LocalCluster(n_workers=1, **kw) as one, Client(one) as c1, LocalCluster(n_workers=2, **kw) as two, \
            Client(two) as c2:
        runs = {"local x1": (None, 1), "local x2": (None, 2), "cluster 1x1": (c1, None), "cluster 2x1": (c2, None)}
        records = {name: [] for name in runs}
        reference = None
        for repeat in range(args.repeats):
            for name, (client, threads) in runs.items():
                record, u = one_run(folder, client, threads)
                if reference is None:
                    reference = u
                if not np.array_equal(u, reference):
                    raise SystemExit(f"{name}: displacements differ from the first local run")
                records[name].append(record)
                print(f"repeat {repeat} {name}: {record['wall']:.1f} s wall, client {record['client_cpu']:.1f} s CPU, "
                      f"workers {record['worker_cpu']:.1f} s CPU", flush=True)
    uptime_after = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    write_report(args, records, uptime_before, uptime_after)


def write_report(args, records: dict, uptime_before: str, uptime_after: str) -> None:
    frames = records["local x1"][0]["frames"]
    points = records["local x1"][0]["points"]
    wall = {name: median(rs, "wall") for name, rs in records.items()}
    lines = [
        "# Tracking on a Dask cluster: 24 Mpx sequence, local against a LocalCluster",
        "",
        f"Command: `python bench/bench_cluster.py --repeats {args.repeats} --frames {args.frames} "
        f"--shape {args.shape[0]} {args.shape[1]}`",
        f"Date: {datetime.datetime.now().isoformat(timespec='seconds')}; machine: {platform.node()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}, optistrain {optistrain.__version__}.",
        f"Load (`uptime`) before: `{uptime_before}`; after: `{uptime_after}`.",
        "",
        f"{frames} frames of {args.shape[0]} x {args.shape[1]} px (uncompressed TIFF, read by the workers in the "
        f"cluster runs), default settings: {points} points per frame. Medians of {args.repeats} runs, taken in turn. "
        "The machine is shared with other sessions (see the load), so wall times are upper bounds; the CPU "
        "columns are the work done. All runs gave identical displacements.",
        "",
        "| run | wall (s) | s/frame | client CPU (s) | worker CPU (s) | tiles/frame |",
        "|---|---|---|---|---|---|",
    ]
    for name, rs in records.items():
        tiles = median(rs, "cluster_tiles") / frames if "cluster_tiles" in rs[0] else 0
        lines.append(f"| {name} | {wall[name]:.1f} | {wall[name] / frames:.2f} | {median(rs, 'client_cpu'):.1f} | "
                     f"{median(rs, 'worker_cpu'):.1f} | {tiles:.0f} |")
    speedup = wall["cluster 1x1"] / wall["cluster 2x1"]
    overhead = wall["cluster 2x1"] / wall["local x2"] - 1
    threads_gain = wall["local x1"] / wall["local x2"]
    cpu = {name: median(rs, "client_cpu") + median(rs, "worker_cpu") for name, rs in records.items()}
    lines += [
        "",
        f"* Speed-up of 2 workers over 1 (x 1 thread), wall: **{speedup:.2f}** (target >= 1.7).",
        f"* Cluster of 2 workers against the local run with threads=2, wall: **{100 * overhead:+.0f} %** "
        f"(target <= 15 %); CPU (client, scheduler and workers against the local process): "
        f"**{100 * (cpu['cluster 2x1'] / cpu['local x2'] - 1):+.0f} %**.",
        f"* Local threads=2 against threads=1, wall: {threads_gain:.2f}.",
    ]
    if threads_gain < 1.5:
        lines.append(f"* These runs got about {threads_gain:.1f} cores' worth of CPU from the shared machine (the gain "
                     "of a second thread): a second worker can gain no more than that here, so the wall-time ratios "
                     "say little about scaling. What holds is the CPU accounting, the split below and the projection "
                     "built from them.")
    lines += [
        "",
        "## Where a cluster frame's time goes (medians, seconds per frame)",
        "",
        "| run | wall | compute (per worker) | frame reads and preparation (per worker) | transfer and scheduling | "
        "client work |",
        "|---|---|---|---|---|---|",
    ]
    split = {}
    for name, workers in (("cluster 1x1", 1), ("cluster 2x1", 2)):
        rs = records[name]
        w = median(rs, "wall") / frames
        compute = median(rs, "cluster_compute") / frames / workers
        prepare = median(rs, "cluster_wait") / frames / workers
        waiting = median(rs, "cluster_wall") / frames
        transfer = max(0.0, waiting - compute - prepare)
        client = w - waiting
        split[name] = (w, compute * workers, prepare * workers, transfer, client)
        lines.append(f"| {name} | {w:.2f} | {compute:.2f} | {prepare:.3f} | {transfer:.3f} | {client:.3f} |")
    _, _, prepare_total, transfer, client = split["cluster 2x1"]
    compute_cpu = median(records["cluster 2x1"], "cluster_compute_cpu") / frames
    lines += [
        "",
        f"The tiles' compute as CPU time (thread time on the workers): {compute_cpu:.2f} s per frame with 2 "
        f"workers, {median(records['cluster 1x1'], 'cluster_compute_cpu') / frames:.2f} s with 1: the work does "
        "not grow with the number of workers; their wall time does when they share the cores with other sessions.",
        "",
        "*compute*: the tiles' matching on the workers (summed over tiles, divided by the workers); *frame reads "
        "and preparation*: tiles waiting for their frames (TIFF read, float32, brightness map; the next frame is "
        "read while the current one is matched, so this is what the prefetch did not hide); *transfer and "
        "scheduling*: the client waiting for a frame's tiles beyond the workers' busy time (task submission, "
        "results, scheduler latency, imbalance); *client work*: everything else the client does per frame "
        "(search centres, outliers, smoothing, filling lost points, base decisions, the texture threshold of a "
        "new base, the results).",
        "",
        "## Projection to N machines (one worker each)",
        "",
        "From the 2-worker split, with the compute as CPU time (a machine of its own per worker): "
        "T(N) = client + transfer + (compute CPU + preparation) / N per frame, taking "
        "transfer and client work as fixed (they do not shrink with N; transfer grows with the number of tiles, "
        "so this is optimistic for large N). Each worker also reads every frame whole, hidden by the prefetch "
        "as long as a read is shorter than a frame's compute share.",
        "",
        "| N | s/frame | speed-up over 1 |",
        "|---|---|---|",
    ]
    t1 = client + transfer + compute_cpu + prepare_total
    for n in (1, 2, 4, 8, 16, 32):
        tn = client + transfer + (compute_cpu + prepare_total) / n
        lines.append(f"| {n} | {tn:.2f} | {t1 / tn:.1f} |")
    lines += ["", f"Limit (N -> infinity): {client + transfer:.2f} s/frame, a speed-up of "
              f"{t1 / max(client + transfer, 1e-9):.0f}.", ""]
    Path(args.out).write_text("\n".join(lines))
    Path(args.out).with_suffix(".json").write_text(json.dumps(records, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
