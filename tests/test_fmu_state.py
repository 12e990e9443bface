"""FMU states cannot be forged into a crash (docs/fmus.md, "FMU state and limits").

A serialized state is a 16-byte header (magic from the instantiation token, CRC-32 of the rest,
size, format) and the instance's data. Forged states are refused with Error and a message, and
leave the instance as it was: wrong magic, another component's state, a bad checksum, and, with
the checksum forged too so that the range checks are reached, delay_frames / n_sub / width out
of the bounds in variables.toml or a negative frame counter. Valid round trips replay exactly.
Both FMI versions. The scenario loader refuses an oversize camera image before anything runs."""

import ctypes
import struct
import zlib

import numpy as np
import pytest

from cosim import cli
from fmu_driver import ERROR, FMICallException, FMUInstance

HEADER = 16


def _api(p: FMUInstance):
    """(get, set, free, serialize, deserialize) of the FMU's version."""
    f = p.fmu
    if p.version == 2:
        return f.getFMUstate, f.setFMUstate, f.freeFMUstate, f.serializeFMUstate, f.deSerializeFMUstate
    return f.getFMUState, f.setFMUState, f.freeFMUState, f.serializeFMUState, f.deserializeFMUState


def serialized(p: FMUInstance) -> bytes:
    get, _, free, serialize, _ = _api(p)
    state = get()
    try:
        return serialize(state)
    finally:
        free(state)


def restore(p: FMUInstance, data: bytes) -> None:
    """Deserialize `data` and set it; raises FMICallException when the FMU refuses either."""
    _, set_, free, _, deserialize = _api(p)
    state = deserialize(data)
    try:
        set_(state)
    finally:
        free(state)


def reseal(data: bytes) -> bytes:
    """The same bytes with a CRC-32 that fits them, as a forger who read docs/fmus.md would make it."""
    b = bytearray(data)
    struct.pack_into("<I", b, 4, zlib.crc32(bytes(b[HEADER:])))
    return bytes(b)


def field_offset(path, name: str, a: int, b: int) -> int:
    """Byte offset of Integer parameter `name` in a serialized state: where two states differing
    only in it (a vs b) differ after the header."""
    states = []
    for value in (a, b):
        with FMUInstance(path, "probe", initialize=False) as p:
            p.set(name, value)
            states.append(serialized(p))
    diff = [i for i in range(HEADER, len(states[0])) if states[0][i] != states[1][i]]
    assert diff and diff[-1] - diff[0] < 4, diff
    offset = diff[0] - diff[0] % 4
    assert struct.unpack_from("<i", states[0], offset)[0] == a
    return offset


def forged(data: bytes, offset: int, value: int, fmt: str = "<i") -> bytes:
    b = bytearray(data)
    struct.pack_into(fmt, b, offset, value)
    return reseal(bytes(b))


CAMERA = {"delay_frames": 3, "rate_mode": 1, "noise_std": 0.5, "seed": 7}
INPUT = [0.6, 0.2, 0.4]


def steps(p: FMUInstance, n: int, h: float = 1e-3) -> np.ndarray:
    out = []
    for k in range(n):
        p.set("p", [INPUT[0] + 0.01 * k, INPUT[1], INPUT[2]])
        p.set("p_dot", [0.1, 0.0, 0.0])
        p.step(None, h)
        out.append(np.concatenate([p.get("s"), p.get("s_dot")]))
    return np.array(out)


def refused(p: FMUInstance, data: bytes, text: str) -> None:
    """`data` is refused with Error and a message containing `text`."""
    n = len(p.messages)
    with pytest.raises(FMICallException) as exc:
        restore(p, data)
    assert exc.value.status == ERROR
    new = [m.text for m in p.messages[n:] if m.status == ERROR]
    assert any(text in m for m in new), new


# ---------------------------------------------------------------- valid states
def test_round_trip_replays_exactly(any_fmu_paths):
    with FMUInstance(any_fmu_paths["Camera"], "camera", CAMERA) as p:
        steps(p, 10)
        data = serialized(p)
        after = steps(p, 10)
        restore(p, data)
        p.time = 10e-3
        np.testing.assert_array_equal(steps(p, 10), after)
    with FMUInstance(any_fmu_paths["Camera"], "other", CAMERA) as q:   # another instance takes it too
        restore(q, data)
        q.time = 10e-3
        np.testing.assert_array_equal(steps(q, 10), after)


def test_serialized_header(any_fmu_paths):
    """Magic per FMU (a Camera's is not a Plant's), CRC-32 of the body, size, format 1."""
    magics = {}
    for name in ("Camera", "Plant"):
        with FMUInstance(any_fmu_paths[name], name) as p:
            data = serialized(p)
        magic, crc, size, fmt = struct.unpack_from("<IIII", data)
        assert crc == zlib.crc32(data[HEADER:]) and size == len(data) and fmt == 1
        magics[name] = magic
    assert magics["Camera"] != magics["Plant"]


# ---------------------------------------------------------------- forged states
def _refused_and_unchanged(path, forge, text, params=CAMERA):
    """A Camera forged by `forge(valid bytes)` is refused; the instance then steps as an untouched twin."""
    with FMUInstance(path, "camera", params) as p, FMUInstance(path, "twin", params) as twin:
        steps(p, 5)
        steps(twin, 5)
        refused(p, forge(serialized(p)), text)
        np.testing.assert_array_equal(steps(p, 10), steps(twin, 10))


