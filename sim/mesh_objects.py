"""Bring your own object: a mesh file as a simulated object, with collision hulls and ground truth.

A :class:`MeshObjectSpec` names the mesh and how to simulate it::

    MeshObjectSpec("my_mug.obj", labels="my_mug.yaml", scale=0.001, mass=0.3)

- ``mesh``: a Wavefront OBJ, an STL (binary or ASCII), a URDF with one visual and one collision
  mesh (its mass, its ``<contact>`` lateral friction and the meshes' ``scale`` are read), or a
  region-definition YAML whose ``source`` names the mesh files
  (:mod:`voxafford_core.data.real_meshes`, the format of the held-out real meshes).
- ``labels`` (optional): where the affordance regions lie, in the mesh frame. Either a
  region-definition YAML in the held-out real meshes' format (``source`` may be left out; its
  ``scale`` and ``rotate`` then define the object frame from the mesh file), or one value per
  mesh vertex (``.npy``, or ``.txt`` with one number a line; non-zero: in the region). Without
  labels the whole surface is the region: any grasp counts.
- ``scale``, ``mass``, ``lateral_friction``: metres per mesh unit (after the labels' own scale),
  kg, and the object's friction coefficient.

Collision comes from a convex decomposition of the mesh, PyBullet's VHACD (``"vhacd"``, the
default), CoACD (``"coacd"``, where the ``coacd`` package is installed) or the single convex hull
(``"hull"``, for convex objects), cached under ``$VOXAFFORD_CACHE/collision/`` by a hash of the
mesh and the method's settings, so a mesh is decomposed once.

The region a pick must take (:func:`pick_affordances`): the handle where the definition names
handle affordances (a mug, a pan, a knife); otherwise the union of ``grasp`` and ``wrap_grasp``
(a bottle by its neck or body, a bowl by its rim or wall). Loading fails with a
:class:`MeshObjectError` that says what to do for a mesh that is missing, empty, non-manifold or
too large for the Panda's 8 cm stroke (with the scale that would fit).

The object's colour, which the simulated RGB-D cameras see, is its OBJ material's
(:func:`obj_colour`: the MTL's diffuse ``Kd`` times the mean of its ``map_Kd`` texture, over
the faces that make the object), else :data:`DEFAULT_COLOUR`.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import math
import os
import struct
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.objects import SimMesh

__all__ = [
    "DECOMPOSITIONS",
    "GRIPPER_STROKE",
    "MAX_GRASP_WIDTH",
    "MeshObject",
    "MeshObjectError",
    "MeshObjectSpec",
    "decompose",
    "load_mesh_object",
    "narrowest_region_width",
    "pick_affordances",
    "read_mesh_file",
    "read_urdf",
]

GRIPPER_STROKE = 0.08
"""The Panda's finger stroke (m), both fingers open."""

MAX_GRASP_WIDTH = 0.072
"""The widest region a pick may close on (m): the stroke less 4 mm of clearance per finger."""

DECOMPOSITIONS = ("vhacd", "coacd", "hull")

NON_MANIFOLD_LIMIT = 0.005
"""Largest fraction of edges shared by more than two triangles that a mesh may have."""

SURFACE_SAMPLES = 20000
DEFAULT_MASS = 0.2
DEFAULT_COLOUR = (0.7, 0.7, 0.7)
"""RGB in [0, 1] of an object whose mesh names no material (an STL, an OBJ without MTL)."""


class MeshObjectError(ValueError):
    """A mesh that cannot be simulated as given; the message says what to change."""


@dataclass
class MeshObjectSpec:
    """A user's object: the mesh, its labels and how to simulate it (see the module docstring)."""

    mesh: str
    labels: str = ""
    scale: float | tuple[float, float, float] = 1.0
    mass: float = 0.0  # kg; 0: the URDF's, else 0.2
    lateral_friction: float = 0.0  # 0: the URDF's, else the world's
    name: str = ""  # what queries call it; empty: the labels' category, else the file's stem
    decomposition: str = "vhacd"
    check_gripper: bool = True  # refuse a region wider than the stroke

    def __post_init__(self) -> None:
        if not str(self.mesh).strip():
            raise MeshObjectError("no mesh file given: set object_mesh to an OBJ, STL or URDF")
        scale = np.broadcast_to(np.asarray(self.scale, dtype=np.float64), (3,))
        if not np.all(np.isfinite(scale)) or not np.all(scale > 0):
            raise MeshObjectError(f"scale must be positive, got {self.scale!r}")
        if not (math.isfinite(self.mass) and self.mass >= 0):
            raise MeshObjectError(f"mass must be >= 0 kg (0: default), got {self.mass}")
        if not (math.isfinite(self.lateral_friction) and self.lateral_friction >= 0):
            raise MeshObjectError(
                f"friction must be >= 0 (0: default), got {self.lateral_friction}"
            )
        if self.decomposition not in DECOMPOSITIONS:
            raise MeshObjectError(
                f"unknown decomposition {self.decomposition!r}; choose one of "
                f"{list(DECOMPOSITIONS)}"
            )

    def scale_vector(self) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.scale, dtype=np.float64), (3,)).copy()


