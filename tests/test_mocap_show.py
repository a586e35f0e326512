"""The retargeting viewer: mp4 + PNG strip of the humanoid beside its source skeleton, headless."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

BVH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh" / "cmu_131_01.bvh"
W, H, N, STRIP = 160, 120, 20, 8
TEXT_ROWS = 16  # the frame label sits in the top rows at this size


def _skip_or_fail(reason: str):
    if os.environ.get("CI"):
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope="module")
def hum():
    from egopose.humanoid.model import Humanoid

    return Humanoid.load()


@pytest.fixture(scope="module")
def gl(hum):
    from egopose.errors import InputError
    from egopose.video.gl import OffscreenRenderer

    try:
        OffscreenRenderer(hum.model, 16, 16).close()
    except InputError as e:
        _skip_or_fail(str(e))


@pytest.fixture(scope="module")
def ref(hum):
    from egopose.mocap.load import load_motions
    from egopose.humanoid.retarget import retarget

    if not BVH.is_file():
        _skip_or_fail(f"shared mocap not found at {BVH}")
    m, r = load_motions(BVH)[0]
    ref = retarget(m, r, hum)
    ref.motion, ref.roles = m, r  # for the source's end bones
    return ref


@pytest.fixture(scope="module")
def ends(hum, ref):
    from egopose.viz.mocap_show import source_leaf_ends

    return source_leaf_ends(ref.motion, ref.roles, hum, ref.meta["scale"], ref.fps)


@pytest.fixture(scope="module")
def shown(hum, ref, ends, gl, tmp_path_factory):
    from egopose.viz.mocap_show import render_beside_source

    out = tmp_path_factory.mktemp("show")
    info = render_beside_source(hum, ref.qpos[:N], ref.source_pos[:N], source_ends=ends[:N], out_mp4=out / "take.mp4",
                       out_png=out / "take.png", width=W, height=H, strip_frames=STRIP)
    return out, info


def _video(path: Path) -> np.ndarray:
    import imageio.v2 as imageio

    with imageio.get_reader(path, format="FFMPEG") as r:
        return np.stack([np.asarray(f) for f in r])


def _strip(path: Path) -> np.ndarray:
    import imageio.v2 as imageio

    return np.asarray(imageio.imread(path))[..., :3]


def _orange(img: np.ndarray) -> np.ndarray:
    """Pixels of the humanoid's geoms (rgba 0.8 0.6 0.4, shaded)."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 90) & (r > g + 10) & (g > b + 10) & (r - b > 40)


