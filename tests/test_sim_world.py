"""SimWorld: the Robot protocol on MuJoCo, its render, grasping, ground truth and threading."""

from __future__ import annotations

import asyncio
import concurrent.futures

import numpy as np
import pytest

from hime.errors import RobotError
from hime.protocols import Robot
from hime.robots import kinematics as k
from hime.sim import catalog, scene
from hime.sim.world import SimWorld
from sim_helpers import small_layout


@pytest.fixture(scope="module")
def world():
    w = SimWorld(small_layout(), seed=0, render=True)
    w.connect()
    yield w
    w.disconnect()


def test_is_a_robot_and_observes_two_nontrivial_cameras(world: SimWorld) -> None:
    assert isinstance(world, Robot)
    obs = world.observe()
    assert set(obs.images) == {"front", "wrist"}
    for img in obs.images.values():
        assert img.shape == (224, 224, 3) and img.dtype == np.uint8
        assert img.std() > 15  # a scene, not a blank frame
    assert not np.array_equal(obs.images["front"], obs.images["wrist"])
    assert obs.state.shape == (7,)
    assert np.allclose(obs.state[:6], k.HOME_Q, atol=0.01) and obs.state[6] > 0.95
    assert world.at_home()


def test_front_view_shows_table_objects_but_not_box_contents(world: SimWorld) -> None:
    seg = world.render_segmentation("front")
    visible = {oid: int(np.isin(seg, world.body_geoms(oid)).sum()) for oid in world.object_ids}
    assert visible["blue ball"] > 15 and visible["yellow duck"] > 15
    assert visible["red block"] == 0  # hidden in the left box
    assert visible["pink block"] == 0  # parked off stage


def test_tcp_site_matches_fk_after_tracking(world: SimWorld) -> None:
    target = k.ik(k.down_pose(np.array([0.33, 0.08, 0.12])), k.HOME_Q)
    start = world.joints()
    for i in range(1, 16):
        world.act(np.concatenate([start[:6] + (target - start[:6]) * i / 15, [1.0]]))
    for _ in range(5):
        world.act(np.concatenate([target, [1.0]]))
    q = world.joints()[:6]
    assert np.allclose(q, target, atol=0.01)
    assert np.allclose(world.tcp_pose()[:3, 3], k.fk(q)[:3, 3], atol=1e-4)


def test_bad_actions_are_rejected_with_clear_errors(world: SimWorld) -> None:
    with pytest.raises(ValueError, match="7 values"):
        world.act(np.zeros(6))
    with pytest.raises(ValueError, match="non-finite"):
        world.act(np.array([0, 0, 0, 0, np.nan, 0, 1.0]))


def test_calls_from_other_threads_and_asyncio_are_safe(world: SimWorld) -> None:
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        shots = list(pool.map(lambda _: world.observe().images["front"].mean(), range(8)))
    assert len(shots) == 8 and all(s > 0 for s in shots)

    async def main() -> float:
        obs = await asyncio.to_thread(world.observe)
        return float(obs.images["wrist"].mean())

    assert asyncio.run(main()) > 0


def test_unconnected_world_raises_robot_error() -> None:
    w = SimWorld(small_layout(), render=False)
    try:
        with pytest.raises(RobotError, match="not connected"):
            w.observe()
    finally:
        w.disconnect()


def _close_open_cycles(w: SimWorld, obj: str, n: int) -> list[bool]:
    """Put the fingertip on the object; close and open `n` times; True where the grasp held."""
    p = w.object_xyz(obj)
    q = k.ik(k.down_pose(p), k.HOME_Q)
    for _ in range(12):
        w.act(np.concatenate([q, [1.0]]))
    out = []
    for _ in range(n):
        w.act(np.concatenate([q, [0.0]]))
        out.append(w.holding() == obj)
        w.act(np.concatenate([q, [1.0]]))
    return out


