"""Parametric, part-labelled meshes of everyday objects at real-world sizes.

Every shape is assembled from a few closed primitives: surfaces of revolution (lathe
profiles), swept tubes and lofted sections (handles, blades, straps), and cuboids. Each
primitive is a closed, consistently oriented triangle mesh on its own; a shape is their union
(primitives may overlap where they join, as a handle enters a mug's wall). Thin-walled
vessels are real open vessels: an outer wall, a rounded rim, an inner wall and an inner
bottom, so "contain" and "pour" have an inside and a rim to live on.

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

__all__ = ["CATEGORIES", "PART_NAMES", "PartMesh", "make_shape"]


@dataclass
class PartMesh:
    """A triangle mesh whose faces carry part labels.

    Attributes:
        category: object category, one of :data:`CATEGORIES`.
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
        v = self.vertices[self.faces]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    def face_normals(self) -> np.ndarray:
        """``(F, 3)`` unit outward normals (zero for degenerate triangles)."""
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)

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


def _rot(axis: str, angle: float) -> np.ndarray:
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


def _lathe_points(profile: np.ndarray, n_theta: int) -> np.ndarray:
    """Revolve an ``(K, 2)`` (r, z) profile about z: ``(K, n_theta, 3)``."""
    theta = np.linspace(0.0, 2.0 * np.pi, n_theta, endpoint=False)
    r, z = profile[:, 0:1], profile[:, 1:2]
    return np.stack(
        [r * np.cos(theta)[None], r * np.sin(theta)[None], np.broadcast_to(z, (len(r), n_theta))],
        axis=-1,
    )


def _ring(r: float, z: float, n: int, offset: float = 0.0) -> np.ndarray:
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


def _smooth_interp(x: np.ndarray, xs: Sequence[float], ys: Sequence[float]) -> np.ndarray:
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


def _fillet(r_corner: float, z_corner: float, radius: float, n: int) -> np.ndarray:
    """A quarter-circle fillet from the bottom (r - radius, z) to the wall (r, z + radius)."""
    a = np.linspace(-np.pi / 2, 0.0, n)
    return np.stack(
        [r_corner - radius + radius * np.cos(a), z_corner + radius + radius * np.sin(a)], 1
    )


# --------------------------------------------------------------------------------------------
# Mesh assembly
# --------------------------------------------------------------------------------------------


