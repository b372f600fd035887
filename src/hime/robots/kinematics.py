"""WidowX-250 6DOF kinematics in the product-of-exponentials form (Interbotix `mr_descriptions`).

One module for the real arm and the simulator: the driver turns end-effector deltas into joint
targets with it, the scripted skills plan grasps with it, and the MuJoCo model is built from the
same screw axes, so a pose means the same thing on both sides. The end effector is Interbotix's
`ee_gripper_link` (between the fingertips); the space frame is `base_link`.

IK is damped least squares on the body Jacobian with joint limits clamped each iteration, since
`modern_robotics.IKinSpace` ignores limits and diverges on unreachable targets instead of failing.
"""

from __future__ import annotations

import math

import modern_robotics as mr
import numpy as np

from hime.errors import RobotError

M_HOME = np.array(
    [
        [1.0, 0.0, 0.0, 0.458325],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.36065],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
"""End-effector pose at q = 0 (arm stretched forward, gripper horizontal)."""

SLIST = np.array(
    [
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, -0.11065, 0.0, 0.0],
        [0.0, 1.0, 0.0, -0.36065, 0.0, 0.04975],
        [1.0, 0.0, 0.0, 0.0, 0.36065, 0.0],
        [0.0, 1.0, 0.0, -0.36065, 0.0, 0.29975],
        [1.0, 0.0, 0.0, 0.0, 0.36065, 0.0],
    ]
).T
"""Space-frame screw axes (6x6, one column per joint), waist..wrist_rotate."""

BLIST = mr.Adjoint(mr.TransInv(M_HOME)) @ SLIST
"""The same axes in the end-effector frame at home, for the body Jacobian."""

JOINT_LIMITS = np.array(
    [
        [-3.14158, 3.14158],
        [-1.88496, 1.98968],
        [-2.14675, 1.6057],
        [-3.14158, 3.14158],
        [-1.74533, 2.14675],
        [-3.14158, 3.14158],
    ]
)
"""(6, 2) lower/upper joint limits in rad (URDF), waist..wrist_rotate."""

SLEEP_Q = np.array([0.0, -1.80, 1.55, 0.0, 0.8, 0.0])
"""Interbotix sleep pose: folded onto the cradle, torque-safe."""

ZERO_Q = np.zeros(6)
"""Interbotix "home" (all zeros): arm stretched out horizontally."""

HOME_XYZ = np.array([0.25, 0.0, 0.25])
HOME_Q = np.array([0.0, -0.18178, 0.00872, 0.0, 1.74386, 0.0])
"""The paper's home pose for `reset`: above the table's middle, gripper open and pointing down
(`ik(down_pose(HOME_XYZ))`, written out so importing this module solves nothing)."""


class IKError(RobotError, ValueError):
    """Raised when no joint vector within limits reaches the target pose within tolerance."""


def clamp(q: np.ndarray) -> np.ndarray:
    """Joint vector clipped into the limits."""
    return np.clip(np.asarray(q, dtype=float), JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])


