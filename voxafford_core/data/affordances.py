"""Affordance vocabularies and per-category affordance regions with soft per-point scores.

The closed set is 3D AffordanceNet's 18 affordances (``displaY`` keeps the data set's capital
Y). OpenAD adds ``none`` as a 19th class and, for open-set evaluation, renames the 19 classes in
the same order (:data:`OPENAD_OPEN_NAMES`).

Each category maps affordances to the parts of :mod:`voxafford_core.data.shapes` that carry
them, as 3D AffordanceNet annotates (a mug: grasp on the handle, contain inside, pourable on
the rim, wrap_grasp on the outer body). Scores are soft like the data set's: 1 in the core of
a region, falling smoothly to 0 across a boundary band; ground truth is the score >= 0.5,
which is exactly the region.
"""

from __future__ import annotations

import numpy as np
import torch

from voxafford_core.data.shapes import CATEGORIES, PART_NAMES

__all__ = [
    "AFFORDANCES",
    "CATEGORY_AFFORDANCES",
    "OOD_PAIRS",
    "OPENAD_CLASSES",
    "OPENAD_OPEN_NAMES",
    "SEMANTIC_CLASS",
    "affordance_scores",
    "category_of_semantic_class",
    "hard_labels",
    "open_name",
    "soft_region_scores",
]

AFFORDANCES: tuple[str, ...] = (
    "grasp", "contain", "lift", "openable", "layable", "sittable", "support", "wrap_grasp",
    "pourable", "move", "displaY", "pushable", "pull", "listen", "wear", "press", "cut", "stab",
)  # fmt: skip
"""3D AffordanceNet's 18 affordances, in the data set's order."""

OPENAD_CLASSES: tuple[str, ...] = (*AFFORDANCES, "none")
"""OpenAD's 19 classes: the 18 affordances plus ``none`` (index 18)."""

OPENAD_OPEN_NAMES: tuple[str, ...] = (
    "grab", "accommodate", "raise", "unlock", "rest", "take a seat", "bear", "wrap", "pour",
    "reposition", "demonstrate", "push", "drag", "hear", "clothe", "thumb", "slice", "jab", "none",
)  # fmt: skip
"""OpenAD's open-set names for :data:`OPENAD_CLASSES`, index for index."""

# Affordance -> parts carrying it, per category.
CATEGORY_AFFORDANCES: dict[str, dict[str, tuple[str, ...]]] = {
    "mug": {"grasp": ("handle",), "contain": ("inner",), "pourable": ("rim",),
            "wrap_grasp": ("body",), "lift": ("handle",), "move": ("body", "handle")},
    "cup": {"grasp": ("body",), "contain": ("inner",), "pourable": ("rim",),
            "wrap_grasp": ("body",), "move": ("body", "bottom")},
    "bowl": {"contain": ("inner",), "wrap_grasp": ("body", "bottom"), "pourable": ("rim",),
             "grasp": ("rim",)},
    "bottle": {"contain": ("body", "shoulder"), "openable": ("cap",), "wrap_grasp": ("body",),
               "grasp": ("neck", "shoulder"), "pourable": ("neck", "cap")},
    "knife": {"grasp": ("handle",), "cut": ("edge",), "stab": ("tip",)},
    "scissors": {"grasp": ("handle",), "cut": ("blade",), "stab": ("tip",)},
    "pan": {"grasp": ("handle",), "lift": ("handle",), "move": ("handle",),
            "contain": ("inner",), "pourable": ("rim",), "support": ("bottom",)},
    "ladle": {"grasp": ("handle",), "lift": ("handle",), "contain": ("inner",),
              "pourable": ("rim",)},
    "fruit": {"grasp": ("body",), "wrap_grasp": ("body",), "lift": ("body",), "move": ("body",)},
    "vase": {"contain": ("inner",), "pourable": ("rim",), "wrap_grasp": ("body",),
             "grasp": ("neck",)},
    "bag": {"grasp": ("handle",), "lift": ("handle",), "contain": ("inner", "bottom"),
            "openable": ("opening",)},
    "laptop": {"displaY": ("screen",), "press": ("keyboard",), "openable": ("lid",),
               "support": ("base",)},
    "door": {"openable": ("panel",), "pushable": ("panel",), "pull": ("handle",)},
    "faucet": {"grasp": ("handle",), "openable": ("handle",)},
    "chair": {"sittable": ("seat",), "support": ("back",), "move": ("leg",)},
    "table": {"support": ("top",), "move": ("edge",)},
    "hat": {"grasp": ("brim",), "wear": ("inner",)},
    "earphone": {"grasp": ("headband",), "listen": ("cushion",), "wear": ("headband",)},
    "keyboard": {"press": ("key",)},
    "display": {"displaY": ("screen",)},
    "trashcan": {"contain": ("inner",), "pourable": ("rim",), "wrap_grasp": ("body",)},
    "bed": {"layable": ("mattress",), "sittable": ("mattress_side",), "support": ("frame",)},
}  # fmt: skip

