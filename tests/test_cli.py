"""The command line on real files written here: run from flags and from TOML, the stored
configuration, resume, calibrate, and every user-error path (one line, status 2, no traceback)."""

from __future__ import annotations

import subprocess
import sys

import cv2
import h5py
import numpy as np
import pytest

import optistrain
from optistrain import synthetic
from optistrain.app import run_config as config
from optistrain.app.cli import main
from optistrain.app.run import load_run

SHAPE = (128, 192)


def write_frames(folder, frames=5, strain=0.0025):
    folder.mkdir(parents=True, exist_ok=True)
    c = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    fields = [synthetic.uniaxial(k * strain, 0.3, center=c, translation=(0.3 * k, 0.1 * k)) for k in range(frames)]
    for k, img in enumerate(synthetic.sequence(SHAPE, fields, noise=1.0, seed=3)):
        cv2.imwrite(str(folder / f"f_{k}.png"), img)
    return folder


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    return write_frames(tmp_path_factory.mktemp("cli") / "frames")


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_run_from_flags_stores_config_and_repeats(frames, tmp_path, capsys):
    out = tmp_path / "r.h5"
    code, text, err = run_cli(capsys, "run", "--images", frames, "--block", 16, "--step", 8, "--search", 3,
                              "--gauge", "name=E1 type=extensometer a=40,64 b=150,64", "--out", out, "--quiet")
    assert code == 0, err
    assert "results written to" in text and "E1" in text
    stored = config.stored_config(out)
    assert stored["block"] == 16 and stored["gauges"][0]["name"] == "E1" and stored["images"] == str(frames)
    # Strain and gauges are stored beside the displacements, equal to what the run data computes.
    strain, gauges = optistrain.io.results_file.read_derived(out)
    data = load_run(out)
    np.testing.assert_array_equal(strain["small_exx"], data.strain.exx)
    np.testing.assert_array_equal(gauges["E1"], np.atleast_1d(data.gauges["E1"]))
    assert strain["small_exx"].shape == optistrain.load(out).valid.shape
    # The stored configuration reproduces the run bit for bit.
    code, _, err = run_cli(capsys, "run", out, "--out", tmp_path / "again.h5", "--quiet")
    assert code == 0, err
    np.testing.assert_array_equal(optistrain.load(out).u, optistrain.load(tmp_path / "again.h5").u)
    # --resume on a complete file keeps it; an existing file without --resume/--overwrite is an error.
    code, _, err = run_cli(capsys, "run", out, "--resume", "--quiet")
    assert code == 0, err
    code, _, err = run_cli(capsys, "run", out, "--quiet")
    assert code == 2 and "exists; use --resume" in err


def test_run_from_toml(frames, tmp_path, capsys):
    toml = tmp_path / "run.toml"
    toml.write_text(f'images = "{frames}"\nblock = 16\nstep = 8\nsearch = 3\nupdate = 2\nout = "res.h5"\n'
                    '[[gauges]]\nname = "SG"\ntype = "strain_gauge"\ncenter = [95.5, 63.5]\nlength = 80\n'
                    'width = 20\n', encoding="utf-8")
    code, text, err = run_cli(capsys, "run", toml, "--quiet")
    assert code == 0, err
    t = optistrain.load(tmp_path / "res.h5")
    assert len(t) == 5 and t.settings["update"] == "every"
    reading = float(text.split("SG")[1].split()[0])
    assert abs(reading - 4 * 2500) < 1000  # µε: the plumbing, not the accuracy (16 px blocks, 5 frames)


def test_run_with_icgn_and_shape_strain(frames, tmp_path, capsys):
    """refine/strain_method from flags: the run stores the IC-GN gradient and its strain is the
    pointwise shape-function strain (exact mean 0.0025 per frame here)."""
    out = tmp_path / "icgn.h5"
    code, _, err = run_cli(capsys, "run", "--images", frames, "--block", 32, "--step", 16, "--search", 3,
                           "--refine", "icgn", "--strain-method", "shape", "--prefilter", 0.5, "--out", out, "--quiet")
    assert code == 0, err
    t = optistrain.load(out)
    assert t.gradient.shape == (5, len(t.points), 2, 2)
    assert t.settings["refine"] == "icgn" and t.settings["prefilter"] == 0.5
    data = load_run(out)
    assert data.strain.method == "shape"
    exx = [data.strain.mean(data.strain.exx)[k] for k in range(5)]
    np.testing.assert_allclose(exx, 0.0025 * np.arange(5), atol=2e-4)