class _Builder:
    """Accumulates closed components with per-face part ids and their collision pieces."""

    def __init__(self, category: str):
        self.category = category
        self.part_names = PART_NAMES[category]
        self._verts: list[np.ndarray] = []
        self._faces: list[np.ndarray] = []
        self._parts: list[np.ndarray] = []
        self.pieces: list[np.ndarray] = []
        self._count = 0

    def pid(self, name: str) -> int:
        return self.part_names.index(name)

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
        points = _lathe_points(profile, n_theta)
        rows = list(range(len(profile))) if piece_rows is None else list(piece_rows)
        pieces = []
        for i, j in itertools.pairwise(rows):
            if abs(profile[j, 1] - profile[i, 1]) > 1e-6:
                pieces.append(
                    np.concatenate(
                        [
                            _ring(profile[i, 0], profile[i, 1], n_sectors),
                            _ring(profile[j, 0], profile[j, 1], n_sectors),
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
        points = _lathe_points(profile, n_theta)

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
                pieces.append(np.concatenate([_ring(r, z, n_sec) for r, z in band]))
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


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _vessel_outer(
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
    fil = _fillet(r_bottom, 0.0, fillet, 4)
    outer = np.concatenate([[[0.0, 0.0]], fil, wall_pts[1:]])
    return outer, len(fil)


# --------------------------------------------------------------------------------------------
# Categories
# --------------------------------------------------------------------------------------------


def _mug(rng: np.random.Generator, with_handle: bool = True) -> PartMesh:
    b = _Builder("mug" if with_handle else "cup")
    if with_handle:
        height, r_top = _u(rng, 0.08, 0.11), _u(rng, 0.035, 0.045)
        r_bot = r_top * _u(rng, 0.85, 1.0)
        thick = _u(rng, 0.003, 0.005)
    else:
        height, r_top = _u(rng, 0.08, 0.12), _u(rng, 0.033, 0.045)
        r_bot = r_top * _u(rng, 0.65, 0.85)
        thick = _u(rng, 0.002, 0.004)
    bulge = _u(rng, -0.04, 0.06) * r_top
    fillet = _u(rng, 0.003, 0.006)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_bot + (r_top - r_bot) * s + bulge * np.sin(np.pi * s)

    outer, n_bottom = _vessel_outer(r_bot, r_top, height, fillet, wall)
    b.add_vessel(outer, thick, n_bottom=n_bottom, rim_band=0.1 * height)
    if with_handle:
        z_top = height - _u(rng, 0.012, 0.022)
        z_bot = _u(rng, 0.012, 0.028)
        reach = _u(rng, 0.028, 0.04)
        width, bar = _u(rng, 0.015, 0.025), _u(rng, 0.008, 0.013)
        psi = np.linspace(np.pi / 2, -np.pi / 2, 21)
        zc, half = (z_top + z_bot) / 2, (z_top - z_bot) / 2
        z = zc + half * np.sin(psi)
        s = (z - fillet) / (height - fillet)
        x = wall(s) - thick / 2 + reach * np.abs(np.cos(psi)) ** 0.7
        path = np.stack([x, np.zeros_like(x), z], axis=1)
        b.add_tube(path, (width / 2, bar / 2), "handle", hint=(0.0, 1.0, 0.0))
    return b.build()


def _bowl(rng: np.random.Generator) -> PartMesh:
    b = _Builder("bowl")
    r_top, height = _u(rng, 0.065, 0.09), _u(rng, 0.05, 0.08)
    r_foot = r_top * _u(rng, 0.35, 0.5)
    power = _u(rng, 1.6, 2.4)
    fillet = _u(rng, 0.003, 0.006)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_foot + (r_top - r_foot) * (1.0 - (1.0 - s) ** power)

    outer, n_bottom = _vessel_outer(r_foot, r_top, height, fillet, wall, n_wall=14)
    b.add_vessel(outer, _u(rng, 0.003, 0.005), n_bottom=n_bottom, rim_band=0.1 * height)
    return b.build()


def _trashcan(rng: np.random.Generator) -> PartMesh:
    b = _Builder("trashcan")
    r_top, height = _u(rng, 0.1, 0.15), _u(rng, 0.25, 0.4)
    r_bot = r_top * _u(rng, 0.75, 0.95)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_bot + (r_top - r_bot) * s

    outer, n_bottom = _vessel_outer(r_bot, r_top, height, 0.01, wall)
    b.add_vessel(outer, _u(rng, 0.002, 0.004), n_bottom=n_bottom, rim_band=0.06 * height)
    return b.build()


def _pan(rng: np.random.Generator) -> PartMesh:
    b = _Builder("pan")
    r_top, height = _u(rng, 0.09, 0.14), _u(rng, 0.035, 0.06)
    r_bot = r_top - _u(rng, 0.01, 0.025)
    fillet = _u(rng, 0.008, 0.015)
    thick = _u(rng, 0.0025, 0.004)

    def wall(s: np.ndarray) -> np.ndarray:
        return r_bot + (r_top - r_bot) * s

    outer, n_bottom = _vessel_outer(r_bot, r_top, height, fillet, wall, n_wall=8)
    b.add_vessel(outer, thick, n_bottom=n_bottom, rim_band=0.15 * height, n_bands=3)
    z0 = height * _u(rng, 0.6, 0.8)
    x0 = float(wall(np.array([(z0 - fillet) / (height - fillet)]))[0]) - thick / 2
    rise, length = math.radians(_u(rng, 5.0, 15.0)), _u(rng, 0.15, 0.22)
    s = np.linspace(0.0, length, 12)
    path = np.stack([x0 + s * math.cos(rise), np.zeros_like(s), z0 + s * math.sin(rise)], 1)
    width, bar = _u(rng, 0.02, 0.03), _u(rng, 0.008, 0.014)
    taper = np.linspace(0.8, 1.15, len(s))[:, None]  # handles widen towards the hand
    b.add_tube(
        path, taper * np.array([[width / 2, bar / 2]]), "handle", hint=(0.0, 1.0, 0.0), piece_step=3
    )
    return b.build()


def _ladle(rng: np.random.Generator) -> PartMesh:
    b = _Builder("ladle")
    radius = _u(rng, 0.035, 0.05)
    depth = radius * _u(rng, 0.7, 0.95)
    thick = _u(rng, 0.0015, 0.0025)
    phi = np.linspace(0.0, np.pi / 2, 12)
    outer = np.stack([radius * np.sin(phi), depth * (1.0 - np.cos(phi))], 1)
    b.add_vessel(
        outer,
        thick,
        n_bottom=0,
        rim_band=0.12 * depth,
        parts={"bottom": "body"},
        n_theta=40,
        n_bands=3,
    )
    # The handle leaves the rim rising, then bends down at its end so the ladle rests on the
    # bowl and the handle tip.
    rise = math.radians(_u(rng, 30.0, 45.0))
    length = _u(rng, 0.2, 0.3)
    s = np.linspace(0.0, 1.0, 18)
    bend = np.clip((s - 0.75) / 0.25, 0.0, 1.0) ** 2 * math.radians(40.0)
    heading = rise - bend
    step = length / (len(s) - 1)
    dx = np.concatenate([[0.0], np.cumsum(np.cos(heading[1:]) * step)])
    dz = np.concatenate([[0.0], np.cumsum(np.sin(heading[1:]) * step)])
    start = np.array([radius - thick / 2, 0.0, depth - 0.004])
    path = start + np.stack([dx, np.zeros_like(dx), dz], 1)
    r_round = _u(rng, 0.004, 0.006)
    paddle = _u(rng, 0.015, 0.022) / 2
    widen = np.clip((s - 0.55) / 0.3, 0.0, 1.0)
    radii = np.stack(
        [r_round + (paddle - r_round) * widen, r_round + (0.0025 - r_round) * widen], 1
    )
    n_bowl = b._count
    b.add_tube(path, radii, "handle", hint=(0.0, 1.0, 0.0), piece_step=3)
    # Tilt about y until the bowl and the handle tip both touch the table.
    verts = np.concatenate(b._verts)
    bowl, handle = verts[:n_bowl], verts[n_bowl:]

    def gap(angle: float) -> float:
        rot = _rot("y", angle)
        return float((handle @ rot.T)[:, 2].min() - (bowl @ rot.T)[:, 2].min())

    lo, hi = 0.0, np.pi / 2
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if gap(mid) > 0 else (lo, mid)
    rot = _rot("y", hi)
    b._verts = [v @ rot.T for v in b._verts]
    b.pieces = [p @ rot.T for p in b.pieces]
    return b.build()


def _vase(rng: np.random.Generator) -> PartMesh:
    b = _Builder("vase")
    height = _u(rng, 0.2, 0.35)
    r_base = _u(rng, 0.04, 0.065)
    r_belly = r_base * _u(rng, 1.1, 1.5)
    r_neck = _u(rng, 0.025, 0.04)
    r_lip = r_neck * _u(rng, 1.1, 1.5)
    z_belly, z_neck = height * _u(rng, 0.3, 0.5), height * _u(rng, 0.72, 0.85)
    fillet = 0.006

    def wall(s: np.ndarray) -> np.ndarray:
        z = fillet + (height - fillet) * s
        return _smooth_interp(z, [0.0, z_belly, z_neck, height], [r_base, r_belly, r_neck, r_lip])

    outer, n_bottom = _vessel_outer(
        r_base, r_top=r_lip, height=height, fillet=fillet, wall=wall, n_wall=20
    )
    b.add_vessel(outer, _u(rng, 0.004, 0.006), n_bottom=n_bottom, rim_band=0.05 * height, n_bands=6)
    # Relabel the outer wall near and above the waist as neck.
    ids = b._parts[-1]
    verts, faces = b._verts[-1], b._faces[-1] - (b._count - len(b._verts[-1]))
    centroid_z = verts[faces][:, :, 2].mean(axis=1)
    neck = (ids == b.pid("body")) & (centroid_z > (z_belly + z_neck) / 2)
    ids[neck] = b.pid("neck")
    return b.build()


def _bottle(rng: np.random.Generator) -> PartMesh:
    b = _Builder("bottle")
    radius, body_h = _u(rng, 0.03, 0.045), _u(rng, 0.12, 0.2)
    shoulder_h, neck_h = _u(rng, 0.03, 0.05), _u(rng, 0.02, 0.04)
    r_neck, cap_h = _u(rng, 0.011, 0.016), _u(rng, 0.012, 0.022)
    fillet = _u(rng, 0.004, 0.008)
    fil = _fillet(radius, 0.0, fillet, 4)
    body = np.stack([np.full(6, radius), np.linspace(fillet, body_h, 6)], 1)[1:]
    t = np.linspace(0.0, 1.0, 8)[1:]
    shoulder = np.stack(
        [radius + (r_neck - radius) * (3 * t**2 - 2 * t**3), body_h + shoulder_h * t], 1
    )
    top = body_h + shoulder_h + neck_h
    neck = np.array([[r_neck, top]])
    profile = np.concatenate([[[0.0, 0.0]], fil, body, shoulder, neck, [[0.0, top]]])
    parts = (
        ["bottom"] * len(fil)
        + ["body"] * len(body)
        + ["shoulder"] * len(shoulder)
        + ["neck", "neck"]
    )
    b.add_solid_lathe(
        profile,
        parts,
        piece_rows=[1, 4, 4 + len(body), 4 + len(body) + 3, len(profile) - 3, len(profile) - 2],
    )
    r_cap = r_neck + _u(rng, 0.0012, 0.002)
    z0, z1 = top - cap_h, top + 0.002
    cap = np.array([[0, z0], [r_cap, z0], [r_cap, z1 - 0.001], [r_cap - 0.001, z1], [0, z1]])
    b.add_solid_lathe(cap, "cap", n_theta=24, piece_rows=[1, 2, 3])
    return b.build()


def _fruit(rng: np.random.Generator) -> PartMesh:
    b = _Builder("fruit")
    a = _u(rng, 0.03, 0.045)
    radii = np.array([a, a * _u(rng, 0.9, 1.1), a * _u(rng, 0.8, 1.15)])
    lat = np.linspace(-np.pi / 2, np.pi / 2, 25)
    lon = np.linspace(0.0, 2 * np.pi, 36, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    deform = np.ones_like(la)
    for m in (2, 3):
        deform += _u(rng, -0.05, 0.05) * np.cos(m * lo + _u(rng, 0, 2 * np.pi)) * np.cos(la) ** m
    deform += _u(rng, -0.06, 0.06) * np.sin(la)  # pear-like when positive, squat when negative
    unit = np.stack([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)], -1)
    pts = unit * deform[..., None] * radii
    pts[0], pts[-1] = pts[0].mean(0), pts[-1].mean(0)  # exact poles
    floor = pts[..., 2].min() + _u(rng, 0.06, 0.16) * radii[2]  # a flattened resting patch
    pts[..., 2] = np.maximum(pts[..., 2], floor)
    pts[0] = pts[0].mean(0)
    rows = [*list(range(0, 25, 3)), 24]
    pieces = [np.concatenate([pts[i], pts[j]]) for i, j in itertools.pairwise(rows)]
    b.add_grid(pts, "body", pieces=pieces)
    top = pts[-1, 0]
    stem_len = _u(rng, 0.008, 0.02)
    s = np.linspace(-0.004, stem_len, 6)
    lean = _u(rng, -0.3, 0.3)
    path = top + np.stack([s * lean, np.zeros_like(s), s], 1)
    b.add_tube(path, (_u(rng, 0.0015, 0.0025),) * 2, "stem", n_phi=8, piece_step=5)
    return b.build()


def _wedge_sections(
    u: np.ndarray, v_edge: np.ndarray, v_spine: np.ndarray, thick: float, n_side: int
) -> np.ndarray:
    """Blade sections (len(u), 2 * n_side, 3) in (u, v, w): a wedge from edge to spine."""
    k = np.linspace(0.0, 1.0, n_side)
    v = v_edge[:, None] + (v_spine - v_edge)[:, None] * k[None]
    w = (0.15e-3 + (thick / 2 - 0.15e-3) * np.sqrt(k))[None].repeat(len(u), 0)
    side_a = np.stack([np.broadcast_to(u[:, None], v.shape), v, w], -1)
    side_b = np.stack([np.broadcast_to(u[:, None], v.shape), v, -w], -1)[:, ::-1]
    return np.concatenate([side_a, side_b], axis=1)


def _knife(rng: np.random.Generator) -> PartMesh:
    b = _Builder("knife")
    handle_len = _u(rng, 0.09, 0.13)
    hw, ht = _u(rng, 0.018, 0.024), _u(rng, 0.012, 0.018)
    x = np.linspace(-handle_len, 0.006, 8)
    path = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    swell = (1.0 + 0.08 * np.sin(np.pi * (x - x[0]) / (x[-1] - x[0])))[:, None]
    b.add_tube(
        path, swell * np.array([[hw / 2, ht / 2]]), "handle", hint=(0.0, 1.0, 0.0), piece_step=7
    )
    length, blade_h = _u(rng, 0.1, 0.2), _u(rng, 0.02, 0.045)
    thick, power = _u(rng, 0.0015, 0.0025), _u(rng, 2.0, 3.0)
    v_spine = hw * 0.35
    u = np.linspace(0.0, 0.97, 20) * length
    v_edge = v_spine - blade_h + blade_h * (u / length) ** power
    n_side = 6
    sections = _wedge_sections(u, v_edge, np.full_like(u, v_spine), thick, n_side)
    tip = np.array([length, v_spine, 0.0])
    start = sections[0].mean(0)
    grid = np.concatenate(
        [start[None, None].repeat(2 * n_side, 1), sections, tip[None, None].repeat(2 * n_side, 1)]
    )
    pieces = [np.concatenate([sections[i], sections[j]]) for i, j in ((0, 7), (7, 14), (14, 19))]
    pieces.append(np.concatenate([sections[19], tip[None]]))
    edge_cols = {0, 2 * n_side - 2, 2 * n_side - 1}  # the quads touching the edge line
    ids = {n: b.pid(n) for n in ("blade", "edge", "tip")}
    tip_row = 1 + int(np.searchsorted(u, 0.82 * length))

    def part_of(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        out = np.full(len(rows), ids["blade"], dtype=np.int64)
        out[np.isin(cols, list(edge_cols))] = ids["edge"]
        out[rows >= tip_row] = ids["tip"]
        return out

    b.add_grid(grid, part_of, pieces=pieces)
    return b.build()


def _scissors(rng: np.random.Generator) -> PartMesh:
    b = _Builder("scissors")
    opening = math.radians(_u(rng, 5.0, 30.0))
    length, base_w = _u(rng, 0.06, 0.1), _u(rng, 0.012, 0.018)
    thick = _u(rng, 0.0015, 0.0025)
    ring_tube = _u(rng, 0.003, 0.0045)
    shank_len = _u(rng, 0.035, 0.05)
    ring_a, ring_b = _u(rng, 0.014, 0.02), _u(rng, 0.009, 0.013)
    n_side = 4
    for sign in (1.0, -1.0):
        u = np.linspace(-0.008, 0.96 * length, 12)
        half = base_w / 2 * np.clip(1.0 - u / length, 0.0, 1.0) ** 0.7
        edge, spine = (-half, half) if sign > 0 else (half, -half)
        sections = _wedge_sections(u, edge, spine, thick, n_side)
        tip = np.array([length, 0.0, 0.0])
        grid = np.concatenate(
            [
                sections[0].mean(0)[None, None].repeat(2 * n_side, 1),
                sections,
                tip[None, None].repeat(2 * n_side, 1),
            ]
        )
        rot = _rot("z", sign * opening / 2)
        shift = np.array([0.0, 0.0, sign * thick / 2])
        grid = grid @ rot.T + shift
        pieces = [
            np.concatenate([sections[i], sections[j]]) @ rot.T + shift for i, j in ((0, 6), (6, 11))
        ]
        pieces.append(np.concatenate([sections[11], tip[None]]) @ rot.T + shift)
        tip_row = 1 + int(np.searchsorted(u, 0.75 * length))
        ids = (b.pid("blade"), b.pid("tip"))
        b.add_grid(
            grid,
            lambda rows, cols, t=tip_row, i=ids: np.where(rows >= t, i[1], i[0]),
            pieces=pieces,
        )
        # Finger ring and shank behind the pivot, on this blade's level.
        side = sign * (ring_b + ring_tube + 0.002)
        centre = np.array([-shank_len - ring_a, side, sign * thick / 2])
        t = np.linspace(0.0, 2 * np.pi, 28, endpoint=False)
        ring = centre + np.stack([ring_a * np.cos(t), ring_b * np.sin(t), np.zeros_like(t)], 1)
        b.add_tube(ring, (ring_tube, ring_tube), "handle", closed=True, n_phi=10, piece_step=4)
        join = centre + np.array([ring_a * 0.9, -sign * ring_b * 0.3, 0.0])
        s = np.linspace(0.0, 1.0, 5)[:, None]
        path = join * (1 - s) + np.array([0.004, 0.0, sign * thick / 2]) * s
        b.add_tube(path, (0.0035, max(thick, 0.002)), "handle", n_phi=10, piece_step=4)
    pivot = np.array(
        [[0, -thick - 0.001], [0.003, -thick - 0.001], [0.003, thick + 0.001], [0, thick + 0.001]]
    )
    b.add_solid_lathe(pivot, "pivot", n_theta=12, piece_rows=[1, 2])
    return b.build()


def _bag(rng: np.random.Generator) -> PartMesh:
    b = _Builder("bag")
    width, depth, height = _u(rng, 0.25, 0.4), _u(rng, 0.08, 0.15), _u(rng, 0.25, 0.38)
    t = 0.003
    b.add_box((0, 0, t / 2), (width, depth, t), ["bottom"] * 4 + ["bottom", "inner"])
    z_mid, h_wall = t + (height - t) / 2, height - t
    for sy in (-1.0, 1.0):  # long walls at +-y
        faces = ["body"] * 4 + ["body", "opening"]
        faces[2 if sy > 0 else 3] = "inner"
        b.add_box((0, sy * (depth - t) / 2, z_mid), (width, t, h_wall), faces)
    for sx in (-1.0, 1.0):
        faces = ["body"] * 4 + ["body", "opening"]
        faces[0 if sx > 0 else 1] = "inner"
        b.add_box((sx * (width - t) / 2, 0, z_mid), (t, depth - 2 * t, h_wall), faces)
    span, rise = width * _u(rng, 0.18, 0.3), _u(rng, 0.08, 0.14)
    strap_w, strap_t = _u(rng, 0.016, 0.025), _u(rng, 0.002, 0.003)
    a = np.linspace(np.pi, 0.0, 17)
    for sy in (-1.0, 1.0):
        path = np.stack(
            [
                span * np.cos(a),
                np.full_like(a, sy * (depth - t) / 2),
                height - 0.012 + (rise + 0.012) * np.sin(a),
            ],
            1,
        )
        b.add_tube(
            path, (strap_t / 2, strap_w / 2), "handle", hint=(0.0, 1.0, 0.0), n_phi=10, piece_step=4
        )
    return b.build()


def _laptop(rng: np.random.Generator) -> PartMesh:
    b = _Builder("laptop")
    width, depth, base_t = _u(rng, 0.3, 0.38), _u(rng, 0.21, 0.26), _u(rng, 0.015, 0.022)
    b.add_box((0, 0, base_t / 2), (width, depth, base_t), "base")
    key_d = depth * _u(rng, 0.4, 0.5)
    key_w = width * _u(rng, 0.82, 0.9)
    b.add_box(
        (0, depth / 2 - 0.02 - key_d / 2, base_t + 0.0006), (key_w, key_d, 0.0012), "keyboard"
    )
    angle = math.radians(_u(rng, 95.0, 125.0))
    screen_h, screen_t = depth * _u(rng, 0.9, 1.0), _u(rng, 0.005, 0.008)
    axes = np.column_stack(
        [[1.0, 0, 0], [0, -math.cos(angle), math.sin(angle)], [0, math.sin(angle), math.cos(angle)]]
    )
    b.add_cuboid(
        (-width / 2, depth / 2, base_t),
        axes,
        (width, screen_h, screen_t),
        ["lid"] * 4 + ["screen", "lid"],
    )
    return b.build()


def _door(rng: np.random.Generator) -> PartMesh:
    b = _Builder("door")
    width, height, thick = _u(rng, 0.75, 0.92), _u(rng, 1.95, 2.1), _u(rng, 0.035, 0.045)
    jamb, frame_d = _u(rng, 0.05, 0.08), _u(rng, 0.09, 0.12)
    gap = 0.004
    b.add_box((0, 0, gap + height / 2), (width, thick, height), "panel")
    for sx in (-1.0, 1.0):
        b.add_box(
            (sx * (width / 2 + gap + jamb / 2), 0, (height + gap + jamb) / 2),
            (jamb, frame_d, height + gap + jamb),
            "frame",
        )
    b.add_box(
        (0, 0, height + gap + jamb / 2 + gap / 2), (width + 2 * gap, frame_d, jamb - gap), "frame"
    )
    hx, hz = width / 2 - _u(rng, 0.055, 0.075), _u(rng, 0.95, 1.05)
    rose_r, lever_len, lever_r = _u(rng, 0.025, 0.03), _u(rng, 0.1, 0.14), _u(rng, 0.009, 0.011)
    for sy in (-1.0, 1.0):
        rose = np.array(
            [[0, -0.002], [rose_r, -0.002], [rose_r, 0.006], [rose_r - 0.004, 0.01], [0, 0.01]]
        )
        rot = _rot("x", -sy * np.pi / 2)  # the rose's axis (z) along +-y
        b.add_solid_lathe(
            rose,
            "handle",
            n_theta=20,
            piece_rows=[1, 2, 3],
            transform=(rot, np.array([hx, sy * thick / 2, hz])),
        )
        s = np.linspace(0.0, 1.0, 10)
        out = sy * (thick / 2 + 0.01 + 0.05 * np.sin(np.clip(s / 0.35, 0, 1) * np.pi / 2))
        x = hx - lever_len * np.clip((s - 0.3) / 0.7, 0.0, 1.0)
        path = np.stack([x, out, np.full_like(s, hz)], 1)
        path[0, 1] = sy * thick / 2
        b.add_tube(path, (lever_r, lever_r), "handle", hint=(0.0, 0.0, 1.0), n_phi=12, piece_step=2)
    return b.build()


def _faucet(rng: np.random.Generator) -> PartMesh:
    b = _Builder("faucet")
    r_base, base_h = _u(rng, 0.025, 0.035), _u(rng, 0.01, 0.015)
    r_col, col_h = _u(rng, 0.012, 0.018), _u(rng, 0.12, 0.2)
    base = np.array(
        [[0, 0], [r_base, 0], [r_base, base_h * 0.7], [r_base * 0.8, base_h], [0, base_h]]
    )
    b.add_solid_lathe(base, "base", n_theta=32, piece_rows=[1, 2, 3])
    col = np.array([[0, base_h - 0.002], [r_col, base_h - 0.002], [r_col, col_h], [0, col_h]])
    b.add_solid_lathe(col, "column", n_theta=24, piece_rows=[1, 2])
    arc_r = _u(rng, 0.05, 0.09)
    a = np.linspace(np.pi, _u(rng, -0.5, -0.2), 24)
    path = np.stack(
        [arc_r + arc_r * np.cos(a), np.zeros_like(a), col_h - 0.015 + arc_r * np.sin(a)], 1
    )
    path[0, 2] = col_h - 0.02
    r_spout = _u(rng, 0.008, 0.012)
    b.add_tube(path, (r_spout, r_spout), "spout", hint=(0.0, 1.0, 0.0), n_phi=14, piece_step=3)
    z_h = col_h * _u(rng, 0.55, 0.75)
    lever, r_lever = _u(rng, 0.05, 0.08), _u(rng, 0.005, 0.007)
    s = np.linspace(0.0, 1.0, 8)
    path = np.stack([-lever * 0.5 * s**1.5, r_col * 0.5 + (lever * 0.8) * s, z_h + 0.015 * s], 1)
    b.add_tube(
        path, (r_lever, r_lever * 1.4), "handle", hint=(0.0, 0.0, 1.0), n_phi=12, piece_step=3
    )
    knob = np.array([[0, 0], [r_lever * 2.2, 0], [r_lever * 2.2, 0.016], [0, 0.016]])
    b.add_solid_lathe(
        knob,
        "handle",
        n_theta=16,
        piece_rows=[1, 2],
        transform=(_rot("x", -np.pi / 2), np.array([0.0, r_col * 0.6, z_h])),
    )
    return b.build()


def _chair(rng: np.random.Generator) -> PartMesh:
    b = _Builder("chair")
    width, depth, seat_t = _u(rng, 0.4, 0.5), _u(rng, 0.4, 0.48), _u(rng, 0.03, 0.05)
    seat_z, leg = _u(rng, 0.42, 0.48), _u(rng, 0.03, 0.045)
    b.add_box((0, 0, seat_z - seat_t / 2), (width, depth, seat_t), "seat")
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.add_box(
                (
                    sx * (width / 2 - 0.02 - leg / 2),
                    sy * (depth / 2 - 0.02 - leg / 2),
                    (seat_z - seat_t) / 2 + 0.0005,
                ),
                (leg, leg, seat_z - seat_t + 0.001),
                "leg",
            )
    back_h, back_t = _u(rng, 0.35, 0.5), _u(rng, 0.02, 0.04)
    tilt = math.radians(_u(rng, 0.0, 12.0))
    axes = np.column_stack(
        [[1.0, 0, 0], [0, math.sin(tilt), math.cos(tilt)], [0, -math.cos(tilt), math.sin(tilt)]]
    )
    b.add_cuboid((-width / 2, depth / 2, seat_z - 0.005), axes, (width, back_h, back_t), "back")
    return b.build()


def _table(rng: np.random.Generator) -> PartMesh:
    b = _Builder("table")
    width, depth, top_t = _u(rng, 0.8, 1.6), _u(rng, 0.6, 0.9), _u(rng, 0.025, 0.045)
    height, leg = _u(rng, 0.7, 0.78), _u(rng, 0.04, 0.07)
    b.add_box(
        (0, 0, height - top_t / 2), (width, depth, top_t), ["edge"] * 4 + ["underside", "top"]
    )
    inset = _u(rng, 0.03, 0.08)
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.add_box(
                (
                    sx * (width / 2 - inset - leg / 2),
                    sy * (depth / 2 - inset - leg / 2),
                    (height - top_t) / 2 + 0.0005,
                ),
                (leg, leg, height - top_t + 0.001),
                "leg",
            )
    return b.build()


def _bed(rng: np.random.Generator) -> PartMesh:
    b = _Builder("bed")
    width, length = _u(rng, 0.9, 1.8), _u(rng, 1.9, 2.1)
    leg_h, frame_t, mat_t = _u(rng, 0.1, 0.2), _u(rng, 0.1, 0.2), _u(rng, 0.15, 0.25)
    z_frame = leg_h + frame_t / 2
    b.add_box((0, 0, z_frame), (width, length, frame_t), "frame")
    b.add_box(
        (0, 0, leg_h + frame_t + mat_t / 2 - 0.001),
        (width - 0.04, length - 0.04, mat_t),
        ["mattress_side"] * 4 + ["mattress_side", "mattress"],
    )
    head_h = _u(rng, 0.5, 0.9)
    b.add_box((0, -length / 2 - 0.025, head_h / 2), (width + 0.04, 0.05, head_h), "headboard")
    for sx in (-1.0, 1.0):
        for sy in (-1.0, 1.0):
            b.add_box(
                (sx * (width / 2 - 0.05), sy * (length / 2 - 0.05), leg_h / 2 + 0.0005),
                (0.06, 0.06, leg_h + 0.001),
                "leg",
            )
    return b.build()


def _hat(rng: np.random.Generator) -> PartMesh:
    b = _Builder("hat")
    r_crown, crown_h = _u(rng, 0.085, 0.1), _u(rng, 0.08, 0.13)
    r_brim, brim_t = r_crown + _u(rng, 0.03, 0.08), _u(rng, 0.003, 0.006)
    dome = _u(rng, 0.01, 0.03)
    s = np.linspace(0.0, 1.0, 8)
    top = np.stack([r_crown * 0.85 * np.sin(s * np.pi / 2), dome * (1 - np.cos(s * np.pi / 2))], 1)
    side = np.stack([r_crown * (0.85 + 0.15 * s[1:]), dome + (crown_h - dome) * s[1:]], 1)
    outer = np.concatenate([top, side])
    rot, trans = _rot("x", np.pi), np.array([0.0, 0.0, crown_h])
    b.add_vessel(
        outer,
        0.003,
        n_bottom=0,
        rim_band=0.0,
        n_bands=3,
        transform=(rot, trans),
        parts={"body": "crown", "bottom": "crown", "rim": "crown"},
    )
    ring = np.array(
        [[r_crown - 0.004, 0.0], [r_brim, 0.0], [r_brim, brim_t], [r_crown - 0.004, brim_t]]
    )
    points = _lathe_points(ring, 48)
    pieces = [np.concatenate([_ring(r, z, 24) for r, z in ring])]
    b.add_grid(points, "brim", wrap_rows=True, pieces=pieces)
    return b.build()


def _earphone(rng: np.random.Generator) -> PartMesh:
    b = _Builder("earphone")
    arc_r, band_w, band_t = _u(rng, 0.075, 0.095), _u(rng, 0.015, 0.025), _u(rng, 0.006, 0.01)
    cup_r, cup_t = _u(rng, 0.035, 0.045), _u(rng, 0.025, 0.035)
    a = np.linspace(np.pi, 0.0, 21)
    x_end = arc_r
    path = np.stack([arc_r * np.cos(a), np.zeros_like(a), cup_r + arc_r * np.sin(a)], 1)
    b.add_tube(
        path, (band_w / 2, band_t / 2), "headband", hint=(0.0, 1.0, 0.0), n_phi=10, piece_step=3
    )
    for sx in (-1.0, 1.0):
        cup = np.array([[0, 0], [cup_r, 0], [cup_r, cup_t * 0.8], [cup_r * 0.8, cup_t], [0, cup_t]])
        # The cup's axis (z) points outward along +-x; its open face (cushion) faces inward.
        rot = _rot("y", sx * np.pi / 2)
        centre = np.array([sx * (x_end - 0.004), 0.0, cup_r])
        b.add_solid_lathe(cup, "earcup", n_theta=28, piece_rows=[1, 2, 3], transform=(rot, centre))
        cushion_r = _u(rng, 0.007, 0.01)
        t = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
        loop = np.stack(
            [cup_r - cushion_r + cushion_r * np.cos(t), -cushion_r * 0.6 + cushion_r * np.sin(t)], 1
        )
        points = _lathe_points(loop, 28) @ rot.T + centre
        pieces = [points.reshape(-1, 3)]
        b.add_grid(points, "cushion", wrap_rows=True, pieces=pieces)
    return b.build()


def _keyboard(rng: np.random.Generator) -> PartMesh:
    b = _Builder("keyboard")
    width, depth, base_t = _u(rng, 0.35, 0.45), _u(rng, 0.12, 0.16), _u(rng, 0.015, 0.025)
    b.add_box((0, 0, base_t / 2), (width, depth, base_t), "base")
    pitch = _u(rng, 0.018, 0.02)
    cols, rows = int((width - 0.02) // pitch), min(6, int((depth - 0.015) // pitch))
    cap, key_h = pitch * 0.82, _u(rng, 0.005, 0.009)
    x0, y0 = -(cols - 1) * pitch / 2, -(rows - 1) * pitch / 2
    for i in range(rows):
        for j in range(cols):
            b.add_box(
                (x0 + j * pitch, y0 + i * pitch, base_t + key_h / 2 - 0.0005),
                (cap, cap, key_h + 0.001),
                "key",
            )
    # One slab for all keys keeps the collision model small.
    key_pieces = b.pieces[1:]
    b.pieces = [*b.pieces[:1], np.concatenate(key_pieces)]
    return b.build()


def _display(rng: np.random.Generator) -> PartMesh:
    b = _Builder("display")
    width = _u(rng, 0.45, 0.65)
    height, thick = width * _u(rng, 0.55, 0.65), _u(rng, 0.02, 0.04)
    base_w, base_d, base_t = width * _u(rng, 0.35, 0.5), _u(rng, 0.15, 0.22), 0.012
    neck_h = _u(rng, 0.08, 0.15)
    b.add_box((0, 0, base_t / 2), (base_w, base_d, base_t), "base")
    b.add_box((0, 0.01, base_t + neck_h / 2 + 0.02), (0.06, 0.025, neck_h + 0.04), "stand")
    bezel = _u(rng, 0.008, 0.02)
    z0 = base_t + neck_h
    b.add_box((0, -0.01, z0 + height / 2), (width, thick, height), "frame")
    b.add_box(
        (0, -0.01 - thick / 2 - 0.0005, z0 + height / 2),
        (width - 2 * bezel, 0.002, height - 2 * bezel),
        ["screen"] * 2 + ["screen", "frame"] + ["screen"] * 2,
    )
    return b.build()


PART_NAMES: dict[str, tuple[str, ...]] = {
    "mug": ("body", "handle", "rim", "bottom", "inner"),
    "cup": ("body", "rim", "bottom", "inner"),
    "bowl": ("body", "rim", "bottom", "inner"),
    "bottle": ("body", "shoulder", "neck", "cap", "bottom"),
    "knife": ("handle", "blade", "edge", "tip"),
    "scissors": ("handle", "blade", "tip", "pivot"),
    "pan": ("body", "handle", "rim", "bottom", "inner"),
    "ladle": ("body", "handle", "rim", "inner"),
    "fruit": ("body", "stem"),
    "vase": ("body", "neck", "rim", "bottom", "inner"),
    "bag": ("body", "handle", "opening", "inner", "bottom"),
    "laptop": ("base", "keyboard", "screen", "lid"),
    "door": ("panel", "handle", "frame"),
    "faucet": ("base", "column", "spout", "handle"),
    "chair": ("seat", "back", "leg"),
    "table": ("top", "edge", "underside", "leg"),
    "hat": ("crown", "brim", "inner"),
    "earphone": ("headband", "earcup", "cushion"),
    "keyboard": ("base", "key"),
    "display": ("screen", "frame", "stand", "base"),
    "trashcan": ("body", "rim", "bottom", "inner"),
    "bed": ("mattress", "mattress_side", "frame", "headboard", "leg"),
}

_MAKERS: dict[str, Callable[[np.random.Generator], PartMesh]] = {
    "mug": _mug,
    "cup": lambda rng: _mug(rng, with_handle=False),
    "bowl": _bowl,
    "bottle": _bottle,
    "knife": _knife,
    "scissors": _scissors,
    "pan": _pan,
    "ladle": _ladle,
    "fruit": _fruit,
    "vase": _vase,
    "bag": _bag,
    "laptop": _laptop,
    "door": _door,
    "faucet": _faucet,
    "chair": _chair,
    "table": _table,
    "hat": _hat,
    "earphone": _earphone,
    "keyboard": _keyboard,
    "display": _display,
    "trashcan": _trashcan,
    "bed": _bed,
}

CATEGORIES: tuple[str, ...] = tuple(_MAKERS)


def make_shape(category: str, rng: np.random.Generator) -> PartMesh:
    """A random instance of ``category`` at real-world size (parameters drawn from ``rng``)."""
    maker = _MAKERS.get(category)
    if maker is None:
        raise ValueError(f"unknown shape category {category!r}; choose one of {list(CATEGORIES)}")
    return maker(rng)
