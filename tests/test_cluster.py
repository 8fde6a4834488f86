"""Runs, sequences and large pairs on a real Dask cluster (distributed.LocalCluster, two worker
processes of one thread): the same results as a local run, bit for bit, also when a worker is
killed mid-run or the client is killed and the run resumed."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import optistrain
from optistrain import Calibration, FrameError, Settings, synthetic
from optistrain.app.cli import main
from optistrain.app.run import run
from optistrain.app.run_config import read_config
from optistrain.analysis.distributed import frame_cache, pair_refine
from optistrain.analysis.distributed.pair_refine import refine_in_tiles
from optistrain.analysis.grid import block_grid
from optistrain.analysis.refinement import refine_settings
from optistrain.native import core, struct_fields, struct_from_fields

from conftest import rms

distributed = pytest.importorskip("distributed")

HELPER = Path(__file__).with_name("track_helper.py")
SHAPE = (160, 192)
CENTRE = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
FIELDS = [synthetic.uniaxial(0.002 * k, 0.3, center=CENTRE, translation=(0.7 * k, -0.45 * k)) for k in range(12)]
TRACK = dict(block=32, step=8, search=4, progress=False)
EVERY = dict(update=4)


@pytest.fixture(scope="module")
def client():
    # dashboard_address ":0", not None: None still binds the scheduler's HTTP routes to port 8787,
    # and another cluster on this machine may hold it (a warning, so an error here)
    with distributed.LocalCluster(processes=True, n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def frames():
    return list(synthetic.sequence(SHAPE, FIELDS, noise=1.0, seed=5))


@pytest.fixture(scope="module")
def folder(tmp_path_factory, frames):
    path = tmp_path_factory.mktemp("cluster_frames")
    for k, frame in enumerate(frames):
        cv2.imwrite(str(path / f"frame_{k:03d}.png"), frame)
    return path


def same_track(a, b) -> None:
    assert len(a) == len(b) and a.complete == b.complete
    for name in ("points", "u", "score", "status", "base", "updated", "active"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.gradient is None) == (b.gradient is None)
    if a.gradient is not None:
        np.testing.assert_array_equal(a.gradient, b.gradient)


def same_field(a, b) -> None:
    for name in ("points", "u", "score", "status", "gradient", "iterations", "zncc"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)


def final_error(t) -> float:
    """RMS error (px) of the last frame's valid points against the exact field."""
    err = t.u[-1] - synthetic.truth(FIELDS[-1], t.points)
    return rms(err[t.valid[-1]])


# -- the settings travel as plain data ------------------------------------------------------------

def test_core_structs_travel_as_plain_fields():
    s = core.MatchSettings()
    s.block, s.search, s.gain, s.subpixel = 24, 7, 1.25, core.Subpixel.gaussian_3point
    fields = struct_fields(s)
    assert all(isinstance(v, (int, float, bool)) for v in fields.values())
    back = struct_from_fields("match", pickle.loads(pickle.dumps(fields)), threads=1)
    assert struct_fields(back) == {**fields, "threads": 1} and back.subpixel == core.Subpixel.gaussian_3point
    r = core.RefineSettings()
    r.shape = core.RefineShape.quadratic
    assert struct_fields(struct_from_fields("refine", struct_fields(r))) == struct_fields(r)
    with pytest.raises(AttributeError):
        struct_from_fields("match", {"no_such_field": 1})


# -- one long sequence: each frame's points in tiles ----------------------------------------------