def test_match_command_with_icgn(frames, tmp_path, capsys):
    """`optistrain match --refine icgn` writes the gradient and IC-GN diagnostics; frame 4 of the
    fixture is 1 % strain along x (Poisson 0.3) plus a (1.2, 0.4) px shift."""
    out = tmp_path / "m.csv"
    code, text, err = run_cli(capsys, "match", frames / "f_0.png", frames / "f_4.png", "--block", 32, "--step", 16,
                              "--search", 4, "--refine", "icgn", "--out", out)
    assert code == 0, err
    header = out.read_text().splitlines()[0].split(",")
    assert header[-6:] == ["dux_dx", "dux_dy", "duy_dx", "duy_dy", "iterations", "zncc"]
    t = np.loadtxt(out, delimiter=",", skiprows=1)
    ok = t[:, 5] == 0
    assert ok.mean() > 0.9
    c = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
    truth = synthetic.truth(synthetic.uniaxial(0.01, 0.3, center=c, translation=(1.2, 0.4)), t[ok, :2])
    assert np.sqrt(np.mean(np.sum((t[ok, 2:4] - truth) ** 2, axis=1))) < 0.01
    np.testing.assert_allclose(t[ok, 6:10].mean(axis=0), [0.01, 0.0, 0.0, -0.003], atol=6e-4)


def test_python_m_entry_point(frames, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "optistrain", "run", "--images", str(tmp_path / "nowhere")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("optistrain")]  # (an editable build may log)
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "no such folder or file" in proc.stderr


def test_user_errors_are_one_line(frames, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken"
    broken.mkdir()
    for k in range(3):
        (broken / f"b_{k}.png").write_bytes(b"not a png")
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text(f'images = "{frames}"\nblok = 16\n', encoding="utf-8")
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"nothing")
    cases = [
        (("run", "--images", tmp_path / "missing"), "no such folder or file"),
        (("run", "--images", empty), "no image files"),
        (("run", "--images", broken, "--out", tmp_path / "b.h5"), "b_0.png"),
        (("run", bad_toml), "unknown option 'blok'"),
        (("run", "--images", frames, "--block", 2), "block must be an integer from 3 to 4096"),
        (("run", "--images", frames, "--calibration", tmp_path / "nocal.json"), "calibration: no such file"),
        (("run", "--images", frames, "--gauge", "name=E1 type=extensometer a=1"), "two numbers"),
        (("run",), "give a configuration file"),
        (("report", tmp_path / "none.h5"), "no such results file"),
        (("report", garbage), "garbage.h5: not a readable HDF5 file"),
        (("export", tmp_path / "none.h5", "--format", "csv"), "no such results file"),
        (("calibrate", tmp_path / "none.png"), "no such image file"),
        (("calibrate", frames / "f_0.png", frames / "f_1.png", frames / "f_2.png"), "chessboard was found in 0"),
        (("match", frames / "f_0.png", tmp_path / "none.png"), "no such image file"),
    ]
    for argv, message in cases:
        code, _, err = run_cli(capsys, *argv)
        assert code == 2, argv
        assert err.startswith("optistrain: error: ") and err.count("\n") == 1, (argv, err)
        assert message in err, (argv, err)


def test_bad_flag_values_exit_2(capsys):
    for argv in (["run", "--block", "abc"], ["calibrate", "x.png", "--board", "9by6"], ["export", "r.h5"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        assert "Traceback" not in capsys.readouterr().err


def test_verbose_shows_the_traceback(tmp_path):
    with pytest.raises(config.ConfigError):
        main(["--verbose", "run", "--images", str(tmp_path / "missing")])


def test_calibrate_command(tmp_path, capsys):
    from optistrain.app import demo

    paths = []
    for k, (r, t) in enumerate(demo.board_poses()):
        paths.append(tmp_path / f"v{k}.png")
        cv2.imwrite(str(paths[-1]), demo.render_board(r, t))
    cv2.imwrite(str(tmp_path / "plane.png"), demo.render_board(np.zeros(3), demo.PLANE_T))
    code, text, err = run_cli(capsys, "calibrate", *paths, "--board", "9x6", "--square", 5,
                              "--plane", tmp_path / "plane.png", "--out", tmp_path / "cal.json")
    assert code == 0, err
    cal = optistrain.Calibration.load(tmp_path / "cal.json")
    assert cal.units == "mm" and cal.rms < 0.5 and "RMS reprojection" in text
    mm = cal.to_plane([[400, 200], [500, 200]])
    assert abs(np.linalg.norm(mm[1] - mm[0]) / (100 * demo.Z_PLANE / demo.K[0, 0]) - 1) < 0.005
    code, _, err = run_cli(capsys, "calibrate", *paths, "--out", tmp_path / "cal.json")
    assert code == 2 and "exists" in err
