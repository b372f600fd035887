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


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


_W = SLIST[:3].T.copy()
_V = SLIST[3:].T.copy()
_WX = [_skew(w) for w in _W]
_WX2 = [wx @ wx for wx in _WX]


def _exp(i: int, theta: float) -> np.ndarray:
    """exp([S_i] theta) for revolute joint i (unit axis), by Rodrigues (mr.MatrixExp6, 10x faster)."""
    s, c = math.sin(theta), math.cos(theta)
    t = np.eye(4)
    t[:3, :3] += s * _WX[i] + (1.0 - c) * _WX2[i]
    t[:3, 3] = (theta * np.eye(3) + (1.0 - c) * _WX[i] + (theta - s) * _WX2[i]) @ _V[i]
    return t


def _fk_chain(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End-effector pose and the space Jacobian (6x6, rows [w; v]) at q."""
    t = np.eye(4)
    js = np.empty((6, 6))
    for i in range(6):
        r, p = t[:3, :3], t[:3, 3]
        w = r @ _W[i]
        js[:3, i] = w
        js[3:, i] = np.cross(p, w) + r @ _V[i]
        t = t @ _exp(i, float(q[i]))
    return t @ M_HOME, js


def fk(q: np.ndarray) -> np.ndarray:
    """4x4 pose of `ee_gripper_link` in the base frame (equals mr.FKinSpace(M_HOME, SLIST, q))."""
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f"fk needs 6 joint angles, got shape {q.shape}")
    return _fk_chain(q)[0]


def _rot_log(r: np.ndarray) -> np.ndarray:
    """Axis * angle of a rotation matrix (robust near 0 and pi)."""
    cos = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    ang = math.acos(cos)
    if ang < 1e-9:
        return np.zeros(3)
    if math.pi - ang < 1e-6:
        d = np.diag(r)
        i = int(np.argmax(d))
        axis = r[:, i] + np.eye(3)[i]
        return axis / np.linalg.norm(axis) * ang
    vec = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return vec * (ang / (2.0 * math.sin(ang)))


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


def _solve(target: np.ndarray, q0: np.ndarray, max_iter: int, damping: float,
           pos_tol: float, rot_tol: float) -> np.ndarray:
    """Damped least squares on the geometric Jacobian of the tip point, limits clamped per step."""
    q = clamp(q0)
    pt, rt = target[:3, 3], target[:3, :3]
    eye = np.eye(6) * damping**2
    history: list[float] = []
    for it in range(max_iter):
        t, js = _fk_chain(q)
        p = t[:3, 3]
        err = np.concatenate([pt - p, _rot_log(rt @ t[:3, :3].T)])
        if np.linalg.norm(err[:3]) < 0.1 * pos_tol and np.linalg.norm(err[3:]) < 0.1 * rot_tol:
            break
        history.append(float(np.linalg.norm(err[:3]) + 0.1 * np.linalg.norm(err[3:])))
        if it >= 12 and history[-1] > 0.97 * history[-11]:
            break  # stalled (at a limit or out of reach): another seed may do better
        w, v = js[:3], js[3:]
        jac = np.vstack([v + np.cross(w.T, p).T, w])  # tip velocity v_i + w_i x p
        dq = jac.T @ np.linalg.solve(jac @ jac.T + eye, err)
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
    max_iter: int = 60,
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
        q = _solve(target, seed, max_iter, 0.01, pos_tol, rot_tol)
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


SHOULDER_Z = 0.11065
WRIST_REACH = math.hypot(0.04975, 0.25) + 0.25
"""Shoulder joint to wrist_angle joint at full stretch (upper arm + forearm), m."""
WRIST_TO_TCP = 0.065 + 0.093575


def topdown_max_height(radius: float, margin: float = 0.012) -> float:
    """Highest fingertip z for a straight-down gripper at a horizontal distance from the waist axis.

    Pointing down puts the wrist joint `WRIST_TO_TCP` above the fingertip, and the wrist joint
    can be at most `WRIST_REACH` (less a margin that keeps IK well conditioned) from the shoulder.
    """
    reach = WRIST_REACH - margin
    if radius >= reach:
        return -math.inf
    return SHOULDER_Z - WRIST_TO_TCP + math.sqrt(reach**2 - radius**2)


def reachable(xyz: np.ndarray, yaw: float | None = None, q_init: np.ndarray | None = None) -> bool:
    """Whether a top-down pose at `xyz` has an IK solution (layout checks, tests)."""
    try:
        ik(down_pose(xyz, yaw), q_init)
    except IKError:
        return False
    return True
