"""The simulated workcell: a Franka Panda on a table, one object, three depth cameras.

:class:`SimWorld` owns its own PyBullet DIRECT client (never the GUI, never the global default
client), so several worlds can live in one process. The robot's base frame is
``panda_link0``; every pose this module returns is in that frame unless named ``world``.
"""

from __future__ import annotations

import pkgutil
import shutil
import tempfile
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import pybullet as p
import pybullet_data

from sim.cameras import CameraRig, CameraRigConfig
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
        for name in ("object_x_range", "object_y_range"):
            r = getattr(self, name)
            if len(r) != 2 or r[0] > r[1]:
                raise ValueError(f"SimWorldConfig.{name} must be (low, high), got {r}")
        if len(self.base_xyz) != 3:
            raise ValueError("SimWorldConfig.base_xyz must be (x, y, z)")
        for name in ("object_lateral_friction", "finger_lateral_friction"):
            check_positive("SimWorldConfig", name, getattr(self, name))
        check_range("SimWorldConfig", "settle_steps", self.settle_steps, 0, 100_000)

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
    current :class:`~sim.objects.ObjectBody` or None), ``cameras`` (:class:`CameraRig`),
    ``t_world_base (4, 4)``.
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

    def sample_pose(self, category: str, rng: np.random.Generator) -> tuple[float, float, float]:
        """A random ``(x, y, yaw)`` in the base frame for ``category``, inside the arm's reach."""
        x = rng.uniform(*self.config.object_x_range)
        y = rng.uniform(*self.config.object_y_range)
        if category in ("pan", "ladle"):
            # Long handles: keep the handle's far end within reach and off the robot base.
            x = min(x, 0.5)
            yaw = rng.uniform(-0.75 * np.pi, 0.75 * np.pi) + np.pi
        else:
            yaw = rng.uniform(-np.pi, np.pi)
        return float(x), float(y), float(yaw)

    def reset_scene(
        self, category: str, pose: tuple[float, float, float] | None = None, seed: int = 0
    ) -> ObjectBody:
        """Replace the object with a new ``category`` instance at ``pose = (x, y, yaw)``.

        ``pose`` is in the base frame, on the table; None draws a random pose. The arm goes
        back to the ready pose, then the object settles for ``config.settle_steps``.
        """
        if category not in CATEGORIES:
            raise ValueError(f"unknown object {category!r}; choose one of {list(CATEGORIES)}")
        rng = np.random.default_rng(seed)
        if self.object is not None:
            p.removeBody(self.object.body_id, physicsClientId=self.client)
            self.object = None
        mesh = make_object_mesh(category, rng)
        x, y, yaw = pose if pose is not None else self.sample_pose(category, rng)
        world = self.t_world_base @ np.array([x, y, 0.0, 1.0])
        world[2] = TABLE_TOP_Z + 0.002
        cfg = self.config
        self.object = spawn_object(
            self.client,
            mesh,
            world[:3],
            yaw,
            self._cache,
            lateral_friction=cfg.object_lateral_friction,
            spinning_friction=cfg.object_spinning_friction,
            rolling_friction=cfg.object_rolling_friction,
            rng=rng,
        )
        self.reset_robot()
        self.step(cfg.settle_steps)
        self._rest_z = self._object_min_z()
        return self.object

    # --- ground truth --------------------------------------------------------------------

    def _require_object(self) -> ObjectBody:
        if self.object is None:
            raise RuntimeError("no object in the scene; call reset_scene(category) first")
        return self.object

    def object_pose(self) -> np.ndarray:
        """Pose ``(4, 4)`` of the object frame in the base frame."""
        obj = self._require_object()
        # PyBullet reports the base's centre-of-mass frame; step back to the object frame.
        pos, quat = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)
        t = np.eye(4)
        t[:3, :3] = np.asarray(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        t[:3, 3] = pos
        t[:3, 3] -= t[:3, :3] @ obj.com_local
        return np.linalg.inv(self.t_world_base) @ t

    def _object_min_z(self) -> float:
        """Lowest point of the object's mesh in the base frame (AABBs are loose when tilted)."""
        obj = self._require_object()
        t = self.object_pose()
        return float((obj.mesh.vertices @ t[2, :3] + t[2, 3]).min())

    def object_lifted(self, min_height: float = 0.05) -> bool:
        """Whether the object's lowest point is ``min_height`` above where it rested."""
        return self._object_min_z() - self._rest_z >= min_height

    def object_held(self) -> bool:
        """Whether the object touches both fingers."""
        obj = self._require_object()
        touching = [
            len(
                p.getContactPoints(
                    self.robot, obj.body_id, linkIndexA=j, physicsClientId=self.client
                )
            )
            > 0
            for j in FINGER_JOINTS
        ]
        return all(touching)

    def object_surface_base(self) -> tuple[np.ndarray, np.ndarray]:
        """Dense ground-truth surface samples ``(S, 3)`` in the base frame and their part ids."""
        obj = self._require_object()
        t = self.object_pose()
        return obj.surface_points @ t[:3, :3].T + t[:3, 3], obj.surface_parts

    def affordance_points(self) -> np.ndarray:
        """Ground-truth affordance region (e.g. the mug's handle): points ``(A, 3)``, base frame."""
        obj = self._require_object()
        pts, parts = self.object_surface_base()
        return pts[np.isin(parts, obj.mesh.affordance_parts())]

    def affordance_mask(self, points: np.ndarray, max_distance: float = 0.01) -> np.ndarray:
        """Ground-truth mask ``(N,)`` of observed ``points (N, 3)`` (base frame).

        A point is in the region when its nearest ground-truth surface sample belongs to an
        affordance part and lies within ``max_distance``.
        """
        obj = self._require_object()
        surf, parts = self.object_surface_base()
        wanted = np.isin(parts, obj.mesh.affordance_parts())
        points = np.asarray(points, dtype=np.float64)
        mask = np.zeros(len(points), dtype=bool)
        surf_sq = (surf**2).sum(axis=1)
        for start in range(0, len(points), 512):
            chunk = points[start : start + 512]
            d2 = (chunk**2).sum(axis=1)[:, None] + surf_sq[None, :] - 2.0 * chunk @ surf.T
            nearest = d2.argmin(axis=1)
            close = d2[np.arange(len(chunk)), nearest] <= max_distance**2
            mask[start : start + 512] = close & wanted[nearest]
        return mask

    def object_cloud(self, noise: bool = True) -> np.ndarray:
        """The object's points ``(M, 3)`` from all cameras (segmentation), base frame."""
        obj = self._require_object()
        clouds = []
        for frame in self.cameras.render_all(noise):
            sel = (frame.seg.reshape(-1) == obj.body_id) & np.all(
                np.isfinite(frame.points_camera), axis=1
            )
            pts = frame.points_camera[sel].astype(np.float64)
            clouds.append(pts @ frame.T_base_camera[:3, :3].T + frame.T_base_camera[:3, 3])
        return np.vstack(clouds) if clouds else np.zeros((0, 3))