@dataclass
class MeshObject:
    """A loaded mesh object in its resting frame (footprint centred on the origin, on z = 0).

    ``mesh`` has the visual triangles and the convex collision pieces; ``surface_points (S, 3)``
    are area-uniform samples in that frame with ``surface_region (S,)`` bool, the region a pick
    must take (:func:`pick_affordances`); ``affordance_regions`` holds every labelled affordance's
    ``(S,)`` mask. ``notes`` says what loading changed (a scale for the stroke, the URDF's mass).
    """

    name: str
    category: str
    mesh: SimMesh
    surface_points: np.ndarray
    surface_region: np.ndarray
    affordance_regions: dict[str, np.ndarray]
    pick_affordances: tuple[str, ...]
    handle: bool  # the pick region is a handle (a mug's, a pan's)
    mass: float
    lateral_friction: float | None
    source: str
    hulls: int
    notes: list[str] = field(default_factory=list)
    colour: tuple[float, float, float] = DEFAULT_COLOUR  # RGB in [0, 1], what cameras see


# ---------------------------------------------------------------------------------------------
# Mesh files


@functools.lru_cache(maxsize=64)
def _texture_mean(path: Path) -> np.ndarray | None:
    """The mean RGB in [0, 1] of an image file, None where it does not load (kept per path:
    a scanned object's texture takes a second to decode, and resets load it again)."""
    from matplotlib import image

    try:
        pixels = np.asarray(image.imread(path))
    except Exception:  # a missing or unreadable texture: the material's Kd alone
        return None
    if pixels.ndim == 2:
        pixels = np.repeat(pixels[..., None], 3, axis=2)
    if pixels.ndim != 3 or pixels.shape[2] < 3 or pixels.size == 0:
        return None
    rgb = pixels[..., :3].reshape(-1, 3).astype(np.float64)
    if pixels.dtype.kind in "iu":
        rgb /= np.iinfo(pixels.dtype).max
    return rgb.mean(axis=0)


def _material_colours(mtl: Path) -> dict[str, np.ndarray]:
    """Material name -> diffuse RGB in [0, 1] of an MTL file: ``Kd`` (1 where absent) times the
    mean of its ``map_Kd`` texture where that loads."""
    colours: dict[str, np.ndarray] = {}
    name, kd, texture = None, None, None

    def close() -> None:
        if name is None:
            return
        colour = np.asarray(kd if kd is not None else (1.0, 1.0, 1.0), dtype=np.float64)
        if texture is not None:
            mean = _texture_mean(mtl.parent / texture)
            if mean is not None:
                colour = colour * mean
        colours[name] = np.clip(colour, 0.0, 1.0)

    for line in mtl.read_text(encoding="utf-8", errors="replace").splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "newmtl":
            close()
            name, kd, texture = " ".join(words[1:]), None, None
        elif words[0] == "Kd" and len(words) >= 4:
            with contextlib.suppress(ValueError):
                kd = [float(w) for w in words[1:4]]
        elif words[0] == "map_Kd" and len(words) >= 2:
            texture = words[-1]  # options (-s, -o ...) come before the file name
    close()
    return colours


