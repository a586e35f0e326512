"""Interactive 3D viewer in the browser (viser): the estimate, its forecasts, the ground truth, the egocentric frame.

``egopose view result.npz`` serves a page (three.js, through viser's bundled client; nothing is fetched from
the internet) with the humanoid's geoms as meshes posed frame by frame from qpos (MuJoCo's forward
kinematics): the estimate opaque orange, a forecast translucent violet (the one issued most recently at or
before the shown frame, drawn ``frame - issue`` steps into it), the ground truth translucent blue. The panel
has a timeline slider, play/pause, and the egocentric frame. Live mode (``egopose stream --view``): the
stream :meth:`Viewer.push`\\ es every estimated frame; with "follow live" on the view jumps to the newest
one (the display refreshes at most 30 times a second, on the viewer's own thread, so streaming does not wait
for the browser).

Tested for real in headless Chromium (tests/test_viewer.py): the page loads, the body's pixels are there,
and moving the timeline moves them.
"""

from __future__ import annotations

import threading
import time

import mujoco
import numpy as np

ESTIMATE_RGB = (235, 120, 30)
TRUTH_RGB = (40, 110, 235)
FORECAST_RGB = (150, 60, 220)
BACKGROUND_RGB = (255, 255, 255)


def _geom_mesh(m: mujoco.MjModel, g: int):
    """Vertices (V, 3) and faces (F, 3) of geom ``g`` in its own frame (capsule, sphere, box, cylinder)."""
    import trimesh

    kind, size = m.geom_type[g], m.geom_size[g]
    T = mujoco.mjtGeom
    if kind == T.mjGEOM_CAPSULE:
        mesh = trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=(10, 10))
    elif kind == T.mjGEOM_SPHERE:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == T.mjGEOM_BOX:
        mesh = trimesh.creation.box(extents=2 * size[:3])
    elif kind == T.mjGEOM_CYLINDER:
        mesh = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=12)
    elif kind == T.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.vertices *= size[:3]
    else:
        return None
    return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.uint32)


class Body:
    """One humanoid drawn in a viser scene under ``name``: a mesh per geom, posed by :meth:`pose`."""

    def __init__(self, server, humanoid, name: str, color, opacity: float | None = None):
        self.m = humanoid.model
        self.d = mujoco.MjData(self.m)
        self.geoms, self.handles = [], []
        for g in range(self.m.ngeom):
            if self.m.geom_bodyid[g] == 0:
                continue  # the floor and the world's geoms
            mesh = _geom_mesh(self.m, g)
            if mesh is None:
                continue
            self.geoms.append(g)
            self.handles.append(server.scene.add_mesh_simple(f"{name}/g{g}", mesh[0], mesh[1], color=color,
                                                             opacity=opacity, cast_shadow=False,
                                                             receive_shadow=False))
        self._quat = np.zeros(4)

    def pose(self, qpos: np.ndarray) -> None:
        """Move every mesh to the humanoid's pose qpos (nq,)."""
        self.d.qpos[:] = qpos
        mujoco.mj_kinematics(self.m, self.d)
        for g, h in zip(self.geoms, self.handles):
            mujoco.mju_mat2Quat(self._quat, self.d.geom_xmat[g])
            h.position = self.d.geom_xpos[g].copy()
            h.wxyz = self._quat.copy()

    @property
    def visible(self) -> bool:
        """Whether the body is drawn."""
        return bool(self.handles and self.handles[0].visible)

    @visible.setter
    def visible(self, v: bool) -> None:
        """Show or hide every mesh."""
        for h in self.handles:
            h.visible = bool(v)


def align_to(qpos: np.ndarray, ref0: np.ndarray) -> np.ndarray:
    """``qpos`` (T, nq) moved rigidly (about z) so that its frame 0 has ``ref0``'s position and heading."""
    from egopose.geometry import heading_angle, quat_from_axis_angle, quat_mul

    out = np.array(qpos, float)
    dyaw = float(heading_angle(ref0[3:7]) - heading_angle(out[0, 3:7]))
    c, s = np.cos(dyaw), np.sin(dyaw)
    xy = out[:, :2] - out[0, :2]
    out[:, 0] = ref0[0] + c * xy[:, 0] - s * xy[:, 1]
    out[:, 1] = ref0[1] + s * xy[:, 0] + c * xy[:, 1]
    rot = quat_from_axis_angle(np.broadcast_to([0.0, 0.0, 1.0], (len(out), 3)), np.full(len(out), dyaw))
    out[:, 3:7] = quat_mul(rot, out[:, 3:7])
    return out


