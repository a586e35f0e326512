"""Property-based tests (Hypothesis) of every input reader: a valid file, then random truncations, byte flips,
inserted bytes, numbers replaced by NaN/inf/garbage, lines dropped or repeated — each mutant either loads (and
then holds finite numbers only) or raises the project's InputError, never another exception.

Fast by default (``EGOPOSE_FUZZ_EXAMPLES``, 60 examples a reader); a fuzzing session raises it, e.g.
``EGOPOSE_FUZZ_EXAMPLES=3000 pytest tests/test_fuzz.py`` (docs/robustness.md: what such sessions found).
"""

from __future__ import annotations

import io
import os
import re
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.control import currently_in_test_context  # noqa: E402

from egopose.errors import InputError  # noqa: E402

EXAMPLES = int(os.environ.get("EGOPOSE_FUZZ_EXAMPLES", "60"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize="EGOPOSE_FUZZ_EXAMPLES" not in os.environ,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
#: what a number in a text file is replaced by
TOKENS = [b"nan", b"NaN", b"inf", b"-inf", b"1e999", b"-1e999", b"", b"-", b"+", b".", b"0", b"-0", b"1e-320",
          b"99999999999999999999999", b"3.5.1", b"0x10", b"1,5", b"\xff\xfe", b"{", b"}", b"End", b"JOINT",
          b"CHANNELS", b"begin", b"end", b":bonedata", b"root"]


@st.composite
def mutated(draw, data: bytes, text: bool = True) -> bytes:
    """``data`` after 1-3 random edits (text files also get token and line edits)."""
    ops = ["truncate", "flip", "insert", "delete"] + (["token", "token", "drop_line", "dup_line"] if text else [])
    out = bytearray(data)
    for op in draw(st.lists(st.sampled_from(ops), min_size=1, max_size=3)):
        n = len(out)
        if op == "truncate":
            out = out[:draw(st.integers(0, n))]
        elif op == "flip" and n:
            out[draw(st.integers(0, n - 1))] ^= draw(st.integers(1, 255))
        elif op == "insert":
            i = draw(st.integers(0, n))
            out[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete" and n:
            i = draw(st.integers(0, n - 1))
            del out[i:i + draw(st.integers(1, 16))]
        elif op == "token":
            spans = [m.span() for m in re.finditer(rb"\S+", bytes(out))]
            if spans:
                a, b = spans[draw(st.integers(0, len(spans) - 1))]
                out[a:b] = draw(st.sampled_from(TOKENS))
        elif op in ("drop_line", "dup_line"):
            lines = bytes(out).split(b"\n")
            i = draw(st.integers(0, len(lines) - 1))
            lines[i:i + 1] = [] if op == "drop_line" else [lines[i], lines[i]]
            out = bytearray(b"\n".join(lines))
    return bytes(out)


def _loads_or_input_error(fn):
    """Run ``fn()``: an InputError is a pass; a result is checked by the caller; anything else fails."""
    try:
        out = fn()
    except InputError as e:
        assert str(e) and "\n" not in str(e), repr(str(e))  # one message
        _event("refused (InputError)")
        return None
    _event("loaded")
    return out


def _event(what: str) -> None:
    """Count an outcome in Hypothesis' statistics (``--hypothesis-show-statistics``), inside a property only."""
    if currently_in_test_context():
        event(what)


def _finite_motions(motions) -> None:
    for m, _ in motions:
        assert np.isfinite(m.positions).all() and np.isfinite(m.rest_pos).all() and m.fps > 0


# ---- mocap readers -------------------------------------------------------------------------------------------
def _bvh_seed() -> bytes | None:
    """A real CMU rig (the development mocap beside the repository, see conftest.py), cut to 4 frames."""
    src = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh" / "cmu_01_01.bvh"
    if not src.exists():
        if os.environ.get("CI"):
            raise RuntimeError(f"CI must have the shared mocap at {src}")
        return None
    head, motion = src.read_text().split("MOTION", 1)
    lines = motion.strip().splitlines()
    return (head + "MOTION\nFrames: 4\n" + lines[1] + "\n" + "\n".join(lines[2:6]) + "\n").encode()


BVH_SEED = _bvh_seed()
needs_bvh = pytest.mark.skipif(BVH_SEED is None, reason="shared mocap not found (see conftest.py)")


def _load(data: bytes, name: str, extra: dict[str, bytes] | None = None):
    from egopose.mocap.load import load_motions

    with tempfile.TemporaryDirectory() as d:
        for n, b in (extra or {}).items():
            (Path(d) / n).write_bytes(b)
        f = Path(d) / name
        f.write_bytes(data)
        out = _loads_or_input_error(lambda: load_motions(f))
        if out is not None:
            _finite_motions(out)


@needs_bvh
def test_the_bvh_seed_loads():
    from egopose.mocap.load import load_motions

    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "x.bvh").write_bytes(BVH_SEED)
        assert load_motions(Path(d) / "x.bvh")[0][0].positions.shape[0] == 4


@needs_bvh
@FUZZ
@given(mutated(BVH_SEED or b""))
def test_bvh_reader_loads_or_raises_input_error(data):
    _load(data, "cmu_01_01.bvh")


def _asf_amc_seed() -> tuple[bytes, bytes]:
    from test_asf_amc import cmu_amc, cmu_asf

    return cmu_asf().encode(), cmu_amc([{"root": [0, 17, 0, 0, 0, 0]}, {"root": [1, 17, 0, 0, 10, 0]}]).encode()


ASF_SEED, AMC_SEED = _asf_amc_seed()


def test_the_asf_amc_seed_loads():
    from egopose.mocap.load import load_motions

    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "16.asf").write_bytes(ASF_SEED)
        (Path(d) / "16_01.amc").write_bytes(AMC_SEED)
        assert load_motions(Path(d) / "16_01.amc")[0][0].positions.shape[0] == 2


@FUZZ
@given(st.one_of(mutated(ASF_SEED).map(lambda b: ("asf", b)), mutated(AMC_SEED).map(lambda b: ("amc", b))))
def test_asf_amc_reader_loads_or_raises_input_error(which_data):
    which, data = which_data
    asf, amc = (data, AMC_SEED) if which == "asf" else (ASF_SEED, data)
    _load(amc, "16_01.amc", {"16.asf": asf})


def _epmocap_seed(T: int = 3) -> bytes:
    def s(x: str) -> bytes:
        return struct.pack("<I", len(x)) + x.encode()

    body = b"EPMOCAP1" + struct.pack("<I", 1) + s("CMU_016_22") + struct.pack("<Id", T, 1 / 30) + struct.pack("<I", 3)
    rng = np.random.default_rng(0)
    q = np.tile([1.0, 0, 0, 0], (T, 1))
    for name, arr in (("position", np.tile([0, 0, 0.9], (T, 1))), ("quaternion", q),
                      ("joints", rng.uniform(-0.3, 0.3, (T, 56)))):
        body += s(name) + struct.pack("<I", arr.shape[1]) + arr.astype("<f4").tobytes()
    return body


EP_SEED = _epmocap_seed()


def test_the_epmocap_seed_loads():
    from egopose.mocap.load import load_motions

    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "x.bin").write_bytes(EP_SEED)
        assert load_motions(Path(d) / "x.bin")[0][0].positions.shape[0] == 3