def fk(q: np.ndarray) -> np.ndarray:
    """4x4 pose of `ee_gripper_link` in the base frame."""
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"fk needs 6 joint angles, got shape {q.shape}")
    return mr.FKinSpace(M_HOME, SLIST, q)


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """Fixed-axis roll-pitch-yaw (x, then y, then z, all about the base axes) to a rotation."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def pose(xyz: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """A 4x4 homogeneous transform from a position and a rotation matrix."""
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = xyz
    return t


def down_pose(xyz: np.ndarray, yaw: float | None = None) -> np.ndarray:
    """Gripper pointing straight down at `xyz`, its fingers' closing axis turned by `yaw`.

    The default yaw is the waist's bearing to the point, which keeps forearm_roll and
    wrist_rotate near zero (the natural top-down grasp of this arm).
    """
    xyz = np.asarray(xyz, dtype=float)
    if yaw is None:
        yaw = math.atan2(xyz[1], xyz[0])
    rz = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    ry = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # x axis -> -z (pitch +90 deg)
    return pose(xyz, rz @ ry)


def pose_error(t_a: np.ndarray, t_b: np.ndarray) -> tuple[float, float]:
    """(position error in m, rotation error in rad) between two poses."""
    dp = float(np.linalg.norm(t_a[:3, 3] - t_b[:3, 3]))
    r = t_a[:3, :3].T @ t_b[:3, :3]
    ang = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0)))
    return dp, ang


def _solve(target: np.ndarray, q0: np.ndarray, max_iter: int, damping: float) -> np.ndarray:
    q = clamp(q0)
    for _ in range(max_iter):
        t = fk(q)
        vb = mr.se3ToVec(mr.MatrixLog6(mr.TransInv(t) @ target))
        if np.linalg.norm(vb[3:]) < 1e-6 and np.linalg.norm(vb[:3]) < 1e-6:
            break
        jb = mr.JacobianBody(BLIST, q)
        dq = jb.T @ np.linalg.solve(jb @ jb.T + damping**2 * np.eye(6), vb)
        step = float(np.max(np.abs(dq)))
        if step > 0.3:
            dq *= 0.3 / step
        q = clamp(q + dq)
    return q


def ik(
    target: np.ndarray,
    q_init: np.ndarray | None = None,
    *,
    pos_tol: float = 1e-3,
    rot_tol: float = 1e-2,
    max_iter: int = 100,
) -> np.ndarray:
    """Joint angles (within limits) that put `ee_gripper_link` at the 4x4 `target`.

    Starts from `q_init` (the current joints, so the answer stays on the same branch), then
    from a few standard seeds; raises IKError with the best residual when none converges.
    """
    target = np.asarray(target, dtype=float)
    if target.shape != (4, 4):
        raise ValueError(f"ik needs a 4x4 target pose, got shape {target.shape}")
    bearing = math.atan2(target[1, 3], target[0, 3])
    seeds = [] if q_init is None else [np.asarray(q_init, dtype=float)]
    seeds += [
        np.array([bearing, 0.0, 0.0, 0.0, 1.0, 0.0]),
        np.array([bearing, -0.5, 0.5, 0.0, 1.2, 0.0]),
        np.array([bearing, 0.5, -0.5, 0.0, 1.5, 0.0]),
    ]
    best: tuple[float, np.ndarray] | None = None
    for seed in seeds:
        q = _solve(target, seed, max_iter, damping=0.01)
        dp, dr = pose_error(fk(q), target)
        if dp <= pos_tol and dr <= rot_tol:
            return q
        score = dp + 0.1 * dr
        if best is None or score < best[0]:
            best = (score, q)
    assert best is not None
    dp, dr = pose_error(fk(best[1]), target)
    raise IKError(
        f"no IK solution within limits for target at {np.round(target[:3, 3], 4).tolist()}: "
        f"best residual {dp * 1000:.1f} mm / {math.degrees(dr):.1f} deg"
    )


def ee_delta_to_joints(q: np.ndarray, dxyz: np.ndarray, drpy: np.ndarray) -> np.ndarray:
    """Joint targets that move the end effector by `dxyz` (m, base frame) and rotate it by `drpy`.

    The rotation is applied about the base axes at the current end-effector position, the
    convention of spacemouse/teleop deltas (and of DROID-style EE-delta actions).
    """
    q = np.asarray(q, dtype=float)
    t = fk(q)
    target = pose(t[:3, 3] + np.asarray(dxyz, dtype=float), rpy_to_matrix(drpy) @ t[:3, :3])
    return ik(target, q)


def reachable(xyz: np.ndarray, yaw: float | None = None, q_init: np.ndarray | None = None) -> bool:
    """Whether a top-down pose at `xyz` has an IK solution (layout checks, tests)."""
    try:
        ik(down_pose(xyz, yaw), q_init)
    except IKError:
        return False
    return True
