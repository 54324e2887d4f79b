"""A toolkit for closed, part-labelled triangle meshes: primitives, sweeps and their union.

Shapes are assembled from a few closed primitives: surfaces of revolution (lathe profiles),
swept tubes and lofted sections (handles, blades, straps), and cuboids. Each primitive is a
closed, consistently oriented triangle mesh on its own; a shape is their union (primitives may
overlap where they join, as a handle enters a mug's wall). Thin-walled vessels are real open
vessels: an outer wall, a rounded rim, an inner wall and an inner bottom, so "contain" and
"pour" have an inside and a rim to live on. :class:`MeshBuilder` accumulates the primitives
with their part labels and collision pieces and returns a :class:`PartMesh`; the category
makers that use it are in :mod:`voxafford_core.data.shapes`.

Conventions of :class:`PartMesh`: metres, object frame, z up, the shape resting on z = 0
with its axis-aligned x/y bounding box centred on the origin.

``collision_pieces`` is a list of point sets whose convex hulls approximate the solid
(a decomposition built with the shape, not computed afterwards), so a physics engine can grasp
a mug's handle or a pan's rim: the convex hull of a whole mug would fill the handle's hole
and the cavity.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "MeshBuilder",
    "PartMesh",
    "axis_rotation",
    "face_areas",
    "face_normals",
    "fillet_arc",
    "lathe_points",
    "ring_points",
    "smooth_interp",
    "uniform",
    "vessel_outer",
    "wedge_sections",
]


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(F,)`` areas of the triangles ``faces (F, 3)`` into ``vertices (V, 3)``."""
    v = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(F, 3)`` unit normals of the triangles ``faces (F, 3)`` into ``vertices (V, 3)``,
    from their winding (zero for degenerate triangles)."""
    v = vertices[faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


@dataclass
class PartMesh:
    """A triangle mesh whose faces carry part labels.

    Attributes:
        category: object category (for the procedural shapes, one of
            :data:`voxafford_core.data.shapes.CATEGORIES`).
        vertices: ``(V, 3)`` float64, metres, object frame, z up, resting on z = 0, x/y centred.
        faces: ``(F, 3)`` int64, counter-clockwise seen from outside (outward normals).
        face_parts: ``(F,)`` int64 index into ``part_names``.
        part_names: the category's part names (the same tuple for every shape of a category).
        collision_pieces: convex pieces, each ``(M, 3)`` points; the union of their convex hulls
            approximates the solid.
    """

    category: str
    vertices: np.ndarray
    faces: np.ndarray
    face_parts: np.ndarray
    part_names: tuple[str, ...]
    collision_pieces: list[np.ndarray] = field(default_factory=list)

    def face_areas(self) -> np.ndarray:
        """``(F,)`` triangle areas in m²."""
        return face_areas(self.vertices, self.faces)

    def face_normals(self) -> np.ndarray:
        """``(F, 3)`` unit outward normals (zero for degenerate triangles)."""
        return face_normals(self.vertices, self.faces)

    def part_id(self, name: str) -> int:
        """The index of part ``name`` in ``part_names``."""
        if name not in self.part_names:
            raise KeyError(f"{self.category} has no part {name!r}; parts are {self.part_names}")
        return self.part_names.index(name)

    def sample_points(
        self, n: int, rng: np.random.Generator, *, with_normals: bool = False
    ) -> tuple[np.ndarray, ...]:
        """Sample ``n`` points uniformly by area.

        Returns ``(points (n, 3) float64, part_ids (n,) int64)``, plus ``normals (n, 3)`` when
        ``with_normals`` is set.
        """
        if n < 1:
            raise ValueError(f"sample_points needs n >= 1, got {n}")
        areas = self.face_areas()
        total = areas.sum()
        if not total > 0:
            raise ValueError(f"{self.category} mesh has zero surface area; nothing to sample")
        face = rng.choice(len(areas), size=n, p=areas / total)
        r1 = np.sqrt(rng.random(n))
        r2 = rng.random(n)
        v = self.vertices[self.faces[face]]
        points = (
            (1.0 - r1)[:, None] * v[:, 0]
            + (r1 * (1.0 - r2))[:, None] * v[:, 1]
            + (r1 * r2)[:, None] * v[:, 2]
        )
        parts = self.face_parts[face].astype(np.int64)
        if with_normals:
            return points, parts, self.face_normals()[face]
        return points, parts


# --------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------


def axis_rotation(axis: str, angle: float) -> np.ndarray:
    """A 3x3 rotation about a coordinate axis."""
    c, s = math.cos(angle), math.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    v = vertices[faces]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _grid(points: np.ndarray, *, wrap_rows: bool = False) -> tuple[np.ndarray, ...]:
    """Triangulate a ``(R, C, 3)`` grid whose columns wrap around (a closed loop).

    A row whose points coincide is a pole (one vertex), which closes the surface there; a
    surface is closed when both end rows are poles or when ``wrap_rows`` is set. Returns
    ``(vertices, faces, face_row, face_col)`` where ``face_row/col`` is the quad each triangle
    came from (for part labelling).
    """
    rows, cols, _ = points.shape
    index = np.empty((rows, cols), dtype=np.int64)
    verts: list[np.ndarray] = []
    count = 0
    for r in range(rows):
        row = points[r]
        if np.ptp(row, axis=0).max() < 1e-12:
            verts.append(row[:1])
            index[r] = count
            count += 1
        else:
            verts.append(row)
            index[r] = np.arange(count, count + cols)
            count += cols
    n_quad_rows = rows if wrap_rows else rows - 1
    r0 = np.repeat(np.arange(n_quad_rows), cols)
    c0 = np.tile(np.arange(cols), n_quad_rows)
    r1 = (r0 + 1) % rows
    c1 = (c0 + 1) % cols
    a, b, c, d = index[r0, c0], index[r1, c0], index[r1, c1], index[r0, c1]
    tris = np.concatenate([np.stack([a, d, c], 1), np.stack([a, c, b], 1)])
    face_row = np.concatenate([r0, r0])
    face_col = np.concatenate([c0, c0])
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return np.concatenate(verts), tris[keep], face_row[keep], face_col[keep]


def lathe_points(profile: np.ndarray, n_theta: int) -> np.ndarray:
    """Revolve an ``(K, 2)`` (r, z) profile about z: ``(K, n_theta, 3)``."""
    theta = np.linspace(0.0, 2.0 * np.pi, n_theta, endpoint=False)
    r, z = profile[:, 0:1], profile[:, 1:2]
    return np.stack(
        [r * np.cos(theta)[None], r * np.sin(theta)[None], np.broadcast_to(z, (len(r), n_theta))],
        axis=-1,
    )


def ring_points(r: float, z: float, n: int, offset: float = 0.0) -> np.ndarray:
    """``n`` points ``(n, 3)`` evenly around the circle of radius ``r`` at height ``z``."""
    t = offset + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.stack([r * np.cos(t), r * np.sin(t), np.full(n, z)], axis=1)


def _frames(path: np.ndarray, hint: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Parallel-transport normals along a polyline: ``(P, 3)`` normals and binormals."""
    if closed:
        tangent = np.roll(path, -1, axis=0) - np.roll(path, 1, axis=0)
    else:
        tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normals = np.empty_like(path)
    n = hint - np.dot(hint, tangent[0]) * tangent[0]
    if np.linalg.norm(n) < 1e-9:  # the hint is along the path: pick any perpendicular
        n = np.cross(tangent[0], [1.0, 0.0, 0.0])
        if np.linalg.norm(n) < 1e-9:
            n = np.cross(tangent[0], [0.0, 1.0, 0.0])
    n /= np.linalg.norm(n)
    for i, t in enumerate(tangent):
        n = n - np.dot(n, t) * t
        n /= np.linalg.norm(n)
        normals[i] = n
    return normals, np.cross(tangent, normals)