def obj_colour(
    path: str | Path,
    groups: list[str] | None = None,
    exclude_groups: list[str] | None = None,
) -> tuple[float, float, float] | None:
    """The colour an OBJ file's materials give it: the diffuse colour (:func:`_material_colours`)
    of the material of each face, averaged over the faces of ``groups`` (``o`` / ``g`` names;
    None: every face) but those of ``exclude_groups``. None where the file names no material
    library, or none of its materials is found.
    """
    path = Path(path)
    materials: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    group, material = "", None
    try:
        lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return None
    for line in lines:
        if line.startswith("f "):
            if material is not None:
                if (groups is None or group in groups) and group not in (exclude_groups or ()):
                    counts[material] = counts.get(material, 0) + 1
        elif line.startswith(("o ", "g ")):
            group = line[2:].strip()
        elif line.startswith("usemtl"):
            material = line[6:].strip()
        elif line.startswith("mtllib"):
            for name in line[6:].split():
                mtl = path.parent / name
                if mtl.is_file():
                    materials.update(_material_colours(mtl))
    known = {m: n for m, n in counts.items() if m in materials}
    if not known:
        return None
    total = sum(known.values())
    mean = sum(materials[m] * n for m, n in known.items()) / total
    return tuple(round(float(c), 4) for c in mean)  # type: ignore[return-value]


def _definition_colour(definition) -> tuple[float, float, float] | None:
    """The colour of a region definition's mesh files (:func:`obj_colour`, each over the
    definition's groups of it), the mean over the files that give one."""
    from voxafford_core.data import real_meshes

    found = []
    for entry in definition.files:
        try:
            path = real_meshes.resolve_source(definition.package, entry["path"])
        except FileNotFoundError:
            continue
        colour = obj_colour(path, entry.get("groups"), entry.get("exclude_groups"))
        if colour is not None:
            found.append(colour)
    if not found:
        return None
    return tuple(round(float(c), 4) for c in np.mean(found, axis=0))  # type: ignore[return-value]


