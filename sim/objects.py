"""The paper's five real-robot objects as meshes with parts, and their PyBullet bodies.

Categories (the paper's Table "Real robot success rates"): ``mug`` (cup with handle), ``cup``
(cup without handle), ``fruit``, ``ladle`` and ``pan``. Each object is a :class:`SimMesh`:
a triangle mesh whose faces carry part labels, plus convex collision pieces, in an object
frame whose origin is the centre of its footprint on the table (z up, resting at z = 0).

Meshes come from ``voxafford_core.data.shapes.make_shape`` when that module exists
(``mesh_source="shapes"`` or ``"auto"``) or from the small procedural builders here
(``"builtin"``). The graspable part of each category (:data:`AFFORDANCE_PARTS`) gives the
ground-truth affordance region used to test picks before a model is trained.
"""

from __future__ import annotations

import itertools
import os
import uuid
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

CATEGORIES: tuple[str, ...] = ("mug", "cup", "fruit", "ladle", "pan")

# Parts a robot grasps on each category; when a mesh has none of these names its whole
# surface is the region.
AFFORDANCE_PARTS: dict[str, tuple[str, ...]] = {
    "mug": ("handle",),
    "cup": ("body", "wall", "side"),
    "fruit": ("body", "fruit"),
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


# --- procedural builders -------------------------------------------------------------------


def _prism(bottom: np.ndarray, top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex prism between two convex rings ``(n, 3)`` (same winding): vertices and faces."""
    n = len(bottom)
    verts = np.vstack([bottom, top])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, n + j), (i, n + j, n + i)]
    for i in range(1, n - 1):
        faces += [(0, i + 1, i), (n, n + i, n + i + 1)]
    return verts, np.asarray(faces, dtype=np.int64)


def _ring(radius: float, z: float, n: int, a0: float = 0.0) -> np.ndarray:
    a = a0 + np.arange(n) * 2 * np.pi / n
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(n, z)], axis=1)


class _Builder:
    def __init__(self, category: str) -> None:
        self.category = category
        self.parts: list[str] = []
        self.pieces: list[tuple[np.ndarray, np.ndarray, int]] = []

    def add(self, part: str, verts: np.ndarray, faces: np.ndarray) -> None:
        # Wind every triangle outwards (pieces are convex) so renderers that cull back faces
        # still see the surface.
        tri = verts[faces]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        outward = np.einsum("ij,ij->i", normal, tri.mean(axis=1) - verts.mean(axis=0)) >= 0
        faces = np.where(outward[:, None], faces, faces[:, ::-1])
        if part not in self.parts:
            self.parts.append(part)
        self.pieces.append((verts, faces, self.parts.index(part)))

    def box(self, part: str, corners: np.ndarray) -> None:
        """Convex hexahedron from 8 corners: bottom ring (4) then top ring (4)."""
        self.add(part, *_prism(corners[:4], corners[4:]))

    def shell(
        self,
        part: str,
        r_bottom: float,
        r_top: float,
        z0: float,
        z1: float,
        wall: float,
        segments: int = 16,
    ) -> None:
        """An open cylindrical (or conical) wall from convex annular sectors."""
        for k in range(segments):
            a0, a1 = 2 * np.pi * k / segments, 2 * np.pi * (k + 1) / segments
            corners = []
            for z, r in ((z0, r_bottom), (z1, r_top)):
                for rr, a in ((r - wall, a0), (r, a0), (r, a1), (r - wall, a1)):
                    corners.append((rr * np.cos(a), rr * np.sin(a), z))
            self.box(part, np.asarray(corners))

    def disc(self, part: str, radius: float, z0: float, z1: float, segments: int = 16) -> None:
        self.add(part, *_prism(_ring(radius, z0, segments), _ring(radius, z1, segments)))

    def bar(
        self, part: str, start: np.ndarray, end: np.ndarray, width: float, thickness: float
    ) -> None:
        """A straight bar of rectangular section; ``width`` horizontal, ``thickness`` vertical."""
        axis = end - start
        axis = axis / np.linalg.norm(axis)
        side = np.cross([0.0, 0.0, 1.0], axis)
        side /= np.linalg.norm(side)
        up = np.cross(axis, side)
        ring = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
        corners = [start + s * width / 2 * side + u * thickness / 2 * up for s, u in ring]
        corners += [end + s * width / 2 * side + u * thickness / 2 * up for s, u in ring]
        self.box(part, np.asarray(corners))

    def build(self) -> SimMesh:
        verts, faces, parts, pieces, piece_faces = [], [], [], [], []
        offset = 0
        for v, f, part in self.pieces:
            verts.append(v)
            faces.append(f + offset)
            parts.append(np.full(len(f), part))
            pieces.append(v)
            piece_faces.append(f)
            offset += len(v)
        return SimMesh(
            self.category,
            np.vstack(verts),
            np.vstack(faces),
            np.concatenate(parts),
            list(self.parts),
            pieces,
            piece_faces,
        )


def _mug(rng: np.random.Generator, handle: bool = True) -> SimMesh:
    b = _Builder("mug" if handle else "cup")
    if handle:
        r, h = rng.uniform(0.036, 0.042), rng.uniform(0.085, 0.10)
        r_top = r
    else:
        r, h = rng.uniform(0.025, 0.028), rng.uniform(0.09, 0.11)
        r_top = r + rng.uniform(0.0, 0.004)
    wall = 0.005
    b.disc("bottom", r, 0.0, 0.008)
    b.shell("body", r, r_top, 0.008, h, wall)
    if handle:
        # A loop in the x-z plane whose ends sink into the wall.
        zc, rl = h * rng.uniform(0.5, 0.58), rng.uniform(0.028, 0.034)
        w, t = rng.uniform(0.012, 0.016), 0.011
        xc = r - 0.006
        angles = np.radians(np.linspace(-85, 85, 8))
        for a0, a1 in itertools.pairwise(angles):
            corners = []
            for a in (a0, a1):
                for rr in (rl - t / 2, rl + t / 2):
                    for y in (-w / 2, w / 2):
                        corners.append((xc + rr * np.cos(a), y, zc + rr * np.sin(a)))
            c = np.asarray(corners)
            # order: bottom ring = the 4 corners at a0, top ring = at a1 (same winding)
            order = [0, 1, 3, 2, 4, 5, 7, 6]
            b.box("handle", c[order])
    return b.build()


def _fruit(rng: np.random.Generator) -> SimMesh:
    b = _Builder("fruit")
    a, c = rng.uniform(0.026, 0.032), rng.uniform(0.025, 0.034)
    aspect = rng.uniform(0.9, 1.1)
    rings, n = 10, 18
    flat = -0.8 * c  # flattened bottom so the fruit does not roll off
    levels = np.linspace(-np.pi / 2, np.pi / 2, rings + 1)[1:-1]
    verts = [(0.0, 0.0, flat)]
    for lat in levels:
        z = max(c * np.sin(lat), flat)
        ring = _ring(a * np.cos(lat), z, n)
        ring[:, 1] *= aspect
        verts += [tuple(v) for v in ring]
    verts.append((0.0, 0.0, c))
    v = np.asarray(verts)
    v[:, 2] -= flat
    faces = []
    for i in range(n):
        faces.append((0, 1 + (i + 1) % n, 1 + i))
    for r in range(rings - 2):
        base = 1 + r * n
        for i in range(n):
            j = (i + 1) % n
            faces += [(base + i, base + j, base + n + j), (base + i, base + n + j, base + n + i)]
    top, last = len(v) - 1, 1 + (rings - 2) * n
    for i in range(n):
        faces.append((last + i, last + (i + 1) % n, top))
    b.add("body", v, np.asarray(faces, dtype=np.int64))
    return b.build()


def _ladle(rng: np.random.Generator) -> SimMesh:
    b = _Builder("ladle")
    r, h = rng.uniform(0.035, 0.04), rng.uniform(0.03, 0.035)
    b.disc("bowl", r * 0.8, 0.0, 0.005)
    b.shell("bowl", r * 0.8, r, 0.005, h, 0.004)
    length, rise = rng.uniform(0.18, 0.22), np.radians(rng.uniform(8.0, 14.0))
    start = np.array([r - 0.006, 0.0, h - 0.006])
    end = start + length * np.array([np.cos(rise), 0.0, np.sin(rise)])
    b.bar("handle", start, end, rng.uniform(0.014, 0.018), 0.008)
    return b.build()


def _pan(rng: np.random.Generator) -> SimMesh:
    b = _Builder("pan")
    r, h = rng.uniform(0.08, 0.09), rng.uniform(0.035, 0.045)
    b.disc("body", r * 0.92, 0.0, 0.005)
    b.shell("body", r * 0.92, r, 0.005, h, 0.004, segments=20)
    length, rise = rng.uniform(0.13, 0.16), np.radians(rng.uniform(5.0, 12.0))
    start = np.array([r - 0.006, 0.0, h - 0.008])
    end = start + length * np.array([np.cos(rise), 0.0, np.sin(rise)])
    b.bar("handle", start, end, rng.uniform(0.02, 0.024), 0.012)
    return b.build()


_BUILDERS = {
    "mug": lambda rng: _mug(rng, True),
    "cup": lambda rng: _mug(rng, False),
    "fruit": _fruit,
    "ladle": _ladle,
    "pan": _pan,
}


# Largest horizontal extent (m) of objects the Panda grasps across their whole body; bigger
# instances are scaled down (a fruit or a tumbler wider than the 0.08 m stroke, less the
# margin and sensor noise, cannot be grasped at all).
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


def _shapes_module():
    try:
        from voxafford_core.data import shapes  # type: ignore[attr-defined]
    except ImportError:
        return None
    return shapes if hasattr(shapes, "make_shape") else None


def make_object_mesh(category: str, rng: np.random.Generator, source: str = "auto") -> SimMesh:
    """A mesh of ``category`` in its resting object frame.

    ``source``: ``"builtin"`` (the builders here), ``"shapes"``
    (``voxafford_core.data.shapes.make_shape``) or ``"auto"`` (shapes when available).
    """
    if category not in CATEGORIES:
        raise ValueError(f"unknown object {category!r}; choose one of {list(CATEGORIES)}")
    if source not in ("auto", "builtin", "shapes"):
        raise ValueError(f"mesh source must be 'auto', 'builtin' or 'shapes', got {source!r}")
    shapes = _shapes_module() if source != "builtin" else None
    if source == "shapes" and shapes is None:
        raise ValueError("mesh source 'shapes' needs voxafford_core.data.shapes.make_shape")
    if shapes is None:
        return _fit_stroke(_BUILDERS[category](rng))
    part = shapes.make_shape(category, rng)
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
    """A spawned object: its PyBullet body id, mesh and dense ground-truth surface samples."""

    body_id: int
    mesh: SimMesh
    com_local: np.ndarray
    surface_points: np.ndarray  # (S, 3) object frame
    surface_parts: np.ndarray  # (S,)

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
) -> ObjectBody:
    """Create the PyBullet body of ``mesh`` at world ``position (3,)`` with ``yaw`` (rad)."""
    os.makedirs(cache_dir, exist_ok=True)
    path = os.path.join(cache_dir, f"{mesh.category}_{uuid.uuid4().hex[:8]}.obj")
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
        rgbaColor=colours.get(mesh.category, (0.7, 0.7, 0.7, 1)),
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
    rng = rng or np.random.default_rng(0)
    pts, parts = mesh.sample_surface(20000, rng)
    return ObjectBody(body, mesh, com, pts, parts)
