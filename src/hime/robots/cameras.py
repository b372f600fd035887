"""Cameras for the real arm: capture threads with latest-frame semantics.

A USB camera or a RealSense delivers frames at its own rate; the control loop wants the newest
one *now*, never a queue of old ones, and never a frozen picture when a cable comes loose. So
each camera has a thread that reads its `FrameSource` as fast as it delivers and keeps only the
latest frame (already cropped and resized to 224x224). `latest()` raises `CameraError` when the
camera never delivered, failed, or has not delivered for `stall_timeout_s`: a policy must not
act on a stale view.

Frame sources are the seam: `OpenCVSource` (any V4L2/UVC device, or a video file) and
`RealSenseSource` (pyrealsense2, imported only when used). Anything with `read()` and `close()`
fits, which is also how the tests drive the thread logic without a camera.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Literal, Protocol

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hime.errors import CameraError
from hime.memory.working import composite
from hime.schema import Observation

log = logging.getLogger(__name__)

IMAGE_SIZE = 224


class FrameSource(Protocol):
    """Blocks until the next frame; returns it as HxWx3 uint8 RGB, or None when none came."""

    name: str

    def read(self) -> np.ndarray | None: ...
    def close(self) -> None: ...


def square_resize(frame: np.ndarray, size: int = IMAGE_SIZE) -> np.ndarray:
    """Centre-crop to a square, then resize: the models were trained on undistorted squares."""
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise CameraError(f"camera frame must be HxWx3 uint8, got {frame.shape} {frame.dtype}")
    h, w = frame.shape[:2]
    side = min(h, w)
    y0, x0 = (h - side) // 2, (w - side) // 2
    crop = frame[y0 : y0 + side, x0 : x0 + side]
    if side == size:
        return np.ascontiguousarray(crop)
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(crop, (size, size), interpolation=interp)


class OpenCVSource:
    """A UVC camera (`/dev/video0`, an index) or a video file, through OpenCV; frames as RGB."""

    def __init__(self, device: str | int, *, width: int | None = None, height: int | None = None,
                 fps: int | None = None, name: str = "wrist") -> None:
        self.name = name
        self.device = device
        self._cap = cv2.VideoCapture(device)
        if not self._cap.isOpened():
            raise CameraError(f"camera {name!r}: OpenCV cannot open {device!r} (missing, busy, or no permission)")
        for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                            (cv2.CAP_PROP_FPS, fps)):
            if value:
                self._cap.set(prop, value)

    def read(self) -> np.ndarray | None:
        ok, frame = self._cap.read()
        if not ok or frame is None:
            return None
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self._cap.release()


class RealSenseSource:
    """The colour stream of an Intel RealSense (D435 in the paper) through pyrealsense2."""

    def __init__(self, serial: str | None = None, *, width: int = 640, height: int = 480, fps: int = 30,
                 name: str = "front", timeout_ms: int = 1000) -> None:
        try:
            import pyrealsense2 as rs  # optional dependency, only for this camera
        except ImportError as exc:
            raise CameraError(
                f"camera {name!r} is a RealSense but pyrealsense2 is not installed: `pip install pyrealsense2` "
                "(wheels exist for x86_64/aarch64 Linux with Python <= 3.12)") from exc
        self.name = name
        self._timeout_ms = timeout_ms
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        try:
            self._pipe.start(cfg)
        except RuntimeError as exc:
            raise CameraError(f"camera {name!r}: RealSense {serial or '(first found)'} did not start: {exc}") from exc

    def read(self) -> np.ndarray | None:
        try:
            frames = self._pipe.wait_for_frames(self._timeout_ms)
        except RuntimeError:
            return None
        color = frames.get_color_frame()
        return None if not color else np.asanyarray(color.get_data()).copy()

    def close(self) -> None:
        self._pipe.stop()


class CaptureThread:
    """Reads one source on its own thread and keeps only the newest resized frame."""

    def __init__(self, source: FrameSource, *, size: int = IMAGE_SIZE, stall_timeout_s: float = 1.0,
                 first_frame_timeout_s: float = 5.0) -> None:
        self.source = source
        self.name = source.name
        self.size = size
        self.stall_timeout_s = stall_timeout_s
        self.first_frame_timeout_s = first_frame_timeout_s
        self.frames = 0
        self._cond = threading.Condition()
        self._frame: np.ndarray | None = None
        self._stamp = 0.0
        self._error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=f"camera-{self.name}", daemon=True)

    def start(self) -> CaptureThread:
        self._started = time.monotonic()
        self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                raw = self.source.read()
                if raw is None:
                    continue  # a dropped frame; a long run of them shows as a stall
                frame = square_resize(np.asarray(raw), self.size)
            except Exception as exc:  # any failure of the source is reported by latest()
                with self._cond:
                    self._error = f"{type(exc).__name__}: {exc}"
                    self._cond.notify_all()
                return
            with self._cond:
                self._frame, self._stamp = frame, time.monotonic()
                self.frames += 1
                self._cond.notify_all()

    def latest(self) -> np.ndarray:
        """The newest frame, waiting for the first one; CameraError if failed or stalled."""
        with self._cond:
            if self._frame is None and self._error is None:
                deadline = self._started + self.first_frame_timeout_s
                while self._frame is None and self._error is None and time.monotonic() < deadline:
                    self._cond.wait(timeout=deadline - time.monotonic())
            if self._error is not None:
                raise CameraError(f"camera {self.name!r} failed: {self._error}")
            if self._frame is None:
                raise CameraError(f"camera {self.name!r} delivered no frame in {self.first_frame_timeout_s:.1f} s")
            age = time.monotonic() - self._stamp
            if age > self.stall_timeout_s:
                raise CameraError(f"camera {self.name!r} stalled: last frame {age:.2f} s ago "
                                  f"(limit {self.stall_timeout_s:.2f} s)")
            return self._frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        try:
            self.source.close()
        except Exception as exc:  # closing must not mask the caller's error
            log.warning("closing camera %s: %s", self.name, exc)


class CameraConfig(BaseModel):
    """One camera of the rig: `kind` opencv (device path, index or file) or realsense (serial)."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["opencv", "realsense"]
    device: str | int | None = None
    width: int | None = None
    height: int | None = None
    fps: int | None = None
    stall_timeout_s: float = Field(1.0, gt=0)