def _tube_sections(
    path: np.ndarray, radii: np.ndarray, n_phi: int, hint: Sequence[float], closed: bool
) -> np.ndarray:
    """Elliptic sections along ``path``: ``(P, n_phi, 3)``; ``radii`` ``(P, 2)`` along (n, b)."""
    normals, binormals = _frames(path, np.asarray(hint, dtype=np.float64), closed)
    phi = np.linspace(0.0, 2.0 * np.pi, n_phi, endpoint=False)
    return (
        path[:, None]
        + (radii[:, 0:1] * np.cos(phi)[None])[..., None] * normals[:, None]
        + (radii[:, 1:2] * np.sin(phi)[None])[..., None] * binormals[:, None]
    )


def smooth_interp(x: np.ndarray, xs: Sequence[float], ys: Sequence[float]) -> np.ndarray:
    """Piecewise smoothstep interpolation through key points (C1 at the keys)."""
    xs_a, ys_a = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    k = np.clip(np.searchsorted(xs_a, x, side="right") - 1, 0, len(xs_a) - 2)
    t = np.clip((x - xs_a[k]) / (xs_a[k + 1] - xs_a[k]), 0.0, 1.0)
    s = t * t * (3.0 - 2.0 * t)
    return ys_a[k] + (ys_a[k + 1] - ys_a[k]) * s


