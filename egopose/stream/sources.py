"""Where streamed frames come from: a video file, a camera, a folder frames are written into, or an array.

Every source yields RGB uint8 frames (H, W, 3) at 30 fps. Video files and cameras go through one class,
:class:`CaptureSource`, around an OpenCV ``VideoCapture`` (``cv2.VideoCapture(path)`` or
``cv2.VideoCapture(N)``): the camera path shares all its code with the file path; the only difference is
``live`` (a camera's frames arrive on their own clock, so they are read through a :class:`LiveFeed`). A
live camera cannot be tested on a machine without one: ``tests/test_stream.py`` drives the camera path with
a fake device (an object with OpenCV's ``read``/``get``/``isOpened``/``release``) that yields frames.

:class:`LiveFeed` reads a live source on a thread into a bounded queue; frames that arrive while the queue
is full are counted in ``dropped`` and discarded, never queued without bound. A dropped frame makes the
next optical flow span two frame intervals; the estimate goes on.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from egopose.errors import InputError

FPS = 30.0
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
#: a folder source ends when this file appears in it (or after ``idle_timeout`` seconds without a new frame)
END_FILE = "END"


class FrameSource:
    """A stream of frames. ``name``: what errors and outputs call it; ``live``: frames come on their own clock."""

    name: str = ""
    live: bool = False

    def frames(self) -> Iterator[np.ndarray]:
        """RGB uint8 frames (H, W, 3) at 30 fps, until the source ends."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the device or file."""


class ArraySource(FrameSource):
    """Frames already in memory (an ``ego.npy``, a take folder's), (T, H, W, 3) uint8."""

    def __init__(self, frames: np.ndarray, name: str):
        from egopose.features.flow import check_frames

        self.array = check_frames(frames, name, min_frames=1)
        self.name = name

    def frames(self) -> Iterator[np.ndarray]:
        """The array's frames."""
        for t in range(len(self.array)):
            yield np.asarray(self.array[t])


class Paced(FrameSource):
    """Another source's frames handed out at 30 fps, as a camera would: a live source (frames are dropped
    when processing falls behind). For trying live behaviour on a file (``egopose stream --realtime``)."""

    live = True

    def __init__(self, inner: FrameSource, fps: float = FPS):
        self.inner, self.name, self.fps = inner, inner.name, fps

    def frames(self) -> Iterator[np.ndarray]:
        """The inner source's frames, one every 1/fps s."""
        t0 = time.perf_counter()
        for t, frame in enumerate(self.inner.frames()):
            time.sleep(max(0.0, t0 + t / self.fps - time.perf_counter()))
            yield frame

    def close(self) -> None:
        """Close the inner source."""
        self.inner.close()


class CaptureSource(FrameSource):
    """A video file or a camera through an OpenCV ``VideoCapture``-like object ``capture``.

    Frames are centre-cropped and resized to ``size`` (as ``egopose video import``). A file (``live=False``)
    is resampled to 30 fps by its timestamps (nearest earlier frame); ``input_fps`` overrides its metadata.
    A camera (``live=True``) delivers every frame as it comes."""

    def __init__(self, capture, name: str, size: tuple[int, int] = (128, 128), live: bool = False,
                 input_fps: float | None = None):
        import cv2

        self.cap, self.name, self.size, self.live = capture, name, tuple(size), live
        if not capture.isOpened():
            raise InputError(name, "cannot be opened as a video: not a video, or an unsupported codec or container"
                             if not live else "cannot be opened: no such camera, or it is in use")
        fps = input_fps or float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        if not live and not (math.isfinite(fps) and 0 < fps <= 1000):
            raise InputError(name, f"its frame rate metadata is {fps:g}; pass the true rate with --fps")
        self.input_fps = fps
        header = float(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0)
        self.header_frames = int(header) if not live and math.isfinite(header) and 0 < header < 1e9 else None

    def frames(self) -> Iterator[np.ndarray]:
        """Decoded, resized frames (resampled to 30 fps for a file)."""
        from egopose.video.io import fit_frame

        n_in, k, prev = 0, 0, None
        while True:
            ok, bgr = self.cap.read()
            if not ok or bgr is None:
                break
            if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
                raise InputError(self.name, f"frames must be 8-bit colour images, got {bgr.shape} {bgr.dtype}",
                                 frame=n_in)
            img = fit_frame(bgr, self.size)
            n_in += 1
            if self.live:
                yield img
                continue
            t = (n_in - 1) / self.input_fps
            if prev is not None:
                while k / FPS < (prev[0] + t) / 2:  # output k is nearest to the previous input frame
                    yield prev[1]
                    k += 1
            prev = (t, img)
        if not self.live:
            if self.header_frames is not None and self.header_frames - n_in > max(1, 0.02 * self.header_frames):
                raise InputError(self.name, f"truncated or corrupt: decoding stops after frame {n_in - 1}, but the "
                                 f"header promises {self.header_frames} frames", frame=n_in)
            if n_in == 0:
                raise InputError(self.name, "contains no video frames", frame=0)
            end = max(1, int(math.floor(n_in / self.input_fps * FPS + 1e-6)))
            while k < end:
                yield prev[1]
                k += 1

    def close(self) -> None:
        """Release the capture."""
        self.cap.release()


