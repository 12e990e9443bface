"""The camera image's two PNG encoders: the C one (image_png.c) gives the NumPy reference's bytes for
every frame, both give the pixels the coverage formulas say, bad coordinates draw nothing, and the
NumPy encoder takes over when C cannot be built."""

import io
import math
import struct
import threading
import zlib

import numpy as np
import pytest
from PIL import Image

from cosim.errors import BuildError
from cosim.record import image
from cosim.record.image import TARGET_RADIUS_PX, TOOL_RADIUS_PX, ImageEncoder
from pngfile import png_chunks

SIZES = ((640, 480), (641, 479), (7, 5), (1, 1), (3000, 40))   # 3000 px: a run of rows beyond deflate's 32 kB window


def _encoders(width, height):
    compiled, numpy_ = ImageEncoder(width, height, compiled=True), ImageEncoder(width, height, compiled=False)
    assert compiled.compiled and not numpy_.compiled
    return compiled, numpy_


def _mark_sets(width, height, rng, count):
    """Mark sets of every kind: none, random ones on and around the image, on its borders and
    corners, piled on one spot, on half-pixel centres (whole-pixel distances: coverages of exactly
    0.5, rounding ties), beyond the image by just the reach."""
    def anywhere(n):
        return [(float(x), float(y)) for x, y in rng.uniform(-15, [width + 15, height + 15], (n, 2))]
    edges = [(0.0, 0.0), (width, height), (0.0, height), (width, 0.0), (width / 2, 0.0), (-0.5, height / 2),
             (width + 0.5, height / 2), (-TARGET_RADIUS_PX - 2.9, 1.0), (width + TARGET_RADIUS_PX + 2.9, 0.0)]
    sets = [([], []), (edges, []), ([], edges), (edges, edges)]
    for _ in range(count):
        kind = rng.integers(4)
        n_tool, n_target = rng.integers(0, 5, 2)
        if kind == 0:
            tool, target = anywhere(n_tool), anywhere(n_target)
        elif kind == 1:                         # overlapping, around one point
            cx, cy = rng.uniform(0, [width, height])
            tool = [(cx + dx, cy + dy) for dx, dy in rng.normal(0, 4, (n_tool, 2))]
            target = [(cx + dx, cy + dy) for dx, dy in rng.normal(0, 4, (n_target, 2))]
        elif kind == 2:                         # on half-pixel centres
            tool = [(x + 0.5, y + 0.5) for x, y in rng.integers(-3, [width + 3, height + 3], (n_tool, 2))]
            target = [(x + 0.5, y + 0.5) for x, y in rng.integers(-3, [width + 3, height + 3], (n_target, 2))]
        else:                                   # picked from the border cases, plus a random one
            tool = [edges[i] for i in rng.integers(len(edges), size=n_tool)] + anywhere(1)
            target = [edges[i] for i in rng.integers(len(edges), size=n_target)]
        sets.append((tool, target))
    return sets


@pytest.mark.parametrize("width,height", SIZES)
def test_the_compiled_encoder_gives_the_numpy_encoders_bytes(width, height):
    rng = np.random.default_rng(width * 1000 + height)
    compiled, numpy_ = _encoders(width, height)
    for tool, target in _mark_sets(width, height, rng, 150 if width * height < 10**6 else 40):
        assert compiled.png(tool, target) == numpy_.png(tool, target), (tool, target)
    # and the encoders' state carries nothing from one frame to the next
    assert compiled.png([], []) == numpy_.png([], [])


@pytest.mark.parametrize("width,height", SIZES[:3])
def test_a_batch_of_frames_is_each_frames_png(width, height):
    """`pngs` (one C call for as many frames as its buffer holds; more calls beyond) gives each frame's
    `png`: several calls for these 700 frames of 640 x 480, frames of no marks and of marks nowhere among them."""
    rng = np.random.default_rng(7)
    compiled, numpy_ = _encoders(width, height)
    sets = _mark_sets(width, height, rng, 100) * 7
    sets[5:5] = [([(math.nan, 3.0)], [(math.inf, 1.0)]), ([], [])]
    frames = compiled._compiled
    calls = []

    class Counting:     # the library, counting the batch calls
        def __getattr__(self, name):
            function = getattr(lib, name)
            return (lambda *a: calls.append(a[1]) or function(*a)) if name == "image_png_frames" else function
    lib, frames._lib = frames._lib, Counting()
    batch = compiled.pngs(sets)
    assert batch == [numpy_.png(tool, target) for tool, target in sets]
    assert numpy_.pngs(sets[:20]) == batch[:20] and compiled.pngs([]) == []
    if (width, height) == (640, 480):
        assert len(calls) >= 3 and calls[0] == len(sets) > calls[1] > calls[2], calls


def _decoded(data: bytes, width: int, height: int) -> np.ndarray:
    """The pixels of an 8-bit grey, unfiltered PNG, every chunk's CRC-32 and the stream's Adler-32 checked."""
    chunks = png_chunks(data)
    assert [kind for kind, _ in chunks] == [b"IHDR", b"IDAT", b"IEND"]
    assert chunks[0][1] == struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    scanlines = np.frombuffer(zlib.decompress(chunks[1][1]), dtype=np.uint8).reshape(height, width + 1)
    assert (scanlines[:, 0] == 0).all()              # filter: none
    return scanlines[:, 1:]


