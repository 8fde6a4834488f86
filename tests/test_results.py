"""The HDF5 results file: layout, load, no silent overwrite, and resume after a SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

import optistrain
from optistrain import synthetic

HELPER = Path(__file__).with_name("track_helper.py")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    path = tmp_path_factory.mktemp("frames")
    fields = [synthetic.uniaxial(0.0005 * k, 0.3, center=(80, 64), translation=(0.3 * k, -0.2 * k))
              for k in range(30)]
    for k, frame in enumerate(synthetic.sequence((128, 160), fields, noise=1.0, seed=4)):
        cv2.imwrite(str(path / f"frame_{k:04d}.png"), frame)
    return path


def same(a, b) -> None:
    assert len(a) == len(b)
    for name in ("points", "u", "score", "status", "base", "updated", "timestamps", "active"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.names == b.names and a.grid_shape == b.grid_shape and a.image_shape == b.image_shape


def test_write_load_layout(tmp_path, folder):
    out = tmp_path / "run.h5"
    t = optistrain.track(folder, update=4, out=out, progress=False)
    loaded = optistrain.load(out)
    same(t, loaded)
    assert loaded.complete and loaded.settings == t.settings and loaded.version == optistrain.__version__
    assert loaded.names[7] == "frame_0007.png"
    same(t, optistrain.track(folder, update=4, progress=False))   # in memory: the same numbers
    with h5py.File(out, "r") as h5:
        assert h5.attrs["format"] == "optistrain.track" and h5.attrs["frames"] == 30
        assert h5.attrs["units"] == "px" and h5["u"].shape == (30, len(t.points), 2)
        assert h5["u"].attrs["units"] == "px" and '"update": "every"' in h5.attrs["settings"]
        assert set(h5) >= {"points", "active", "u", "score", "status", "base", "updated", "frame_name", "timestamp"}


def test_never_overwrites(tmp_path, folder):
    out = tmp_path / "run.h5"
    out.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        optistrain.track(folder, out=out, progress=False)
    assert out.read_bytes() == b"precious"
    optistrain.track(folder, out=out, overwrite=True, progress=False)
    assert len(optistrain.load(out)) == 30


def test_frame_error_saves_what_was_computed(tmp_path, folder):
    bad = tmp_path / "bad"
    bad.mkdir()
    for k in range(12):
        (bad / f"frame_{k:04d}.png").write_bytes((folder / f"frame_{k:04d}.png").read_bytes())
    (bad / "frame_0009.png").write_bytes(b"broken")
    out = tmp_path / "partial.h5"
    with pytest.raises(optistrain.FrameError, match=r"frame 9 \(frame_0009.png\)") as info:
        optistrain.track(bad, update=4, out=out, progress=False)
    assert len(info.value.track) == 9
    partial = optistrain.load(out)
    assert len(partial) == 9 and not partial.complete
    # fix the frame and resume: identical to an uninterrupted run on the good frames
    (bad / "frame_0009.png").write_bytes((folder / "frame_0009.png").read_bytes())
    resumed = optistrain.track(bad, update=4, out=out, resume=True, progress=False)
    same(resumed, optistrain.track(bad, update=4, progress=False))
    assert resumed.complete


def test_resume_refuses_other_settings(tmp_path, folder):
    out = tmp_path / "run.h5"
    optistrain.track(folder, update=4, out=out, progress=False, callback=lambda t, f: t < 5)
    with pytest.raises(ValueError, match="settings differ.*search"):
        optistrain.track(folder, update=4, search=6, out=out, resume=True, progress=False)


def test_sigkill_then_resume(tmp_path, folder):
    out = tmp_path / "killed.h5"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with subprocess.Popen([sys.executable, str(HELPER), str(folder), str(out), "--delay", "0.05"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) as proc:
        try:
            for line in proc.stdout:
                if line.strip() == "frame 13":
                    break
            else:
                pytest.fail(f"helper ended early: {proc.stderr.read()}")
            proc.send_signal(signal.SIGKILL)   # mid-run: it is computing or writing frame 14 or 15
            proc.wait(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == -signal.SIGKILL
    killed = optistrain.load(out)              # readable up to the last complete frame
    assert 14 <= len(killed) < 30 and not killed.complete
    reference = optistrain.track(folder, update=4, progress=False)
    same(killed, optistrain.track(folder, update=4, progress=False, callback=lambda t, f: t < len(killed) - 1))
    done = subprocess.run([sys.executable, str(HELPER), str(folder), str(out), "--resume"], capture_output=True,
                          text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0] == f"frame {len(killed)}"   # continued, not restarted
    resumed = optistrain.load(out)
    assert resumed.complete
    same(resumed, reference)


def test_resume_from_iterator_and_complete_file(tmp_path, folder):
    frames = [cv2.imread(str(folder / f"frame_{k:04d}.png"), cv2.IMREAD_UNCHANGED) for k in range(20)]
    out = tmp_path / "it.h5"
    optistrain.track(iter(frames), update=3, out=out, progress=False, callback=lambda t, f: t < 10)
    resumed = optistrain.track(iter(frames), update=3, out=out, resume=True, progress=False)
    same(resumed, optistrain.track(frames, update=3, progress=False))
    again = optistrain.track(frames, update=3, out=out, resume=True, progress=False)   # nothing left to do
    same(again, resumed)
