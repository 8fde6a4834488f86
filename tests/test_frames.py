"""Frame readers: real files written here (PNG folder, 16-bit TIFF stack, FFV1 video)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

import optistrain
from optistrain import synthetic
from optistrain.io.frames import FrameError, read_frames, to_grey


@pytest.fixture(scope="module")
def frames8():
    fields = [synthetic.Translation(0.4 * k, 0.25 * k) for k in range(12)]
    return list(synthetic.sequence((128, 160), fields, noise=1.0, seed=2)), fields


def frames_of(source):
    return [f for _, _, _, f in read_frames(source)]


def test_png_folder_natural_order(tmp_path, frames8):
    frames, _ = frames8
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"img{k}.png"), f)   # img2 before img10
    (tmp_path / "notes.txt").write_text("not an image")
    src = read_frames(tmp_path)
    assert len(src) == 12 and src.name(2) == "img2.png" and src.name(10) == "img10.png"
    read = frames_of(tmp_path)
    assert all(np.array_equal(a, b) for a, b in zip(read, frames))
    assert read[0].dtype == np.uint8
    assert len(read_frames(str(tmp_path / "img1*.png"))) == 3   # glob: img1, img10, img11
    assert len(read_frames(tmp_path, pattern="img?.png")) == 10
    t_files = optistrain.track(tmp_path, progress=False)
    t_arrays = optistrain.track(frames, progress=False)
    assert np.array_equal(t_files.u, t_arrays.u) and t_files.names[3] == "img3.png"


def test_16bit_png_and_tiff_stack(tmp_path, frames8):
    frames, fields = frames8
    frames16 = [f.astype(np.uint16) * 250 for f in frames]
    (tmp_path / "png16").mkdir()
    for k, f in enumerate(frames16):
        cv2.imwrite(str(tmp_path / "png16" / f"f_{k:03d}.png"), f)
    assert all(np.array_equal(a, b) for a, b in zip(frames_of(tmp_path / "png16"), frames16))
    stack = tmp_path / "stack.tif"
    tifffile.imwrite(stack, np.stack(frames16))
    src = read_frames(stack)
    assert len(src) == 12 and src.name(4) == "stack.tif[page 4]"
    read = frames_of(stack)
    assert read[5].dtype == np.uint16 and all(np.array_equal(a, b) for a, b in zip(read, frames16))
    t = optistrain.track(stack, block=32, progress=False)
    err = t.u[-1] - synthetic.truth(fields[-1], t.points)
    assert np.sqrt(np.mean(np.sum(err[t.valid[-1]] ** 2, axis=1))) < 0.05


def _write_video(path, frames, fourcc="FFV1"):
    h, w = frames[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10.0, (w, h), isColor=False)
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()


def test_ffv1_video_lossless(tmp_path, frames8):
    frames, _ = frames8
    path = tmp_path / "test.avi"
    _write_video(path, frames)
    src = read_frames(path)
    assert len(src) == 12
    items = list(src)
    assert all(np.array_equal(f, g) for (_, _, _, f), g in zip(items, frames))   # FFV1 is lossless
    assert items[3][1] == "test.avi#3" and np.isfinite(items[3][2])
    t = optistrain.track(path, progress=False)
    assert np.array_equal(t.u, optistrain.track(frames, progress=False).u)
    assert np.isfinite(t.timestamps).all()


def test_truncated_video(tmp_path, frames8):
    frames, _ = frames8
    path = tmp_path / "cut.avi"
    _write_video(path, frames, "MJPG")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(FrameError, match=r"frame \d+ \(cut.avi#\d+\).*ends early"):
        frames_of(path)


def test_colour_rule(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    grey = to_grey(rgb)
    expected = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert grey.dtype == np.float32 and np.allclose(grey, expected, atol=1e-3)
    cv2.imwrite(str(tmp_path / "c.png"), rgb[..., ::-1])   # OpenCV writes BGR
    assert np.allclose(frames_of(tmp_path)[0], expected, atol=1e-3)
    same = np.repeat(rgb[..., :1], 3, axis=2)
    assert to_grey(same).dtype == np.uint8 and np.array_equal(to_grey(same), rgb[..., 0])
    rgba = np.dstack([rgb, np.full((20, 30), 7, np.uint8)])
    assert np.allclose(to_grey(rgba), expected, atol=1e-3)


def test_bad_frames_named(tmp_path, frames8):
    frames, _ = frames8
    for k, f in enumerate(frames[:5]):
        cv2.imwrite(str(tmp_path / f"a{k}.png"), f)
    (tmp_path / "a3.png").write_bytes(b"\x89PNG garbage")
    with pytest.raises(FrameError, match=r"frame 3 \(a3.png\): .*cannot decode"):
        frames_of(tmp_path)
    cv2.imwrite(str(tmp_path / "a3.png"), frames[3][:100])
    with pytest.raises(FrameError, match=r"frame 3 \(a3.png\): shape \(100, 160\) differs"):
        frames_of(tmp_path)
    with pytest.raises(FileNotFoundError):
        read_frames(tmp_path / "missing.avi")
    with pytest.raises(TypeError):
        read_frames(42)


def test_iterator_is_read_once_and_lazily():
    made = []

    def gen():
        for k in range(5):
            made.append(k)
            yield np.zeros((8, 8), np.uint8) + k

    src = read_frames(gen())
    assert src.length() is None and made == []
    it = iter(src)
    next(it)
    assert made == [0]
