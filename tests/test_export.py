"""Export round trips: CSV and VTK values equal those of the results file."""

from __future__ import annotations

import numpy as np
import pytest

from optistrain.app.cli import main
from optistrain.app.run import load_run
from test_cli import write_frames


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    frames = write_frames(root / "frames", frames=3)
    assert main(["run", "--images", str(frames), "--block", "16", "--step", "8", "--search", "3", "--quiet",
                 "--fps", "4", "--gauge", "name=E1 type=extensometer a=40,64 b=150,64", "--out",
                 str(root / "r.h5")]) == 0
    return root / "r.h5"


def test_csv_equals_results(run, tmp_path):
    assert main(["export", str(run), "--format", "csv", "--out", str(tmp_path / "csv")]) == 0
    data = load_run(run)
    for t in range(len(data.track)):
        table = np.loadtxt(tmp_path / "csv" / f"frame_{t:04d}.csv", delimiter=",", skiprows=1)
        np.testing.assert_array_equal(table[:, :2], data.result.points)
        np.testing.assert_array_equal(table[:, 2:4], data.track.u[t])
        np.testing.assert_array_equal(table[:, 4], data.track.score[t])
        np.testing.assert_array_equal(table[:, 5], data.track.status[t])
        np.testing.assert_array_equal(table[:, 7], data.strain.exx[t] * 1e6)
    g = np.loadtxt(tmp_path / "csv" / "gauges.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(g[:, 1], data.time)
    np.testing.assert_array_equal(g[:, 2], data.gauges["E1"] * 1e6)


def test_vtk_round_trip(run, tmp_path):
    meshio = pytest.importorskip("meshio")
    assert main(["export", str(run), "--format", "vtk", "--out", str(tmp_path / "vtk")]) == 0
    data = load_run(run)
    assert (tmp_path / "vtk" / "run.pvd").is_file()
    for t in range(len(data.track)):
        m = meshio.read(tmp_path / "vtk" / f"frame_{t:04d}.vtu")
        np.testing.assert_allclose(m.points[:, :2], data.result.points, rtol=0, atol=1e-9)
        np.testing.assert_allclose(m.point_data["u"][:, :2], data.track.u[t], rtol=0, atol=0)
        np.testing.assert_allclose(m.point_data["von_mises"], data.strain.von_mises[t], rtol=0, atol=0)
        assert m.cells_dict["quad"].shape[0] == (data.track.grid_shape[0] - 1) * (data.track.grid_shape[1] - 1)


def test_icgn_run_exports_the_shape_gradient(tmp_path):
    frames = write_frames(tmp_path / "frames", frames=3)
    out = tmp_path / "icgn.h5"
    assert main(["run", "--images", str(frames), "--block", "32", "--step", "16", "--search", "3", "--quiet",
                 "--refine", "icgn", "--out", str(out)]) == 0
    assert main(["export", str(out), "--format", "csv", "--out", str(tmp_path / "csv")]) == 0
    data = load_run(out)
    header = (tmp_path / "csv" / "frame_0002.csv").read_text(encoding="utf-8").splitlines()[0].split(",")
    assert header[-4:] == ["dux_dX", "dux_dY", "duy_dX", "duy_dY"]
    table = np.loadtxt(tmp_path / "csv" / "frame_0002.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(table[:, -4:], data.result.gradient[2].reshape(-1, 4))
    assert abs(np.median(table[:, -4]) - 0.005) < 5e-4  # frame 2 of the fixture: 0.5 % along x