class FolderSource(FrameSource):
    """Image files written into ``folder`` (any of :data:`IMAGE_SUFFIXES`), taken in name order as they appear.

    Writers should write each file under another name and rename it into place; a file that cannot be read
    is retried for ``settle`` seconds, then it is an error naming the file. The stream ends when a file named
    :data:`END_FILE` appears or no new frame has come for ``idle_timeout`` seconds."""

    live = True

    def __init__(self, folder: str | Path, size: tuple[int, int] = (128, 128), idle_timeout: float = 5.0,
                 poll: float = 0.005, settle: float = 1.0):
        self.folder, self.size = Path(folder), tuple(size)
        if not self.folder.is_dir():
            raise InputError(self.folder, "missing: no such folder")
        self.name, self.idle_timeout, self.poll, self.settle = str(self.folder), idle_timeout, poll, settle

    def frames(self) -> Iterator[np.ndarray]:
        """Frames in name order as they are written."""
        import cv2

        from egopose.video.io import fit_frame

        seen: set[str] = set()
        last_new = time.monotonic()
        first_bad: dict[str, float] = {}
        while True:
            names = sorted(p.name for p in self.folder.iterdir()
                           if p.suffix.lower() in IMAGE_SUFFIXES and p.name not in seen)
            for n in names:
                bgr = cv2.imread(str(self.folder / n), cv2.IMREAD_COLOR)
                if bgr is None:
                    since = first_bad.setdefault(n, time.monotonic())
                    if time.monotonic() - since > self.settle:
                        raise InputError(self.folder / n, "not a readable image", frame=len(seen))
                    break  # keep name order: wait for this one
                seen.add(n)
                last_new = time.monotonic()
                yield fit_frame(bgr, self.size)
            else:
                if (self.folder / END_FILE).exists() or time.monotonic() - last_new > self.idle_timeout:
                    return
                time.sleep(self.poll)


class LiveFeed:
    """A live source read on a thread into a queue of at most ``maxsize`` frames: iterate it for
    ``(frame, arrival time)``; frames arriving while the queue is full are ``dropped`` (counted)."""

    _END = object()

    def __init__(self, source: FrameSource, maxsize: int = 2, clock: Callable[[], float] = time.perf_counter):
        self.source, self.clock = source, clock
        self.q: queue.Queue = queue.Queue(maxsize=max(1, maxsize))
        self.received = self.dropped = 0
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._count = threading.Lock()  # received/dropped against stop()'s discards
        self._thread = threading.Thread(target=self._run, name="egopose-feed", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            for frame in self.source.frames():
                if self._stop.is_set():
                    break
                with self._count:
                    self.received += 1
                    try:
                        self.q.put_nowait((frame, self.clock()))
                    except queue.Full:
                        self.dropped += 1
        except BaseException as e:  # handed to the consumer
            self._error = e
        finally:
            while True:  # the end marker must get in, also when the consumer stopped with a full queue
                try:
                    self.q.put(self._END, timeout=0.1)
                    break
                except queue.Full:
                    if self._stop.is_set():
                        break

    def __iter__(self):
        while True:
            item = self.q.get()
            if item is self._END:
                if self._error is not None:
                    raise self._error
                return
            yield item

    def stop(self) -> int:
        """Stop taking frames (the consumer has had enough); the frames still queued are discarded and no longer
        count as ``received``. Returns how many were discarded."""
        self._stop.set()
        left = 0
        with self._count:
            while True:
                try:
                    item = self.q.get_nowait()
                except queue.Empty:
                    break
                if item is not self._END:
                    left += 1
            self.received -= left
        return left

    def close(self) -> None:
        """Stop reading (the source is closed by its owner)."""
        self.stop()
        self._thread.join(timeout=5.0)


def open_source(source: str | Path | None = None, camera: int | None = None, size: tuple[int, int] = (128, 128),
                fps: float | None = None, realtime: float = 0.0, idle_timeout: float = 5.0,
                opener: Callable | None = None) -> FrameSource:
    """The :class:`FrameSource` for ``egopose stream``: ``camera`` N (``opener(N)``, default
    ``cv2.VideoCapture``), a folder of frames (a take folder with ``ego.npy`` is read as an array), an
    ``.npy`` array, or a video file (``opener(path)``). ``realtime``: play a file or array at this many frames
    per second as a live source (``True``: 30; 0: off)."""
    import cv2

    if camera is not None:
        opener = opener or cv2.VideoCapture
        return CaptureSource(opener(int(camera)), f"camera {camera}", size, live=True)
    if source is None:
        raise InputError(None, "give a SOURCE (video file, .npy, folder) or --camera N")
    path = Path(source)
    if not path.exists():
        raise InputError(path, "missing: no such file or folder")
    if path.is_dir() and not (path / "ego.npy").exists():
        return FolderSource(path, size, idle_timeout)
    if path.is_dir():
        path = path / "ego.npy"
    if path.suffix == ".npy":
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError) as e:
            raise InputError(path, f"not a readable .npy array ({e})") from None
        src = ArraySource(arr, str(path))
    else:
        src = CaptureSource((opener or cv2.VideoCapture)(str(path)), str(path), size, live=False, input_fps=fps)
    rate = FPS if realtime is True else float(realtime or 0.0)
    return Paced(src, rate) if rate > 0 else src
