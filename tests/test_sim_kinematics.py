"""wx250s kinematics: PoE forward kinematics, damped-least-squares IK, EE deltas, reach."""

from __future__ import annotations

import modern_robotics as mr
import numpy as np
import pytest

from hime.errors import RobotError
from hime.robots import kinematics as k
from hime.sim import catalog, scene, skills
from hime.sim.tasks import FAMILIES, make_task


def test_fk_at_zero_is_the_interbotix_home_matrix() -> None:
    assert np.allclose(k.fk(np.zeros(6)), k.M_HOME)
    # the elbow alone lowers the tip: pitching about +y by 90 deg points the forearm down
    t = k.fk(np.array([0.0, 0.0, np.pi / 2, 0.0, 0.0, 0.0]))
    assert t[2, 3] < k.M_HOME[2, 3] - 0.3


def test_fk_and_jacobian_match_modern_robotics() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(k.JOINT_LIMITS[:, 0], k.JOINT_LIMITS[:, 1])
        t, js = k._fk_chain(q)
        assert np.allclose(t, mr.FKinSpace(k.M_HOME, k.SLIST, q), atol=1e-9)
        assert np.allclose(js, mr.JacobianSpace(k.SLIST, q), atol=1e-9)


def test_home_pose_points_down_above_the_table() -> None:
    dp, dr = k.pose_error(k.fk(k.HOME_Q), k.down_pose(k.HOME_XYZ))
    assert dp < 1e-4 and dr < 1e-3


def test_ik_round_trips_random_reachable_poses_within_limits() -> None:
    rng = np.random.default_rng(0)
    lo, hi = k.JOINT_LIMITS[:, 0], k.JOINT_LIMITS[:, 1]
    solved = 0
    for _ in range(25):
        q = rng.uniform([-1.2, -0.6, -0.8, -0.5, 0.2, -0.5], [1.2, 0.8, 0.6, 0.5, 1.6, 0.5])
        target = k.fk(q)
        q_sol = k.ik(target, q_init=k.HOME_Q)
        assert np.all(q_sol >= lo - 1e-9) and np.all(q_sol <= hi + 1e-9)
        dp, dr = k.pose_error(k.fk(q_sol), target)
        assert dp < 1e-3 and dr < 1e-2
        solved += 1
    assert solved == 25


def test_ik_raises_for_an_unreachable_pose() -> None:
    with pytest.raises(k.IKError, match="no IK solution") as info:
        k.ik(k.down_pose(np.array([0.9, 0.0, 0.1])))
    assert isinstance(info.value, RobotError)
    with pytest.raises(ValueError):
        k.ik(np.eye(3))
    with pytest.raises(ValueError):
        k.fk(np.zeros(5))


def test_ee_delta_moves_the_tip_by_the_delta() -> None:
    q = k.HOME_Q
    q2 = k.ee_delta_to_joints(q, np.array([0.02, -0.01, 0.03]), np.zeros(3))
    assert np.allclose(k.fk(q2)[:3, 3], k.fk(q)[:3, 3] + [0.02, -0.01, 0.03], atol=1e-3)
    q3 = k.ee_delta_to_joints(q, np.zeros(3), np.array([0.0, 0.0, 0.2]))
    t3 = k.fk(q3)
    assert np.allclose(t3[:3, 3], k.fk(q)[:3, 3], atol=1e-3)
    assert np.allclose(t3[:3, :3], k.rpy_to_matrix([0, 0, 0.2]) @ k.fk(q)[:3, :3], atol=1e-2)


def test_topdown_max_height_bounds_reach() -> None:
    for r in (0.36, 0.42, 0.46):
        z = k.topdown_max_height(r)
        assert k.reachable(np.array([r, 0.0, min(z, 0.2)]))
        assert not k.reachable(np.array([r, 0.0, k.topdown_max_height(r, margin=0.0) + 0.01]))


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_every_place_and_object_of_every_layout_is_reachable(name: str) -> None:
    """Grasp height, travel height and inspection height for all places and starting objects."""
    for seed in range(3):
        layout = make_task(name, seed).layout
        points = []
        for place in layout.places:
            p = np.array(catalog.PLACES[place].xyz)
            for dx, dy in scene.slots(place):
                xy = p[:2] + np.array([dx, dy])
                points.append([*xy, scene.floor_z(place) + 0.017])
                points.append([*xy, skills.travel_z(xy)])
            points.append([p[0], p[1], scene.floor_z(place) + skills.INSPECT_ABOVE])
        points += [[*o.xyz[:2], 0.017] for o in layout.objects if o.xyz is not None]
        missing = [pt for pt in points if not k.reachable(np.array(pt))]
        assert not missing, f"{name} seed {seed}: unreachable {missing[:3]}"
