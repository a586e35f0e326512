"""Headless offscreen rendering of MuJoCo models and mp4 writing: the low-level drawing helpers of ``video/``.

:class:`OffscreenRenderer` draws a model's scene into an RGB array; :func:`write_mp4` and
:func:`open_mp4_writer` encode frames (libx264, yuv420p), the one mp4 format every egopose video uses.

The OpenGL backend is chosen here rather than through ``mujoco.Renderer``, because that one fixes its
backend when ``mujoco`` is first imported (often before this module, with no ``MUJOCO_GL`` set yet):
``MUJOCO_GL`` (``egl`` by default, or ``osmesa``) is tried first and the other one after it. That fallback
only helps when the first backend failed before its library was loaded; otherwise the error says to start
again with ``MUJOCO_GL=osmesa``.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Iterable

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from egopose.errors import InputError  # noqa: E402

#: Headlight of the render (the model's own is dim for a third-person view).
HEADLIGHT_AMBIENT = 0.35
HEADLIGHT_DIFFUSE = 0.55
#: (multisamples, slices, stacks) of a fast render: on a software rasteriser (llvmpipe) 4x multisampling and
#: finely tessellated capsules cost more than half of each frame.
FAST_QUALITY = (0, 12, 8)

_INSTALL_HINT = ("install libegl1 libgl1-mesa-dri (or libosmesa6, and set MUJOCO_GL=osmesa before starting "
                 "Python: once EGL is loaded, MuJoCo cannot switch to OSMesa in the same process) and PyOpenGL")


# ---- headless OpenGL -------------------------------------------------------------------------------
def _backend_order() -> list[str]:
    want = os.environ.get("MUJOCO_GL", "egl").strip().lower()
    order = ["egl", "osmesa"]
    return [want] + [b for b in order if b != want] if want in order else order


def _import_backend(name: str):
    """The ``GLContext`` class of backend ``name``. PyOpenGL binds one platform per process (through
    ``PYOPENGL_PLATFORM``); one that MuJoCo's own backend module chose (not the user) is unbound first."""
    plat = os.environ.get("PYOPENGL_PLATFORM", "").lower()
    if plat and plat != name:
        chooser = sys.modules.get(f"mujoco.{plat}")
        if chooser is None or getattr(chooser, "PYOPENGL_PLATFORM", "") is not None:
            raise ImportError(f"PYOPENGL_PLATFORM is {plat!r}, so the {name!r} backend cannot be used")
        for mod in [m for m in sys.modules if m == "OpenGL" or m.startswith("OpenGL.")
                    or m == f"mujoco.{plat}" or m.startswith(f"mujoco.{plat}.")]:
            del sys.modules[mod]
        del os.environ["PYOPENGL_PLATFORM"]
    if name == "egl":
        from mujoco.egl import GLContext
    else:
        from mujoco.osmesa import GLContext
    return GLContext


def _make_contexts(model: mujoco.MjModel, width: int, height: int, fast: bool):
    """``(backend, GL context, MjrContext)`` of the first backend that works, both current and offscreen;
    raises :class:`InputError` naming every backend's failure if none does."""
    errors = []
    vis, q = model.vis.global_, model.vis.quality
    for name in _backend_order():
        ctx = con = None
        old = (vis.offwidth, vis.offheight, q.offsamples, q.numslices, q.numstacks)
        try:
            ctx = _import_backend(name)(width, height)
            ctx.make_current()
            # buffer size, multisampling and tessellation are read from the model when the context is made
            vis.offwidth, vis.offheight = max(old[0], width), max(old[1], height)
            if fast:
                q.offsamples, q.numslices, q.numstacks = FAST_QUALITY
            con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
            if con.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN:
                raise RuntimeError("the offscreen framebuffer is not available")
            return name, ctx, con
        except Exception as e:  # noqa: BLE001 - any failure here means "this backend does not work"
            errors.append(f"{name}: {type(e).__name__}: {str(e).strip()}")
            for obj in (con, ctx):
                if obj is not None:
                    with contextlib.suppress(Exception):
                        obj.free()
        finally:
            vis.offwidth, vis.offheight, q.offsamples, q.numslices, q.numstacks = old
    raise InputError(None, "headless rendering failed (" + "; ".join(errors) + f"): {_INSTALL_HINT}")


class OffscreenRenderer:
    """A minimal offscreen renderer: ``scene`` to add geoms to after :meth:`update_scene`, then :meth:`render`."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, extra_geoms: int = 0,
                 fast: bool = True):
        self.model, self.width, self.height = model, width, height
        self.backend, self._ctx, self._con = _make_contexts(model, width, height, fast)
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + extra_geoms + 100)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self.option = mujoco.MjvOption()
        self.option.sitegroup[:] = 0  # hide the marker sites (end points, camera mount)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def update_scene(self, data: mujoco.MjData) -> None:
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL,
                               self.scene)
        for i in range(self.scene.nlight):  # a brighter headlight than the model's, without shadows
            light = self.scene.lights[i]
            if light.headlight:
                light.ambient[:] = HEADLIGHT_AMBIENT
                light.diffuse[:] = HEADLIGHT_DIFFUSE

    def add_sphere(self, pos: np.ndarray, radius: float, rgba) -> None:
        g = self._next_geom()
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius, 0, 0]), np.asarray(pos, float),
                            np.eye(3).ravel(), np.asarray(rgba, np.float32))

    def add_capsule(self, a: np.ndarray, b: np.ndarray, radius: float, rgba) -> None:
        g = self._next_geom()
        mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                            np.asarray(rgba, np.float32))
        mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, np.asarray(a, float), np.asarray(b, float))

    def _next_geom(self) -> mujoco.MjvGeom:
        s = self.scene
        if s.ngeom >= s.maxgeom:
            raise RuntimeError(f"scene full ({s.maxgeom} geoms)")
        s.ngeom += 1
        return s.geoms[s.ngeom - 1]

    def render(self) -> np.ndarray:
        """The current scene as RGB. Shape: (height, width, 3), uint8 (a fresh array)."""
        self._ctx.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._con)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._con)
        return np.flipud(self._pixels).copy()

    def close(self) -> None:
        con, self._con = getattr(self, "_con", None), None
        if con is not None:
            with contextlib.suppress(Exception):
                con.free()
        ctx, self._ctx = getattr(self, "_ctx", None), None
        if ctx is not None:
            with contextlib.suppress(Exception):
                ctx.free()


# ---- mp4 ---------------------------------------------------------------------------------------------
def open_mp4_writer(path: str | Path, fps: float):
    """An imageio writer of RGB frames (H, W, 3) uint8 to an mp4 at ``path`` (libx264, yuv420p, quality 7);
    use as a context manager and ``append_data`` each frame. The caller owns atomicity (write to a
    temporary path, :func:`egopose.io.atomic_path`)."""
    import imageio.v2 as imageio

    return imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=7,
                              pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error")


def write_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: float) -> None:
    """Encode ``frames`` (each (H, W, 3) uint8, even H and W) into the mp4 at ``path`` with :func:`open_mp4_writer`."""
    with open_mp4_writer(path, fps) as w:
        for f in frames:
            w.append_data(f)
