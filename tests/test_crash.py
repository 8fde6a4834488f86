"""Crash safety on real processes and real file systems: SIGKILL at random points (file creation
included), SIGINT of ``optistrain run``, a full disk (a small tmpfs; root only) and a file-size
limit (RLIMIT_FSIZE). After each, every frame that was reported stored is in the file, equal to
an uninterrupted run, and resuming gives a run bit-identical to an uninterrupted one."""

from __future__ import annotations

import errno
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain.app.run import load_run
from optistrain.app.run_config import stored_config
from optistrain.io.hdf5 import ResultsWriteError

HELPER = Path(__file__).with_name("crash_helper.py")
OPTIONS = dict(block=16, step=4, search=3, update=3, refine=None)   # the helper's (the CSM layout: the size limits are set for it)
ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def render(frames: int):
    fields = [synthetic.uniaxial(0.0004 * k, 0.3, center=(80, 64), translation=(0.2 * k, -0.1 * k))
              for k in range(frames)]
    return list(synthetic.sequence((128, 160), fields, noise=1.0, seed=4))


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    """The first 30 of 70 frames in a folder (PNG), and the uninterrupted run over them."""
    folder = tmp_path_factory.mktemp("crash") / "frames"
    folder.mkdir()
    for k, img in enumerate(render(70)[:30]):
        cv2.imwrite(str(folder / f"f_{k:03d}.png"), img)
    return folder, optistrain.track(folder, progress=False, **OPTIONS)


@pytest.fixture(scope="module")
def long_sequence(tmp_path_factory):
    """All 70 frames in a folder and in memory, and the uninterrupted run: with frames of unknown
    length (an iterator) the file grows in blocks of 64 frames, so a second block is needed."""
    folder = tmp_path_factory.mktemp("crash_long") / "frames"
    folder.mkdir()
    frames = render(70)
    for k, img in enumerate(frames):
        cv2.imwrite(str(folder / f"f_{k:03d}.png"), img)
    return folder, frames, optistrain.track(frames, progress=False, **OPTIONS)


def same_frames(stored, reference, frames: int | None = None) -> None:
    """`stored` holds exactly the first frames of `reference` (all of them without `frames`)."""
    k = len(stored) if frames is None else frames
    assert len(stored) == k <= len(reference)
    for name in ("u", "score", "status", "base", "updated"):
        np.testing.assert_array_equal(getattr(stored, name), getattr(reference, name)[:k], err_msg=name)
    np.testing.assert_array_equal(stored.points, reference.points)
    assert stored.names == reference.names[:k]