def _offset_inward(outer: np.ndarray, thickness: float) -> np.ndarray:
    """Offset an (r, z) polyline, traversed with the solid on its left, by ``thickness``."""
    seg = np.diff(outer, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    seg_n = np.stack([-seg[:, 1], seg[:, 0]], axis=1)  # into the wall (left of travel)
    out = np.empty_like(outer)
    for i in range(len(outer)):
        if i == 0:
            m, scale = seg_n[0], 1.0
        elif i == len(outer) - 1:
            m, scale = seg_n[-1], 1.0
        else:
            m = seg_n[i - 1] + seg_n[i]
            m /= np.linalg.norm(m)
            scale = 1.0 / max(float(np.dot(m, seg_n[i])), 0.5)  # miter, limited at sharp turns
        out[i] = outer[i] + thickness * scale * m
    out[0, 0] = 0.0
    return out


def fillet_arc(r_corner: float, z_corner: float, radius: float, n: int) -> np.ndarray:
    """A quarter-circle fillet from the bottom (r - radius, z) to the wall (r, z + radius)."""
    a = np.linspace(-np.pi / 2, 0.0, n)
    return np.stack(
        [r_corner - radius + radius * np.cos(a), z_corner + radius + radius * np.sin(a)], 1
    )


# --------------------------------------------------------------------------------------------
# Mesh assembly
# --------------------------------------------------------------------------------------------


class MeshBuilder:
    """Accumulates closed components with per-face part ids and their collision pieces.

    Args:
        category: the category of the shape being built (copied into the :class:`PartMesh`).
        part_names: the category's part names; components are labelled by these names.
    """

    def __init__(self, category: str, part_names: tuple[str, ...]):
        self.category = category
        self.part_names = part_names
        self._verts: list[np.ndarray] = []
        self._faces: list[np.ndarray] = []
        self._parts: list[np.ndarray] = []
        self.pieces: list[np.ndarray] = []
        self._count = 0

    def pid(self, name: str) -> int:
        """The index of part ``name`` in ``part_names``."""
        return self.part_names.index(name)

    @property
    def vertex_count(self) -> int:
        """The number of vertices added so far."""
        return self._count

    def vertices(self) -> np.ndarray:
        """``(V, 3)`` every vertex added so far, in the order added (not yet re-centred)."""
        return np.concatenate(self._verts)

    def last_component(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The component added last: ``vertices (V, 3)``, ``faces (F, 3)`` indexing those
        vertices, and a copy of its ``face_parts (F,)``."""
        verts = self._verts[-1]
        return verts, self._faces[-1] - (self._count - len(verts)), self._parts[-1].copy()

    def relabel_last(self, mask: np.ndarray, part: str) -> None:
        """Label the faces ``mask`` (``(F,)`` bool) of the component added last as ``part``."""
        self._parts[-1][mask] = self.pid(part)

    def rotate(self, rot: np.ndarray) -> None:
        """Rotate everything added so far, collision pieces included, by the 3x3 ``rot``."""
        self._verts = [v @ rot.T for v in self._verts]
        self.pieces = [p @ rot.T for p in self.pieces]

    def add(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        parts: np.ndarray | str,
        pieces: Sequence[np.ndarray] = (),
    ) -> None:
        """Add one closed component; its faces are flipped if it came out inside-out."""
        if isinstance(parts, str):
            parts = np.full(len(faces), self.pid(parts), dtype=np.int64)
        faces = np.asarray(faces, dtype=np.int64)
        if _signed_volume(vertices, faces) < 0:
            faces = faces[:, ::-1]
        self._verts.append(np.asarray(vertices, dtype=np.float64))
        self._faces.append(faces + self._count)
        self._parts.append(np.asarray(parts, dtype=np.int64))
        self._count += len(vertices)
        self.pieces.extend(np.asarray(p, dtype=np.float64) for p in pieces)

    def add_grid(
        self,
        points: np.ndarray,
        part_of: Callable[[np.ndarray, np.ndarray], np.ndarray] | str,
        *,
        wrap_rows: bool = False,
        pieces: Sequence[np.ndarray] = (),
    ) -> None:
        verts, faces, rows, cols = _grid(points, wrap_rows=wrap_rows)
        parts = part_of if isinstance(part_of, str) else part_of(rows, cols)
        self.add(verts, faces, parts, pieces)

    def add_cuboid(
        self,
        origin: Sequence[float],
        axes: np.ndarray,
        extents: Sequence[float],
        parts: str | Sequence[str],
    ) -> None:
        """A box ``origin + axes @ (u, v, w)`` for ``(u, v, w)`` in ``[0, extents]``.

        ``axes`` is 3x3 with the box axes as columns; ``parts`` is one name or six, for the
        faces -u, +u, -v, +v, -w, +w.
        """
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
        verts = np.asarray(origin, float) + (corners * np.asarray(extents, float)) @ axes.T
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        names = [parts] * 6 if isinstance(parts, str) else list(parts)
        centre = verts.mean(axis=0)
        faces, face_parts = [], []
        for (a, b, c, d), name in zip(quads, names):
            for tri in ((a, b, c), (a, c, d)):
                p = verts[list(tri)]
                normal = np.cross(p[1] - p[0], p[2] - p[0])
                faces.append(tri if np.dot(normal, p.mean(0) - centre) > 0 else tri[::-1])
                face_parts.append(self.pid(name))
        self.add(verts, np.array(faces), np.array(face_parts), [verts])

    def add_box(
        self, centre: Sequence[float], size: Sequence[float], parts: str | Sequence[str]
    ) -> None:
        """An axis-aligned box by centre and size."""
        size_a = np.asarray(size, float)
        self.add_cuboid(np.asarray(centre, float) - size_a / 2, np.eye(3), size_a, parts)

    def add_tube(
        self,
        path: np.ndarray,
        radii: np.ndarray | Sequence[float],
        part: str,
        *,
        hint: Sequence[float] = (0.0, 0.0, 1.0),
        closed: bool = False,
        n_phi: int = 16,
        piece_step: int = 2,
    ) -> None:
        """A tube with elliptic sections along ``path`` (P, 3), capped unless ``closed``."""
        radii_a = np.broadcast_to(np.asarray(radii, float), (len(path), 2))
        sections = _tube_sections(path, radii_a, n_phi, hint, closed)
        idx = list(range(0, len(path), piece_step))
        if closed:
            idx.append(0)
        elif idx[-1] != len(path) - 1:
            idx.append(len(path) - 1)
        pieces = [np.concatenate([sections[i], sections[j]]) for i, j in itertools.pairwise(idx)]
        if not closed:
            sections = np.concatenate(
                [path[:1, None].repeat(n_phi, 1), sections, path[-1:, None].repeat(n_phi, 1)]
            )
        self.add_grid(sections, part, wrap_rows=closed, pieces=pieces)

    def add_solid_lathe(
        self,
        profile: np.ndarray,
        row_parts: Sequence[str] | str,
        *,
        n_theta: int = 32,
        n_sectors: int = 16,
        piece_rows: Sequence[int] | None = None,
        transform: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """A solid of revolution of an (r, z) profile from the axis (bottom) to the axis (top).

        ``row_parts[i]`` labels the band between profile points i and i + 1. Collision pieces
        are frustums between the profile points ``piece_rows`` (every point by default).
        """
        points = lathe_points(profile, n_theta)
        rows = list(range(len(profile))) if piece_rows is None else list(piece_rows)
        pieces = []
        for i, j in itertools.pairwise(rows):
            if abs(profile[j, 1] - profile[i, 1]) > 1e-6:
                pieces.append(
                    np.concatenate(
                        [
                            ring_points(profile[i, 0], profile[i, 1], n_sectors),
                            ring_points(profile[j, 0], profile[j, 1], n_sectors),
                        ]
                    )
                )
        if transform is not None:
            rot, trans = transform
            points = points @ rot.T + trans
            pieces = [p @ rot.T + trans for p in pieces]
        if isinstance(row_parts, str):
            part_of: Callable | str = row_parts
        else:
            ids = np.array([self.pid(n) for n in row_parts], dtype=np.int64)

            def part_of(rows_: np.ndarray, cols_: np.ndarray) -> np.ndarray:
                return ids[rows_]

        self.add_grid(points, part_of, pieces=pieces)

    def add_vessel(
        self,
        outer: np.ndarray,
        thickness: float,
        *,
        n_bottom: int,
        rim_band: float,
        parts: dict[str, str] | None = None,
        n_theta: int = 48,
        n_bands: int = 4,
        transform: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """An open thin-walled vessel from its outer (r, z) profile.

        ``outer`` runs from the bottom centre (r = 0) outward and up to the rim; the first
        ``n_bottom`` segments are the outer bottom. The inner wall is the outer one offset by
        ``thickness``; a round lip joins them. Part names default to body / bottom / rim /
        inner; ``parts`` renames them (e.g. ``{"bottom": "body"}`` for a round-bottomed ladle).
        Band parts: outer segments below the rim band are body, everything within
        ``rim_band`` of the top (outer, lip and inner) is rim, the rest of the inside is inner.
        """
        names = {"body": "body", "bottom": "bottom", "rim": "rim", "inner": "inner"}
        names.update(parts or {})
        inner = _offset_inward(outer, thickness)
        top = outer[-1, 1]
        above = np.nonzero(inner[:, 1] > top)[0]
        if len(above):  # a flared wall's offset ends above the rim: cut it at the rim height
            k = int(above[0])
            t = (top - inner[k - 1, 1]) / (inner[k, 1] - inner[k - 1, 1])
            inner = np.concatenate([inner[:k], [inner[k - 1] + t * (inner[k] - inner[k - 1])]])
        # The lip: a half circle over the wall top, from the outer to the inner top point.
        centre = 0.5 * (outer[-1] + inner[-1])
        e_out = outer[-1] - inner[-1]
        half = np.linalg.norm(e_out) / 2
        e_out /= 2 * half
        e_up = np.array([-e_out[1], e_out[0]])
        if e_up[1] < 0:
            e_up = -e_up
        a = np.linspace(0.0, np.pi, 7)[1:-1]
        lip = centre + half * (np.cos(a)[:, None] * e_out + np.sin(a)[:, None] * e_up)
        profile = np.concatenate([outer, lip, inner[::-1]])
        labels = []
        n_outer = len(outer) - 1
        for i in range(len(profile) - 1):
            z_hi = max(profile[i, 1], profile[i + 1, 1])
            if n_outer <= i < n_outer + len(lip) + 1 or z_hi > top - rim_band:
                labels.append(names["rim"])
            elif i < n_bottom:
                labels.append(names["bottom"])
            elif i < n_outer:
                labels.append(names["body"])
            else:
                labels.append(names["inner"])
        ids = np.array([self.pid(n) for n in labels], dtype=np.int64)
        points = lathe_points(profile, n_theta)

        # Collision: wall bands (outer/inner point pairs) revolved over angular sectors; the
        # hull of each is a thick annular wedge that follows the wall, leaving the cavity free.
        radius = float(outer[:, 0].max())
        n_sec = int(np.clip(math.ceil(2 * math.pi * radius / 0.02), 12, 32))
        m = min(len(outer), len(inner))
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(outer[:m], axis=0), axis=1))])
        cuts = sorted(
            {0, n_bottom, m - 1, *np.searchsorted(arc, np.linspace(0, arc[-1], n_bands + 2)[1:-1])}
        )
        cuts = [c for c in cuts if c < m]
        pieces = []
        sector = 2 * math.pi / n_sec
        for i, j in itertools.pairwise(cuts):
            band = np.concatenate([outer[i : j + 1], inner[i : j + 1]])
            flat_disc = i == 0 and np.ptp(outer[: j + 1, 1]) < 1e-9
            if flat_disc:  # a flat bottom is one convex slab
                pieces.append(np.concatenate([ring_points(r, z, n_sec) for r, z in band]))
                continue
            for s in range(n_sec):
                ang = np.array([s * sector, (s + 1) * sector])
                pts = [
                    np.stack([r * np.cos(ang), r * np.sin(ang), np.full(2, z)], 1) for r, z in band
                ]
                pieces.append(np.concatenate(pts))
        if transform is not None:
            rot, trans = transform
            points = points @ rot.T + trans
            pieces = [p @ rot.T + trans for p in pieces]
        self.add_grid(points, lambda rows, cols: ids[rows], pieces=pieces)

    def build(self) -> PartMesh:
        """The union of the components, resting on z = 0 with its x/y box centred."""
        vertices = np.concatenate(self._verts)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        return PartMesh(
            category=self.category,
            vertices=vertices + shift,
            faces=np.concatenate(self._faces),
            face_parts=np.concatenate(self._parts),
            part_names=self.part_names,
            collision_pieces=[p + shift for p in self.pieces],
        )


# --------------------------------------------------------------------------------------------
# Parameter draws and profiles shared by the category makers
# --------------------------------------------------------------------------------------------


def uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    """One draw from U(lo, hi) as a Python float."""
    return float(rng.uniform(lo, hi))


def vessel_outer(
    r_bottom: float,
    r_top: float,
    height: float,
    fillet: float,
    wall: Callable[[np.ndarray], np.ndarray],
    n_wall: int = 12,
) -> tuple[np.ndarray, int]:
    """Outer profile: flat bottom, fillet, wall r = wall(s) for s in [0, 1]; and its n_bottom."""
    s = np.linspace(0.0, 1.0, n_wall)
    z = fillet + (height - fillet) * s
    wall_pts = np.stack([wall(s), z], axis=1)
    wall_pts[0, 0] = r_bottom
    fil = fillet_arc(r_bottom, 0.0, fillet, 4)
    outer = np.concatenate([[[0.0, 0.0]], fil, wall_pts[1:]])
    return outer, len(fil)


def wedge_sections(
    u: np.ndarray, v_edge: np.ndarray, v_spine: np.ndarray, thick: float, n_side: int
) -> np.ndarray:
    """Blade sections (len(u), 2 * n_side, 3) in (u, v, w): a wedge from edge to spine."""
    k = np.linspace(0.0, 1.0, n_side)
    v = v_edge[:, None] + (v_spine - v_edge)[:, None] * k[None]
    w = (0.15e-3 + (thick / 2 - 0.15e-3) * np.sqrt(k))[None].repeat(len(u), 0)
    side_a = np.stack([np.broadcast_to(u[:, None], v.shape), v, w], -1)
    side_b = np.stack([np.broadcast_to(u[:, None], v.shape), v, -w], -1)[:, ::-1]
    return np.concatenate([side_a, side_b], axis=1)