OOD_PAIRS: tuple[tuple[str, str], ...] = (
    ("mug", "wrap_grasp"),
    ("knife", "stab"),
    ("bottle", "openable"),
    ("pan", "lift"),
    ("laptop", "press"),
    ("vase", "grasp"),
)
"""The out-of-distribution split, as the paper's AffordPose table: (category, affordance) pairs
that training never shows together (``TrainConfig.hold_out_ood``), while the category and the
affordance each occur in other pairs (a knife is still cut with and grasped, scissors still
stab). ``python -m voxafford_core.evaluate --split ood`` evaluates exactly these pairs."""

SEMANTIC_CLASS: dict[str, str] = {
    c: {"trashcan": "TrashCan"}.get(c, c.capitalize()) for c in CATEGORIES
}
"""The data sets' "semantic class" spelling of each category (``Mug``, ``TrashCan``)."""


def category_of_semantic_class(name: str) -> str:
    """The category key of a data set's semantic class (``"TrashCan"`` -> ``"trashcan"``)."""
    return name.replace(" ", "").lower()


def open_name(affordance: str) -> str:
    """OpenAD's open-set name of a closed-set affordance (``"grasp"`` -> ``"grab"``)."""
    if affordance not in OPENAD_CLASSES:
        raise ValueError(f"unknown affordance {affordance!r}; known: {list(OPENAD_CLASSES)}")
    return OPENAD_OPEN_NAMES[OPENAD_CLASSES.index(affordance)]


def _check_tables() -> None:
    for cat, table in CATEGORY_AFFORDANCES.items():
        for aff, parts in table.items():
            if aff not in AFFORDANCES:
                raise AssertionError(f"{cat}: {aff!r} is not an AffordanceNet affordance")
            missing = set(parts) - set(PART_NAMES[cat])
            if missing:
                raise AssertionError(f"{cat}.{aff}: parts {sorted(missing)} not in {cat} parts")
    if set(CATEGORY_AFFORDANCES) != set(CATEGORIES):
        raise AssertionError("CATEGORY_AFFORDANCES must cover every shape category")
    for cat, aff in OOD_PAIRS:
        if aff not in CATEGORY_AFFORDANCES.get(cat, {}):
            raise AssertionError(f"OOD pair ({cat}, {aff}): {cat} does not carry {aff}")
        kept = {(c, a) for c, t in CATEGORY_AFFORDANCES.items() for a in t} - set(OOD_PAIRS)
        if not any(c == cat for c, _ in kept) or not any(a == aff for _, a in kept):
            raise AssertionError(
                f"OOD pair ({cat}, {aff}): the category and the affordance must each stay in "
                "some training pair"
            )


_check_tables()


def _nearest_distance(
    query: np.ndarray,
    ref: np.ndarray,
    query_normals: np.ndarray | None = None,
    ref_normals: np.ndarray | None = None,
    chunk: int = 2048,
) -> np.ndarray:
    """Distance from each ``query`` point ``(Q, 3)`` to its nearest ``ref`` point ``(R, 3)``.

    With normals, reference points facing away from the query point (normals more than 120
    degrees apart) are ignored: they are the other side of a thin wall, near in space but far
    along the surface, and would make every point of a thin vessel look like a boundary point.
    """
    if len(ref) == 0:
        return np.full(len(query), np.inf)
    q = torch.from_numpy(np.ascontiguousarray(query, np.float32))
    r = torch.from_numpy(np.ascontiguousarray(ref, np.float32))
    use_normals = query_normals is not None and ref_normals is not None
    if use_normals:
        qn = torch.from_numpy(np.ascontiguousarray(query_normals, np.float32))
        rn = torch.from_numpy(np.ascontiguousarray(ref_normals, np.float32))
    out = []
    for i in range(0, len(q), chunk):
        d = torch.cdist(q[i : i + chunk], r)
        if use_normals:
            d = d.masked_fill(qn[i : i + chunk] @ rn.T < -0.5, float("inf"))
        out.append(d.min(dim=1).values)
    return torch.cat(out).numpy().astype(np.float64)


