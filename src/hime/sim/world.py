"""`SimWorld`: the MuJoCo tabletop as a `hime.protocols.Robot`, plus ground truth for the tasks.

MuJoCo's model, data and renderer live on one dedicated thread (EGL contexts belong to the
thread that made them, and MjData is not thread-safe): every public method submits its work to
that thread and waits, so callers on any thread (the event loop's `asyncio.to_thread`, a test)
are safe. A method called from the worker itself runs inline, so helpers can compose.

Grasping is a weld switched on when the gripper closes (commanded opening crosses 0.5) with an
object within `GRASP_RADIUS` of the fingertip centre; with probability `grasp_failure_rate` (a
seeded RNG) the gripper closes on nothing instead. Opening releases the weld; the object drops
and settles. The ground-truth queries (`contents`, `holding`, `inspected`, ...) are for tasks,
the oracle and the scripted skills' narrow view; the stand-in VLM never sees them.
"""

from __future__ import annotations

import concurrent.futures
import math
import threading
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from hime.errors import RobotError
from hime.robots import kinematics
from hime.schema import ACTION_DIM, Observation
from hime.sim import _gl, catalog, scene
from hime.sim.scene import SceneLayout

mujoco = _gl.mujoco
T = TypeVar("T")

GRASP_RADIUS = 0.03
"""Fingertip centre to object centre distance within which closing the gripper grasps it."""
INSPECT_HOLD_STEPS = 3
"""Control steps the wrist camera must keep looking into a place for it to count as inspected."""
INSPECTABLE = ("box", "bowl", "card", "plate")