@pytest.mark.parametrize("case", ["folder", "icgn_roi", "paper_in_memory", "calibrated_folder", "iterator"])
def test_track_on_cluster_is_bitwise_local(client, frames, folder, case):
    """Frames read by the workers (a folder: also undistorted and prefiltered there) or sent by the
    client (a list, an iterator); brightness maps, IC-GN, a region of interest."""
    roi = np.zeros(SHAPE, bool)
    roi[10:150, 20:170] = True
    calibration = Calibration(camera_matrix=np.array([[420.0, 0, 95.5], [0, 420.0, 79.5], [0, 0, 1]]),
                              dist_coeffs=np.array([0.02, 0, 0, 0, 0]))
    source, settings, kw = {
        "folder": (folder, None, dict(tiles=5, update="auto", max_displacement=2.5)),
        "icgn_roi": (folder, None, dict(tiles=3, refine="icgn", roi=roi, **EVERY)),
        "paper_in_memory": (frames, Settings.paper(), dict(update=3)),  # default tiles
        "calibrated_folder": (folder, None, dict(tiles=4, calibration=calibration, prefilter=0.8, **EVERY)),
        "iterator": (None, None, dict(tiles=2, **EVERY)),
    }[case]
    remote_kw = dict(kw)
    local_kw = {k: v for k, v in kw.items() if k != "tiles"}
    local = optistrain.track(iter(frames) if source is None else source, settings, **TRACK, **local_kw)
    remote = optistrain.track(iter(frames) if source is None else source, settings, client=client, **TRACK,
                              **remote_kw)
    same_track(local, remote)
    assert local.updated.any()  # base updates happened, so the workers' base images changed
    # 1.5 x the errors measured (px): 0.056, 0.0053, 0.139 (the paper's method), 0.049; the
    # undistorted frames' field is no longer FIELDS
    bound = {"folder": 0.085, "icgn_roi": 0.008, "paper_in_memory": 0.21, "iterator": 0.075}.get(case)
    if bound is not None:
        assert final_error(remote) < bound
    assert remote.timing["cluster_tiles"] >= len(frames)
    if case in ("icgn_roi", "folder"):  # IC-GN / the CSM from the prediction ran in the tiles, as locally
        assert remote.timing["started"] == local.timing["started"] > 0
    if case == "paper_in_memory":  # the paper's method searches every frame
        assert remote.timing["started"] == local.timing["started"] == 0