def test_grasp_failure_rate_is_honoured_and_seeded() -> None:
    results = []
    for _ in range(2):
        w = SimWorld(small_layout(), seed=7, grasp_failure_rate=0.3, render=False)
        w.connect()
        try:
            results.append(_close_open_cycles(w, "blue ball", 150))
            assert w.grasp_attempts == 150
        finally:
            w.disconnect()
    assert results[0] == results[1]  # same seed, same failures
    fail = 1 - np.mean(results[0])
    assert 0.18 < fail < 0.42


def test_grasp_needs_an_object_between_the_fingers() -> None:
    w = SimWorld(small_layout(), grasp_failure_rate=0.0, render=False)
    w.connect()
    try:
        w.act(np.concatenate([k.HOME_Q, [0.0]]))  # closing in mid-air
        assert w.holding() is None and w.grasp_attempts == 1
        assert _close_open_cycles(w, "yellow duck", 3) == [True, True, True]
    finally:
        w.disconnect()


def test_put_teleports_and_ground_truth_follows(world: SimWorld) -> None:
    assert world.place_of("red block") == "left box"
    assert world.contents("left box") == ["red block"]
    world.put("pink block", "middle box")
    assert world.place_of("pink block") == "middle box"
    assert world.ever_in("pink block", "middle box")
    seg = world.render_segmentation("front")
    assert not np.isin(seg, world.body_geoms("pink block")).any()  # inside a box: hidden
    world.put("pink block", "plate")
    assert world.place_of("pink block") == "plate"
    assert np.isin(world.render_segmentation("front"), world.body_geoms("pink block")).sum() > 10
    world.remove("pink block")
    assert world.place_of("pink block") is None and "pink block" not in world.contents("plate")
    with pytest.raises(KeyError):
        world.put("green cylinder", "plate")
    with pytest.raises(KeyError):
        world.put("pink block", "bowl")


def test_safe_folds_to_sleep_and_disconnect_is_final() -> None:
    w = SimWorld(small_layout(), render=False)
    w.connect()
    w.safe()
    assert np.allclose(w.joints()[:6], k.SLEEP_Q, atol=0.1)
    w.disconnect()
    w.disconnect()  # idempotent
    with pytest.raises(RobotError, match="disconnected"):
        w.observe()


def test_layout_with_unknown_place_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown place"):
        scene.build_mjcf(scene.SceneLayout(places=["kitchen sink"]))
    assert "left box" in catalog.PLACES


def test_osmesa_fallback_when_egl_cannot_start() -> None:
    """An EGL device that does not exist makes EGL fail; the world renders through OSMesa instead."""
    import os
    import subprocess
    import sys

    code = (
        "import os\n"
        "from hime.sim.world import SimWorld\n"
        "from hime.sim.scene import SceneLayout\n"
        "w = SimWorld(SceneLayout(places=['left box'])); w.connect()\n"
        "img = w.observe().images['front']; w.disconnect()\n"
        "print(os.environ['MUJOCO_GL'], img.shape, round(float(img.std()), 1))\n"
    )
    env = {**os.environ, "MUJOCO_GL": "egl", "MUJOCO_EGL_DEVICE_ID": "97"}
    env.pop("PYOPENGL_PLATFORM", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    backend, *_, std = out.stdout.split()
    assert backend == "osmesa" and float(std) > 15


def test_act_ee_delta_moves_the_fingertip(world: SimWorld) -> None:
    for _ in range(3):
        world.act(np.concatenate([k.HOME_Q, [1.0]]))
    start = world.tcp_pose()[:3, 3]
    for _ in range(5):
        world.act_ee_delta(np.array([0.01, 0.0, -0.01]), np.zeros(3), 1.0)
    for _ in range(5):
        world.act_ee_delta(np.zeros(3), np.zeros(3), 1.0)
    assert np.allclose(world.tcp_pose()[:3, 3], start + np.array([0.05, 0.0, -0.05]), atol=0.004)
