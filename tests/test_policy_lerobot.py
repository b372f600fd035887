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


async def test_act_drives_an_episode_through_the_scheduler(act_dir: tuple[Path, object]) -> None:
    from hime.policies.lerobot import LeRobotPolicy

    policy = LeRobotPolicy.from_pretrained(act_dir[0])
    stats: list[ChunkStats] = []
    clock = SimClock()
    sched = ChunkScheduler(policy, simulated=True, sim_latency_steps=1, on_chunk=stats.append)
    rng = np.random.default_rng(0)
    state = np.zeros(ACTION_DIM)
    executed = []
    with clock.actor():
        for step in range(30):
            await clock.sleep_until(step * 0.1)
            action = await sched.next_action(camera_obs(step, rng, state), "inspect left box")
            assert action.shape == (ACTION_DIM,) and np.isfinite(action).all()
            state = action  # a position-controlled arm reaches its target within the tick
            executed.append(action)
    await sched.aclose()
    assert sched.stalls == 0 and len(stats) == 6  # a chunk every 5 steps
    assert [s.obs_step for s in stats] == [0, 4, 9, 14, 19, 24]
    assert len({tuple(a) for a in executed}) == 30  # every tick a distinct action from the model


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