def test_track_frame_error_from_a_worker(client, frames, tmp_path):
    for k, frame in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"frame_{k:03d}.png"), frame)
    (tmp_path / "frame_006.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    errors = []
    for client_ in (None, client):
        with pytest.raises(FrameError) as info:
            optistrain.track(tmp_path, client=client_, **TRACK, **EVERY)
        errors.append(info.value)
    local, remote = errors
    assert remote.index == local.index == 6 and remote.name == "frame_006.png"
    same_track(local.track, remote.track)  # the frames before it, as a partial result
    assert len(remote.track) == 6 and not remote.track.complete


def test_tiles_and_strategy_are_checked(client, frames):
    with pytest.raises(ValueError, match="tiles is only used with client"):
        optistrain.track(frames, tiles=3, **TRACK)
    with pytest.raises(ValueError, match="tiles must be an integer >= 1"):
        optistrain.match(frames[0], frames[1], client=client, tiles=0)
    with pytest.raises(ValueError, match='strategy="propagate" cannot run on a cluster'):
        optistrain.match(frames[0], frames[1], client=client, strategy="propagate")


def test_track_of_masked_frames_on_cluster_is_bitwise_local(client):
    """Masked arrays (a marker moving down the specimen): the masks stay on the client and reach the
    workers with their frames; the base's masked blocks, the frames' masked search regions and the
    brightness map over unmasked pixels give the local results, with IC-GN too."""
    shape = (192, 192)
    fields = [synthetic.uniaxial(0.001 * k, 0.3, center=(96, 96), translation=(0.4 * k, -0.2 * k)) for k in range(6)]
    masked = []
    for k, frame in enumerate(synthetic.sequence(shape, fields, noise=1.0, seed=4)):
        mask = np.zeros(shape, bool)
        mask[60 + 3 * k:90 + 3 * k, 50:80] = True
        data = frame.copy()
        data[mask] = 255
        masked.append(np.ma.masked_array(data, mask))
    for extra in (dict(), dict(refine="icgn", update=3)):
        opts = dict(block=16, step=8, search=4, progress=False, **extra)
        local = optistrain.track(masked, **opts)
        assert ((local.status == int(core.Status.outside)).sum(axis=1) > 0).all()
        same_track(local, optistrain.track(masked, client=client, tiles=3, **opts))


def test_track_retry_of_refused_points_on_cluster_is_bitwise_local(client):
    """Dark, noisy frames where IC-GN refuses a quarter of the points: the retries from the
    neighbours' solution (optistrain.analysis.tracking.retry) run in the tiles, with the local result."""
    shape = (160, 192)
    fields = [synthetic.uniaxial(0.002 * k, 0.3, center=CENTRE, translation=(0.35 * k, -0.25 * k)) for k in range(6)]
    dark = list(synthetic.sequence(shape, fields, noise=3.0, contrast=20.0, background=30.0, seed=11))
    opts = dict(block=32, step=16, search=4, progress=False)
    local = optistrain.track(dark, **opts)
    remote = optistrain.track(dark, client=client, tiles=3, **opts)
    same_track(local, remote)
    assert remote.timing["recovered"] == local.timing["recovered"] > 0


# -- one large pair: tiles of the point grid, each with crops of the images -----------------------

def test_match_on_cluster_is_bitwise_local(client):
    """Tiles of the block grid (1 tile, uneven tilings, the default), each matched on crops."""
    field = synthetic.uniaxial(0.01, 0.3, center=(200, 160), translation=(3.3, -2.1))
    ref, cur = synthetic.pair((320, 400), field=field, noise=1.0, seed=2)
    roi = np.zeros(ref.shape, bool)
    roi[30:300, 20:380] = True
    # (options, bound: 1.5 x the RMS error measured, px)
    cases = [(dict(tiles=1), 0.055), (dict(tiles=7), 0.055), (dict(), 0.055),
             (dict(roi=roi, refine="icgn", tiles=5), 0.02),
             (dict(block=24, step=8, subpixel="gaussian_3point", tiles=11), 0.035),
             (dict(settings=Settings.paper(), tiles=4), 0.125)]
    for kw, bound in cases:
        local = optistrain.match(ref, cur, search=8, **{k: v for k, v in kw.items() if k != "tiles"})
        same_field(local, optistrain.match(ref, cur, search=8, client=client, **kw))
        valid = local.valid
        assert rms(local.u[valid] - synthetic.truth(field, local.points[valid])) < bound
    # with search centres (a prediction per point): core.match_points in tiles
    centres = np.tile([3.0, -2.0], (len(local.points), 1))
    local = optistrain.match(ref, cur, search_centres=centres, search=5)
    same_field(local, optistrain.match(ref, cur, search_centres=centres, search=5, client=client, tiles=6))


@pytest.mark.parametrize("margin", [None, 0])
def test_icgn_of_a_pair_in_tiles_is_bitwise_local(client, monkeypatch, margin):
    """IC-GN in tiles on crops of the B-spline coefficients: equal to the whole images' refinement,
    including the points whose subsets or iterations leave their crop and are refined again on the
    client (with no margin around the subsets, every point on a tile's edge)."""
    if margin is not None:
        monkeypatch.setattr(pair_refine, "_margin", lambda settings: margin)
    field = synthetic.uniaxial(0.02, 0.3, center=(200, 160), translation=(3.3, -2.1))
    ref, cur = (a.astype(np.float32) for a in synthetic.pair((320, 400), field=field, noise=1.0, seed=4))
    centres, grid_shape = block_grid(ref.shape, 24, 12)
    seeds = np.zeros((len(centres), 12))
    seeds[:, :2] = np.rint(synthetic.truth(field, centres))  # integer seeds, as the CSM search gives
    active = np.ones(len(centres), np.uint8)
    active[::7] = 0
    for shape in ("affine", "quadratic"):
        s = refine_settings(24, shape=shape, threads=1)
        spline = core.BSplineImage(cur, 1)
        local = core.refine_points(ref, spline, centres, seeds, active, s)
        for tiles in (1, 9):
            tiled = refine_in_tiles(client, ref, spline, centres, seeds, active, s, grid_shape=grid_shape, tiles=tiles)
            for a, b in zip(local, tiled):
                assert np.array_equal(a, b)
        assert (local[3][active == 1] == int(core.RefineOutcome.converged)).mean() > 0.9
    with pytest.raises(ValueError, match="whole current image"):
        crop = core.BSplineImage.from_coefficients(np.ascontiguousarray(spline.coefficients[:100, :100]), 1.0)
        refine_in_tiles(client, ref, crop, centres, seeds, active, s, grid_shape=grid_shape)


# -- many runs: one task each ---------------------------------------------------------------------

def write_config(path: Path, images: Path, out: str, extra: str = "") -> Path:
    path.write_text(f'images = "{images}"\nout = "{out}"\nblock = 32\nstep = 16\nsearch = 4\n{extra}')
    return path


def test_run_many_with_a_broken_config(client, folder, tmp_path):
    a = write_config(tmp_path / "a.toml", folder, "a.h5")
    b = write_config(tmp_path / "b.toml", folder, "b.h5", 'preset = "paper"\nupdate = 3\nrefine = "icgn"\n')
    broken = write_config(tmp_path / "broken.toml", tmp_path / "no_such_folder", "broken.h5")
    twin = write_config(tmp_path / "twin.toml", folder, "a.h5")
    outcomes = optistrain.run_many([a, broken, b, twin], client, progress=False)
    assert [o.ok for o in outcomes] == [True, False, True, False]
    assert "images: no such folder" in outcomes[1].error          # raised on the worker
    assert "also the results file of" in outcomes[3].error       # refused on the client
    assert outcomes[0].frames == outcomes[2].frames == len(FIELDS)
    for path, outcome in ((a, outcomes[0]), (b, outcomes[2])):
        cfg = read_config(path)
        cfg["out"] = str(tmp_path / f"local_{path.stem}.h5")
        same_track(optistrain.load(outcome.out), run(cfg, progress=False))
    # the command line: exit status = number of failed runs; existing results are refused ...
    assert main(["run", str(a), str(b), str(broken), "--scheduler", client.scheduler.address, "--quiet"]) == 3
    # ... or replaced
    assert main(["run", str(a), str(b), str(broken), "--scheduler", client.scheduler.address, "--quiet",
                 "--overwrite"]) == 1
    same_track(optistrain.load(tmp_path / "a.h5"), optistrain.load(tmp_path / "local_a.h5"))


def test_cli_one_run_on_a_local_cluster(folder, tmp_path):
    cfg = write_config(tmp_path / "one.toml", folder, "one.h5", 'normalize = false\n')
    assert main(["run", str(cfg), "--scheduler", "local:1", "--tiles", "3", "--quiet"]) == 0
    reference = read_config(cfg)
    reference["out"] = str(tmp_path / "reference.h5")
    same_track(optistrain.load(tmp_path / "one.h5"), run(reference, progress=False))
    assert main(["run", str(cfg), "--scheduler", "local:x", "--quiet", "--overwrite"]) == 2


# -- faults -------------------------------------------------------------------------------------

def test_worker_killed_mid_run(client, folder):
    reference = optistrain.track(folder, **TRACK, **EVERY, refine="icgn")
    pids = client.run(os.getpid)
    victim = sorted(pids.values())[0]
    killed = []

    def kill_soon(t, field):
        if t == 3:  # while frame 4's tiles run
            threading.Timer(0.05, lambda: (os.kill(victim, signal.SIGKILL), killed.append(time.perf_counter()))).start()

    result = optistrain.track(folder, **TRACK, **EVERY, refine="icgn", client=client, tiles=8, callback=kill_soon)
    assert len(killed) == 1 and killed[0] < time.perf_counter() - 0.2  # well before the run ended
    same_track(reference, result)
    client.wait_for_workers(2, timeout=60)  # the nanny restarts it for the tests after this one
    assert victim not in client.run(os.getpid).values()


def test_worker_killed_while_matching_a_pair(client):
    """The tiles' crops travel in their tasks, so Dask runs a dead worker's tasks again elsewhere."""
    ref, cur = synthetic.pair((800, 1000), field=synthetic.Translation(2.3, -1.1), noise=1.0, seed=3)
    reference = optistrain.match(ref, cur, search=8)
    victim = sorted(client.run(os.getpid).values())[0]
    threading.Timer(0.15, os.kill, (victim, signal.SIGKILL)).start()
    same_field(reference, optistrain.match(ref, cur, search=8, client=client, tiles=40))
    client.wait_for_workers(2, timeout=60)
    assert victim not in client.run(os.getpid).values()


def test_client_killed_then_resumed(client, folder, tmp_path):
    out = tmp_path / "killed.h5"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    command = [sys.executable, str(HELPER), str(folder), str(out), "--delay", "0.15",
               "--scheduler", client.scheduler.address]
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) as proc:
        try:
            for line in proc.stdout:
                if line.strip() == "frame 5":
                    break
            else:
                pytest.fail(f"helper ended early: {proc.stderr.read()}")
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    killed = optistrain.load(out)
    assert 6 <= len(killed) < len(FIELDS) and not killed.complete
    reference = optistrain.track(folder, update=4, progress=False)
    copy = tmp_path / "killed_copy.h5"
    copy.write_bytes(out.read_bytes())
    for path, client_ in ((out, client), (copy, None)):  # resumed with the cluster, and without
        resumed = optistrain.track(folder, update=4, out=path, resume=True, progress=False, client=client_)
        same_track(resumed, reference)
        assert resumed.complete


def test_cluster_frames_are_freed(client, folder, frames):
    """A run's frames and what was computed from them leave the workers' caches when it ends
    (whatever runs killed earlier left is bounded by the caches' size)."""
    before = set().union(*client.run(frame_cache.tokens).values())
    optistrain.track(folder, client=client, **TRACK, refine="icgn")
    optistrain.track(frames[:4], client=client, **TRACK)
    assert set().union(*client.run(frame_cache.tokens).values()) <= before