def test_wrong_magic_refused(any_fmu_paths):
    _refused_and_unchanged(any_fmu_paths["Camera"], lambda d: reseal(bytes([d[0] ^ 1]) + d[1:]),
                           "not a state of this FMU")


def test_bad_checksum_refused(any_fmu_paths):
    def flip(d):
        b = bytearray(d)
        b[len(b) // 2] ^= 0x10
        return bytes(b)
    _refused_and_unchanged(any_fmu_paths["Camera"], flip, "checksum does not match")


def test_truncated_state_refused(any_fmu_paths):
    _refused_and_unchanged(any_fmu_paths["Camera"], lambda d: d[:-8], "is not a state of this FMU")


def test_other_components_state_refused(any_fmu_paths):
    with FMUInstance(any_fmu_paths["Plant"], "plant") as plant:
        other = serialized(plant)
    _refused_and_unchanged(any_fmu_paths["Camera"], lambda d: other, "is not a state of this FMU")
    # padded to the Camera's size, with a fitting checksum: the magic still tells
    _refused_and_unchanged(any_fmu_paths["Camera"], lambda d: reseal(other + bytes(len(d) - len(other))),
                           "wrong magic number")


@pytest.mark.parametrize("name,value,text", [
    ("delay_frames", 1_000_000, "delay_frames = 1000000 is out of range: it must be <= 100"),
    ("delay_frames", -1, "delay_frames = -1 is out of range: it must be >= 0"),
    ("width", 100_000, "width = 100000 is out of range: it must be <= 8192"),
    ("height", 0, "height = 0 is out of range: it must be >= 1"),
    ("rate_mode", 2, "rate_mode = 2 is out of range"),
])
def test_camera_parameter_out_of_range_refused(any_fmu_paths, name, value, text):
    offset = field_offset(any_fmu_paths["Camera"], name, *((0, 1) if name == "rate_mode" else (3, 77)))
    _refused_and_unchanged(any_fmu_paths["Camera"], lambda d: forged(d, offset, value), text)


def test_camera_frame_counter_refused(any_fmu_paths):
    """Internal state the table does not cover: the model's own check (model_check_state)."""
    path = any_fmu_paths["Camera"]
    with FMUInstance(path, "a", CAMERA) as a, FMUInstance(path, "b", CAMERA) as b:
        steps(a, 3)
        steps(b, 4)
        sa, sb = serialized(a), serialized(b)
    # `steps` (a long) is the first field after the delay line that goes 3 -> 4
    at = next(i for i in range(HEADER, len(sa) - 8, 8)
              if struct.unpack_from("<q", sa, i)[0] == 3 and struct.unpack_from("<q", sb, i)[0] == 4)
    _refused_and_unchanged(path, lambda d: forged(d, at, -5, "<q"), "steps = -5 frames captured")
    _refused_and_unchanged(path, lambda d: forged(d, at, 2**63 - 1, "<q"), "frames captured")


@pytest.mark.parametrize("value,text", [(2**31 - 1, "n_sub = 2147483647 is out of range: it must be <= 100000"),
                                        (0, "n_sub = 0 is out of range: it must be >= 1")])
def test_plant_n_sub_out_of_range_refused(any_fmu_paths, value, text):
    path = any_fmu_paths["Plant"]
    offset = field_offset(path, "n_sub", 3, 77)
    with FMUInstance(path, "plant") as p, FMUInstance(path, "twin") as twin:
        for q in (p, twin):
            q.set("q_dot_ref", [0.5, -0.2, 0.01])
            q.step(None, 1e-3)
        refused(p, forged(serialized(p), offset, value), text)
        for q in (p, twin):
            q.step(None, 1e-3)
        np.testing.assert_array_equal(p.get("q"), twin.get("q"))


def test_forged_in_memory_state_refused_by_set(any_fmu_paths):
    """setFMUstate re-checks too: a state edited in memory (it holds the serialized bytes) is refused."""
    path = any_fmu_paths["Camera"]
    offset = field_offset(path, "delay_frames", 3, 77)
    with FMUInstance(path, "camera", CAMERA) as p:
        steps(p, 5)
        get, set_, free, serialize, _ = _api(p)
        state = get()
        bad = forged(serialize(state), offset, 1_000_000)
        ctypes.memmove(state, bad, len(bad))
        with pytest.raises(FMICallException) as exc:
            set_(state)
        free(state)
        assert exc.value.status == ERROR
        assert any("delay_frames = 1000000 is out of range" in m for m in p.texts(ERROR)), p.messages
        p.step(None, 1e-3)


# ---------------------------------------------------------------- scenario limits
@pytest.mark.parametrize("override", ["camera.width=100000", "camera.height=100000"])
def test_oversize_image_refused_before_the_run(tmp_path, capsys, fmu_dir, override):
    out = tmp_path / "run.mcap"
    code = cli.main(["run", "positioning-kinematic", "--set", override, "--image", "--out", str(out),
                     "--fmu-dir", str(fmu_dir), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "maximum 8192" in err, err
    assert not list(tmp_path.glob("run.mcap*"))