def helper(folder, out, *args, timeout=120):
    return subprocess.run([sys.executable, str(HELPER), str(folder), str(out), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=ENV)


def test_sigkill_at_random_points_then_resume(sequence, tmp_path):
    folder, reference = sequence
    out = tmp_path / "killed.h5"
    rng = np.random.default_rng(2024)
    delays = [0.0, 0.003, 0.01] + list(rng.uniform(0.1, 0.6, 2))  # the first ones: during file creation
    outcomes = []
    for delay in delays:
        # 30 ms per frame: every resumed run lasts longer than the kill delays below (with less, a run
        # resuming a nearly complete file could finish before its kill).
        with subprocess.Popen([sys.executable, str(HELPER), str(folder), str(out), "--resume", "--delay", "0.03"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV) as proc:
            try:
                assert proc.stdout.readline().strip() == "start", proc.stderr.read()
                time.sleep(delay)
                proc.send_signal(signal.SIGKILL)
                reported = [int(line.split()[1]) for line in proc.stdout.read().splitlines() if line.startswith("frame")]
                proc.wait(timeout=30)
            finally:
                if proc.poll() is None:
                    proc.kill()
        if proc.returncode != -signal.SIGKILL:
            break  # the run ended before the kill
        if not out.exists():
            outcomes.append("no file")
            continue
        stored = optistrain.load(out)          # readable, whatever the kill interrupted
        if stored.complete:  # the kill landed after the last frame was stored, before the exit
            same_frames(stored, reference, len(reference))
            outcomes.append("complete")
            break
        if reported:
            assert len(stored) >= reported[-1] + 1   # every frame reported stored survives
        same_frames(stored, reference)
        outcomes.append(len(stored))
    print("frames stored after each kill:", outcomes)
    done = helper(folder, out, "--resume")
    assert done.returncode == 0, done.stderr
    resumed = optistrain.load(out)
    assert resumed.complete
    same_frames(resumed, reference, len(reference))
    assert any(o in ("no file", 0) for o in outcomes[:3]), outcomes      # kills before the first frame ...
    assert any(isinstance(o, int) and o > 0 for o in outcomes), outcomes  # ... and inside the run


def test_sigint_of_optistrain_run_then_resume(sequence, tmp_path):
    """Ctrl-C (SIGINT) of the command line: exit 130, every stored frame kept with the run's own
    configuration (block 24, IC-GN, a gauge), and --resume completes it bit-identically."""
    folder, _ = sequence
    from optistrain.app.cli import main

    flags = ["--images", folder, "--pattern", "f_0[01]*.png", "--block", 24, "--step", 8, "--search", 3,
             "--refine", "icgn", "--gauge", "name=E1 type=extensometer a=30,60 b=130,60"]
    command = [sys.executable, "-m", "optistrain", "run", *map(str, flags)]
    whole = tmp_path / "whole.h5"
    assert main(["run", *map(str, flags), "--out", str(whole), "--quiet"]) == 0
    reference = optistrain.load(whole)
    out = tmp_path / "interrupted.h5"
    proc = subprocess.Popen(command + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV)
    progress = b""
    while proc.poll() is None and not re.search(rb"\b([2-9]|1[0-9])/20\b", progress):  # the bar: frames done
        progress += os.read(proc.stderr.fileno(), 256)
    proc.send_signal(signal.SIGINT)
    _, rest = proc.communicate(timeout=60)
    err = (progress + rest).decode(errors="replace")
    assert proc.returncode == 130 and "optistrain: interrupted" in err and "Traceback" not in err, err
    stored = optistrain.load(out)
    assert 0 < len(stored) < len(reference), "the interrupt should land inside the run"
    same_frames(stored, reference)
    cfg = load_run(out).cfg                   # the report of the interrupted run shows its own settings
    assert cfg["block"] == 24 and cfg["refine"] == "icgn" and cfg["gauges"][0]["name"] == "E1"
    assert stored_config(out) == stored_config(whole) | {"out": str(out)}
    done = subprocess.run(command + ["--out", str(out), "--resume", "--quiet"], capture_output=True, text=True,
                          timeout=300, env=ENV)
    assert done.returncode == 0, done.stderr
    same_frames(optistrain.load(out), reference, len(reference))
    np.testing.assert_array_equal(load_run(out).gauges["E1"], load_run(whole).gauges["E1"])


def test_file_size_limit_at_creation(sequence, tmp_path):
    """A file the operating system will not let grow to the run's size (EFBIG past RLIMIT_FSIZE, the
    same path as a full disk or EIO): refused at creation with one line, nothing left behind."""
    folder, _ = sequence
    out = tmp_path / "limited.h5"
    proc = helper(folder, out, "--fsize", 600_000)
    assert proc.returncode == 3 and "Traceback" not in proc.stderr, proc.stderr
    message = proc.stdout.splitlines()[-1]
    assert "limited.h5: cannot create the results file: File too large (errno 27)" in message, message
    assert os.listdir(tmp_path) == []


def test_file_size_limit_while_growing(long_sequence, tmp_path):
    """Frames of unknown length (an iterator): the file grows in blocks of 64 frames; the growth
    past the limit is refused before HDF5 allocates, and the 64 frames stored are kept."""
    folder, _, reference = long_sequence
    out = tmp_path / "grown.h5"
    proc = helper(folder, out, "--iterate", "--fsize", 2_500_000)
    assert proc.returncode == 3, proc.stderr
    assert "File too large" in proc.stdout and "the 64 frames stored are kept" in proc.stdout, proc.stdout
    same_frames(optistrain.load(out), reference, 64)
    done = helper(folder, out, "--iterate", "--resume")
    assert done.returncode == 0, done.stderr
    same_frames(optistrain.load(out), reference, len(reference))


@pytest.fixture
def small_disk(tmp_path):
    """A 3 MB tmpfs (root only; skipped where it cannot be mounted)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {proc.stderr.strip() or proc.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], capture_output=True)


def test_full_disk(sequence, long_sequence, small_disk, capsys):
    folder, _ = sequence
    _, frames, whole = long_sequence
    from optistrain.app.cli import main

    # A run that cannot fit: refused before the first frame, nothing left behind.
    out = small_disk / "big.h5"
    assert main(["run", "--images", str(folder), "--block", "8", "--step", "2", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "big.h5: not enough free space" in err and "3.1 MB free" not in err[:20], err
    assert sorted(os.listdir(small_disk)) == []
    # The disk fills during a run of unknown length: ENOSPC at the growth, the 64 frames kept.
    out = small_disk / "r.h5"
    with pytest.raises(ResultsWriteError) as info:
        optistrain.track(iter(frames), out=out, progress=False, **OPTIONS)
    assert info.value.errno == errno.ENOSPC and "r.h5" in str(info.value) and "--resume" in str(info.value)
    same_frames(info.value.track, whole, 64)
    same_frames(optistrain.load(out), whole, 64)
    # Space is freed (the file system grows): the run resumes, bit-identical.
    subprocess.run(["mount", "-o", "remount,size=8m", str(small_disk)], check=True)
    same_frames(optistrain.track(iter(frames), out=out, resume=True, progress=False, **OPTIONS), whole, len(whole))
    os.remove(out)
    # The frames fit but the strain results do not: exit 2, the frames all stored.
    subprocess.run(["mount", "-o", "remount,size=3m", str(small_disk)], check=True)
    (small_disk / "filler").write_bytes(b"\0" * 1_700_000)
    out = small_disk / "derived.h5"
    assert main(["run", "--images", str(folder), "--block", "16", "--step", "8", "--refine", "none", "--out", str(out),
                 "--quiet"]) == 2   # the CSM layout: the filler is sized for it
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "strain and gauge results" in err and "frames are all stored" in err, err
    stored = optistrain.load(out)
    assert stored.complete and len(stored) == 30