class SimWorld:
    """A WidowX-250s on a table, built from a task's `SceneLayout` (see module docstring)."""

    camera_names: tuple[str, ...] = ("front", "wrist")

    def __init__(
        self,
        layout: SceneLayout,
        *,
        seed: int = 0,
        grasp_failure_rate: float = 0.0,
        render: bool = True,
        control_period: float = 0.1,
        timestep: float = 0.005,
    ) -> None:
        if not 0.0 <= grasp_failure_rate <= 1.0:
            raise ValueError(f"grasp_failure_rate must be in [0, 1], got {grasp_failure_rate}")
        self.layout = layout
        self.grasp_failure_rate = grasp_failure_rate
        self.render_enabled = render
        self.control_period = control_period
        self._timestep = timestep
        self._n_sub = max(1, round(control_period / timestep))
        self._rng = np.random.default_rng(seed)
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="hime-mujoco")
        self._closed = False
        self._worker_ident: int | None = None
        self._model: mujoco.MjModel | None = None
        self._data: mujoco.MjData | None = None
        self._renderer: mujoco.Renderer | None = None
        self.step = 0
        self._target = np.zeros(ACTION_DIM)
        self._last_opening = 1.0
        self._held: str | None = None
        self._closed_on_nothing = False
        self.last_release: tuple[str, int] | None = None
        """(object id, control step) of the latest release by the gripper."""
        self.grasp_attempts = 0
        self.grasp_failures = 0
        self._inspect_count: dict[str, int] = {}
        self._inspected: dict[str, int] = {}
        self._ever_in: set[tuple[str, str]] = set()
        self._ids = [o.id for o in layout.objects]
        kinds = ("box", "bowl", "plate", "card", "spot")
        self._place_order = sorted((n for n in layout.places if n != "table"),
                                   key=lambda n: kinds.index(catalog.PLACES[n].kind))
        """Containers before flat places, so an object in a box on a spot's mark is in the box."""

    # ----------------------------------------------------------------------------------------
    # the worker thread

    def _call(self, fn: Callable[[], T]) -> T:
        if threading.get_ident() == self._worker_ident:
            return fn()
        if self._closed:
            raise RobotError("SimWorld is disconnected")
        return self._pool.submit(fn).result()

    def _mark_worker(self) -> None:
        self._worker_ident = threading.get_ident()

    @property
    def connected(self) -> bool:
        return self._data is not None

    def _need(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        if self._model is None or self._data is None:
            raise RobotError("SimWorld is not connected: call connect() first")
        return self._model, self._data

    # ----------------------------------------------------------------------------------------
    # Robot protocol

    def connect(self) -> None:
        """Compile the scene, put the arm at home and let the objects settle (idempotent)."""
        self._call(self._mark_worker)
        self._call(self._connect)

    def _connect(self) -> None:
        if self._data is not None:
            return
        model = mujoco.MjModel.from_xml_string(scene.build_mjcf(self.layout))
        model.opt.timestep = self._timestep
        data = mujoco.MjData(model)
        self._model, self._data = model, data
        self._arm_qadr = [model.jnt_qposadr[model.joint(j).id] for j in scene.ARM_JOINTS]
        self._finger_qadr = model.jnt_qposadr[model.joint("left_finger").id]
        self._rfinger_qadr = model.jnt_qposadr[model.joint("right_finger").id]
        self._tcp = model.site("tcp").id
        self._grip_body = model.body("gripper_link").id
        self._wrist_cam = model.camera("wrist").id
        self._bodies = {oid: model.body(scene.body_name(oid)).id for oid in self._ids}
        self._welds = {oid: model.equality(f"grasp_{scene.body_name(oid)}").id for oid in self._ids}
        self._free_qadr = {oid: model.jnt_qposadr[model.body_jntadr[b]] for oid, b in self._bodies.items()}
        self._free_dadr = {oid: model.jnt_dofadr[model.body_jntadr[b]] for oid, b in self._bodies.items()}
        self._set_arm(kinematics.HOME_Q, 1.0)
        mujoco.mj_step(model, data, nstep=max(1, round(0.5 / self._timestep)))
        data.time = 0.0  # the episode's clock starts once the table has settled
        self._record_places()
        if self.render_enabled:
            self._renderer = _gl.make_renderer(model, catalog.CAMERA_SIZE, catalog.CAMERA_SIZE)

    def _set_arm(self, q: np.ndarray, opening: float) -> None:
        """Teleport the arm (start-up only) and hold it there."""
        model, data = self._need()
        for adr, v in zip(self._arm_qadr, q, strict=True):
            data.qpos[adr] = v
        f = scene.FINGER_MIN + opening * (scene.FINGER_MAX - scene.FINGER_MIN)
        data.qpos[self._finger_qadr] = f
        data.qpos[self._rfinger_qadr] = -f
        self._target = np.concatenate([q, [opening]])
        self._apply_ctrl()
        mujoco.mj_forward(model, data)

    def observe(self) -> Observation:
        return self._call(self._observe)

    def _observe(self) -> Observation:
        _, data = self._need()
        images = {name: self._render(name) for name in self.camera_names}
        return Observation(images=images, state=self._state(), step=self.step, t=float(data.time))

    def _render(self, camera: str) -> np.ndarray:
        if self._renderer is None:
            return np.zeros((catalog.CAMERA_SIZE, catalog.CAMERA_SIZE, 3), dtype=np.uint8)
        _, data = self._need()
        self._renderer.update_scene(data, camera)
        return self._renderer.render().copy()

    def render_segmentation(self, camera: str) -> np.ndarray:
        """(H, W) geom ids seen by a camera (-1 = nothing): tests check what is visible."""

        def seg() -> np.ndarray:
            if self._renderer is None:
                raise RobotError("rendering is off in this SimWorld")
            _, data = self._need()
            self._renderer.enable_segmentation_rendering()
            try:
                self._renderer.update_scene(data, camera)
                seg = self._renderer.render()
                out = np.where(seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[:, :, 0], -1).astype(np.int32)
            finally:
                self._renderer.disable_segmentation_rendering()
            return out

        return self._call(seg)

    def geom_names(self) -> list[str]:
        """Every geom's name by id ("" when unnamed), to read segmentation renders."""

        def names() -> list[str]:
            model, _ = self._need()
            return [model.geom(g).name for g in range(model.ngeom)]

        return self._call(names)

    def body_geoms(self, obj_id: str) -> list[int]:
        def geoms() -> list[int]:
            model, _ = self._need()
            b = self._bodies[obj_id]
            return [g for g in range(model.ngeom) if model.geom_bodyid[g] == b]

        return self._call(geoms)

    def _state(self) -> np.ndarray:
        _, data = self._need()
        q = np.array([data.qpos[a] for a in self._arm_qadr])
        f = float(data.qpos[self._finger_qadr])
        opening = (f - scene.FINGER_MIN) / (scene.FINGER_MAX - scene.FINGER_MIN)
        return np.concatenate([q, [min(max(opening, 0.0), 1.0)]])

    def act(self, action: np.ndarray) -> None:
        """Hold joint targets (6 rad + gripper opening in [0, 1]) for one control period."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have {ACTION_DIM} values, got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has non-finite values: {a.tolist()}")
        self._call(lambda: self._act(a))

    def _act(self, a: np.ndarray) -> None:
        model, data = self._need()
        a = a.copy()
        a[:6] = kinematics.clamp(a[:6])
        a[6] = min(max(a[6], 0.0), 1.0)
        self._target = a
        self._grasp_logic(a[6])
        self._apply_ctrl()
        mujoco.mj_step(model, data, nstep=self._n_sub)
        self.step += 1
        self._track_inspection()
        self._record_places()

    def _apply_ctrl(self) -> None:
        _, data = self._need()
        data.ctrl[:6] = self._target[:6]
        f = scene.FINGER_MIN + self._target[6] * (scene.FINGER_MAX - scene.FINGER_MIN)
        if self._held is not None:  # the fingers stop on the object's faces
            f = max(f, scene.half_width(scene.kind_of(self._held)) + 0.011)
        data.ctrl[6] = f

    def act_ee_delta(self, dxyz: np.ndarray, drpy: np.ndarray, gripper: float) -> None:
        """Move the fingertip centre by `dxyz` (m) and rotate it by `drpy` (rad), through IK.

        Deltas are taken from the last commanded target, not the measured joints, so a stream
        of small deltas does not drift with tracking lag. Raises IKError when unreachable.
        """
        q = self._call(lambda: self._target[:6].copy())
        q_new = kinematics.ee_delta_to_joints(q, dxyz, drpy)
        self.act(np.concatenate([q_new, [gripper]]))

    def safe(self) -> None:
        """Open the gripper, release anything held, and fold the arm to the sleep pose."""
        if self._data is None:
            return

        def go() -> None:
            start = self._target.copy()
            goal = np.concatenate([kinematics.SLEEP_Q, [1.0]])
            for k in range(1, 16):
                self._act(start + (goal - start) * k / 15)

        self._call(go)

    def disconnect(self) -> None:
        if getattr(self._pool, "_shutdown", False):  # idempotent: the runtime and the harness both close
            return

        def close() -> None:
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None
            self._model = self._data = None

        if self._closed:
            return
        try:
            self._call(close)
        finally:
            self._closed = True
            self._pool.shutdown(wait=True)

    # ----------------------------------------------------------------------------------------
    # grasping

    def _grasp_logic(self, opening: float) -> None:
        _, data = self._need()
        if opening > 0.5:
            if self._held is not None:
                data.eq_active[self._welds[self._held]] = 0
                self.last_release = (self._held, self.step)
                self._held = None
            self._closed_on_nothing = False
        elif self._last_opening > 0.5 and self._held is None and not self._closed_on_nothing:
            self.grasp_attempts += 1
            obj = self._nearest_object(GRASP_RADIUS)
            if obj is None or self._rng.random() < self.grasp_failure_rate:
                self._closed_on_nothing = True
                if obj is not None:
                    self.grasp_failures += 1
            else:
                self._attach(obj)
        self._last_opening = opening

    def _nearest_object(self, radius: float) -> str | None:
        _, data = self._need()
        tcp = data.site_xpos[self._tcp]
        best, best_d = None, radius
        for oid, b in self._bodies.items():
            dist = float(np.linalg.norm(data.xpos[b] - tcp))
            if dist <= best_d:
                best, best_d = oid, dist
        return best

    def _attach(self, obj: str) -> None:
        """Weld with the current relative pose (else the object snaps to its qpos0 offset)."""
        model, data = self._need()
        b = self._bodies[obj]
        p1, q1 = data.xpos[self._grip_body], data.xquat[self._grip_body]
        p2, q2 = data.xpos[b], data.xquat[b]
        qi = np.zeros(4)
        mujoco.mju_negQuat(qi, q1)
        rp = np.zeros(3)
        mujoco.mju_rotVecQuat(rp, p2 - p1, qi)
        rq = np.zeros(4)
        mujoco.mju_mulQuat(rq, qi, q2)
        eq = self._welds[obj]
        model.eq_data[eq, 0:3] = 0.0
        model.eq_data[eq, 3:6] = rp
        model.eq_data[eq, 6:10] = rq
        data.eq_active[eq] = 1
        self._held = obj

    # ----------------------------------------------------------------------------------------
    # ground truth (tasks, oracle, the skills' narrow view; never the stand-in VLM)

    @property
    def object_ids(self) -> list[str]:
        return list(self._ids)

    def holding(self) -> str | None:
        return self._held

    def object_xyz(self, obj_id: str) -> np.ndarray:
        def get() -> np.ndarray:
            _, data = self._need()
            return data.xpos[self._bodies[obj_id]].copy()

        return self._call(get)

    def positions(self) -> dict[str, np.ndarray]:
        def get() -> dict[str, np.ndarray]:
            _, data = self._need()
            return {oid: data.xpos[b].copy() for oid, b in self._bodies.items()}

        return self._call(get)

    def tcp_pose(self) -> np.ndarray:
        def get() -> np.ndarray:
            _, data = self._need()
            return kinematics.pose(data.site_xpos[self._tcp].copy(), data.site_xmat[self._tcp].reshape(3, 3).copy())

        return self._call(get)

    def joints(self) -> np.ndarray:
        return self._call(self._state)

    def at_home(self, tol: float = 0.05) -> bool:
        s = self.joints()
        return bool(np.max(np.abs(s[:6] - kinematics.HOME_Q)) < tol and s[6] > 0.8)

    def _place_of_xyz(self, p: np.ndarray) -> str | None:
        """The layout place whose volume holds a point (containers first, then flat places)."""
        for name in self._place_order:
            pl = catalog.PLACES[name]
            dx, dy = p[0] - pl.xyz[0], p[1] - pl.xyz[1]
            r = scene.footprint(name)
            inside = (max(abs(dx), abs(dy)) <= r) if pl.kind in ("box", "card") else (math.hypot(dx, dy) <= r)
            top = scene.BOX_HEIGHT if pl.kind == "box" else scene.BOWL_HEIGHT if pl.kind == "bowl" else 0.06
            if inside and -0.01 <= p[2] <= top:
                return name
        if -0.01 <= p[2] <= 0.06 and abs(p[0] - 0.25) < 0.45 and abs(p[1]) < 0.55 and "table" in self.layout.places:
            return "table"
        return None

    def place_of(self, obj_id: str) -> str | None:
        """Where an object rests (None while held, or off stage)."""
        if obj_id == self._held:
            return None
        return self._place_of_xyz(self.object_xyz(obj_id))

    def contents(self, place: str) -> list[str]:
        """Object ids resting in/on a place (held objects are in none)."""
        pos = self.positions()
        return [oid for oid, p in pos.items() if oid != self._held and self._place_of_xyz(p) == place]

    def _record_places(self) -> None:
        _, data = self._need()
        for oid, b in self._bodies.items():
            if oid == self._held:
                continue
            place = self._place_of_xyz(data.xpos[b])
            if place is not None:
                self._ever_in.add((oid, place))

    def ever_in(self, obj_id: str, place: str) -> bool:
        """Whether the object has rested in the place at the end of some control step."""
        return (obj_id, place) in self._ever_in

    def _track_inspection(self) -> None:
        """Count steps the wrist camera's axis meets a place's floor from close above, looking down."""
        _, data = self._need()
        cam_p = data.cam_xpos[self._wrist_cam]
        axis = -data.cam_xmat[self._wrist_cam].reshape(3, 3)[:, 2]
        for name in self.layout.places:
            pl = catalog.PLACES[name]
            if pl.kind not in INSPECTABLE:
                continue
            fz = scene.floor_z(name)
            ok = False
            if axis[2] < -0.85:
                t = (fz - cam_p[2]) / axis[2]
                hit = cam_p + t * axis
                dist = max(abs(hit[0] - pl.xyz[0]), abs(hit[1] - pl.xyz[1]))
                ok = dist <= 0.8 * scene.footprint(name) and 0.05 <= cam_p[2] - fz <= 0.25
            self._inspect_count[name] = self._inspect_count.get(name, 0) + 1 if ok else 0
            if self._inspect_count[name] >= INSPECT_HOLD_STEPS and name not in self._inspected:
                self._inspected[name] = self.step

    def inspected(self, place: str) -> bool:
        return place in self._inspected

    def inspections(self) -> dict[str, int]:
        """Place -> control step at which the wrist camera first looked into it."""
        return dict(self._inspected)

    def looking_into(self) -> str | None:
        """The place the wrist camera currently looks into (for a held inspection), if any."""
        for name, n in self._inspect_count.items():
            if n >= 1:
                return name
        return None

    def free_slot(self, place: str, exclude: str | None = None) -> np.ndarray:
        """A resting xy in a place clear of the objects there (the first of its slots)."""
        pl = catalog.PLACES[place]
        pos = {k: v for k, v in self.positions().items() if k != exclude and k != self._held}
        for dx, dy in scene.slots(place):
            xy = np.array([pl.xyz[0] + dx, pl.xyz[1] + dy])
            if all(np.linalg.norm(p[:2] - xy) > 0.03 or p[2] < -1.0 for p in pos.values()):
                return xy
        return np.array(pl.xyz[:2], dtype=float)

    # ----------------------------------------------------------------------------------------
    # what a human does between control steps

    def put(self, obj_id: str, place: str) -> None:
        """Teleport an object into a place (a human's hand), at a free slot, at rest."""
        if obj_id not in self._bodies:
            raise KeyError(f"no object {obj_id!r} in this scene; it has {self._ids}")
        if place not in self.layout.places:
            raise KeyError(f"place {place!r} is not in this scene; it has {self.layout.places}")
        xy = self.free_slot(place, exclude=obj_id)
        z = scene.floor_z(place) + scene.rest_height(scene.kind_of(obj_id)) + 0.003
        self._call(lambda: self._teleport(obj_id, (float(xy[0]), float(xy[1]), z), settle=True))

    def remove(self, obj_id: str) -> None:
        """Take an object off the table (back to the hidden shelf)."""
        if obj_id not in self._bodies:
            raise KeyError(f"no object {obj_id!r} in this scene; it has {self._ids}")
        self._call(lambda: self._teleport(obj_id, (1.5, 0.0, scene.PARK_Z + 0.05), settle=False))

    def _teleport(self, obj_id: str, xyz: tuple[float, float, float], *, settle: bool) -> None:
        model, data = self._need()
        if self._held == obj_id:
            data.eq_active[self._welds[obj_id]] = 0
            self._held = None
        qa, da = self._free_qadr[obj_id], self._free_dadr[obj_id]
        data.qpos[qa: qa + 3] = xyz
        data.qpos[qa + 3: qa + 7] = [1.0, 0.0, 0.0, 0.0]
        data.qvel[da: da + 6] = 0.0
        data.qvel[da + 2] = -0.01  # a velocity wakes a sleeping body (MuJoCo's wake signal)
        mujoco.mj_forward(model, data)
        if settle:
            mujoco.mj_step(model, data, nstep=20)
            self._record_places()


class WorldView:
    """The narrow, read-only window the scripted skills get: what a policy could see on the table.

    It exposes object positions and what lies in each place (a skilled VLA sees where things
    are) but none of a task's hidden facts (recipe, preference, events) and nothing that mutates.
    """

    def __init__(self, world: SimWorld) -> None:
        self._world = world

    @property
    def places(self) -> list[str]:
        return list(self._world.layout.places)

    def contents(self, place: str) -> list[str]:
        return self._world.contents(place)

    def object_xyz(self, obj_id: str) -> np.ndarray:
        return self._world.object_xyz(obj_id)

    def free_slot(self, place: str) -> np.ndarray:
        return self._world.free_slot(place)

    def holding(self) -> str | None:
        return self._world.holding()
