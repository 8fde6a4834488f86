"""The tracking loop's frame read-ahead (io/read_ahead.py) and its per-frame time split: results
identical with and without it, at most one frame read ahead, errors where they were, the split."""

from __future__ import annotations

import os

import numpy as np
import pytest
import tifffile

import optistrain
from optistrain import FrameError, synthetic
from optistrain.analysis.tracking import sequence
from optistrain.analysis.tracking.frame_buffers import FrameBuffers
from optistrain.io.read_ahead import ReadAhead

SHAPE = (160, 192)


@pytest.fixture(scope="module")
def frames():
    fields = [synthetic.uniaxial(0.004 * k, 0.3, center=(95.5, 79.5), translation=(0.6 * k, 0.3 * k))
              for k in range(8)]
    return list(synthetic.sequence(SHAPE, fields, noise=1.0, seed=4)), fields


def run(frames, read_ahead: bool, monkeypatch, **options):
    monkeypatch.setattr(sequence, "READ_AHEAD", read_ahead)
    return optistrain.track(frames, block=32, step=16, search=4, progress=False, **options)


@pytest.mark.parametrize("refine", [None, "icgn"])
def test_same_results_with_and_without_read_ahead(frames, tmp_path, monkeypatch, refine):
    images, fields = frames
    stack = tmp_path / "stack.tif"
    with tifffile.TiffWriter(stack) as tif:
        for im in images:
            tif.write(np.clip(np.rint(im), 0, 255).astype(np.uint8))
    a = run(stack, True, monkeypatch, refine=refine, out=tmp_path / "a.h5")
    b = run(stack, False, monkeypatch, refine=refine, out=tmp_path / "b.h5")
    for name in ("u", "score", "status", "base"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    if refine is not None:
        assert np.array_equal(a.gradient, b.gradient)
    # and right: the final frame against the exact field (8-bit rounding: a few hundredths of a px)
    err = a.u[-1] - synthetic.truth(fields[-1], a.points)
    assert np.sqrt(np.mean(np.sum(err[a.valid[-1]] ** 2, axis=1))) < 0.05


def test_at_most_one_frame_ahead(frames, monkeypatch):
    images, _ = frames
    pulled = []

    def source():
        for k, im in enumerate(images):
            pulled.append(k)
            yield im
    ahead = []
    monkeypatch.setattr(sequence, "READ_AHEAD", True)
    t = optistrain.track(source(), block=32, step=16, search=4, progress=False,
                         callback=lambda i, f: ahead.append(len(pulled) - 1 - i) or i < 5)
    assert len(t) == 6 and not t.complete
    # while frame i is handled, frames up to i + 1 have been taken from the source, never more
    assert max(ahead) <= 1 and len(pulled) <= 7


def test_a_bad_frame_keeps_the_frames_before(frames, tmp_path, monkeypatch):
    images, _ = frames
    folder = tmp_path / "seq"
    folder.mkdir()
    for k, im in enumerate(images[:5]):
        tifffile.imwrite(folder / f"f{k}.tif", np.clip(np.rint(im), 0, 255).astype(np.uint8))
    (folder / "f5.tif").write_bytes(b"not a tiff")
    for ahead in (True, False):
        monkeypatch.setattr(sequence, "READ_AHEAD", ahead)
        with pytest.raises(FrameError, match="frame 5") as info:
            optistrain.track(folder, block=32, step=16, search=4, progress=False, out=tmp_path / f"r{ahead}.h5",
                             overwrite=True)
        assert len(info.value.track) == 5 and not info.value.track.complete


def test_time_split(frames, monkeypatch):
    images, _ = frames
    t = run(images, True, monkeypatch, refine="icgn")
    split = t.timing["frames"]
    assert split.shape == (len(images), len(sequence.FRAME_SPLIT))
    assert (split >= 0).all() and (split[1:, 1] > 0).all() and (split[1:, 2] > 0).all()  # match, refine
    for k, key in enumerate(sequence.FRAME_SPLIT):
        assert t.timing[key] == pytest.approx(split[:, k].sum())
    assert t.timing["read_wait"] > 0
    inline = run(images, False, monkeypatch)  # no thread: the loop waits for every read, frame 0 aside
    assert inline.timing["read_wait"] >= inline.timing["frames"][1:, 0].sum()
    plain = run(images, True, monkeypatch, refine=None)
    assert (plain.timing["frames"][:, 2] == 0).all() and plain.timing["refine"] == 0


def test_read_ahead_order_and_errors():
    items = iter([1, 2, 3])

    def produce():
        value = next(items, None)
        if value == 3:
            raise ValueError("three")
        return value
    for background in (True, False):
        items = iter([1, 2, 3])
        with ReadAhead(produce, background=background) as reader:
            assert reader.next() == 1 and reader.next() == 2
            with pytest.raises(ValueError, match="three"):
                reader.next()
            assert reader.next() is None


def test_reused_frame_buffers_change_nothing(frames, monkeypatch):
    """uint8 frames go through the reused float32 buffers, the same frames given as float32 do not:
    same results (and the buffers' pixels are exact)."""
    images, _ = frames
    eight = [np.clip(np.rint(im), 0, 255).astype(np.uint8) for im in images]
    a = run(eight, True, monkeypatch, refine="icgn", update=3)  # base updates: a kept buffer must stay intact
    b = run([im.astype(np.float32) for im in eight], True, monkeypatch, refine="icgn", update=3)
    assert a.updated.sum() >= 2
    for name in ("u", "score", "status", "base", "gradient"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_a_held_frame_buffer_is_never_reused():
    pool = FrameBuffers((3, 4), capacity=2)
    frame = np.arange(12, dtype=np.uint16).reshape(3, 4) * 1000
    a, b, c = (pool.converted(frame + k) for k in range(3))  # all held: three arrays (the third not kept)
    assert len({id(a), id(b), id(c)}) == 3
    assert np.array_equal(c, (frame + 2).astype(np.float32))
    id_a, id_b = id(a), id(b)
    del b
    d = pool.converted(frame + 5)
    assert id(d) == id_b and np.array_equal(d, (frame + 5).astype(np.float32))  # free: reused
    view = a[1:]
    del a
    e = pool.converted(frame + 7)
    assert id(e) != id_a  # a view still holds the first buffer
    assert np.array_equal(view, (frame[1:]).astype(np.float32))
    assert not pool.accepts(frame.astype(np.float32)) and not pool.accepts(frame[:2])


def test_read_ahead_by_default_only_where_a_core_is_free(monkeypatch):
    """READ_AHEAD = None (the default): a background reader only when the matching threads leave a
    core free (on 2 cores matching on both, the reader made each 24 Mpx frame 25-35 % slower)."""
    monkeypatch.setattr(sequence, "READ_AHEAD", None)
    monkeypatch.setattr(os, "cpu_count", lambda: 4)
    assert not sequence.reads_ahead(None) and not sequence.reads_ahead(4)
    assert sequence.reads_ahead(3) and sequence.reads_ahead(1)
    monkeypatch.setattr(sequence, "READ_AHEAD", True)
    assert sequence.reads_ahead(None)
    monkeypatch.setattr(sequence, "READ_AHEAD", False)
    assert not sequence.reads_ahead(1)
