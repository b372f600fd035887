"""Capture threads, resizing and camera errors; the WidowX robot's observe with cameras.

No camera is attached here, so the thread logic is driven through the `FrameSource` seam by
sources that produce numbered frames, stall or fail on purpose; `OpenCVSource` is tested on a
real video file read by OpenCV's capture backend (the same API as a UVC device).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from hime.errors import CameraError
from hime.robots.cameras import (
    CameraConfig,
    CameraRig,
    CaptureThread,
    OpenCVSource,
    RealSenseSource,
    square_resize,
)
from hime.robots.dxl_emulator import DxlEmulator
from hime.robots.widowx import WidowX, WidowXConfig
from robot_helpers import FAST_ARM, TEST_LATENCY_MS, emulator_fixture  # noqa: F401 - fixtures by name


class CountingSource:
    """Frames whose pixels hold their sequence number; stalls or fails on request."""

    def __init__(self, name: str = "wrist", shape: tuple[int, int] = (480, 640), period_s: float = 0.01,
                 stall_after: int | None = None, fail_after: int | None = None) -> None:
        self.name, self.shape, self.period_s = name, shape, period_s
        self.stall_after, self.fail_after = stall_after, fail_after
        self.n = 0
        self.closed = threading.Event()

    def read(self) -> np.ndarray | None:
        if self.fail_after is not None and self.n >= self.fail_after:
            raise OSError("USB device disconnected")
        if self.stall_after is not None and self.n >= self.stall_after:
            self.closed.wait(0.05)
            return None
        time.sleep(self.period_s)
        self.n += 1
        return np.full((*self.shape, 3), self.n % 256, dtype=np.uint8)

    def close(self) -> None:
        self.closed.set()


def test_square_resize_crops_the_centre() -> None:
    frame = np.zeros((480, 640, 3), dtype=np.uint8)
    frame[:, :80] = 255  # left margin, cropped away
    frame[:, 560:] = 255
    out = square_resize(frame)
    assert out.shape == (224, 224, 3) and out.dtype == np.uint8 and out.max() == 0
    with pytest.raises(CameraError, match="HxWx3 uint8"):
        square_resize(np.zeros((10, 10), dtype=np.uint8))


def test_latest_frame_semantics() -> None:
    src = CountingSource(period_s=0.005)
    cap = CaptureThread(src).start()
    try:
        first = cap.latest()
        assert first.shape == (224, 224, 3)
        time.sleep(0.1)
        newer = cap.latest()
        assert int(newer[0, 0, 0]) > int(first[0, 0, 0])  # never a queue of old frames
        assert abs(int(newer[0, 0, 0]) - src.n % 256) <= 2
    finally:
        cap.close()
    assert src.closed.is_set()


def test_a_stalled_camera_is_an_error_not_a_frozen_frame() -> None:
    cap = CaptureThread(CountingSource(stall_after=3), stall_timeout_s=0.2).start()
    try:
        cap.latest()
        time.sleep(0.35)
        with pytest.raises(CameraError, match=r"'wrist' stalled: last frame"):
            cap.latest()
    finally:
        cap.close()


def test_a_failing_or_silent_camera_is_a_clear_error() -> None:
    cap = CaptureThread(CountingSource(fail_after=2)).start()
    time.sleep(0.1)
    with pytest.raises(CameraError, match="USB device disconnected"):
        cap.latest()
    cap.close()
    cap = CaptureThread(CountingSource(stall_after=0), first_frame_timeout_s=0.2).start()
    with pytest.raises(CameraError, match=r"no frame in 0\.2 s"):
        cap.latest()
    cap.close()


def test_opencv_source_on_a_real_video_and_a_missing_device(tmp_path: Path) -> None:
    path = tmp_path / "wrist.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    for k in range(60):
        frame = np.zeros((240, 320, 3), dtype=np.uint8)
        frame[:, :, 2] = 200  # red in BGR
        frame[:, :, 1] = k
        writer.write(frame)
    writer.release()
    src = OpenCVSource(str(path))
    rgb = src.read()
    assert rgb is not None and rgb.shape == (240, 320, 3)
    assert rgb[..., 0].mean() > 150 and rgb[..., 2].mean() < 50  # converted to RGB
    src.close()
    with pytest.raises(CameraError, match="cannot open"):
        OpenCVSource(str(tmp_path / "no-such-camera"))


def test_realsense_without_pyrealsense2_says_how_to_install() -> None:
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        with pytest.raises(CameraError, match="pip install pyrealsense2"):
            RealSenseSource()
    else:
        pytest.skip("pyrealsense2 is installed here")
    with pytest.raises(CameraError, match="needs `device`"):
        CameraRig.open({"wrist": CameraConfig(kind="opencv")})


def test_widowx_observe_with_cameras_and_a_stall_makes_it_safe(emulator: DxlEmulator) -> None:
    wrist, front = CountingSource("wrist"), CountingSource("front", shape=(720, 1280), stall_after=20)
    rig = CameraRig([CaptureThread(wrist, stall_timeout_s=0.3).start(),
                     CaptureThread(front, stall_timeout_s=0.3).start()])
    cfg = WidowXConfig(port=emulator.port, bus={"latency_timer_ms": TEST_LATENCY_MS}, arm=FAST_ARM)
    robot = WidowX(cfg, cameras=rig)
    robot.connect()
    try:
        assert set(robot.camera_names) == {"wrist", "front"}
        obs = robot.observe()
        assert {k: v.shape for k, v in obs.images.items()} == {"wrist": (224, 224, 3), "front": (224, 224, 3)}
        assert obs.state.shape == (7,)
        assert rig.composite(obs.state).shape == (224, 448, 3)
        robot.act(obs.state)
        time.sleep(0.8)  # the front camera stops delivering
        with pytest.raises(CameraError, match="'front' stalled"):
            robot.observe()
        assert [emulator.value(i, "torque_enable") for i in range(1, 10)] == [0] * 9
    finally:
        robot.disconnect()
    assert wrist.closed.is_set() and front.closed.is_set()



def test_default_widowx_without_cameras_fails_before_touching_the_arm(emulator: DxlEmulator) -> None:
    cfg = WidowXConfig(port=emulator.port, cameras={"wrist": CameraConfig(kind="opencv", device="/dev/no-video9")},
                       bus={"latency_timer_ms": TEST_LATENCY_MS})
    robot = WidowX(cfg)
    with pytest.raises(CameraError, match="cannot open '/dev/no-video9'"):
        robot.connect()
    assert emulator.packets_in == 0  # the arm was never touched
