"""The simulated workcell: a Franka Panda on a table, its objects, three depth cameras.

:class:`SimWorld` owns its own PyBullet DIRECT client (never the GUI, never the global default
client), so several worlds can live in one process. The robot's base frame is
``panda_link0``; every pose this module returns is in that frame unless named ``world``.

A scene holds one target object (one of the five categories or a user's mesh,
:class:`~sim.mesh_objects.MeshObjectSpec`) and, in a clutter scene, other objects around it.
Ground truth is per object: pose, lifted, held, and where the fingers touch it
(:meth:`SimWorld.finger_contacts`), which :func:`judge_grasp` turns into a strict verdict: held
and lifted with both fingers on the region the pick must take.
"""

from __future__ import annotations

import pkgutil
import re
import shutil
import tempfile
import time
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
import pybullet as p
import pybullet_data

from sim.cameras import CameraRig, CameraRigConfig
from sim.mesh_objects import MeshObjectSpec, load_mesh_object
from sim.objects import CATEGORIES, ObjectBody, make_object_mesh, spawn_object
from voxafford_core.config import check_choice, check_positive, check_range, param
from voxafford_core.grasping.ik import PANDA_READY_Q

TABLE_TOP_Z = 0.625  # pybullet_data's table/table.urdf
ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
TCP_LINK = 11


@dataclass
class SimWorldConfig:
    """Physics, robot placement, object placement and rendering of the simulated workcell."""

    time_step: float = param(1.0 / 240.0, description="Physics time step (s)")
    solver_iterations: int = param(100, description="Constraint solver iterations per step")
    gravity: float = param(-9.81, description="Gravity along world z (m/s^2)")
    base_xyz: tuple[float, ...] = param(
        (-0.55, 0.0, TABLE_TOP_Z), description="Robot base (panda_link0) position in the world (m)"
    )
    real_time: bool = param(False, description="Sleep so that simulated time follows wall time")
    renderer: str = param("auto", description="'egl', 'tiny' or 'auto' (EGL where it loads)")
    object_x_range: tuple[float, ...] = param(
        (0.45, 0.60), description="Object x range in the base frame (m)"
    )
    object_y_range: tuple[float, ...] = param(
        (-0.15, 0.15), description="Object y range in the base frame (m)"
    )
    clutter_x_range: tuple[float, ...] = param(
        (0.38, 0.64), description="Object x range of a clutter scene in the base frame (m)"
    )
    clutter_y_range: tuple[float, ...] = param(
        (-0.24, 0.24), description="Object y range of a clutter scene in the base frame (m)"
    )
    clutter_gap: float = param(0.02, description="Least gap between objects in clutter (m)")
    object_lateral_friction: float = param(1.0, description="Object lateral friction")
    object_spinning_friction: float = param(0.1, description="Object spinning friction")
    object_rolling_friction: float = param(0.0005, description="Object rolling friction")
    finger_lateral_friction: float = param(1.2, description="Finger pad lateral friction")
    settle_steps: int = param(120, description="Steps run after a scene reset so the object rests")
    cameras: CameraRigConfig = param(description="Depth camera rig", factory=CameraRigConfig)
    seed: int = param(0, description="Seed of camera noise")

    def __post_init__(self) -> None:
        check_range("SimWorldConfig", "time_step", self.time_step, 1e-4, 0.05)
        check_range("SimWorldConfig", "solver_iterations", self.solver_iterations, 1, 10_000)
        check_choice("SimWorldConfig", "renderer", self.renderer, ("auto", "egl", "tiny"))
        for name in ("object_x_range", "object_y_range", "clutter_x_range", "clutter_y_range"):
            r = getattr(self, name)
            if len(r) != 2 or r[0] > r[1]:
                raise ValueError(f"SimWorldConfig.{name} must be (low, high), got {r}")
        if len(self.base_xyz) != 3:
            raise ValueError("SimWorldConfig.base_xyz must be (x, y, z)")
        for name in ("object_lateral_friction", "finger_lateral_friction"):
            check_positive("SimWorldConfig", name, getattr(self, name))
        check_range("SimWorldConfig", "settle_steps", self.settle_steps, 0, 100_000)
        check_range("SimWorldConfig", "clutter_gap", self.clutter_gap, 0.0, 0.2)

    def with_camera_scale(self, scale: float) -> SimWorldConfig:
        """This config with every camera's image scaled by ``scale`` (intrinsics with it)."""
        if scale == 1.0:
            return self
        cam = self.cameras.camera
        scaled = cam.scaled(round(cam.width * scale), round(cam.height * scale))
        return replace(self, cameras=replace(self.cameras, camera=scaled))