def _oracle(width, height, tool, target) -> np.ndarray:
    """The frame from the formulas, over every pixel (no boxes): black with a level-40 grid line on
    every 80th row and column, then the brightest of each pixel's coverages: a tool disc of radius
    5 px covers clip(5.5 - d, 0, 1) of a pixel whose centre is d px from its centre (level 255), a
    target ring of radius 8 px and width 2 px clip(1.5 - |d - 8|, 0, 1) (level 128)."""
    frame = np.zeros((height, width))
    frame[::80, :] = frame[:, ::80] = 40
    ys, xs = np.mgrid[0:height, 0:width] + 0.5          # pixel centres
    for marks, cover, peak in ((tool, lambda d: 5.5 - d, 255), (target, lambda d: 1.5 - abs(d - 8.0), 128)):
        for cx, cy in marks:
            if math.isfinite(cx) and math.isfinite(cy):
                d = np.hypot(xs - cx, ys - cy)
                frame = np.maximum(frame, np.round(np.clip(cover(d), 0, 1) * peak))
    return frame.astype(np.uint8)


@pytest.mark.parametrize("width,height", SIZES[:4])
def test_both_encoders_draw_the_coverage_formulas(width, height):
    assert (TOOL_RADIUS_PX, TARGET_RADIUS_PX) == (5.0, 8.0)   # the oracle's numbers
    rng = np.random.default_rng(3)
    compiled, numpy_ = _encoders(width, height)
    for tool, target in _mark_sets(width, height, rng, 25):
        expected = _oracle(width, height, tool, target)
        for encoder in (compiled, numpy_):
            data = encoder.png(tool, target)
            pixels = _decoded(data, width, height)
            # exact: hypot and the encoders' sqrt(dx^2 + dy^2) could differ in the last bit, but
            # not for these marks (it would take a coverage within a rounding of a level's tie)
            assert (pixels == expected).all(), (tool, target)
            assert (np.array(Image.open(io.BytesIO(data))) == pixels).all()


def test_marks_at_nan_or_infinity_draw_nothing_and_huge_ones_clip():
    nowhere = [(math.nan, 10.0), (10.0, math.nan), (math.inf, 5.0), (-math.inf, -math.inf), (math.nan, math.inf)]
    far = [(1e300, 1e300), (-1e300, 20.0), (20.0, -1e300), (2.0**63, 1.0), (-(2.0**63), 1.0)]
    real = [(20.3, 17.8)], [(30.0, 25.5)]
    for width, height in ((64, 48), (1, 1)):
        compiled, numpy_ = _encoders(width, height)
        alone = numpy_.png(*real)
        for junk in (nowhere, far, nowhere + far):
            for tool, target in ((junk + real[0], real[1]), (real[0], real[1] + junk), (junk + real[0], junk + real[1])):
                assert compiled.png(tool, target) == numpy_.png(tool, target) == alone
            assert compiled.png(junk, junk) == numpy_.png(junk, junk) == numpy_.png([], [])


def test_the_numpy_encoder_takes_over_when_c_cannot_be_built(monkeypatch, tmp_path):
    monkeypatch.setenv("SCARA_COSIM_FMU_DIR", str(tmp_path))     # nothing built there yet
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    image._library.cache_clear()
    try:
        encoder = ImageEncoder(64, 48)
        assert not encoder.compiled
        with pytest.raises(BuildError, match="could not be built"):
            ImageEncoder(64, 48, compiled=True)
        assert _decoded(encoder.png([(10.0, 10.0)], []), 64, 48)[9, 9] == 255
    finally:
        monkeypatch.undo()
        image._library.cache_clear()
    assert ImageEncoder(64, 48).compiled


def test_the_compiled_encoder_is_built_into_the_folder_asked_for(tmp_path):
    encoder = ImageEncoder(64, 48, fmu_dir=tmp_path)
    assert encoder.compiled and (tmp_path / "lib" / "image_png.so").is_file()
    assert encoder.png([(10.0, 10.0)], [(30.0, 20.0)]) == ImageEncoder(64, 48, compiled=False).png(
        [(10.0, 10.0)], [(30.0, 20.0)])


def test_encoders_in_two_threads_at_once_each_give_their_frames():
    """The C calls run without the GIL; each encoder's state is its own."""
    rng = np.random.default_rng(11)
    frames = [_mark_sets(320, 240, rng, 60) for _ in range(2)]
    expected = [[ImageEncoder(320, 240, compiled=False).png(*marks) for marks in f] for f in frames]
    got = [None, None]

    def encode(k):
        encoder = ImageEncoder(320, 240, compiled=True)
        got[k] = [encoder.png(*marks) for marks in frames[k] for _ in range(3)][::3]
    threads = [threading.Thread(target=encode, args=(k,)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert got == expected
