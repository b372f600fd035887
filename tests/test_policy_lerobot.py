"""LeRobotPolicy: a tiny random ACT built, saved with its processors, loaded and run in an episode."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from hime.clock import SimClock
from hime.errors import PolicyError
from hime.policies import ChunkScheduler, ChunkStats
from hime.schema import ACTION_DIM, Observation

pytestmark = [
    pytest.mark.lerobot,
    pytest.mark.skipif(importlib.util.find_spec("lerobot") is None,
                       reason="lerobot is not installed: run `make lerobot` (docs/policies.md)"),
]


@pytest.fixture(scope="module")
def act_dir(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    from hime.policies.lerobot import save_random_act

    path = tmp_path_factory.mktemp("act")
    live = save_random_act(path)
    return path, live


def camera_obs(step: int, rng: np.random.Generator, state: np.ndarray | None = None) -> Observation:
    images = {c: rng.integers(0, 256, (224, 224, 3), dtype=np.uint8) for c in ("front", "wrist")}
    return Observation(images=images, state=np.zeros(ACTION_DIM) if state is None else state, step=step,
                       t=step / 10)


def test_loaded_act_matches_the_saved_model(act_dir: tuple[Path, object]) -> None:
    import torch
    from lerobot.policies.factory import make_pre_post_processors

    from hime.policies.lerobot import LeRobotPolicy

    path, live = act_dir
    assert {p.name for p in path.iterdir()} >= {"config.json", "model.safetensors", "policy_preprocessor.json",
                                                "policy_postprocessor.json"}
    policy = LeRobotPolicy.from_pretrained(path)
    assert policy.type == "act" and set(policy.image_keys) == {"front", "wrist"}
    obs = camera_obs(0, np.random.default_rng(1), state=np.linspace(-1, 1, ACTION_DIM))
    chunk = policy.infer(obs, "pick up red block from table and place it to left box")
    assert chunk.shape == (10, ACTION_DIM) and chunk.dtype == np.float64 and np.isfinite(chunk).all()
    np.testing.assert_array_equal(chunk, policy.infer(obs, "pick up red block from table and place it to left box"))
    # the same input through the in-memory model and freshly built processors: the reload lost nothing
    pre, post = make_pre_post_processors(live.config, pretrained_path=str(path))  # type: ignore[attr-defined]
    live.eval()  # type: ignore[attr-defined]
    with torch.inference_mode():
        expected = post(live.predict_action_chunk(pre(policy.batch(obs, "x"))))  # type: ignore[attr-defined]
    np.testing.assert_allclose(chunk, expected[0].double().numpy(), rtol=1e-5, atol=1e-6)
    # normalisation is in the loop: the un-normalised output is not what the model emits
    other = policy.infer(camera_obs(0, np.random.default_rng(2)), "x")
    assert not np.allclose(chunk, other)


async def test_act_drives_a_simulated_episode_and_it_is_recorded(act_dir: tuple[Path, object], tmp_path: Path) -> None:
    """The whole Executor path: MuJoCo cameras -> ACT via the scheduler -> the arm -> a LeRobotDataset."""
    import asyncio

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from hime.policies.lerobot import LeRobotPolicy
    from hime.record import BackgroundRecorder, EpisodeRecorder
    from hime.sim.world import SimWorld
    from sim_helpers import small_layout

    policy = LeRobotPolicy.from_pretrained(act_dir[0])
    stats: list[ChunkStats] = []
    clock = SimClock()
    sched = ChunkScheduler(policy, simulated=True, sim_latency_steps=1, on_chunk=stats.append)
    recorder = BackgroundRecorder(EpisodeRecorder(tmp_path / "demos"))
    world = SimWorld(small_layout())
    await asyncio.to_thread(world.connect)
    tasks = ["inspect left box"] * 12 + ["pick up red block from table and place it to plate"] * 18
    states = []
    try:
        with clock.actor():
            for step, task in enumerate(tasks):
                await clock.sleep_until(step * 0.1)
                if step == 12:
                    sched.reset()  # the Planner moved on to the next subtask
                obs = (await asyncio.to_thread(world.observe)).model_copy(update={"step": step})
                action = await sched.next_action(obs, task)
                await asyncio.to_thread(world.act, action)
                recorder.add(obs, action, task)
                states.append(obs.state)
    finally:
        await asyncio.to_thread(world.disconnect)
    await sched.aclose()
    assert await recorder.save_episode() == 0
    await recorder.aclose()
    assert sched.stalls == 0 and sched.cold_starts == 2
    assert [(s.task[:7], s.obs_step) for s in stats] == [("inspect", 0), ("inspect", 4), ("inspect", 9),
                                                         ("pick up", 12), ("pick up", 16), ("pick up", 21),
                                                         ("pick up", 26)]
    assert not np.allclose(states[0], states[-1])  # the arm moved under the policy's commands
    ds = LeRobotDataset("local/hime", root=tmp_path / "demos")
    assert ds.num_frames == 30 and [ds[i]["task"] for i in (0, 11, 12, 29)] == [tasks[i] for i in (0, 11, 12, 29)]


def test_mapping_errors_are_clear(act_dir: tuple[Path, object], tmp_path: Path) -> None:
    from hime.policies.lerobot import LeRobotPolicy

    with pytest.raises(PolicyError, match="does not map"):
        LeRobotPolicy.from_pretrained(act_dir[0], image_keys={"front": "observation.images.front"})
    with pytest.raises(PolicyError, match="state input"):
        LeRobotPolicy.from_pretrained(act_dir[0], state_key="observation.joints")
    with pytest.raises(PolicyError, match=r"no config\.json"):
        LeRobotPolicy.from_pretrained(tmp_path)
    policy = LeRobotPolicy.from_pretrained(act_dir[0], image_keys={"front": "observation.images.front",
                                                                     "wrist": "observation.images.wrist",
                                                                     "top": "observation.images.top"})
    obs = camera_obs(0, np.random.default_rng(0))
    with pytest.raises(PolicyError, match="no 'wrist' camera"):
        policy.infer(Observation(images={"front": obs.images["front"]}, state=obs.state), "x")


def test_wrong_action_dimension_is_refused(tmp_path: Path) -> None:
    from hime.policies.lerobot import LeRobotPolicy, save_random_act

    save_random_act(tmp_path, cameras=("front",), action_dim=6, image_hw=(32, 32))
    with pytest.raises(PolicyError, match=r"action has shape \(6,\)"):
        LeRobotPolicy.from_pretrained(tmp_path)


@pytest.mark.slow
def test_history_keeping_policy_returns_its_whole_action_queue(tmp_path: Path) -> None:
    from hime.policies.lerobot import LeRobotPolicy
    from policy_helpers import save_random_diffusion

    save_random_diffusion(tmp_path)
    policy = LeRobotPolicy.from_pretrained(tmp_path, image_keys={"front": "observation.images.front"})
    assert policy.type == "diffusion"
    rng = np.random.default_rng(0)
    first = policy.infer(camera_obs(0, rng), "x")
    second = policy.infer(camera_obs(1, rng), "x")
    assert first.shape == second.shape == (8, ACTION_DIM)  # n_action_steps, each call a fresh chunk
    assert np.isfinite(first).all() and np.abs(first).max() <= 2.0 + 1e-6  # un-normalised to [min, max]
    assert not np.allclose(first, second)
    assert len(policy.policy._queues["action"]) == 0
