"""Faults of the results file and of run inputs, on real files: a flipped bit or a NaN in the file,
an old file without checksums, a file left before its first frame, frames other than the stored
run's, option combinations that exclude each other, a bad load CSV. Each gives one line naming
the file or option (exit status 2 on the command line), never a traceback or silent data."""

from __future__ import annotations

import json

import cv2
import h5py
import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain.app.cli import main
from optistrain.app.run import load_run
from optistrain.io import results_file
from optistrain.io.hdf5 import ResultsFileError

SHAPE = (96, 128)
OPTS = dict(block=16, step=8, search=3, update=3, refine=None, progress=False)   # the CSM mode: format v1 had no IC-GN gradient


@pytest.fixture(scope="module")
def frames():
    fields = [synthetic.uniaxial(0.001 * k, 0.3, center=(64, 48), translation=(0.3 * k, -0.1 * k)) for k in range(8)]
    return list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=5))


@pytest.fixture(scope="module")
def folder(tmp_path_factory, frames):
    path = tmp_path_factory.mktemp("faults") / "frames"
    path.mkdir()
    for k, img in enumerate(frames):
        cv2.imwrite(str(path / f"f_{k}.png"), img)
    return path


def cli(capsys, *argv):
    code = main([str(a) for a in argv])
    _, err = capsys.readouterr()
    return code, err


def one_line(err: str) -> bool:
    return err.startswith("optistrain: error: ") and err.count("\n") == 1


def same(a, b) -> None:
    assert len(a) == len(b)
    for name in ("points", "u", "score", "status", "base", "updated", "active"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def flip_bit(path, dataset: str, frame: int, byte: int = 40) -> None:
    """Flip one bit inside the stored chunk of `frame` (what bit rot or a bad sector does)."""
    with h5py.File(path, "r") as h5:
        info = h5[dataset].id.get_chunk_info_by_coord((frame,) + (0,) * (h5[dataset].ndim - 1))
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset + byte)
        value = fh.read(1)[0]
        fh.seek(info.byte_offset + byte)
        fh.write(bytes([value ^ 0x10]))


def write_v1(track, path) -> None:
    """The layout of format version 1 (before checksums and preallocation), as optistrain 0.1 wrote it."""
    n = len(track.points)
    with h5py.File(path, "w") as h5:
        a = h5.attrs
        a.update(format="optistrain.track", format_version=1, library_version="0.1.0", created="2025-01-01T00:00:00",
                 units="px", scale_mm_per_px=np.nan, settings=json.dumps(track.settings, sort_keys=True),
                 source="array sequence", expected_frames=8, grid_shape=np.asarray(track.grid_shape),
                 image_shape=np.asarray(track.image_shape), complete=False)
        h5["points"], h5["active"] = track.points, track.active
        for name, data in (("u", track.u), ("score", track.score), ("status", track.status), ("base", track.base),
                           ("updated", track.updated), ("timestamp", track.timestamps)):
            h5.create_dataset(name, data=data, maxshape=(None,) + data.shape[1:],
                              chunks=(1,) + data.shape[1:] if data.ndim > 1 else (256,))
        h5.create_dataset("frame_name", data=track.names, maxshape=(None,), chunks=(256,), dtype=h5py.string_dtype())
        a["frames"] = len(track)
    assert n == track.u.shape[1]


def test_checksums_report_a_flipped_bit(frames, tmp_path, capsys):
    out = tmp_path / "run.h5"
    optistrain.track(frames, out=out, **OPTS)
    with h5py.File(out, "r") as h5:
        assert all(h5[name].fletcher32 for name in ("points", "u", "score", "status", "base", "frame_name"))
    flip_bit(out, "u", 3)
    with pytest.raises(ResultsFileError, match=r"run.h5: dataset 'u' is damaged at frame 3 .*checksum"):
        optistrain.load(out)
    code, err = cli(capsys, "export", out, "--format", "csv", "--out", tmp_path / "csv")
    assert code == 2 and one_line(err) and "damaged at frame 3" in err
    assert not (tmp_path / "csv").exists()


def test_old_file_without_checksums_loads_resumes_and_reports_bad_values(frames, tmp_path):
    whole = optistrain.track(frames, **OPTS)
    part = optistrain.track(frames, callback=lambda t, f: t < 4, **OPTS)
    old = tmp_path / "v1.h5"
    write_v1(part, old)
    same(optistrain.load(old), part)
    resumed = optistrain.track(frames, out=old, resume=True, **OPTS)   # appended in the old layout
    same(resumed, whole)
    same(optistrain.load(old), whole)
    for name, index, value, message in (("u", (2, 5, 0), np.nan, r"NaN or infinite displacement at frame 2, point 5"),
                                        ("status", (6, 1), 200, r"code 200 at frame 6, point 1"),
                                        ("base", (4,), 7, r"frame 4 was matched against frame 7")):
        bad = tmp_path / f"bad_{name}.h5"
        write_v1(whole, bad)
        with h5py.File(bad, "r+") as h5:
            h5[name][index] = value
        with pytest.raises(ResultsFileError, match=message):
            optistrain.load(bad)


def test_a_csm_run_resumes_in_the_csm_mode_with_the_default_refine(frames, tmp_path):
    """A run stored in the CSM mode (the track default before IC-GN became it) resumed with
    refine left at "auto" continues as it began, identical to the uninterrupted run."""
    opts = {k: v for k, v in OPTS.items() if k != "refine"}
    whole = optistrain.track(frames, refine=None, **opts)
    out = tmp_path / "csm.h5"
    part = optistrain.track(frames, out=out, refine=None, callback=lambda t, f: t < 4, **opts)
    assert not part.complete
    resumed = optistrain.track(frames, out=out, resume=True, **opts)
    same(resumed, whole)
    assert resumed.settings["refine"] is None and resumed.gradient is None
    fresh = optistrain.track(frames, **opts)   # a new run refines
    assert fresh.settings["refine"] == "icgn"