class SimWorld:
    """A PyBullet workcell with ground truth for tests.

    Attributes: ``client`` (PyBullet client id), ``robot`` (body id), ``object`` (the
    target :class:`~sim.objects.ObjectBody` or None), ``objects`` (every object of the scene,
    the target first), ``cameras`` (:class:`CameraRig`), ``t_world_base (4, 4)``.
    """

    def __init__(self, config: SimWorldConfig | None = None) -> None:
        self.config = cfg = config or SimWorldConfig()
        self.client = p.connect(p.DIRECT)
        if self.client < 0:
            raise RuntimeError("PyBullet could not open a DIRECT client")
        self._cache = tempfile.mkdtemp(prefix="voxafford_sim_")
        # Mesh files go even when close() is never called.
        weakref.finalize(self, shutil.rmtree, self._cache, True)
        self.renderer = self._load_renderer(cfg.renderer)
        c = self.client
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        p.setGravity(0, 0, cfg.gravity, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=cfg.time_step,
            numSolverIterations=cfg.solver_iterations,
            physicsClientId=c,
        )
        self.plane = p.loadURDF("plane.urdf", physicsClientId=c)
        self.table = p.loadURDF("table/table.urdf", [0, 0, 0], useFixedBase=True, physicsClientId=c)
        self.t_world_base = np.eye(4)
        self.t_world_base[:3, 3] = cfg.base_xyz
        self.robot = p.loadURDF(
            "franka_panda/panda.urdf", list(cfg.base_xyz), useFixedBase=True, physicsClientId=c
        )
        for j in FINGER_JOINTS:
            p.changeDynamics(
                self.robot, j, lateralFriction=cfg.finger_lateral_friction, physicsClientId=c
            )
        self.cameras = CameraRig(c, cfg.cameras, self.t_world_base, self.renderer, cfg.seed)
        self.object: ObjectBody | None = None
        self.objects: list[ObjectBody] = []
        self.sim_time = 0.0
        self._step_hooks: list[Callable[[float], None]] = []
        self.reset_robot()

    # --- lifecycle -----------------------------------------------------------------------

    def _load_renderer(self, wanted: str) -> str:
        if wanted == "tiny":
            return "tiny"
        loader = pkgutil.get_loader("eglRenderer")
        plugin = -1
        if loader is not None:
            plugin = p.loadPlugin(
                loader.get_filename(), "_eglRendererPlugin", physicsClientId=self.client
            )
        if plugin < 0:
            if wanted == "egl":
                raise RuntimeError("the EGL renderer plugin did not load; use renderer='tiny'")
            return "tiny"
        return "egl"

    def close(self) -> None:
        """Disconnect the client and remove the mesh cache."""
        if self.client >= 0:
            try:
                p.disconnect(self.client)
            except p.error:
                pass
            self.client = -1
        shutil.rmtree(self._cache, ignore_errors=True)

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- stepping ------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (in real time when ``config.real_time``).

        After each step the hooks of :meth:`add_step_hook` run with the simulated time, so a
        caller can publish state while a blocking motion (a trajectory, the gripper) runs.
        """
        dt = self.config.time_step
        for _ in range(n):
            t0 = time.perf_counter()
            p.stepSimulation(physicsClientId=self.client)
            self.sim_time += dt
            for hook in self._step_hooks:
                hook(self.sim_time)
            if self.config.real_time:
                rest = dt - (time.perf_counter() - t0)
                if rest > 0:
                    time.sleep(rest)

    def add_step_hook(self, hook: Callable[[float], None]) -> None:
        """Call ``hook(sim_time_s)`` after every physics step."""
        self._step_hooks.append(hook)

    # --- scene ---------------------------------------------------------------------------

    def reset_robot(self, q: np.ndarray | None = None) -> None:
        """Put the arm at ``q (7,)`` (default the ready pose) with the gripper open, at rest."""
        q = np.asarray(PANDA_READY_Q if q is None else q, dtype=float)
        for j, qj in zip(ARM_JOINTS, q):
            p.resetJointState(self.robot, j, float(qj), 0.0, physicsClientId=self.client)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, 0.04, 0.0, physicsClientId=self.client)
        p.setJointMotorControlArray(
            self.robot,
            list(ARM_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=q.tolist(),
            forces=[87.0] * 4 + [12.0] * 3,
            physicsClientId=self.client,
        )
        p.setJointMotorControlArray(
            self.robot,
            list(FINGER_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=[0.04, 0.04],
            forces=[40.0, 40.0],
            physicsClientId=self.client,
        )

    def sample_pose(
        self,
        category: str,
        rng: np.random.Generator,
        x_range: tuple[float, ...] | None = None,
        y_range: tuple[float, ...] | None = None,
    ) -> tuple[float, float, float]:
        """A random ``(x, y, yaw)`` in the base frame for ``category``, inside the arm's reach."""
        x = rng.uniform(*(x_range or self.config.object_x_range))
        y = rng.uniform(*(y_range or self.config.object_y_range))
        if category in ("pan", "ladle"):
            # Long handles: keep the handle's far end within reach and off the robot base.
            x = min(x, 0.5)
            yaw = rng.uniform(-0.75 * np.pi, 0.75 * np.pi) + np.pi
        else:
            yaw = rng.uniform(-np.pi, np.pi)
        return float(x), float(y), float(yaw)

    def _remove_objects(self) -> None:
        for obj in self.objects:
            p.removeBody(obj.body_id, physicsClientId=self.client)
        self.objects = []
        self.object = None

    def _spawn(
        self,
        what: str | MeshObjectSpec,
        xy_yaw: tuple[float, float, float] | None,
        rng,
        ranges: tuple = (None, None),
    ) -> ObjectBody:
        """Build ``what`` and place it at ``xy_yaw`` (None: a random pose in ``ranges``).

        The mesh is drawn from ``rng`` before the pose, so a seed gives the same object at the
        same place whether or not other objects follow it."""
        cfg = self.config
        if isinstance(what, MeshObjectSpec):
            loaded = load_mesh_object(what, rng)
        else:
            if what not in CATEGORIES:
                raise ValueError(f"unknown object {what!r}; choose one of {list(CATEGORIES)}")
            mesh = make_object_mesh(what, rng)
        kind = what if isinstance(what, str) else ""
        x, y, yaw = xy_yaw if xy_yaw is not None else self.sample_pose(kind, rng, *ranges)
        world = self.t_world_base @ np.array([x, y, 0.0, 1.0])
        world[2] = TABLE_TOP_Z + 0.002
        friction = dict(
            lateral_friction=cfg.object_lateral_friction,
            spinning_friction=cfg.object_spinning_friction,
            rolling_friction=cfg.object_rolling_friction,
        )
        if isinstance(what, MeshObjectSpec):
            if loaded.lateral_friction:
                friction["lateral_friction"] = loaded.lateral_friction
            body = spawn_object(
                self.client,
                loaded.mesh,
                world[:3],
                yaw,
                self._cache,
                mass=loaded.mass,
                surface=(loaded.surface_points, loaded.surface_region),
                colour=(*loaded.colour, 1.0),
                **friction,
            )
            body.name = loaded.name
            body.source = loaded.source
            return body
        return spawn_object(self.client, mesh, world[:3], yaw, self._cache, rng=rng, **friction)

    def _overlaps(self, body: ObjectBody, others: Sequence[ObjectBody], gap: float) -> bool:
        return any(
            p.getClosestPoints(body.body_id, o.body_id, gap, physicsClientId=self.client)
            for o in others
        )

    def reset_scene(
        self,
        category: str | MeshObjectSpec,
        pose: tuple[float, float, float] | None = None,
        seed: int = 0,
        clutter: Sequence[str | MeshObjectSpec] = (),
    ) -> ObjectBody:
        """Replace the scene with a new target object at ``pose = (x, y, yaw)``.

        ``category`` is one of the five categories (a new random instance) or a
        :class:`~sim.mesh_objects.MeshObjectSpec` (a user's mesh). ``pose`` is in the base frame,
        on the table; None draws a random pose. ``clutter`` adds other objects around the target
        at random poses, each at least ``config.clutter_gap`` from the rest; then the scene is a
        clutter scene, drawn over ``config.clutter_x_range`` / ``clutter_y_range``. The arm goes
        back to the ready pose, then the objects settle for ``config.settle_steps``. Returns the
        target (``self.object``); every object is in ``self.objects``.
        """
        if isinstance(category, str) and category not in CATEGORIES:
            raise ValueError(f"unknown object {category!r}; choose one of {list(CATEGORIES)}")
        for extra in clutter:
            if isinstance(extra, str) and extra not in CATEGORIES:
                raise ValueError(
                    f"unknown clutter object {extra!r}; choose from {list(CATEGORIES)}"
                )
        rng = np.random.default_rng(seed)
        self._remove_objects()
        cfg = self.config
        ranges = (cfg.clutter_x_range, cfg.clutter_y_range) if clutter else (None, None)

        def kind(what: str | MeshObjectSpec) -> str:
            return what if isinstance(what, str) else ""

        try:
            self.object = self._spawn(category, pose, rng, ranges)
            self.objects = [self.object]
            for k, extra in enumerate(clutter):
                body = self._spawn(extra, None, rng, ranges)
                self.objects.append(body)
                for _ in range(100):
                    if not self._overlaps(body, self.objects[:-1], cfg.clutter_gap):
                        break
                    x, y, yaw = self.sample_pose(kind(extra), rng, *ranges)
                    world = self.t_world_base @ np.array([x, y, 0.0, 1.0])
                    world[2] = TABLE_TOP_Z + 0.002
                    # The body's base is its centre of mass: place the object frame's origin.
                    quat = p.getQuaternionFromEuler([0.0, 0.0, yaw])
                    rot = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
                    p.resetBasePositionAndOrientation(
                        body.body_id,
                        (world[:3] + rot @ body.com_local).tolist(),
                        quat,
                        physicsClientId=self.client,
                    )
                else:
                    raise RuntimeError(
                        f"no free place on the table for clutter object {k + 1} "
                        f"({body.name}) among {[o.name for o in self.objects[:-1]]}; use fewer "
                        "or smaller objects, or widen clutter_x_range / clutter_y_range"
                    )
        except BaseException:
            self._remove_objects()
            raise
        self.reset_robot()
        self.step(cfg.settle_steps)
        for obj in self.objects:
            obj.rest_z = self._object_min_z(obj)
        self._rest_z = self.object.rest_z
        return self.object

    # --- ground truth --------------------------------------------------------------------

    def _require_object(self, obj: ObjectBody | None = None) -> ObjectBody:
        if obj is not None:
            return obj
        if self.object is None:
            raise RuntimeError("no object in the scene; call reset_scene(category) first")
        return self.object

    def find_object(self, name: str) -> ObjectBody | None:
        """The scene's object called ``name``, or the one a query names ("pick up the mug"):
        the longest object name that appears in it as whole words; None when none does."""
        text = f" {_words(name)} "
        best, best_len = None, 0
        for obj in self.objects:
            for n in {_words(obj.name), _words(obj.category)}:
                if n and f" {n} " in text and len(n) > best_len:
                    best, best_len = obj, len(n)
        return best

    def object_pose(self, obj: ObjectBody | None = None) -> np.ndarray:
        """Pose ``(4, 4)`` of the object frame (default: the target's) in the base frame."""
        obj = self._require_object(obj)
        # PyBullet reports the base's centre-of-mass frame; step back to the object frame.
        pos, quat = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)
        t = np.eye(4)
        t[:3, :3] = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        t[:3, 3] = pos
        t[:3, 3] -= t[:3, :3] @ obj.com_local
        return np.linalg.inv(self.t_world_base) @ t

    def _object_min_z(self, obj: ObjectBody | None = None) -> float:
        """Lowest point of the object's mesh in the base frame (AABBs are loose when tilted)."""
        obj = self._require_object(obj)
        t = self.object_pose(obj)
        return float((obj.mesh.vertices @ t[2, :3] + t[2, 3]).min())

    def object_lifted(self, min_height: float = 0.05, obj: ObjectBody | None = None) -> bool:
        """Whether the object's lowest point is ``min_height`` above where it rested."""
        obj = self._require_object(obj)
        return self._object_min_z(obj) - obj.rest_z >= min_height

    def object_held(self, obj: ObjectBody | None = None) -> bool:
        """Whether the object touches both fingers."""
        return all(len(c) > 0 for c in self.finger_contacts(obj)[0])

    def finger_contacts(
        self, obj: ObjectBody | None = None
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Where each finger touches the object: per finger, contact points ``(K, 3)`` in the
        object frame and their normal forces ``(K,)`` (N)."""
        obj = self._require_object(obj)
        t_world_object = self.t_world_base @ self.object_pose(obj)
        inv = np.linalg.inv(t_world_object)
        points, forces = [], []
        for j in FINGER_JOINTS:
            contacts = p.getContactPoints(
                self.robot, obj.body_id, linkIndexA=j, physicsClientId=self.client
            )
            world = np.asarray([c[6] for c in contacts], dtype=np.float64).reshape(-1, 3)
            points.append(world @ inv[:3, :3].T + inv[:3, 3])
            forces.append(np.asarray([c[9] for c in contacts], dtype=np.float64))
        return points, forces

    def judge(self, obj: ObjectBody | None = None, min_height: float = 0.05) -> GraspJudgement:
        """The strict verdict on ``obj`` (default: the target) as it is now."""
        obj = self._require_object(obj)
        points, forces = self.finger_contacts(obj)
        return judge_grasp(
            points,
            forces,
            obj.surface_points,
            obj.surface_region,
            lifted=self.object_lifted(min_height, obj),
        )

    def object_surface_base(self, obj: ObjectBody | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Dense ground-truth surface samples ``(S, 3)`` in the base frame and their part ids."""
        obj = self._require_object(obj)
        t = self.object_pose(obj)
        return obj.surface_points @ t[:3, :3].T + t[:3, 3], obj.surface_parts

    def affordance_points(self, obj: ObjectBody | None = None) -> np.ndarray:
        """Ground-truth pick region (e.g. the mug's handle): points ``(A, 3)``, base frame."""
        obj = self._require_object(obj)
        pts, _ = self.object_surface_base(obj)
        return pts[obj.surface_region]

    def affordance_mask(
        self, points: np.ndarray, max_distance: float = 0.01, obj: ObjectBody | None = None
    ) -> np.ndarray:
        """Ground-truth mask ``(N,)`` of observed ``points (N, 3)`` (base frame).

        A point is in the region when its nearest ground-truth surface sample of ``obj``
        (default: the target) is in the pick region and lies within ``max_distance``.
        """
        obj = self._require_object(obj)
        surf, _ = self.object_surface_base(obj)
        points = np.asarray(points, dtype=np.float64)
        nearest, d2 = _nearest(points, surf)
        return (d2 <= max_distance**2) & obj.surface_region[nearest]

    def object_cloud(self, noise: bool = True, obj: ObjectBody | None = None) -> np.ndarray:
        """The object's points ``(M, 3)`` from all cameras (segmentation), base frame."""
        return self.object_clouds([self._require_object(obj)], noise)[0]

    def object_clouds(self, objs: list[ObjectBody], noise: bool = True) -> list[np.ndarray]:
        """Each object's points ``(M_i, 3)`` from all cameras, base frame: one rendering."""
        objs = [self._require_object(o) for o in objs]
        clouds: list[list[np.ndarray]] = [[] for _ in objs]
        for frame in self.cameras.render_all(noise):
            seg = frame.seg.reshape(-1)
            finite = np.all(np.isfinite(frame.points_camera), axis=1)
            for out, obj in zip(clouds, objs):
                pts = frame.points_camera[(seg == obj.body_id) & finite].astype(np.float64)
                out.append(pts @ frame.T_base_camera[:3, :3].T + frame.T_base_camera[:3, 3])
        return [np.vstack(c) if c else np.zeros((0, 3)) for c in clouds]


def _words(text: str) -> str:
    """Lower-case words of ``text`` separated by single spaces ("the Mug's handle?" ->
    "the mug handle")."""
    text = re.sub(r"'s\b", "", text.lower())
    return " ".join(re.sub(r"[^a-z0-9]+", " ", text).split())


def _nearest(
    points: np.ndarray, ref: np.ndarray, chunk: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """Index into ``ref (S, 3)`` of each point's nearest sample ``(N,)`` and its squared
    distance ``(N,)``."""
    nearest = np.zeros(len(points), dtype=np.int64)
    d2min = np.full(len(points), np.inf)
    ref_sq = (ref**2).sum(axis=1)
    for start in range(0, len(points), chunk):
        c = points[start : start + chunk]
        d2 = (c**2).sum(axis=1)[:, None] + ref_sq[None, :] - 2.0 * c @ ref.T
        k = d2.argmin(axis=1)
        nearest[start : start + chunk] = k
        d2min[start : start + chunk] = np.maximum(d2[np.arange(len(c)), k], 0.0)
    return nearest, d2min


@dataclass
class GraspJudgement:
    """How a grasp holds an object: ``held`` (both fingers touch it), ``lifted``, and per
    finger the fraction of its contact force on the pick region (``fractions``, 0 without
    contact). ``strict``: held and lifted with both fingers on the region; ``lenient``: held
    and lifted anywhere."""

    held: bool
    lifted: bool
    fractions: tuple[float, float]
    on_region: bool

    @property
    def strict(self) -> bool:
        return self.held and self.lifted and self.on_region

    @property
    def lenient(self) -> bool:
        return self.held and self.lifted

    def as_dict(self) -> dict:
        return {
            "held": self.held,
            "lifted": self.lifted,
            "fingers_on_region": [round(f, 3) for f in self.fractions],
            "on_region": self.on_region,
            "strict": self.strict,
            "lenient": self.lenient,
        }


def judge_grasp(
    finger_points: Sequence[np.ndarray],
    finger_forces: Sequence[np.ndarray] | None,
    surface_points: np.ndarray,
    surface_region: np.ndarray,
    *,
    lifted: bool,
    max_distance: float = 0.015,
    min_fraction: float = 0.5,
) -> GraspJudgement:
    """Judge a grasp from where its two fingers touch the object.

    ``finger_points``: per finger, contact points ``(K, 3)`` in the object frame;
    ``finger_forces``: their normal forces ``(K,)`` (None: equal weights). Each contact takes
    the label of its nearest ground-truth sample in ``surface_points (S, 3)`` /
    ``surface_region (S,)`` (off the region when that sample is farther than ``max_distance``).
    A finger is on the region when at least ``min_fraction`` of its contact force is; the grasp
    is when both are.
    """
    if len(finger_points) != 2:
        raise ValueError(f"need the contacts of two fingers, got {len(finger_points)}")
    surface_points = np.asarray(surface_points, dtype=np.float64)
    surface_region = np.asarray(surface_region, dtype=bool)
    if surface_points.shape != (len(surface_region), 3):
        raise ValueError(
            f"surface_points must be (S, 3) beside surface_region (S,); got "
            f"{surface_points.shape} and {surface_region.shape}"
        )
    fractions = []
    for k, pts in enumerate(finger_points):
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            fractions.append(0.0)
            continue
        w = np.ones(len(pts)) if finger_forces is None else np.asarray(finger_forces[k], float)
        if len(w) != len(pts):
            raise ValueError(f"finger {k}: {len(pts)} contact points but {len(w)} forces")
        w = np.maximum(w, 0.0)
        if not w.sum() > 0:
            w = np.ones(len(pts))
        nearest, d2 = _nearest(pts, surface_points)
        inside = surface_region[nearest] & (d2 <= max_distance**2)
        fractions.append(float((w * inside).sum() / w.sum()))
    held = all(len(np.asarray(pts).reshape(-1, 3)) > 0 for pts in finger_points)
    on_region = held and min(fractions) >= min_fraction
    return GraspJudgement(held, bool(lifted), (fractions[0], fractions[1]), on_region)
