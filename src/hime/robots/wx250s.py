"""The WidowX-250 6DOF ("wx250s") servo chain, as data.

Everything here comes from Interbotix's `wx250s.yaml` and the ROBOTIS control tables (see
docs/hardware.md and the research notes): IDs, models, drive modes, shadows, position limits,
home and sleep poses. The driver, the emulator and the tests all read this one table, so a
correction (say, a different gripper model) is made once and every layer agrees.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

ModelName = Literal["XM430-W350", "XL430-W250"]

MODEL_NUMBERS: dict[str, int] = {"XM430-W350": 1020, "XL430-W250": 1060}
"""Model Number (address 0) each model answers to PING with."""

PULSES_PER_REV = 4096
CENTER_PULSE = 2048
"""2048 pulses is 0 rad (Interbotix and the ROBOTIS Easy SDK agree): 0 is -pi, 4095 about +pi."""
RAD_PER_PULSE = 2 * math.pi / PULSES_PER_REV


class MotorSpec(BaseModel):
    """One servo on the bus. A shadow (`shadow_of` set) follows its master via Secondary ID."""

    model_config = ConfigDict(frozen=True)

    name: str
    id: int
    model: ModelName
    drive_mode: int = 0
    shadow_of: int | None = None
    min_pulse: int = 0
    max_pulse: int = 4095
    operating_mode: Literal["position", "pwm"] = "position"

    @property
    def model_number(self) -> int:
        return MODEL_NUMBERS[self.model]

    @property
    def secondary_id(self) -> int:
        """255 means "off" in the control table; a shadow listens on its master's ID."""
        return 255 if self.shadow_of is None else self.shadow_of

    @property
    def has_current(self) -> bool:
        """XL430s report Present Load at 126, not Present Current (no current sensing)."""
        return self.model == "XM430-W350"


class GripperGeometry(BaseModel):
    """Interbotix gripper: a horn (crank) turning a link that slides each finger.

    Opening 0 is the fingers at their closed limit, 1 at their open limit (URDF prismatic limits),
    so an opening means the same distance on the real arm and in the simulator.
    """

    model_config = ConfigDict(frozen=True)

    horn_radius: float = 0.014
    arm_length: float = 0.024
    finger_min: float = 0.015
    finger_max: float = 0.037

    def finger(self, theta: float) -> float:
        """Finger distance from the centre (m) for a horn angle (rad), slider-crank geometry."""
        r, length = self.horn_radius, self.arm_length
        return r * math.sin(theta) + math.sqrt(max(length**2 - (r * math.cos(theta)) ** 2, 0.0))

    def theta_for_finger(self, d: float) -> float:
        """Inverse of `finger` on [-pi/2, pi/2] (monotonic there) by bisection."""
        lo, hi = -math.pi / 2, math.pi / 2
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if self.finger(mid) < d:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def opening_to_theta(self, opening: float) -> float:
        o = min(max(float(opening), 0.0), 1.0)
        return self.theta_for_finger(self.finger_min + o * (self.finger_max - self.finger_min))

    def theta_to_opening(self, theta: float) -> float:
        d = self.finger(float(theta))
        return min(max((d - self.finger_min) / (self.finger_max - self.finger_min), 0.0), 1.0)


class ArmTable(BaseModel):
    """A whole arm: its motors, which of them are joints (masters), poses and bus settings."""

    model_config = ConfigDict(frozen=True)

    name: str
    motors: tuple[MotorSpec, ...]
    joint_names: tuple[str, ...]
    """The 6 arm joints in action order, then the gripper."""
    gripper: str
    home: tuple[float, ...]
    sleep: tuple[float, ...]
    baudrate: int = 1_000_000
    return_delay_time: int = 0
    velocity_limit: int = 131
    gripper_geometry: GripperGeometry = GripperGeometry()

    def motor(self, name: str) -> MotorSpec:
        for m in self.motors:
            if m.name == name:
                return m
        raise KeyError(f"{self.name} has no motor {name!r}")

    def by_id(self, dxl_id: int) -> MotorSpec:
        for m in self.motors:
            if m.id == dxl_id:
                return m
        raise KeyError(f"{self.name} has no servo ID {dxl_id}")

    @property
    def arm_joints(self) -> tuple[MotorSpec, ...]:
        return tuple(self.motor(n) for n in self.joint_names if n != self.gripper)

    @property
    def masters(self) -> tuple[MotorSpec, ...]:
        """The IDs the driver talks to each tick: the 6 arm joints and the gripper."""
        return (*self.arm_joints, self.motor(self.gripper))

    @property
    def shadows(self) -> tuple[MotorSpec, ...]:
        return tuple(m for m in self.motors if m.shadow_of is not None)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) in rad for the 6 arm joints, from the servos' position limits."""
        lo = np.array([pulse_to_rad(m.min_pulse) for m in self.arm_joints])
        hi = np.array([pulse_to_rad(m.max_pulse) for m in self.arm_joints])
        return lo, hi


def pulse_to_rad(pulse: int | float) -> float:
    return (float(pulse) - CENTER_PULSE) * RAD_PER_PULSE


def rad_to_pulse(rad: float) -> int:
    return round(float(rad) / RAD_PER_PULSE + CENTER_PULSE)


def _m(name: str, dxl_id: int, model: ModelName = "XM430-W350", **kw: object) -> MotorSpec:
    return MotorSpec(name=name, id=dxl_id, model=model, **kw)  # type: ignore[arg-type]


WX250S = ArmTable(
    name="wx250s",
    motors=(
        _m("waist", 1, min_pulse=0, max_pulse=4095),
        _m("shoulder", 2, min_pulse=819, max_pulse=3345),
        _m("shoulder_shadow", 3, drive_mode=1, shadow_of=2, min_pulse=819, max_pulse=3345),
        _m("elbow", 4, min_pulse=648, max_pulse=3094),
        _m("elbow_shadow", 5, drive_mode=1, shadow_of=4, min_pulse=648, max_pulse=3094),
        _m("forearm_roll", 6, min_pulse=0, max_pulse=4095),
        _m("wrist_angle", 7, drive_mode=1, min_pulse=910, max_pulse=3447),
        _m("wrist_rotate", 8, "XL430-W250", min_pulse=0, max_pulse=4095),
        _m("gripper", 9, "XL430-W250", min_pulse=0, max_pulse=4095, operating_mode="pwm"),
    ),
    joint_names=("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper"),
    gripper="gripper",
    home=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    sleep=(0.0, -1.80, 1.55, 0.0, 0.8, 0.0),
)
"""Interbotix wx250s: forearm_roll is ID 6 and wrist_angle ID 7 (the yaml; Trossen's web page swaps them)."""

TABLES: dict[str, ArmTable] = {"wx250s": WX250S}