def _floats_replaced(draw, data: bytes) -> bytes:
    """Some float32 of an EPMOCAP payload replaced by NaN, ±inf or a huge value (the header stays valid)."""
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(40, len(out) - 4))
        out[i:i + 4] = struct.pack("<f", draw(st.sampled_from([np.nan, np.inf, -np.inf, 3e38, -3e38, 1e-45])))
    return bytes(out)


@FUZZ
@given(st.one_of(mutated(EP_SEED, text=False), st.composite(lambda draw: _floats_replaced(draw, EP_SEED))(),
                 st.integers(0, 6).map(_epmocap_seed)))
def test_epmocap_reader_loads_or_raises_input_error(data):
    _load(data, "x.bin")


# ---- the video input path (a video file or an ego.npy) --------------------------------------------------------
def _frames(T=5, size=16, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (T, size, size, 3), dtype=np.uint8)


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


NPY_SEED = _npy_bytes(_frames())


def _through_the_input_path(data: bytes, name: str) -> None:
    """What ``egopose estimate`` does with a file before the model sees it: read the frames, then optical flow."""
    from egopose.features.flow import compute_flow
    from egopose.pipelines.common import read_frames

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / name
        f.write_bytes(data)
        flow = _loads_or_input_error(lambda: compute_flow(np.asarray(read_frames(f)), path=f))
        if flow is not None:
            assert np.isfinite(flow).all() and flow.shape[-1] == 2


@st.composite
def odd_arrays(draw) -> bytes:
    """Arrays of the wrong kind: float frames with NaN/inf, wrong channel counts, too few or too small frames."""
    T = draw(st.integers(0, 4))
    H, W = draw(st.integers(0, 20)), draw(st.integers(0, 20))
    C = draw(st.sampled_from([1, 2, 3, 4]))
    dtype = draw(st.sampled_from(["uint8", "float32", "float64", "int16", "bool"]))
    a = np.zeros((T, H, W, C), dtype=dtype)
    if dtype.startswith("float") and a.size:
        a.flat[draw(st.integers(0, a.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    if draw(st.booleans()):
        a = a.reshape(draw(st.sampled_from([(-1,), (T, -1), (T, H, -1)])) if a.size else (0,))
    return _npy_bytes(a)


@FUZZ
@given(st.one_of(mutated(NPY_SEED, text=False), odd_arrays()))
def test_ego_npy_loads_or_raises_input_error(data):
    _through_the_input_path(data, "ego.npy")


def _mp4_seed() -> bytes:
    import imageio.v2 as imageio

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "v.mp4"
        with imageio.get_writer(f, format="FFMPEG", mode="I", fps=30, codec="libx264", macro_block_size=1,
                                ffmpeg_log_level="error") as wr:
            for frame in _frames(8, 16):
                wr.append_data(frame)
        return f.read_bytes()


@pytest.fixture(scope="module")
def mp4_seed():
    return _mp4_seed()


def test_the_mp4_seed_loads(mp4_seed):
    _through_the_input_path(mp4_seed, "v.mp4")


@settings(FUZZ, max_examples=max(EXAMPLES // 2, 10))
@given(data=st.data())
def test_a_video_file_loads_or_raises_input_error(mp4_seed, data):
    _through_the_input_path(data.draw(mutated(mp4_seed, text=False)), "v.mp4")