def test_file_left_before_its_first_frame(folder, tmp_path, capsys):
    """What a kill between the file's creation and its first frame leaves: resume starts again in
    its place, --overwrite replaces it, report and export say what happened (exit 2)."""
    out = tmp_path / "empty.h5"
    code, err = cli(capsys, "run", "--images", folder, "--block", 16, "--out", out, "--quiet")
    assert code == 0, err
    reference = optistrain.load(out)
    writer = results_file.Writer.create(out, points=reference.points, grid_shape=reference.grid_shape,
                                        image_shape=reference.image_shape, active=reference.active,
                                        settings=reference.settings, scale=None, source="x", version="test",
                                        length=8, overwrite=True)
    writer.close()
    assert len(optistrain.load(out)) == 0
    for argv in (("report", out, "--animate", "none"), ("export", out, "--format", "csv")):
        code, err = cli(capsys, *argv)
        assert code == 2 and one_line(err) and "holds no complete frame" in err and "--resume" in err
    code, err = cli(capsys, "run", "--images", folder, "--block", 16, "--out", out, "--resume", "--quiet")
    assert code == 0, err
    same(optistrain.load(out), reference)
    writer = results_file.Writer.create(out, points=reference.points, grid_shape=reference.grid_shape,
                                        image_shape=reference.image_shape, active=reference.active,
                                        settings=reference.settings, scale=None, source="x", version="test",
                                        length=8, overwrite=True)
    writer.close()
    code, err = cli(capsys, "run", "--images", folder, "--block", 16, "--out", out, "--overwrite", "--quiet")
    assert code == 0, err
    same(optistrain.load(out), reference)


def test_out_and_resume_options(folder, tmp_path, capsys):
    out = tmp_path / "r.h5"
    code, err = cli(capsys, "run", "--images", folder, "--block", 16, "--out", out, "--resume", "--overwrite")
    assert code == 2 and one_line(err) and "--resume and --overwrite exclude each other" in err
    assert not out.exists()
    code, err = cli(capsys, "run", "--images", folder, "--out", tmp_path)
    assert code == 2 and one_line(err) and "is a folder" in err and "--overwrite" not in err
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x89HDF not really")
    code, err = cli(capsys, "run", "--images", folder, "--block", 16, "--out", garbage, "--resume", "--quiet")
    assert code == 2 and one_line(err) and "garbage.h5: not a readable HDF5 file" in err and "--overwrite" in err
    code, err = cli(capsys, "run", "--images", folder, "--block", 16, "--out", garbage, "--overwrite", "--quiet")
    assert code == 0, err
    assert len(optistrain.load(garbage)) == 8


def test_resume_on_other_frames_is_refused(frames, tmp_path):
    out = tmp_path / "r.h5"
    optistrain.track(frames, out=out, callback=lambda t, f: t < 3, **OPTS)
    other = [f.copy() for f in frames]
    other[0][10, 10] ^= 1
    with pytest.raises(ValueError, match=r"frame 0 differs from the stored run's"):
        optistrain.track(other, out=out, resume=True, **OPTS)
    with pytest.raises(ValueError, match=r"frame 0 differs"):
        optistrain.track(iter(other), out=out, resume=True, **OPTS)
    same(optistrain.track(frames, out=out, resume=True, **OPTS), optistrain.track(frames, **OPTS))


def test_load_csv_is_checked_before_the_run(folder, tmp_path, capsys):
    out = tmp_path / "r.h5"
    nan_csv, text_csv, dup_csv, timed = (tmp_path / n for n in ("nan.csv", "text.csv", "dup.csv", "timed.csv"))
    nan_csv.write_text("frame,force\n0,1\n1,nan\n")
    text_csv.write_bytes(b"\xff\xfe\x00garbage")
    dup_csv.write_text("0,1\n1,2\n1,3\n")
    timed.write_text("time (s),force (N)\n0,0\n1,10\n")
    for path, message in ((tmp_path / "none.csv", "load: no such file"), (nan_csv, "NaN or infinite"),
                          (text_csv, "text.csv"), (dup_csv, "same frame twice"), (timed, "set fps")):
        code, err = cli(capsys, "run", "--images", folder, "--load", path, "--area", 10, "--out", out, "--quiet")
        assert code == 2 and one_line(err) and message in err, err
        assert not out.exists()   # refused before the first frame


def test_bare_track_file_reports_its_own_settings(frames, tmp_path):
    """A file written by optistrain.track (no run configuration) shows the settings it was run with."""
    out = tmp_path / "bare.h5"
    optistrain.track(frames, out=out, block=24, step=12, search=3, refine="icgn", progress=False)
    cfg = load_run(out).cfg
    assert cfg["block"] == 24 and cfg["step"] == 12 and cfg["refine"] == "icgn"


def test_a_tiny_smoothing_sigma_is_the_identity(frames):
    """smooth = 2.5e-232 (found by the fuzz suite) gave NaN displacements: sigma squared underflows."""
    tiny = optistrain.match(frames[0], frames[3], block=16, step=8, smooth=2.5e-232)
    off = optistrain.match(frames[0], frames[3], block=16, step=8, smooth=0)
    np.testing.assert_array_equal(tiny.u, off.u)
    assert np.isfinite(optistrain.track(frames, smooth=1e-200, **OPTS).u).all()