def _green(img: np.ndarray) -> np.ndarray:
    """Pixels of the source skeleton (SOURCE_RGBA, shaded)."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (g > 90) & (g > r + 50) & (g > b + 30)


def test_outputs_and_report(shown):
    out, info = shown
    assert info["mp4"] == str(out / "take.mp4") and info["png"] == str(out / "take.png")
    assert info["frames"] == N
    assert info["strip_indices"] == sorted(set(info["strip_indices"])) and len(info["strip_indices"]) == STRIP
    assert info["strip_indices"][0] == 0 and info["strip_indices"][-1] == N - 1
    assert 0 < info["s_per_frame"] <= info["s_per_frame_total"] < 5
    assert info["backend"] in ("egl", "osmesa")
    assert sorted(p.name for p in out.iterdir()) == ["take.mp4", "take.png"]  # no temporary files left


def test_mp4_reads_back(shown):
    out, _ = shown
    v = _video(out / "take.mp4")
    assert v.shape == (N, H, W, 3)
    assert all(f.std() > 15 for f in v), "a blank frame"
    body = v[:, TEXT_ROWS:].astype(int)  # below the label, which changes every frame anyway
    changed = (np.abs(np.diff(body, axis=0)).max(axis=-1) > 40).sum(axis=(1, 2))
    assert (changed > 0).all(), f"consecutive frames identical: changed pixels {changed}"
    assert np.abs(body[-1] - body[0]).max(axis=-1).__gt__(40).sum() > 100  # the humanoid moved


def test_strip_shows_both_figures(shown):
    out, _ = shown
    s = _strip(out / "take.png")
    assert s.shape == (H, STRIP * W, 3)
    panels = [s[:, k * W:(k + 1) * W] for k in range(STRIP)]
    assert all(p.std() > 15 for p in panels)
    for k, p in enumerate(panels):
        o, g = _orange(p[TEXT_ROWS:]), _green(p[TEXT_ROWS:])
        assert o.sum() > 100, f"panel {k}: humanoid not visible ({o.sum()} orange pixels)"
        assert g.sum() > 20, f"panel {k}: source skeleton not visible ({g.sum()} green pixels)"
        # side by side: the source stands to the right of the humanoid
        assert np.nonzero(o)[1].mean() + 10 < np.nonzero(g)[1].mean()
    diffs = [np.abs(panels[k + 1][TEXT_ROWS:].astype(int) - panels[k][TEXT_ROWS:]).max() for k in range(STRIP - 1)]
    assert min(diffs) > 40


def test_creates_missing_folders_and_keeps_going_without_source(hum, ref, gl, tmp_path):
    from egopose.viz.mocap_show import render_beside_source

    mp4, png = tmp_path / "a" / "b" / "x.mp4", tmp_path / "c" / "x.png"
    info = render_beside_source(hum, ref.qpos[:3], out_mp4=mp4, out_png=png, width=W, height=H, strip_frames=8)
    assert mp4.is_file() and png.is_file() and info["frames"] == 3
    s = _strip(png)
    assert s.shape == (H, 3 * W, 3)  # a take shorter than the strip shows every frame
    assert _green(s[TEXT_ROWS:]).sum() == 0 and _orange(s[TEXT_ROWS:]).sum() > 100


def test_failure_mid_render_leaves_nothing(hum, ref, gl, tmp_path, monkeypatch):
    from egopose.video.gl import OffscreenRenderer
    from egopose.viz import mocap_show

    real = OffscreenRenderer.render
    calls = []

    def flaky(self):
        calls.append(1)
        if len(calls) > 3:
            raise RuntimeError("boom")
        return real(self)

    monkeypatch.setattr(OffscreenRenderer, "render", flaky)
    (tmp_path / "old.png").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="boom"):
        mocap_show.render_beside_source(hum, ref.qpos[:10], ref.source_pos[:10], out_mp4=tmp_path / "new" / "x.mp4",
                               out_png=tmp_path / "old.png", width=W, height=H)
    assert len(calls) == 4
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == ["old.png"]
    assert (tmp_path / "old.png").read_bytes() == b"old"  # an earlier output is left as it was


def test_source_leaf_ends(hum, ref, ends):
    """The end bones are there for the bodies that end a chain only, and point where the humanoid's do."""
    import mujoco

    assert ends.shape == ref.source_pos.shape
    leaves = {"lfoot", "rfoot", "head", "lwrist", "rwrist"}
    for i, b in enumerate(hum.body_names):
        assert np.isfinite(ends[:, i]).all() == (b in leaves), b
        assert np.isnan(ends[:, i]).all() == (b not in leaves), b
    d = hum.make_data()
    for t in (0, len(ref.qpos) // 2, len(ref.qpos) - 1):
        d.qpos[:] = ref.qpos[t]
        mujoco.mj_kinematics(hum.model, d)
        for b in leaves:
            k = hum.body_names.index(b)
            mine = d.xmat[hum.body_id(b)].reshape(3, 3) @ hum.rest_end(b)
            src = ends[t, k] - ref.source_pos[t, k]
            cos = mine @ src / np.linalg.norm(mine) / np.linalg.norm(src)
            assert cos > np.cos(np.deg2rad(5)), (b, t)


def test_bad_input(hum, ref, tmp_path):
    from egopose.errors import InputError
    from egopose.viz.mocap_show import render_beside_source

    with pytest.raises(InputError, match="nothing to render"):
        render_beside_source(hum, np.zeros((0, hum.nq)), out_png=tmp_path / "x.png")
    with pytest.raises(InputError, match="nq"):
        render_beside_source(hum, np.zeros((3, hum.nq - 1)), out_png=tmp_path / "x.png")
    with pytest.raises(InputError, match="source_pos"):
        render_beside_source(hum, ref.qpos[:3], ref.source_pos[:2], out_png=tmp_path / "x.png")
    with pytest.raises(InputError, match="source_parents"):
        render_beside_source(hum, ref.qpos[:3], ref.source_pos[:3, :5], out_png=tmp_path / "x.png")
    with pytest.raises(InputError, match="source_ends"):
        render_beside_source(hum, ref.qpos[:3], ref.source_pos[:3], source_ends=np.zeros((3, 2, 3)), out_png=tmp_path / "x.png")
    with pytest.raises(InputError, match="even"):
        render_beside_source(hum, ref.qpos[:3], out_png=tmp_path / "x.png", width=161)
    assert not any(tmp_path.iterdir())


def test_context_failure_is_an_input_error(hum, ref, tmp_path, monkeypatch):
    from egopose.errors import InputError
    from egopose.video import gl
    from egopose.viz import mocap_show

    def no_gl(name):
        raise ImportError(f"no {name} here")

    monkeypatch.setattr(gl, "_import_backend", no_gl)
    with pytest.raises(InputError, match="headless rendering failed") as e:
        mocap_show.render_beside_source(hum, ref.qpos[:3], out_mp4=tmp_path / "x.mp4", out_png=tmp_path / "x.png")
    assert "libegl1" in str(e.value) and "egl: ImportError" in str(e.value) and "osmesa" in str(e.value)
    assert not any(tmp_path.iterdir())


def test_progress_bar(hum, ref, gl, tmp_path, capsys):
    from egopose.viz.mocap_show import render_beside_source

    render_beside_source(hum, ref.qpos[:2], out_png=tmp_path / "x.png", width=32, height=32, progress=True)
    assert "frame" in capsys.readouterr().err