def _read_stl(path: Path) -> tuple[np.ndarray, np.ndarray]:
    data = path.read_bytes()
    if len(data) >= 84:
        (count,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * count == len(data):  # binary
            rec = np.frombuffer(data, dtype=np.uint8, offset=84, count=50 * count).reshape(
                count, 50
            )
            tri = rec[:, 12:48].copy().view("<f4").reshape(count, 3, 3).astype(np.float64)
            return tri.reshape(-1, 3), np.arange(3 * count, dtype=np.int64).reshape(count, 3)
    text = data.decode("ascii", errors="replace")
    if not text.lstrip().lower().startswith("solid"):
        raise MeshObjectError(f"{path} is neither a binary nor an ASCII STL file")
    verts = [
        [float(x) for x in line.split()[1:4]]
        for line in text.splitlines()
        if line.strip().lower().startswith("vertex")
    ]
    if len(verts) % 3:
        raise MeshObjectError(f"{path}: {len(verts)} vertices do not make whole triangles")
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    return v, np.arange(len(v), dtype=np.int64).reshape(-1, 3)


def read_mesh_file(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """An OBJ or STL file as ``(vertices (V, 3), faces (F, 3) int64, face groups (F,))``.

    Raises :class:`MeshObjectError` (a ``ValueError``) for a missing, unreadable or empty file.
    """
    from voxafford_core.data.real_meshes import read_obj

    path = Path(path).expanduser()
    if not path.is_file():
        raise MeshObjectError(f"mesh file {path} does not exist; give an OBJ, STL or URDF path")
    suffix = path.suffix.lower()
    try:
        if suffix == ".obj":
            vertices, faces, groups = read_obj(path)
        elif suffix == ".stl":
            vertices, faces = _read_stl(path)
            groups = [""] * len(faces)
        else:
            raise MeshObjectError(
                f"{path}: unsupported mesh format {suffix!r}; use OBJ or STL (or a URDF)"
            )
    except MeshObjectError:
        raise
    except (ValueError, OSError, UnicodeDecodeError, struct.error) as exc:
        if "no faces" in str(exc):
            raise MeshObjectError(f"mesh {path} is empty: it has no triangles") from exc
        raise MeshObjectError(f"mesh {path} could not be read: {exc}") from exc
    if len(faces) == 0 or len(vertices) == 0:
        raise MeshObjectError(f"mesh {path} is empty: it has no triangles")
    if not np.all(np.isfinite(vertices)):
        raise MeshObjectError(f"mesh {path} has non-finite vertex coordinates")
    return vertices, faces, groups


@dataclass
class UrdfObject:
    """What a one-link URDF says about its object."""

    visual: Path
    visual_scale: np.ndarray
    collision: Path
    collision_scale: np.ndarray
    mass: float | None
    lateral_friction: float | None


def _mesh_element(link: ET.Element, kind: str, urdf: Path) -> tuple[Path, np.ndarray]:
    meshes = [el for el in link.findall(f"{kind}/geometry/mesh")]
    others = [g for g in link.findall(f"{kind}/geometry/*") if g.tag != "mesh"]
    if len(meshes) != 1 or others:
        raise MeshObjectError(
            f"{urdf}: link {link.get('name')!r} needs exactly one {kind} mesh, found "
            f"{len(meshes)} mesh(es) and {len(others)} other geometries; give the mesh file itself"
        )
    filename = meshes[0].get("filename", "")
    for prefix in ("package://", "file://"):
        if filename.startswith(prefix):
            filename = filename[len(prefix) :]
    path = Path(filename)
    if not path.is_absolute():
        candidates = [urdf.parent / path, urdf.parent / Path(*path.parts[1:])]
        path = next((c for c in candidates if c.is_file()), candidates[0])
    scale = np.ones(3)
    if meshes[0].get("scale"):
        scale = np.broadcast_to(np.asarray(meshes[0].get("scale").split(), float), (3,)).copy()
    return path, scale


def read_urdf(path: str | Path) -> UrdfObject:
    """The visual and collision meshes, mass and friction of a URDF with one such link."""
    path = Path(path).expanduser()
    if not path.is_file():
        raise MeshObjectError(f"URDF file {path} does not exist")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise MeshObjectError(f"{path} is not valid XML: {exc}") from exc
    links = [link for link in root.findall("link") if link.find("visual") is not None]
    if len(links) != 1:
        raise MeshObjectError(
            f"{path} has {len(links)} links with a visual; only single-link objects are "
            "supported (one visual and one collision mesh)"
        )
    link = links[0]
    visual, visual_scale = _mesh_element(link, "visual", path)
    collision, collision_scale = _mesh_element(link, "collision", path)
    mass_el = link.find("inertial/mass")
    mass = float(mass_el.get("value")) if mass_el is not None and mass_el.get("value") else None
    friction_el = link.find("contact/lateral_friction")
    friction = (
        float(friction_el.get("value"))
        if friction_el is not None and friction_el.get("value")
        else None
    )
    return UrdfObject(visual, visual_scale, collision, collision_scale, mass, friction)


def weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices (OBJ files split them at texture seams) and drop degenerate
    triangles: ``(vertices (V', 3), faces (F', 3))``."""
    extent = float(np.ptp(vertices, axis=0).max()) or 1.0
    keys = np.round(vertices / (extent * 1e-7)).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    f = inverse.reshape(-1)[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return vertices[first], f[keep]


def check_mesh(vertices: np.ndarray, faces: np.ndarray, where: str) -> None:
    """Raise :class:`MeshObjectError` for an empty (no area) or non-manifold mesh (more than
    :data:`NON_MANIFOLD_LIMIT` of its edges shared by three or more triangles)."""
    if len(faces) == 0:
        raise MeshObjectError(f"mesh {where} is empty: it has no triangles")
    v, f = weld(vertices, faces)
    tri = v[f] if len(f) else np.zeros((0, 3, 3))
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if len(f) == 0 or not area.sum() > 0:
        raise MeshObjectError(f"mesh {where} is empty: every triangle has zero area")
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    bad = int((counts > 2).sum())
    if bad > NON_MANIFOLD_LIMIT * len(counts):
        raise MeshObjectError(
            f"mesh {where} is non-manifold: {bad} of its {len(counts)} edges are shared by three "
            "or more triangles (overlapping or duplicated surfaces); repair it (remove duplicate "
            "faces, make it manifold) and export it again"
        )


# ---------------------------------------------------------------------------------------------
# Convex decomposition


def collision_cache_dir() -> Path:
    """``$VOXAFFORD_CACHE/collision`` (default ``~/.cache/voxafford/collision``)."""
    root = os.environ.get("VOXAFFORD_CACHE") or str(Path.home() / ".cache" / "voxafford")
    return Path(root) / "collision"


_VHACD_SETTINGS = {"resolution": 200000, "maxNumVerticesPerCH": 64, "concavity": 0.0025}
_COACD_SETTINGS = {"threshold": 0.05}


@contextlib.contextmanager
def _quiet_stdout():
    """Silence a C library's prints to file descriptor 1 (VHACD logs every step there)."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                os.dup2(fd, 1)
    finally:
        os.close(fd)


def _write_obj(path: Path, pieces: list[tuple[np.ndarray, np.ndarray]]) -> None:
    lines, offset = [], 1
    for k, (v, f) in enumerate(pieces):
        lines.append(f"o hull{k}")
        lines += [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in v]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in f]
        offset += len(v)
    path.write_text("\n".join(lines) + "\n")


def _read_pieces(path: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """An OBJ of one object per convex piece (VHACD's output and the cache's format)."""
    pieces: list[tuple[list, list]] = []
    verts: list[list[float]] = []
    for line in path.read_text().splitlines():
        if line.startswith("o ") or (line.startswith("v ") and not pieces):
            pieces.append(([], []))
            if line.startswith("o "):
                continue
        if line.startswith("v "):
            xyz = [float(x) for x in line.split()[1:4]]
            verts.append(xyz)
            pieces[-1][0].append(len(verts) - 1)
        elif line.startswith("f "):
            pieces[-1][1].append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    all_v = np.asarray(verts, dtype=np.float64)
    out = []
    for vidx, faces in pieces:
        if len(vidx) < 4:
            continue
        base = vidx[0]
        f = np.asarray(faces, dtype=np.int64).reshape(-1, 3) - base
        out.append((all_v[vidx], f))
    return out


def _vhacd(vertices: np.ndarray, faces: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    import pybullet as p

    with tempfile.TemporaryDirectory(prefix="voxafford_vhacd_") as tmp:
        src, out, log = Path(tmp, "in.obj"), Path(tmp, "out.obj"), Path(tmp, "log.txt")
        _write_obj(src, [(vertices, faces)])
        with _quiet_stdout():
            p.vhacd(str(src), str(out), str(log), **_VHACD_SETTINGS)
        if not out.is_file():
            raise MeshObjectError("VHACD produced no decomposition; try decomposition 'hull'")
        return _read_pieces(out)


def _coacd(vertices: np.ndarray, faces: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    try:
        import coacd
    except ImportError as exc:
        raise MeshObjectError(
            "decomposition 'coacd' needs the coacd package (pip install coacd); or use 'vhacd'"
        ) from exc
    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(vertices, faces), **_COACD_SETTINGS)
    return [(np.asarray(v, np.float64), np.asarray(f, np.int64)) for v, f in parts]


def decompose(
    vertices: np.ndarray,
    faces: np.ndarray,
    method: str = "vhacd",
    cache_dir: str | Path | None = None,
) -> tuple[list[tuple[np.ndarray, np.ndarray]], bool]:
    """Convex pieces ``[(vertices (M, 3), faces (K, 3))]`` of a mesh, and whether they came from
    the cache (``cache_dir``, default :func:`collision_cache_dir`), keyed by the mesh's hash and
    the method's settings."""
    if method not in DECOMPOSITIONS:
        raise MeshObjectError(f"unknown decomposition {method!r}; choose one of {DECOMPOSITIONS}")
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if method == "hull":
        return [(vertices, np.zeros((0, 3), np.int64))], False
    settings = _VHACD_SETTINGS if method == "vhacd" else _COACD_SETTINGS
    digest = hashlib.sha256()
    digest.update(vertices.tobytes())
    digest.update(faces.tobytes())
    digest.update(f"{method}:{sorted(settings.items())}".encode())
    cache = Path(cache_dir) if cache_dir is not None else collision_cache_dir()
    path = cache / f"{method}_{digest.hexdigest()[:24]}.obj"
    if path.is_file():
        pieces = _read_pieces(path)
        if pieces:
            return pieces, True
    pieces = _vhacd(vertices, faces) if method == "vhacd" else _coacd(vertices, faces)
    if not pieces:
        raise MeshObjectError(f"the {method} decomposition is empty; try decomposition 'hull'")
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    _write_obj(tmp, pieces)
    os.replace(tmp, path)  # atomic: concurrent loaders never read half a file
    return pieces, False


# ---------------------------------------------------------------------------------------------
# Regions


def pick_affordances(definition) -> tuple[str, ...]:
    """The affordances whose union a pick of this object must take (see the module docstring)."""
    affs = tuple(definition.affordances)
    handle = tuple(a for a in ("grasp", "lift") if a in definition.handle_affordances)
    if handle:
        return handle[:1]
    chosen = tuple(a for a in ("grasp", "wrap_grasp") if a in affs)
    return chosen or affs


def narrowest_region_width(points: np.ndarray, region: np.ndarray, cell: float = 0.01) -> float:
    """The narrowest horizontal width (m) of the region's most graspable piece.

    The region's points ``(S, 3)`` where ``region (S,)`` are split into connected pieces
    (``cell``-sized voxels touching); each piece's width is its smallest extent over horizontal
    closing directions (5° steps), the width two fingers closing horizontally must span. A pot
    with two handles is as graspable as one of them."""
    pts = np.asarray(points, dtype=np.float64)[np.asarray(region, dtype=bool)]
    if len(pts) == 0:
        return float("inf")
    keys = np.floor(pts / cell).astype(np.int64)
    cells, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    index = {tuple(c): i for i, c in enumerate(cells)}
    label = -np.ones(len(cells), dtype=np.int64)
    offsets = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
    n = 0
    for start in range(len(cells)):
        if label[start] >= 0:
            continue
        label[start] = n
        stack = [start]
        while stack:
            i = stack.pop()
            x, y, z = cells[i]
            for dx, dy, dz in offsets:
                j = index.get((x + dx, y + dy, z + dz))
                if j is not None and label[j] < 0:
                    label[j] = n
                    stack.append(j)
        n += 1
    angles = np.radians(np.arange(0.0, 180.0, 5.0))
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    best = float("inf")
    point_label = label[inverse]
    for k in range(n):
        piece = pts[point_label == k, :2]
        if len(piece) < 20 and n > 1:
            continue  # a few stray points are not a place to grasp
        proj = piece @ dirs.T
        best = min(best, float((proj.max(axis=0) - proj.min(axis=0)).min()))
    return best


def _labels_definition(labels: Path, mesh_path: Path | None):
    """A region definition from a labels YAML; ``source`` defaults to the mesh file."""
    import yaml

    from voxafford_core.data import real_meshes

    if not labels.is_file():
        raise MeshObjectError(f"labels file {labels} does not exist")
    try:
        raw = yaml.safe_load(labels.read_text())
    except yaml.YAMLError as exc:
        raise MeshObjectError(f"labels file {labels} is not valid YAML: {exc}") from exc
    if not isinstance(raw, dict):
        raise MeshObjectError(f"labels file {labels} must be a mapping (a region definition)")
    raw = dict(raw)
    raw.setdefault("name", labels.stem)
    if "source" not in raw:
        if mesh_path is None:
            raise MeshObjectError(f"{labels} has no 'source' and no mesh file was given")
        raw["source"] = {"package": "", "files": [{"path": str(mesh_path)}]}
    try:
        definition = real_meshes._check_definition(raw, str(labels))
    except ValueError as exc:
        raise MeshObjectError(f"labels file {labels}: {exc}") from exc
    definition.path = labels
    return definition


def _sample(
    vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``n`` area-uniform samples: points (n, 3), normals (n, 3), face ids (n,), and the
    nearest corner (0, 1 or 2) of each sample's triangle (n,)."""
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    face = rng.choice(len(faces), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[face] / np.maximum(np.linalg.norm(cross[face], axis=1, keepdims=True), 1e-20)
    corner = np.argmax(np.stack([1.0 - u - v, u, v], axis=1), axis=1)
    return pts, normals, face, corner


def _vertex_labels(path: Path, n_vertices: int) -> np.ndarray:
    if not path.is_file():
        raise MeshObjectError(f"labels file {path} does not exist")
    try:
        values = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, ndmin=1)
    except (ValueError, OSError) as exc:
        raise MeshObjectError(f"labels file {path} could not be read: {exc}") from exc
    values = np.asarray(values).reshape(-1)
    if len(values) != n_vertices:
        raise MeshObjectError(
            f"labels file {path} has {len(values)} values; the mesh has {n_vertices} vertices "
            "(one value per vertex, in the file's order)"
        )
    return values != 0


# ---------------------------------------------------------------------------------------------
# Loading


def load_mesh_object(
    spec: MeshObjectSpec,
    rng: np.random.Generator | None = None,
    cache_dir: str | Path | None = None,
) -> MeshObject:
    """Load, check, label and decompose ``spec``'s mesh into a :class:`MeshObject`.

    Raises :class:`MeshObjectError` with what to change when the mesh is missing, empty,
    non-manifold, or its pick region is wider than :data:`MAX_GRASP_WIDTH`.
    """
    from voxafford_core.data import real_meshes

    rng = rng or np.random.default_rng(0)
    mesh_path = Path(spec.mesh).expanduser()
    notes: list[str] = []
    mass, friction = spec.mass or None, spec.lateral_friction or None
    definition = None
    groups: list[str]
    collision_mesh: tuple[np.ndarray, np.ndarray] | None = None
    colour: tuple[float, float, float] | None = None
    if mesh_path.suffix.lower() in (".yaml", ".yml"):
        definition = _labels_definition(mesh_path, None)
        if spec.labels:
            raise MeshObjectError(
                f"{mesh_path} is a region definition (mesh and labels); leave labels empty"
            )
        try:
            loaded = real_meshes.load_mesh(definition)
        except (FileNotFoundError, ValueError) as exc:
            raise MeshObjectError(f"{mesh_path}: {exc}") from exc
        vertices, faces = loaded.vertices, loaded.faces
        groups = [loaded.part_names[i] for i in loaded.face_parts]
        transform = np.eye(3)  # load_mesh applied the definition's scale and rotation
        colour = _definition_colour(definition)
    else:
        if mesh_path.suffix.lower() == ".urdf":
            urdf = read_urdf(mesh_path)
            vertices, faces, groups = read_mesh_file(urdf.visual)
            colour = obj_colour(urdf.visual) if urdf.visual.suffix.lower() == ".obj" else None
            vertices = vertices * urdf.visual_scale
            cv, cf, _ = read_mesh_file(urdf.collision)
            collision_mesh = (cv * urdf.collision_scale, cf)
            if mass is None and urdf.mass is not None:
                mass = urdf.mass
                notes.append(f"mass {mass:g} kg from the URDF")
            if friction is None and urdf.lateral_friction is not None:
                friction = urdf.lateral_friction
        else:
            vertices, faces, groups = read_mesh_file(mesh_path)
            colour = obj_colour(mesh_path) if mesh_path.suffix.lower() == ".obj" else None
        transform = np.eye(3)
        if spec.labels and Path(spec.labels).suffix.lower() in (".yaml", ".yml"):
            definition = _labels_definition(Path(spec.labels).expanduser(), mesh_path)
            transform = real_meshes._rotation(definition.rotate) @ np.diag(definition.scale)
    check_mesh(vertices, faces, str(mesh_path))

    # Object frame (the labels' frame), then the user's scale.
    vertices = vertices @ transform.T
    scale = spec.scale_vector()
    names = tuple(sorted(set(groups)))
    lookup = {g: i for i, g in enumerate(names)}
    face_parts = np.asarray([lookup[g] for g in groups], dtype=np.int64)

    pts, normals, face, corner = _sample(vertices, faces, SURFACE_SAMPLES, rng)
    regions: dict[str, np.ndarray] = {}
    if definition is not None:
        for aff in definition.affordances:
            regions[aff] = real_meshes.region_mask(
                definition, aff, pts, normals, face_parts[face], names
            )
        picks = pick_affordances(definition)
        region = np.zeros(len(pts), dtype=bool)
        for aff in picks:
            region |= regions[aff]
        if not region.any():
            raise MeshObjectError(
                f"the labelled region {list(picks)} holds no point of {mesh_path}; check the "
                "labels' boxes against the mesh's bounds (in the mesh frame)"
            )
        category = definition.category
        default_name = definition.display_name or definition.category
    elif spec.labels:
        per_vertex = _vertex_labels(Path(spec.labels).expanduser(), len(vertices))
        region = per_vertex[faces[face, corner]]
        if not region.any():
            raise MeshObjectError(f"labels file {spec.labels} marks no vertex of the mesh")
        regions["grasp"] = region
        picks, category, default_name = ("grasp",), "", mesh_path.stem
    else:
        region = np.ones(len(pts), dtype=bool)
        picks, category, default_name = (), "", mesh_path.stem
        notes.append("no labels: the whole surface counts as the region")

    # Decompose before the user's scale: one cache entry serves every scale of a mesh.
    if collision_mesh is not None:
        col_v, col_f = collision_mesh[0] @ transform.T, collision_mesh[1]
    else:
        col_v, col_f = vertices, faces
    vertices = vertices * scale
    pts = pts * scale
    extent = np.ptp(vertices, axis=0)
    if extent.max() > 2.0:
        raise MeshObjectError(
            f"{mesh_path} is {extent.max():.1f} m across after scale {scale.tolist()}; its units "
            "may be millimetres (scale 0.001) or centimetres (scale 0.01)"
        )
    if spec.check_gripper:
        width = narrowest_region_width(pts, region)
        if width > MAX_GRASP_WIDTH:
            factor = MAX_GRASP_WIDTH / width * 0.97
            suggested = [round(float(s) * factor, 4) for s in scale]
            suggestion = suggested[0] if len(set(suggested)) == 1 else suggested
            what = f"its {'/'.join(picks)} region" if picks else "it"
            raise MeshObjectError(
                f"{mesh_path} is too large for the Panda's {GRIPPER_STROKE * 1000:.0f} mm stroke: "
                f"{what} is {width * 1000:.0f} mm across at its narrowest (at most "
                f"{MAX_GRASP_WIDTH * 1000:.0f} mm fits); scale it by {suggestion} or less "
                f"(object_scale:={suggestion})"
            )

    pieces, cached = decompose(col_v, col_f, spec.decomposition, cache_dir)
    pieces = [(v * scale, f) for v, f in pieces]
    notes.append(
        f"{len(pieces)} convex piece(s) from {spec.decomposition}" + (" (cached)" if cached else "")
    )

    # Rest on z = 0 with the footprint centred on the origin.
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    name = spec.name or default_name
    sim_mesh = SimMesh(
        name,
        vertices + shift,
        np.asarray(faces, dtype=np.int64),
        face_parts,
        list(names),
        [v + shift for v, _ in pieces],
        [f if len(f) else None for _, f in pieces],
    )
    return MeshObject(
        name=name,
        category=category,
        mesh=sim_mesh,
        surface_points=pts + shift,
        surface_region=region,
        affordance_regions=regions,
        pick_affordances=tuple(picks),
        handle=definition is not None and bool(set(picks) & set(definition.handle_affordances)),
        mass=float(mass) if mass else DEFAULT_MASS,
        lateral_friction=friction,
        source=str(mesh_path),
        hulls=len(pieces),
        notes=notes,
        colour=colour or DEFAULT_COLOUR,
    )


#: Categories of the committed real meshes that a parallel gripper cannot pick (a basin tap).
NOT_PICKABLE = frozenset({"faucet"})


def real_mesh_targets(names: list[str] | None = None) -> list[dict]:
    """The committed real meshes (``voxafford_core/data/heldout/real``) as pick targets:
    per mesh its ``name``, ``query_name`` (its category), ``handle`` (whether its region is a
    handle), ``reset`` (the ``~/reset_scene`` fields that place it) and a ``note`` when it
    had to be scaled to fit the Panda's stroke. ``names`` picks some by name.

    Raises:
        ValueError: a name in ``names`` is no committed mesh.
    """
    from voxafford_core.data.real_meshes import REGIONS_DIR, load_definitions

    definitions = [d for d in load_definitions(REGIONS_DIR) if d.category not in NOT_PICKABLE]
    entries = []
    for d in definitions:
        if names and d.name not in names:
            continue
        # The single hull is enough to measure it; sim_node decomposes (and caches) it.
        spec = MeshObjectSpec(str(d.path), check_gripper=False, decomposition="hull")
        try:
            loaded = load_mesh_object(spec)
        except ValueError as exc:
            print(f"skipping {d.name}: {exc}", flush=True)
            continue
        width = narrowest_region_width(loaded.surface_points, loaded.surface_region)
        scale, note = 1.0, ""
        if width > MAX_GRASP_WIDTH:
            scale = round(MAX_GRASP_WIDTH / width * 0.97, 3)
            note = f"scaled x{scale} ({width * 1000:.0f} mm wide region)"
        query_name = loaded.category or "mug"
        entries.append(
            {
                "name": d.name,
                "query_name": query_name,
                "handle": loaded.handle,
                "reset": {"mesh": str(d.path), "scale": scale, "name": query_name},
                "note": note,
            }
        )
    if names:
        unknown = sorted(set(names) - {e["name"] for e in entries})
        if unknown:
            known = sorted(d.name for d in definitions)
            raise ValueError(f"no committed real mesh called {unknown}; the meshes: {known}")
    return entries
