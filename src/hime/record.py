"""Episodes → a LeRobotDataset (format v3.0) of subtask-conditioned demonstrations.

The paper fine-tunes its Executor on demonstrations stored in the LeRobot format, each frame
conditioned on the subtask being executed. `hime.run --record DIR` writes every episode it runs
here: front and wrist images, the 7-vector state and action, and the *current subtask* as the
frame's `task`, so a policy trained with LeRobot on DIR learns exactly the interface the Executor
calls (`infer(obs, subtask)`).

Choices:

* **Images, not video, by default** (`video=False`): PNGs inside the parquet files need no codec to
  write or read; any LeRobot install reads them back. Video (`video=True`, AV1 through PyAV's
  bundled FFmpeg) is ~20x smaller but reading it needs torchcodec and system FFmpeg libraries
  (Debian: libavcodec59 & co.); it works on this machine and is tested, but is opt-in.
* **One dataset, many episodes**: an existing dataset at `root` is opened and appended to (as
  `lerobot-record --resume` does), after checking its features match; a new one is created otherwise.
* **Writes are off the event loop**: `EpisodeRecorder` is blocking and must be owned by one
  thread; `BackgroundRecorder` is the façade the runtime uses from the loop: `add()` never blocks
  (frames go to a single writer thread through a bounded backlog; if the disk falls behind by
  more than `max_pending` frames, frames are dropped, counted and logged rather than stalling
  the arm), and `save_episode()` / `aclose()` are awaited in that thread.
* `finalize()` is mandatory in v3.0 (it writes the parquet footers); `BackgroundRecorder.aclose`
  and the context manager call it.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from hime.errors import RecordError
from hime.schema import ACTION_DIM, JOINT_NAMES, Observation

os.environ.setdefault("HF_HUB_OFFLINE", "1")

try:
    from hime.policies import tvshim

    tvshim.install()  # lerobot.datasets imports torchvision

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
except ImportError as e:  # pragma: no cover - exercised only without the extra
    raise ImportError(f"hime.record needs the lerobot extra (make lerobot; docs/policies.md): {e}") from e

log = logging.getLogger(__name__)

AXIS_NAMES = [*JOINT_NAMES, "gripper"]


def dataset_features(cameras: Sequence[str], image_size: int, *, video: bool) -> dict[str, dict[str, Any]]:
    """LeRobot feature spec of a HiMe episode: one image feature per camera, state and action."""
    features: dict[str, dict[str, Any]] = {
        f"observation.images.{cam}": {"dtype": "video" if video else "image",
                                      "shape": (image_size, image_size, 3),
                                      "names": ["height", "width", "channels"]}
        for cam in cameras
    }
    features["observation.state"] = {"dtype": "float32", "shape": (ACTION_DIM,), "names": AXIS_NAMES}
    features["action"] = {"dtype": "float32", "shape": (ACTION_DIM,), "names": AXIS_NAMES}
    return features


class EpisodeRecorder:
    """Blocking writer of one LeRobotDataset at `root`; use it from one thread only."""

    def __init__(self, root: str | Path, *, repo_id: str = "local/hime", fps: int = 10, robot_type: str = "wx250s",
                 image_size: int = 224, cameras: Sequence[str] = ("front", "wrist"), video: bool = False,
                 image_writer_threads: int = 2) -> None:
        self.root = Path(root)
        self.cameras = tuple(cameras)
        self.image_size = image_size
        self.features = dataset_features(self.cameras, image_size, video=video)
        self._finalized = False
        self._frames = 0
        if (self.root / "meta" / "info.json").is_file():
            self.dataset = LeRobotDataset(repo_id, root=self.root)
            theirs = {k: (v["dtype"], tuple(v["shape"])) for k, v in self.dataset.meta.features.items()
                      if k in self.features or k.startswith("observation.")}
            ours = {k: (v["dtype"], tuple(v["shape"])) for k, v in self.features.items()}
            if theirs != ours or self.dataset.meta.fps != fps:
                raise RecordError(f"the dataset at {self.root} has features {theirs} at {self.dataset.meta.fps} fps; "
                                  f"this recorder writes {ours} at {fps} fps")
            if image_writer_threads:
                self.dataset.start_image_writer(num_threads=image_writer_threads)
            log.info("appending to %s (%d episodes)", self.root, self.dataset.meta.total_episodes)
        else:
            if self.root.exists() and any(self.root.iterdir()):
                raise RecordError(f"{self.root} exists, is not empty and is not a LeRobot dataset")
            if self.root.exists():
                self.root.rmdir()  # LeRobotDataset.create insists on making the directory itself
            self.dataset = LeRobotDataset.create(repo_id, fps=fps, features=self.features, root=self.root,
                                                 robot_type=robot_type, use_videos=video,
                                                 image_writer_threads=image_writer_threads)

    @property
    def episodes(self) -> int:
        """Episodes saved in the dataset (including those there before)."""
        return self.dataset.meta.total_episodes

    @property
    def frames_in_episode(self) -> int:
        return self._frames

    def add(self, obs: Observation, action: np.ndarray, task: str) -> None:
        """One control tick: what the robot saw, what it was told to do, and the subtask."""
        if self._finalized:
            raise RecordError("recorder already finalized")
        if not task or not task.strip():
            raise RecordError("a frame needs the current subtask as its task (got an empty string)")
        frame: dict[str, Any] = {"task": task.strip()}
        for cam in self.cameras:
            if cam not in obs.images:
                raise RecordError(f"observation has no {cam!r} camera (has {sorted(obs.images)})")
            frame[f"observation.images.{cam}"] = self._image(obs.images[cam])
        frame["observation.state"] = _vector(obs.state, "state")
        frame["action"] = _vector(action, "action")
        try:
            self.dataset.add_frame(frame)
        except ValueError as e:
            raise RecordError(f"LeRobot refused the frame: {e}") from e
        self._frames += 1

    def save_episode(self) -> int | None:
        """Write the buffered frames as one episode; returns its index (None if there were no frames)."""
        if self._frames == 0:
            return None
        index = self.dataset.meta.total_episodes
        self.dataset.save_episode()
        self._frames = 0
        return index

    def discard_episode(self) -> None:
        """Drop the frames buffered since the last save (a faulted episode)."""
        if self._frames:
            self.dataset.clear_episode_buffer()
            self._frames = 0

    def finalize(self) -> None:
        """Close the parquet writers: without this, a v3.0 dataset cannot be read."""
        if self._finalized:
            return
        if self._frames:
            log.warning("finalizing %s with %d unsaved frames: saving them as an episode", self.root, self._frames)
            self.save_episode()
        if self.dataset.image_writer is not None:
            self.dataset.stop_image_writer()
        self.dataset.finalize()
        self._finalized = True

    def __enter__(self) -> EpisodeRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finalize()

    def _image(self, image: np.ndarray) -> np.ndarray:
        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise RecordError(f"camera image must be HxWx3 uint8, got {image.shape} {image.dtype}")
        if image.shape[:2] != (self.image_size, self.image_size):
            image = np.asarray(Image.fromarray(image).resize((self.image_size, self.image_size),
                                                             Image.Resampling.BILINEAR))
        return image


def _vector(value: np.ndarray, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float32).reshape(-1)
    if v.shape != (ACTION_DIM,) or not np.isfinite(v).all():
        raise RecordError(f"{what} must be {ACTION_DIM} finite numbers, got {np.asarray(value).shape}")
    return v


class BackgroundRecorder:
    """Feeds an `EpisodeRecorder` from the event loop: `add` never blocks, writes run on one thread."""

    def __init__(self, recorder: EpisodeRecorder, *, max_pending: int = 300) -> None:
        self.recorder = recorder
        self.max_pending = max_pending
        self.dropped = 0
        self.errors = 0
        self._first_error: BaseException | None = None
        self._pending = 0
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hime-record")
        self._closed = False

    @property
    def pending(self) -> int:
        return self._pending

    def add(self, obs: Observation, action: np.ndarray, task: str) -> None:
        """Queue one frame (safe to call on the loop; returns at once)."""
        if self._closed:
            raise RecordError("recorder closed")
        with self._lock:
            if self._pending >= self.max_pending:
                self.dropped += 1
                if self.dropped == 1 or self.dropped % 100 == 0:
                    log.warning("recording %d frames behind: dropped %d frames so far", self._pending, self.dropped)
                return
            self._pending += 1
        future = self._pool.submit(self.recorder.add, obs, np.array(action, copy=True), task)
        future.add_done_callback(self._done)

    async def save_episode(self) -> int | None:
        """Wait for the queued frames, write the episode; raises the first frame error of the episode."""
        index = await asyncio.wrap_future(self._pool.submit(self._save))
        return index

    async def discard_episode(self) -> None:
        await asyncio.wrap_future(self._pool.submit(self.recorder.discard_episode))
        self._first_error = None

    async def aclose(self) -> None:
        """Save nothing further; finalize the dataset so LeRobot can read it."""
        if self._closed:
            return
        self._closed = True
        await asyncio.wrap_future(self._pool.submit(self.recorder.finalize))
        await asyncio.to_thread(self._pool.shutdown, wait=True)

    def _save(self) -> int | None:
        error, self._first_error = self._first_error, None
        index = self.recorder.save_episode()
        if error is not None:
            raise RecordError(f"{self.errors} frame(s) of the episode could not be recorded: {error}") from error
        return index

    def _done(self, future: Future[None]) -> None:
        with self._lock:
            self._pending -= 1
        error = future.exception()
        if error is not None:
            self.errors += 1
            if self._first_error is None:
                self._first_error = error
            log.warning("frame not recorded: %s", error)