def soft_region_scores(
    points: np.ndarray,
    inside: np.ndarray,
    band: float,
    *,
    normals: np.ndarray | None = None,
    ref_points: np.ndarray | None = None,
    ref_inside: np.ndarray | None = None,
    ref_normals: np.ndarray | None = None,
) -> np.ndarray:
    """Soft membership scores ``(N,)`` in [0, 1] for a region.

    ``inside`` ``(N,)`` marks the points in the region. The signed distance to the region's
    boundary (distance to the nearest point on the other side, positive inside) is mapped
    through a smoothstep over ``band``: 1 deeper than band / 2 inside, 0 farther than band / 2
    outside, > 0.5 exactly inside. ``ref_points``/``ref_inside`` (a denser or complete sample
    of the same shape, e.g. the full shape for a partial view) locate the boundary instead of
    ``points`` themselves. ``normals`` ``(N, 3)`` (and ``ref_normals``) make the distance
    surface-aware: the far side of a thin wall does not count as a boundary.
    """
    if band <= 0:
        raise ValueError(f"band must be > 0, got {band}")
    inside = np.asarray(inside, dtype=bool)
    if ref_points is None:
        ref_points, ref_inside, ref_normals = points, inside, normals
    ref_inside = np.asarray(ref_inside, dtype=bool)
    nq = (lambda m: None) if normals is None else (lambda m: normals[m])
    nr = (lambda m: None) if ref_normals is None else (lambda m: ref_normals[m])
    signed = np.empty(len(points))
    if inside.any():
        signed[inside] = _nearest_distance(
            points[inside], ref_points[~ref_inside], nq(inside), nr(~ref_inside)
        )
    if (~inside).any():
        signed[~inside] = -_nearest_distance(
            points[~inside], ref_points[ref_inside], nq(~inside), nr(ref_inside)
        )
    t = np.clip(0.5 + signed / band, 0.0, 1.0)
    scores = t * t * (3.0 - 2.0 * t)
    # Keep the binarisation exact at the boundary (smoothstep(0.5) == 0.5).
    scores[inside] = np.maximum(scores[inside], 0.5 + 1e-6)
    scores[~inside] = np.minimum(scores[~inside], 0.5 - 1e-6)
    return scores.astype(np.float32)


def affordance_scores(
    category: str,
    points: np.ndarray,
    part_ids: np.ndarray,
    *,
    band: float = 0.1,
    normals: np.ndarray | None = None,
    ref_points: np.ndarray | None = None,
    ref_part_ids: np.ndarray | None = None,
    ref_normals: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Scores ``{affordance: (N,) float32}`` for all 18 affordances (zeros where absent).

    ``points`` ``(N, 3)`` and ``part_ids`` ``(N,)`` index into ``PART_NAMES[category]``;
    ``band`` is in the units of ``points`` (0.1 suits points normalised to the unit sphere);
    ``normals`` make the boundary distance surface-aware (see :func:`soft_region_scores`).
    """
    if category not in CATEGORY_AFFORDANCES:
        raise ValueError(f"unknown category {category!r}; choose one of {list(CATEGORIES)}")
    names = PART_NAMES[category]
    out = {a: np.zeros(len(points), dtype=np.float32) for a in AFFORDANCES}
    for aff, parts in CATEGORY_AFFORDANCES[category].items():
        ids = [names.index(p) for p in parts]
        inside = np.isin(part_ids, ids)
        ref_inside = None if ref_part_ids is None else np.isin(ref_part_ids, ids)
        out[aff] = soft_region_scores(
            points,
            inside,
            band,
            normals=normals,
            ref_points=ref_points,
            ref_inside=ref_inside,
            ref_normals=ref_normals,
        )
    return out


def hard_labels(scores: dict[str, np.ndarray], threshold: float = 0.5) -> np.ndarray:
    """OpenAD's one label per point ``(N,)`` int64 over :data:`OPENAD_CLASSES`.

    A point takes the affordance with the highest score among those >= ``threshold``, and
    ``none`` (18) where no affordance reaches it.
    """
    n = len(next(iter(scores.values())))
    stacked = np.stack([scores.get(a, np.zeros(n, np.float32)) for a in AFFORDANCES], axis=1)
    label = np.argmax(stacked, axis=1)
    label[stacked.max(axis=1) < threshold] = len(AFFORDANCES)
    return label.astype(np.int64)
