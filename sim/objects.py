"""The paper's five real-robot objects as meshes with parts, and their PyBullet bodies.

Categories (the paper's Table "Real robot success rates"): ``mug`` (cup with handle), ``cup``
(cup without handle), ``fruit``, ``ladle`` and ``pan``. Each object is a :class:`SimMesh`:
a triangle mesh whose faces carry part labels, plus convex collision pieces, in an object
frame whose origin is the centre of its footprint on the table (z up, resting at z = 0).

Meshes come from ``voxafford_core.data.shapes.make_shape``, the same parametric shapes the
training data is made of (scaled down where the Panda's 8 cm stroke needs it). The graspable
part of each category (:data:`AFFORDANCE_PARTS`) gives the ground-truth affordance region used
to test picks without a model.
"""

from __future__ import annotations

import os
import re
import uuid
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from voxafford_core.data.shapes import make_shape

CATEGORIES: tuple[str, ...] = ("mug", "cup", "fruit", "ladle", "pan")

# Parts a pick must take on each category (the cup by its body, the fruit anywhere, the others
# by their handle); when a mesh has none of these names its whole surface is the region.
AFFORDANCE_PARTS: dict[str, tuple[str, ...]] = {
    "mug": ("handle",),
    "cup": ("body", "wall", "side"),
    "fruit": (),  # anywhere on it
    "ladle": ("handle",),
    "pan": ("handle",),
}

# kg; a mug ~0.3, a pan ~0.5 in reality: lighter pans keep the handle lift within what two
# finger pads hold against the torque of a centre of mass 0.15 m away.
MASSES: dict[str, float] = {"mug": 0.3, "cup": 0.2, "fruit": 0.15, "ladle": 0.15, "pan": 0.35}