def open_source(name: str, cfg: CameraConfig) -> FrameSource:
    if cfg.kind == "realsense":
        kw: dict[str, Any] = {k: v for k, v in (("width", cfg.width), ("height", cfg.height), ("fps", cfg.fps)) if v}
        return RealSenseSource(None if cfg.device is None else str(cfg.device), name=name, **kw)
    if cfg.device is None:
        raise CameraError(f"camera {name!r}: an opencv camera needs `device` (e.g. /dev/video0 or 0)")
    return OpenCVSource(cfg.device, width=cfg.width, height=cfg.height, fps=cfg.fps, name=name)


class CameraRig:
    """The named cameras of a robot, each on its own capture thread."""

    def __init__(self, captures: list[CaptureThread]) -> None:
        self.captures = {c.name: c for c in captures}

    @classmethod
    def open(cls, cameras: dict[str, CameraConfig], size: int = IMAGE_SIZE) -> CameraRig:
        captures: list[CaptureThread] = []
        try:
            for name, cfg in cameras.items():
                captures.append(CaptureThread(open_source(name, cfg), size=size,
                                              stall_timeout_s=cfg.stall_timeout_s).start())
        except Exception:
            for c in captures:
                c.close()
            raise
        return cls(captures)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.captures)

    def images(self) -> dict[str, np.ndarray]:
        return {name: c.latest() for name, c in self.captures.items()}

    def composite(self, state: np.ndarray) -> np.ndarray:
        """The models' 224x448 view (wrist left, front right) of the current frames."""
        return composite(Observation(images=self.images(), state=state))

    def close(self) -> None:
        for c in self.captures.values():
            c.close()
