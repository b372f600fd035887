"""Recording episodes as a LeRobotDataset and reading them back with LeRobot's own reader."""

from __future__ import annotations

import asyncio
import importlib.util
import threading
from pathlib import Path

import numpy as np
import pytest

from hime.errors import RecordError
from hime.schema import ACTION_DIM, Observation

pytestmark = [
    pytest.mark.lerobot,
    pytest.mark.skipif(importlib.util.find_spec("lerobot") is None,
                       reason="lerobot is not installed: run `make lerobot` (docs/policies.md)"),
]

INSPECT = "inspect left box"
PICK = "pick up red block from table and place it to left box"


def frame(step: int, size: int = 224) -> tuple[Observation, np.ndarray]:
    rng = np.random.default_rng(step)
    # smooth images (a gradient plus an offset) so the lossy video path has something realistic to encode
    base = np.linspace(0, 200, size, dtype=np.float32)[None, :, None] + np.zeros((size, 1, 3), np.float32)
    images = {"front": (base + step).astype(np.uint8), "wrist": (255 - base - step).astype(np.uint8)}
    state = rng.uniform(-1, 1, ACTION_DIM)
    return Observation(images=images, state=state, step=step, t=step / 10), state + 0.01


def read(root: Path):  # type: ignore[no-untyped-def]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/hime", root=root)


async def test_background_recording_reads_back_with_frames_and_subtasks(tmp_path: Path) -> None:
    from hime.record import BackgroundRecorder, EpisodeRecorder

    root = tmp_path / "demos"
    rec = BackgroundRecorder(EpisodeRecorder(root))
    tasks = [INSPECT] * 5 + [PICK] * 7
    sent = []
    for step, task in enumerate(tasks):
        obs, action = frame(step)
        rec.add(obs, action, task)  # returns at once: the writes are on the recorder's thread
        sent.append((obs, action))
    assert await rec.save_episode() == 0
    for step in range(8):
        obs, action = frame(100 + step)
        rec.add(obs, action, "reset")
    assert await rec.save_episode() == 1
    await rec.aclose()
    assert rec.dropped == 0 and rec.errors == 0

    ds = read(root)
    assert ds.num_episodes == 2 and ds.num_frames == 20 and ds.fps == 10
    assert set(ds.meta.tasks.index) == {INSPECT, PICK, "reset"}
    assert [ds[i]["task"] for i in range(20)] == tasks + ["reset"] * 8
    assert ds.meta.robot_type == "wx250s"
    assert set(ds.meta.camera_keys) == {"observation.images.front", "observation.images.wrist"}
    for i in (0, 6, 11):
        item = ds[i]
        obs, action = sent[i]
        front = (item["observation.images.front"].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8)
        np.testing.assert_array_equal(front, obs.images["front"])  # PNG: lossless
        np.testing.assert_allclose(item["observation.state"].numpy(), obs.state, rtol=1e-6)
        np.testing.assert_allclose(item["action"].numpy(), action, rtol=1e-6)
        assert int(item["episode_index"]) == 0 and int(item["frame_index"]) == i
    assert int(ds[12]["episode_index"]) == 1


def test_appending_to_an_existing_dataset_and_refusing_a_different_one(tmp_path: Path) -> None:
    from hime.record import EpisodeRecorder

    root = tmp_path / "demos"
    for episode in range(2):
        with EpisodeRecorder(root) as rec:
            for step in range(4):
                rec.add(*frame(step), INSPECT if episode == 0 else PICK)
            assert rec.save_episode() == episode
    ds = read(root)
    assert ds.num_episodes == 2 and ds.num_frames == 8
    assert [ds[i]["task"] for i in (0, 7)] == [INSPECT, PICK]
    with pytest.raises(RecordError, match="has features"):
        EpisodeRecorder(root, image_size=96)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(RecordError, match="not a LeRobot dataset"):
        EpisodeRecorder(tmp_path / "other")


def test_bad_frames_are_refused_with_reasons(tmp_path: Path) -> None:
    from hime.record import EpisodeRecorder

    rec = EpisodeRecorder(tmp_path / "d", image_size=64)
    obs, action = frame(0)
    with pytest.raises(RecordError, match="subtask"):
        rec.add(obs, action, "  ")
    with pytest.raises(RecordError, match="action must be 7"):
        rec.add(obs, action[:6], INSPECT)
    with pytest.raises(RecordError, match="no 'wrist' camera"):
        rec.add(Observation(images={"front": obs.images["front"]}, state=obs.state), action, INSPECT)
    rec.add(obs, action, INSPECT)  # 224 images stored at the recorder's 64x64
    assert rec.save_episode() == 0 and rec.save_episode() is None  # nothing new: no empty episode
    rec.finalize()
    ds = read(tmp_path / "d")
    assert ds.num_frames == 1 and tuple(ds[0]["observation.images.front"].shape) == (3, 64, 64)


async def test_background_recorder_drops_rather_than_blocks_and_reports_bad_frames(tmp_path: Path) -> None:
    from hime.record import BackgroundRecorder, EpisodeRecorder

    rec = BackgroundRecorder(EpisodeRecorder(tmp_path / "d", image_size=32), max_pending=3)
    gate = threading.Event()
    rec._pool.submit(gate.wait)  # a disk that has stalled
    for step in range(5):
        rec.add(*frame(step), INSPECT)
    assert rec.pending == 3 and rec.dropped == 2
    gate.set()
    obs, _ = frame(9)
    await asyncio.sleep(0.05)
    rec.add(obs, np.full(ACTION_DIM, np.nan), INSPECT)  # refused on the writer thread
    with pytest.raises(RecordError, match="1 frame"):
        await rec.save_episode()
    await rec.aclose()
    assert read(tmp_path / "d").num_frames == 3


def test_video_episodes_read_back_through_torchcodec(tmp_path: Path) -> None:
    from hime.record import EpisodeRecorder

    with EpisodeRecorder(tmp_path / "v", video=True, image_size=64) as rec:
        for step in range(10):
            rec.add(*frame(step, size=64), PICK if step > 3 else INSPECT)
        rec.save_episode()
    ds = read(tmp_path / "v")
    assert ds.num_frames == 10 and ds.meta.video_keys == ["observation.images.front", "observation.images.wrist"]
    assert [ds[i]["task"] for i in (0, 3, 4, 9)] == [INSPECT, INSPECT, PICK, PICK]
    decoded = ds[5]["observation.images.front"].numpy().transpose(1, 2, 0) * 255
    assert np.abs(decoded - frame(5, size=64)[0].images["front"]).mean() < 8  # lossy, but the same picture