@dataclass
class SimMesh:
    """A part-labelled object mesh in its object frame (metres).

    ``vertices (V, 3)``, ``faces (F, 3)`` int, ``face_parts (F,)`` index into ``part_names``,
    ``collision_pieces`` list of ``(M, 3)`` convex point sets (each with its hull faces in
    ``piece_faces`` when known).
    """

    category: str
    vertices: np.ndarray
    faces: np.ndarray
    face_parts: np.ndarray
    part_names: list[str]
    collision_pieces: list[np.ndarray]
    piece_faces: list[np.ndarray | None] = field(default_factory=list)

    def affordance_parts(self) -> list[int]:
        """Part indices of this category's graspable region."""
        wanted = AFFORDANCE_PARTS.get(self.category, ())
        idx = [i for i, n in enumerate(self.part_names) if n in wanted]
        return idx or list(range(len(self.part_names)))

    def sample_surface(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` area-uniform surface points ``(n, 3)`` and their part indices ``(n,)``."""
        tri = self.vertices[self.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        f = rng.choice(len(self.faces), size=n, p=area / area.sum())
        u, v = rng.random(n), rng.random(n)
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        t = tri[f]
        pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
        return pts, self.face_parts[f]


# Largest footprint (m) that still fits between the Panda's fingers with a margin.
MAX_EXTENT: dict[str, float] = {"fruit": 0.062, "cup": 0.064}


def _fit_stroke(mesh: SimMesh) -> SimMesh:
    limit = MAX_EXTENT.get(mesh.category)
    if limit is None:
        return mesh
    extent = float((mesh.vertices[:, :2].max(axis=0) - mesh.vertices[:, :2].min(axis=0)).max())
    if extent <= limit:
        return mesh
    scale = limit / extent
    mesh.vertices = mesh.vertices * scale
    mesh.collision_pieces = [c * scale for c in mesh.collision_pieces]
    return mesh


def make_object_mesh(category: str, rng: np.random.Generator) -> SimMesh:
    """A random ``category`` object (``voxafford_core.data.shapes``) in its resting frame."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown object {category!r}; choose one of {list(CATEGORIES)}")
    part = make_shape(category, rng)
    mesh = SimMesh(
        category,
        np.asarray(part.vertices, dtype=np.float64),
        np.asarray(part.faces, dtype=np.int64),
        np.asarray(part.face_parts, dtype=np.int64),
        list(part.part_names),
        [np.asarray(c, dtype=np.float64) for c in part.collision_pieces],
        [None] * len(part.collision_pieces),
    )
    # Rest the object on z = 0, centred on its footprint.
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    mesh.vertices = mesh.vertices + shift
    mesh.collision_pieces = [c + shift for c in mesh.collision_pieces]
    return _fit_stroke(mesh)


def _write_collision_obj(mesh: SimMesh, path: str) -> None:
    """One OBJ object per convex piece: PyBullet builds a compound of their convex hulls."""
    lines = []
    offset = 1
    for k, piece in enumerate(mesh.collision_pieces):
        faces = mesh.piece_faces[k] if k < len(mesh.piece_faces) else None
        if faces is None:
            # Any faces that reference every vertex; only the vertices shape the hull.
            m = len(piece)
            faces = np.asarray([(0, i, i + 1) for i in range(1, m - 1)], dtype=np.int64)
        lines.append(f"o piece{k}")
        lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in piece]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in faces]
        offset += len(piece)
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


def _centre_of_mass(mesh: SimMesh) -> np.ndarray:
    """Bounding-volume weighted centroid of the convex pieces (object frame)."""
    centres, weights = [], []
    for piece in mesh.collision_pieces:
        ext = np.maximum(piece.max(axis=0) - piece.min(axis=0), 1e-4)
        centres.append(piece.mean(axis=0))
        weights.append(float(np.prod(ext)))
    return np.average(np.asarray(centres), axis=0, weights=np.asarray(weights))


@dataclass
class ObjectBody:
    """A spawned object: its PyBullet body id, mesh and dense ground-truth surface samples.

    ``surface_region (S,)`` marks the samples in the region a pick must take (the mesh's
    affordance parts, or a labels file's region for a mesh object); ``name`` is what a query
    calls the object.
    """

    body_id: int
    mesh: SimMesh
    com_local: np.ndarray
    surface_points: np.ndarray  # (S, 3) object frame
    surface_parts: np.ndarray  # (S,)
    surface_region: np.ndarray | None = None  # (S,) bool
    name: str = ""
    rest_z: float = 0.0  # lowest point in the base frame once it settled
    source: str = ""  # the mesh file of a user's object

    def __post_init__(self) -> None:
        if self.surface_region is None:
            self.surface_region = np.isin(self.surface_parts, self.mesh.affordance_parts())
        self.name = self.name or self.mesh.category

    @property
    def category(self) -> str:
        return self.mesh.category


def spawn_object(
    client: int,
    mesh: SimMesh,
    position: np.ndarray,
    yaw: float,
    cache_dir: str,
    mass: float | None = None,
    lateral_friction: float = 1.0,
    spinning_friction: float = 0.1,
    rolling_friction: float = 0.0005,
    rng: np.random.Generator | None = None,
    surface: tuple[np.ndarray, np.ndarray] | None = None,
    colour: tuple[float, float, float, float] | None = None,
) -> ObjectBody:
    """Create the PyBullet body of ``mesh`` at world ``position (3,)`` with ``yaw`` (rad).

    ``surface``: ground-truth samples ``(S, 3)`` in the object frame with their region mask
    ``(S,)`` (a labelled mesh object's); default: samples of ``mesh`` labelled by its parts.
    """
    os.makedirs(cache_dir, exist_ok=True)
    stem = re.sub(r"[^A-Za-z0-9_-]", "_", mesh.category)[:40] or "object"
    path = os.path.join(cache_dir, f"{stem}_{uuid.uuid4().hex[:8]}.obj")
    _write_collision_obj(mesh, path)
    col = p.createCollisionShape(p.GEOM_MESH, fileName=path, physicsClientId=client)
    colours = {
        "mug": (0.85, 0.3, 0.2, 1),
        "cup": (0.2, 0.5, 0.85, 1),
        "fruit": (0.95, 0.6, 0.1, 1),
        "ladle": (0.6, 0.6, 0.65, 1),
        "pan": (0.2, 0.2, 0.22, 1),
    }
    # A file, not in-memory vertices: the EGL plugin cannot convert in-memory meshes.
    vis_path = path[:-4] + "_visual.obj"
    with open(vis_path, "w") as fh:
        fh.write("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in mesh.vertices))
        fh.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in mesh.faces))
    vis = p.createVisualShape(
        p.GEOM_MESH,
        fileName=vis_path,
        rgbaColor=colour or colours.get(mesh.category, (0.7, 0.7, 0.7, 1)),
        physicsClientId=client,
    )
    if col < 0 or vis < 0:
        raise RuntimeError(f"PyBullet could not build the {mesh.category} body from {path}")
    com = _centre_of_mass(mesh)
    body = p.createMultiBody(
        baseMass=MASSES.get(mesh.category, 0.2) if mass is None else mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(map(float, position)),
        baseOrientation=p.getQuaternionFromEuler([0.0, 0.0, float(yaw)]),
        baseInertialFramePosition=com.tolist(),
        physicsClientId=client,
    )
    p.changeDynamics(
        body,
        -1,
        lateralFriction=lateral_friction,
        spinningFriction=spinning_friction,
        rollingFriction=rolling_friction,
        restitution=0.0,
        physicsClientId=client,
    )
    if surface is not None:
        pts, region = surface
        return ObjectBody(body, mesh, com, pts, np.zeros(len(pts), np.int64), region.astype(bool))
    rng = rng or np.random.default_rng(0)
    pts, parts = mesh.sample_surface(20000, rng)
    return ObjectBody(body, mesh, com, pts, parts)