class Viewer:
    """The viewer's server. :meth:`load` a whole result, or :meth:`push` frames live; :meth:`show` a frame.

    ``host``/``port``: where the page is served (``port=0`` picks a free one); :attr:`url` is its address."""

    def __init__(self, humanoid, port: int = 8080, host: str = "127.0.0.1", live: bool = False, fps: float = 30.0):
        import viser

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host, self.fps, self.live = host, fps, live
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/floor", width=20.0, height=20.0, cell_size=0.5, plane="xy", cell_color=(200, 200, 200),
                    section_color=(150, 150, 150))
        self.server.initial_camera.position = (0.0, -4.0, 1.6)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.9)
        self.estimate = Body(self.server, humanoid, "/estimate", ESTIMATE_RGB)
        self.truth = Body(self.server, humanoid, "/truth", TRUTH_RGB, opacity=0.45)
        self.forecast = Body(self.server, humanoid, "/forecast", FORECAST_RGB, opacity=0.35)
        self.truth.visible = self.forecast.visible = False
        self.qpos: list[np.ndarray] = []
        self.qpos_truth: np.ndarray | None = None
        self.ego: np.ndarray | list | None = None
        self.forecasts: list[tuple[int, np.ndarray]] = []   # (issued at frame, qpos (H, nq))
        self._lock = threading.RLock()
        self.frame = -1
        gui = self.server.gui
        self.slider = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0)
        self.play = gui.add_checkbox("play", initial_value=False)
        self.follow = gui.add_checkbox("follow live", initial_value=live, visible=live)
        self.show_truth = gui.add_checkbox("ground truth", initial_value=True)
        self.show_forecast = gui.add_checkbox("forecast", initial_value=True)
        self.info = gui.add_markdown("no frames yet")
        self.image = None
        self.slider.on_update(lambda _: self.show(int(self.slider.value)))
        for cb in (self.show_truth, self.show_forecast):
            cb.on_update(lambda _: self.show(self.frame, force=True))
        self._new = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._tick, name="egopose-viewer", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        """The port the page is served on."""
        return self.server.get_port()

    @property
    def url(self) -> str:
        """The page's address."""
        return f"http://{self.host}:{self.port}"

    # ---- content ---------------------------------------------------------------------------------------------
    def load(self, qpos: np.ndarray, truth: np.ndarray | None = None, ego: np.ndarray | None = None,
             forecasts: list[tuple[int, np.ndarray]] = ()) -> None:
        """A whole result: qpos (T, nq); truth (T', nq) shown aligned to the estimate's frame 0; ego (T'', h, w, 3)
        uint8; forecasts as (issued at frame, qpos (H, nq))."""
        with self._lock:
            self.qpos = list(np.asarray(qpos, float))
            self.qpos_truth = None if truth is None else align_to(truth, self.qpos[0])
            self.ego = None if ego is None else np.asarray(ego)
            self.forecasts = sorted((int(k), np.asarray(q, float)) for k, q in forecasts)
            self._extend()
            self.show(0, force=True)

    def push(self, result, image: np.ndarray | None = None) -> None:
        """Live: append one estimated frame (a :class:`~egopose.stream.estimator.FrameResult`) and its egocentric
        image (h, w, 3) uint8 when given (kept for scrubbing: 49 KB a frame at 128×128)."""
        with self._lock:
            self.qpos.append(np.asarray(result.qpos, float))
            if image is not None:
                if self.ego is None or isinstance(self.ego, np.ndarray):
                    self.ego = [] if self.ego is None else list(self.ego)
                while len(self.ego) < len(self.qpos) - 1:
                    self.ego.append(np.asarray(image))  # frames before the first image: show it there too
                self.ego.append(np.asarray(image))
            self._new = True

    def push_forecast(self, forecast) -> None:
        """Live: a finished :class:`~egopose.stream.forecast.Forecast`."""
        with self._lock:
            self.forecasts.append((int(forecast.frame), np.asarray(forecast.qpos, float)))
            self.forecasts.sort(key=lambda f: f[0])
            self._new = True

    def finish(self) -> None:
        """Live stream over: the timeline keeps every frame to scrub."""
        with self._lock:
            self._extend()
            self.follow.value = False

    def _extend(self) -> None:
        n = max(len(self.qpos), 1)
        self.slider.max = max(n - 1, 1)
        self.info.content = f"{len(self.qpos)} frames, {len(self.forecasts)} forecasts"

    # ---- display ---------------------------------------------------------------------------------------------
    def show(self, t: int, force: bool = False) -> None:
        """Draw frame ``t`` (estimate, forecast issued at or before it, truth, egocentric frame)."""
        with self._lock:
            if not self.qpos:
                return
            t = int(np.clip(t, 0, len(self.qpos) - 1))
            if t == self.frame and not force:
                return
            self.frame = t
            with self.server.atomic():
                self.estimate.pose(self.qpos[t])
                fc = [f for f in self.forecasts if f[0] <= t and t - f[0] <= len(f[1])]
                on = bool(fc) and self.show_forecast.value and t > fc[-1][0]
                if on:
                    k, q = fc[-1]
                    self.forecast.pose(q[t - k - 1])
                self.forecast.visible = on
                tr = self.qpos_truth is not None and t < len(self.qpos_truth) and self.show_truth.value
                if tr:
                    self.truth.pose(self.qpos_truth[t])
                self.truth.visible = tr
                if self.ego is not None and t < len(self.ego):
                    if self.image is None:
                        self.image = self.server.gui.add_image(self.ego[t], label="egocentric", format="jpeg")
                    else:
                        self.image.image = self.ego[t]
            if int(self.slider.value) != t:
                self.slider.value = t

    def _tick(self) -> None:
        """At most 30 refreshes a second: live frames (follow), or playback."""
        period = 1.0 / 30.0
        while not self._stop.wait(period):
            try:
                with self._lock:
                    if self._new:
                        self._new = False
                        self._extend()
                        if self.follow.value:
                            self.show(len(self.qpos) - 1)
                    elif self.play.value and self.qpos:
                        self.show((self.frame + max(1, round(self.fps * period))) % len(self.qpos))
            except Exception:  # a closing server; the viewer thread never takes the stream down
                if self._stop.is_set():
                    return

    def close(self) -> None:
        """Stop the server."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.server.stop()
