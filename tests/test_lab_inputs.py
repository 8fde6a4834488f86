"""Real lab inputs: every image and video format a lab produces, written here by the library that
would normally produce it (OpenCV, tifffile, Pillow, PyAV), read back through ``optistrain.track``
and ``optistrain run``; lossless formats must give the written grey levels and the same
displacements bit for bit, lossy ones the truth within a tolerance. Damaged or unsupported files
give one line naming the file and the fix."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import cv2
import numpy as np
import pytest
import tifffile
from PIL import Image

import optistrain
from optistrain import synthetic
from optistrain.app.cli import main
from optistrain.app.run import load_run
from optistrain.io.frames import read_frames
from optistrain.io.grey import ImageReadError, grey_frame, read_image

from conftest import rms, shared_data

SHAPE = (96, 128)
CENTRE = ((SHAPE[1] - 1) / 2, (SHAPE[0] - 1) / 2)
FIELDS = [synthetic.uniaxial(0.004 * k, 0.3, center=CENTRE, translation=(0.6 * k, -0.35 * k)) for k in range(3)]
GEOMETRY = dict(block=16, step=16, search=4)


@pytest.fixture(scope="module")
def frames8():
    return list(synthetic.sequence(SHAPE, FIELDS, noise=1.0, seed=5))


@pytest.fixture(scope="module")
def frames12():
    """12-bit frames in uint16 whose grey levels use all 12 bits (not 8-bit data times 16)."""
    frames = list(synthetic.sequence(SHAPE, FIELDS, noise=6.0, background=640.0, contrast=2880.0, bits=12, seed=5))
    assert frames[0].dtype == np.uint16 and max(int(f.max()) for f in frames) <= 4095
    assert all(np.count_nonzero(f % 16) > 0.8 * f.size for f in frames)
    return frames


@pytest.fixture(scope="module")
def expected(frames8, frames12):
    """Displacements tracked from the arrays themselves, checked against the exact field."""
    out = {}
    for bits, frames in ((8, frames8), (12, frames12)):
        t = optistrain.track(frames, progress=False, **GEOMETRY)
        err = t.u[-1] - synthetic.truth(FIELDS[-1], t.points)
        assert t.valid[-1].all() and rms(err) < 0.05
        out[bits] = t
    return out


def run_cli(capsys, images, out, *extra):
    code = main(["run", "--images", str(images), "--block", "16", "--step", "16", "--search", "4", "--quiet",
                 "--out", str(out), *map(str, extra)])
    _, err = capsys.readouterr()
    return code, err


def frames_of(source):
    return [f for _, _, _, f in read_frames(source)]


# ---------------------------------------------------------------------------------------------
# Writers: each writes the frames as a lab's software would, and returns what to give --images.
# ---------------------------------------------------------------------------------------------

def _folder(path, frames, ext, write):
    path.mkdir()
    for k, f in enumerate(frames):
        write(str(path / f"frame_{k:03d}.{ext}"), f)
    return path


def cv2_files(ext, *params):
    return lambda path, frames: _folder(path, frames, ext, lambda p, f: cv2.imwrite(p, f, list(params)))


def tifffile_files(**kwargs):
    return lambda path, frames: _folder(path, frames, "tif", lambda p, f: tifffile.imwrite(p, f, **kwargs))


def pillow_files(ext, **kwargs):
    return lambda path, frames: _folder(path, frames, ext, lambda p, f: Image.fromarray(f).save(p, **kwargs))


def tifffile_stack(**kwargs):
    def write(path, frames):
        tifffile.imwrite(path.with_suffix(".tif"), np.stack(frames), photometric="minisblack", **kwargs)
        return path.with_suffix(".tif")
    return write


def cv2_stack(path, frames):
    ok = cv2.imwritemulti(str(path.with_suffix(".tiff")), frames)   # OpenCV's multi-page TIFF (LZW)
    assert ok
    return path.with_suffix(".tiff")


def pillow_stack(path, frames, compression="tiff_lzw"):
    first, *rest = [Image.fromarray(f) for f in frames]
    first.save(path.with_suffix(".tif"), save_all=True, append_images=rest, compression=compression)
    return path.with_suffix(".tif")


LOSSLESS8 = {
    "opencv tif (LZW)": cv2_files("tif"),
    "opencv tif (no compression)": cv2_files("tif", cv2.IMWRITE_TIFF_COMPRESSION, 1),
    "opencv png": cv2_files("png"),
    "opencv bmp": cv2_files("bmp"),
    "tifffile none": tifffile_files(),
    "tifffile lzw": tifffile_files(compression="lzw"),
    "tifffile deflate": tifffile_files(compression="zlib"),
    "tifffile zstd": tifffile_files(compression="zstd"),
    "tifffile packbits": tifffile_files(compression="packbits"),
    "tifffile lzw tiled": tifffile_files(compression="lzw", tile=(32, 32)),
    "tifffile lzw + predictor": tifffile_files(compression="lzw", predictor=True),
    "pillow tif lzw": pillow_files("tif", compression="tiff_lzw"),
    "pillow tif deflate": pillow_files("tif", compression="tiff_adobe_deflate"),
    "pillow tif packbits": pillow_files("tif", compression="packbits"),
    "pillow png": pillow_files("png"),
    "pillow bmp": pillow_files("bmp"),
    "tifffile multi-page zstd": tifffile_stack(compression="zstd"),
    "tifffile bigtiff multi-page": tifffile_stack(bigtiff=True),
    "tifffile bigtiff tiled deflate": tifffile_stack(bigtiff=True, tile=(32, 32), compression="zlib"),
    "opencv imwritemulti": cv2_stack,
    "pillow multi-page lzw": pillow_stack,
}

LOSSLESS16 = {
    "opencv png 16-bit": cv2_files("png"),
    "opencv tif 16-bit (LZW)": cv2_files("tif"),
    "tifffile 16-bit deflate tiled": tifffile_files(compression="zlib", tile=(32, 48)),
    "tifffile 16-bit zstd": tifffile_files(compression="zstd"),
    "tifffile packed 12-bit": tifffile_files(bitspersample=12),
    "pillow png 16-bit": pillow_files("png"),
    "tifffile bigtiff 16-bit lzw": tifffile_stack(bigtiff=True, compression="lzw"),
}

LOSSY8 = {   # name: (writer, largest grey-level error of the decoded frames, RMS displacement error bound px)
    "opencv jpeg q95": (cv2_files("jpg", cv2.IMWRITE_JPEG_QUALITY, 95), 12, 0.08),
    "pillow jpeg q95": (pillow_files("jpg", quality=95), 12, 0.08),
    "tifffile jpeg": (tifffile_files(compression="jpeg", compressionargs={"level": 95}), 12, 0.08),
    "pillow tif jpeg": (pillow_files("tif", compression="jpeg", quality=95), 12, 0.08),
}


@pytest.mark.parametrize("name", LOSSLESS8)
def test_lossless_8bit(name, frames8, expected, tmp_path, capsys):
    images = LOSSLESS8[name](tmp_path / "images", frames8)
    read = frames_of(images)
    assert len(read) == len(frames8)
    assert all(r.dtype == np.uint8 and np.array_equal(r, f) for r, f in zip(read, frames8))
    t = optistrain.track(images, progress=False, **GEOMETRY)
    np.testing.assert_array_equal(t.u, expected[8].u)
    code, err = run_cli(capsys, images, tmp_path / "r.h5")
    assert code == 0, err
    np.testing.assert_array_equal(optistrain.load(tmp_path / "r.h5").u, expected[8].u)


@pytest.mark.parametrize("name", LOSSLESS16)
def test_12bit_in_16bit_containers_keep_full_precision(name, frames12, expected, tmp_path, capsys):
    images = LOSSLESS16[name](tmp_path / "images", frames12)
    read = frames_of(images)
    assert all(r.dtype == np.uint16 and np.array_equal(r, f) for r, f in zip(read, frames12))
    assert read_image(next(images.iterdir()) if images.is_dir() else images).dtype == np.uint16
    code, err = run_cli(capsys, images, tmp_path / "r.h5")
    assert code == 0, err
    np.testing.assert_array_equal(optistrain.load(tmp_path / "r.h5").u, expected[12].u)


@pytest.mark.parametrize("name", LOSSY8)
def test_lossy_jpeg(name, frames8, expected, tmp_path, capsys):
    write, max_level_error, bound = LOSSY8[name]
    images = write(tmp_path / "images", frames8)
    read = frames_of(images)
    assert all(r.dtype == np.uint8 for r in read)
    worst = max(int(np.abs(r.astype(int) - f).max()) for r, f in zip(read, frames8))
    assert 0 < worst <= max_level_error   # lossy, but close
    code, err = run_cli(capsys, images, tmp_path / "r.h5")
    assert code == 0, err
    t = optistrain.load(tmp_path / "r.h5")
    assert t.valid[-1].all()
    assert rms(t.u[-1] - synthetic.truth(FIELDS[-1], t.points)) < bound


# ---------------------------------------------------------------------------------------------
# Videos
# ---------------------------------------------------------------------------------------------

def opencv_video(path, frames, fourcc, colour=False):
    h, w = frames[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10.0, (w, h), isColor=colour)
    assert writer.isOpened(), fourcc
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) if colour else f)
    writer.release()
    return path


def h264_video(path, frames, crf=12):
    """H.264 in MP4 by PyAV's libx264 (OpenCV's wheel has no H.264 encoder), yuv420p as cameras write."""
    av = pytest.importorskip("av", reason="PyAV (pip install av) writes the H.264 test video")
    h, w = frames[0].shape
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=10)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.options = {"crf": str(crf)}
        for f in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(f, format="gray")))
        container.mux(stream.encode())
    return path


VIDEOS = {   # name: (writer, largest grey-level error, RMS displacement error bound px); 0 = lossless
    "FFV1 avi (OpenCV)": (lambda p, f: opencv_video(p.with_suffix(".avi"), f, "FFV1"), 0, None),
    "FFV1 mkv (OpenCV, colour)": (lambda p, f: opencv_video(p.with_suffix(".mkv"), f, "FFV1", colour=True), 0, None),
    "MJPG avi (OpenCV)": (lambda p, f: opencv_video(p.with_suffix(".avi"), f, "MJPG"), 16, 0.1),
    "MPEG-4 mp4 (OpenCV)": (lambda p, f: opencv_video(p.with_suffix(".mp4"), f, "mp4v"), 40, 0.15),
    "H.264 mp4 (PyAV)": (lambda p, f: h264_video(p.with_suffix(".mp4"), f), 16, 0.1),
}


@pytest.mark.parametrize("name", VIDEOS)
def test_video(name, frames8, expected, tmp_path, capsys):
    write, max_level_error, bound = VIDEOS[name]
    video = write(tmp_path / "video", frames8)
    src = read_frames(video)
    assert len(src) == len(frames8) and src.codec.strip()
    read = frames_of(video)
    assert len(read) == len(frames8) and all(r.shape == SHAPE and r.dtype == np.uint8 for r in read)
    worst = max(int(np.abs(r.astype(int) - f).max()) for r, f in zip(read, frames8))
    assert worst <= max_level_error
    code, err = run_cli(capsys, video, tmp_path / "r.h5")
    assert code == 0, err
    t = optistrain.load(tmp_path / "r.h5")
    if max_level_error == 0:
        np.testing.assert_array_equal(t.u, expected[8].u)
    else:
        assert t.valid[-1].all() and rms(t.u[-1] - synthetic.truth(FIELDS[-1], t.points)) < bound


def test_damaged_videos_named(tmp_path, capsys):
    (tmp_path / "empty.mp4").write_bytes(b"")
    (tmp_path / "notes.avi").write_text("not a video", encoding="utf-8")
    for name, message in (("empty.mp4", "empty file (0 bytes), not a video"),
                          ("notes.avi", "OpenCV cannot open it as a video")):
        code, err = run_cli(capsys, tmp_path / name, tmp_path / "r.h5")
        assert code == 2 and err.count("\n") == 1 and f"{tmp_path / name}: {message}" in err, err
        assert "convert it to an image folder" in err or "empty" in err, err


# ---------------------------------------------------------------------------------------------
# Colour, palette and other TIFF layouts: one grey rule (BT.601) for all
# ---------------------------------------------------------------------------------------------

def test_colour_tiff_layouts_share_one_grey_rule(tmp_path):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    luma = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    files = {"contig.tif": lambda p: tifffile.imwrite(p, rgb, photometric="rgb", compression="lzw"),
             "planar.tif": lambda p: tifffile.imwrite(p, np.moveaxis(rgb, -1, 0), photometric="rgb",
                                                      planarconfig="separate"),
             "ycbcr-jpeg.tif": lambda p: tifffile.imwrite(p, rgb, photometric="rgb", compression="jpeg",
                                                         compressionargs={"level": 100}),
             "opencv.tif": lambda p: cv2.imwrite(p, rgb[..., ::-1]),
             "opencv.png": lambda p: cv2.imwrite(p, rgb[..., ::-1]),
             "pillow-rgba.png": lambda p: Image.fromarray(np.dstack([rgb, np.full((40, 50), 9, np.uint8)])).save(p),
             "pillow.bmp": lambda p: Image.fromarray(rgb).save(p)}
    for name, write in files.items():
        write(str(tmp_path / name))
        grey = read_image(tmp_path / name)
        tol = 10.0 if "jpeg" in name else 1e-3   # JPEG: subsampled chroma of random colours
        assert grey.dtype == np.float32 and grey.shape == (40, 50), name
        assert np.abs(grey - luma).max() < tol, name


def test_palette_grey_alpha_and_miniswhite(tmp_path):
    rng = np.random.default_rng(2)
    idx = rng.integers(0, 256, (30, 40), dtype=np.uint8)
    grey_map = np.tile(np.arange(256, dtype=np.uint16) * 257, (3, 1))   # an 8-bit grey palette, 16-bit in the file
    tifffile.imwrite(tmp_path / "palette.tif", idx, photometric="palette", colormap=grey_map)
    got = read_image(tmp_path / "palette.tif")
    assert got.dtype == np.uint8 and np.array_equal(got, idx)
    colour_map = rng.integers(0, 65536, (3, 256)).astype(np.uint16)
    tifffile.imwrite(tmp_path / "colour_palette.tif", idx, photometric="palette", colormap=colour_map)
    rgb = colour_map[:, idx].astype(np.float64)
    assert np.allclose(read_image(tmp_path / "colour_palette.tif"), 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2],
                       rtol=1e-5)
    Image.fromarray(idx).convert("P").save(tmp_path / "palette.png")
    assert np.array_equal(read_image(tmp_path / "palette.png"), idx)
    tifffile.imwrite(tmp_path / "grey_alpha.tif", np.dstack([idx, 255 - idx]), photometric="minisblack",
                     extrasamples=["unassalpha"])
    assert np.array_equal(read_image(tmp_path / "grey_alpha.tif"), idx)
    Image.fromarray(idx).convert("LA").save(tmp_path / "grey_alpha.png")
    assert np.array_equal(read_image(tmp_path / "grey_alpha.png"), idx)
    tifffile.imwrite(tmp_path / "white.tif", idx, photometric="miniswhite")
    assert np.array_equal(read_image(tmp_path / "white.tif"), 255 - idx)   # 0 is white in the file
    tifffile.imwrite(tmp_path / "big_endian.tif", idx.astype(np.uint16) * 200, byteorder=">", compression="lzw")
    got = read_image(tmp_path / "big_endian.tif")
    assert got.dtype == np.uint16 and np.array_equal(got, idx.astype(np.uint16) * 200)
    assert grey_frame(idx.astype(">u2")).dtype == np.uint16
    tifffile.imwrite(tmp_path / "int16.tif", idx.astype(np.int16) - 100)
    got = read_image(tmp_path / "int16.tif")
    assert got.dtype == np.float32 and np.array_equal(got, idx.astype(np.float32) - 100)


def test_content_decides_the_decoder_not_the_name(tmp_path, frames8):
    cv2.imwrite(str(tmp_path / "png_named.tif"), frames8[0])
    tifffile.imwrite(tmp_path / "tiff_named.png", frames8[0], compression="lzw")
    assert np.array_equal(read_image(tmp_path / "png_named.tif"), frames8[0])
    assert np.array_equal(read_image(tmp_path / "tiff_named.png"), frames8[0])


# ---------------------------------------------------------------------------------------------
# Files that cannot be decoded: one line naming the file, the format and what to do
# ---------------------------------------------------------------------------------------------

def _bad_folder(tmp_path, frames, name, content):
    folder = tmp_path / "images"
    folder.mkdir()
    cv2.imwrite(str(folder / "a0.png"), frames[0])
    (folder / name).write_bytes(content)
    cv2.imwrite(str(folder / "a2.png"), frames[1])
    return folder


def test_damaged_files_name_file_and_reason(tmp_path, frames8, capsys):
    lzw = cv2.imencode(".tif", frames8[0])[1].tobytes()   # OpenCV writes the directory after the data
    tifffile.imwrite(tmp_path / "lzw.tif", frames8[0], compression="lzw")   # tifffile before it
    lzw_first = (tmp_path / "lzw.tif").read_bytes()
    png = cv2.imencode(".png", frames8[0])[1].tobytes()
    jpg = cv2.imencode(".jpg", frames8[0])[1].tobytes()
    cases = [
        ("a1.tif", b"", "empty file (0 bytes)"),
        ("a1.png", b"", "empty file (0 bytes)"),
        ("a1.tiff", lzw[: len(lzw) // 2], "TIFF file without a readable page (truncated or damaged)"),
        ("a1.tif", lzw_first[: len(lzw_first) // 2],
         "cannot decode this TIFF (LZW compression; truncated or damaged?)"),
        ("a1.jpg", jpg[: len(jpg) // 2], "cannot decode this JPG file (damaged or truncated?)"),
        ("a1.bmp", b"BM" + b"\0" * 40, "cannot decode this BMP file (damaged or truncated?)"),
        ("a1.png", png[:100] + b"\0" * 50, "cannot decode this PNG file (damaged or truncated?): OSError: broken"),
        ("a1.png", b"\x89PNG garbage", "damaged PNG file: OpenCV and Pillow cannot decode it"),
        ("a1.tif", b"lab notes, not an image\n", "not an image file that OpenCV or Pillow can decode"),
        ("a1.tif", b"II*\x00\xff\xff\xff\x7f", "TIFF"),
    ]
    for k, (name, content, message) in enumerate(cases):
        sub = tmp_path / f"case{k}"
        sub.mkdir()
        folder = _bad_folder(sub, frames8, name, content)
        code, err = run_cli(capsys, folder, sub / "r.h5")
        assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, (name, err)
        assert f"frame 1 ({name}): {folder / name}: " in err and message in err, (name, err)


def test_unsupported_tiff_layouts_are_refused_clearly(tmp_path, frames8, capsys):
    f = frames8[0]
    tifffile.imwrite(tmp_path / "volume.tif", np.stack([f, f, f, f]), volumetric=True, tile=(32, 32),
                     photometric="minisblack")
    tifffile.imwrite(tmp_path / "cmyk.tif", np.dstack([f, f, f, f]), photometric="separated")
    for name, message in (("volume.tif", r"a 3-D volume page \(depth 4"), ("cmyk.tif", "CMYK TIFF data")):
        with pytest.raises(ImageReadError, match=message):
            read_image(tmp_path / name)
    code, err = run_cli(capsys, tmp_path / "volume.tif", tmp_path / "r.h5")
    assert code == 2 and "volume.tif[page 0]" in err and "3-D volume" in err, err


def test_one_pixel_and_single_frame_inputs(tmp_path, capsys):
    folder = tmp_path / "tiny"
    folder.mkdir()
    for k in range(2):
        tifffile.imwrite(folder / f"p{k}.tif", np.full((1, 1), 7, np.uint8))
    assert read_image(folder / "p0.tif").shape == (1, 1)
    code, err = run_cli(capsys, folder, tmp_path / "r.h5")
    assert code == 2 and "does not fit in the images (1 x 1 px)" in err, err
    tifffile.imwrite(tmp_path / "one_page.tif", np.zeros(SHAPE, np.uint8))
    code, err = run_cli(capsys, tmp_path / "one_page.tif", tmp_path / "r.h5")
    assert code == 2 and "single frame" in err, err


def test_without_imagecodecs_the_message_says_what_to_install(tmp_path, frames8):
    """A Python where imagecodecs cannot be imported (tifffile then uses its own few codecs): the
    LZW TIFFs OpenCV writes by default, and ZSTD/JPEG ones, fail with the package to install."""
    folder = tmp_path / "lzw"
    folder.mkdir()
    for k, f in enumerate(frames8):
        cv2.imwrite(str(folder / f"f{k}.tif"), f)
    tifffile.imwrite(tmp_path / "zstd.tif", np.stack(frames8), compression="zstd", photometric="minisblack")
    tifffile.imwrite(tmp_path / "deflate.tif", frames8[0], compression="zlib")
    script = textwrap.dedent(f"""
        import sys
        sys.modules["imagecodecs"] = None   # import imagecodecs now fails, as where it is not installed
        from optistrain.app.cli import main
        from optistrain.io.grey import read_image
        assert read_image({str(tmp_path / "deflate.tif")!r}).shape == {SHAPE}   # tifffile's own zlib
        codes = [main(["run", "--images", p, "--out", {str(tmp_path / "r.h5")!r}, "--quiet"])
                 for p in ({str(folder)!r}, {str(tmp_path / "zstd.tif")!r})]
        sys.exit(10 * codes[0] + codes[1])
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 22, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("optistrain: error:")]
    assert len(lines) == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert f"{folder / 'f0.tif'}: TIFF with LZW compression" in lines[0]
    assert "zstd.tif (page 0): TIFF with ZSTD compression" in lines[1]
    for line in lines:
        assert "needs the imagecodecs package, which is not installed (pip install imagecodecs)" in line


# ---------------------------------------------------------------------------------------------
# A real lab sequence: SUN-DIC's planar example (5 LZW TIFFs; ../shared/data/sundic_planar)
# ---------------------------------------------------------------------------------------------

def test_sundic_planar_lzw_tiffs_through_run(tmp_path, capsys):
    """SOURCE.md: 5 real 1514 x 582 8-bit LZW TIFFs of a speckled beam-like specimen, loading
    unknown, no ground truth. Checked here: the files decode through ``optistrain run``; nearly
    every point of the specimen band is valid in every frame; each displacement agrees with an
    independent estimate (OpenCV's exhaustive ZNCC template search with a parabolic sub-pixel peak,
    which shares no code with optistrain); the motion grows over the sequence (frames of a test
    under increasing load), the specimen's left end moving left; and the strain is a stretching
    along the beam that localises and grows, with contraction across the localisation."""
    folder = shared_data("sundic_planar")
    out = tmp_path / "sundic.h5"
    # The increments reach 25 px between frames 3 and 4, so a wider search than the default.
    code = main(["run", "--images", str(folder), "--roi", "0,90,1513,500", "--block", "32", "--step", "32",
                 "--search", "32", "--refine", "icgn", "--quiet", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    t = optistrain.load(out)
    images = [read_image(folder / f"img_{k}.tif") for k in range(5)]
    assert images[0].shape == (582, 1514) and images[0].dtype == np.uint8 and t.names[0] == "img_0.tif"
    act = t.active
    assert act.sum() == 611
    valid = (t.valid & act).sum(axis=1)
    assert valid.min() >= 0.95 * act.sum(), valid   # measured 585..611 of 611

    h, reach = 16, 48
    for k in range(1, 5):
        diff = []
        for i in np.flatnonzero(act & t.valid[k]):
            x, y = (int(np.floor(v)) for v in t.points[i])   # the 32-px block spans x-15 .. x+16
            y0, x0 = y - h + 1 - reach, x - h + 1 - reach
            if y0 < 0 or x0 < 0 or y + h + 1 + reach > 582 or x + h + 1 + reach > 1514:
                continue
            r = cv2.matchTemplate(images[k][y0:y + h + 1 + reach, x0:x + h + 1 + reach],
                                  images[0][y - h + 1:y + h + 1, x - h + 1:x + h + 1], cv2.TM_CCOEFF_NORMED)
            iy, ix = np.unravel_index(np.argmax(r), r.shape)
            if not (0 < iy < r.shape[0] - 1 and 0 < ix < r.shape[1] - 1):
                continue
            fx = 0.5 * (r[iy, ix - 1] - r[iy, ix + 1]) / (r[iy, ix - 1] - 2 * r[iy, ix] + r[iy, ix + 1])
            fy = 0.5 * (r[iy - 1, ix] - r[iy + 1, ix]) / (r[iy - 1, ix] - 2 * r[iy, ix] + r[iy + 1, ix])
            diff.append(np.hypot(ix - reach + fx - t.u[k][i, 0], iy - reach + fy - t.u[k][i, 1]))
        diff = np.array(diff)
        assert len(diff) > 500
        # measured: median 0.02-0.04 px, 98.6-100 % within 0.5 px
        assert np.median(diff) < 0.06 and np.mean(diff < 0.5) > 0.97, (k, np.median(diff), np.mean(diff < 0.5))

    rows, cols = t.grid_shape
    ux = np.where(t.valid & act, t.u[:, :, 0], np.nan).reshape(len(t), rows, cols)
    left = np.nanmedian(ux[:, :, 1:4], axis=(1, 2))     # left end of the specimen (x = 52..116 px)
    right = np.nanmedian(ux[:, :, -4:-1], axis=(1, 2))  # right end
    assert np.all(np.diff(left) < 0) and left[-1] < -30, left          # measured -2.4, -4.7, -14.7, -41.6 px
    assert np.all(np.diff(left - right) < 0), left - right              # measured -1.9, -4.1, -8.3, -34.6 px
    uy = np.where(t.valid & act, t.u[:, :, 1], np.nan)
    assert np.all(np.abs(np.nanmedian(uy[1:], axis=1)) < 0.5)          # along the beam: uy small

    # What the strain shows: stretching along the beam that localises near x = 900 px and grows
    # (a tensile neck: the beam contracts across there by the last frame).
    data = load_run(out)
    x = t.points.reshape(rows, cols, 2)[0, :, 0]
    ok = (data.strain.valid & act).reshape(len(t), rows, cols)
    with warnings.catch_warnings():   # columns without a valid strain (the edges) give NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        exx = np.nanmedian(np.where(ok, data.strain.exx.reshape(ok.shape), np.nan), axis=1)   # per column
        eyy = np.nanmedian(np.where(ok, data.strain.eyy.reshape(ok.shape), np.nan), axis=1)
    exx[np.isnan(exx)] = -np.inf
    peak = np.nanargmax(exx, axis=1)
    assert np.all((x[peak[1:]] > 800) & (x[peak[1:]] < 1000)), x[peak]                # measured 884-916 px
    peaks = exx[np.arange(len(t)), peak] * 1e6
    assert np.all(np.diff(peaks[1:]) > 0) and peaks[3] > 1e4 and peaks[4] > 5e4, peaks  # 2.4e3 .. 1.3e5 µε
    assert eyy[4, peak[4]] < -1e-2 and eyy[3, peak[3]] < 0, eyy[:, peak[4]]             # -4.2e4, -2.4e3 µε
