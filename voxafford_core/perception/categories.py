"""Which object categories a cluster could be, from its size on the table, and object words.

The model knows the categories of the procedural shape generator it was trained on
(:data:`voxafford_core.data.shapes.CATEGORIES`, at real-world sizes). The shipped model cannot
say which category a cluster is: its input is normalised to the unit sphere (the size is gone),
its LLM reads the instruction only, and the category head of its point encoder's pretraining
is not part of the checkpoint. A cluster's size is known, though, and it separates most
categories: a mug's footprint with its handle, a bottle's height, a knife's flatness. Where
sizes overlap, the shape of the top separates most of the rest: an open cup is low in the
middle of its footprint, a fruit of the same size is highest there (:func:`centre_dip`).

:func:`measure` gives a cluster's :class:`ObjectSize` (height above the table plane, the long
and short sides of its smallest footprint rectangle, and the centre dip); :func:`size_mismatch`
says how far that size is from a category's range in :data:`CATEGORY_SIZES` and
:data:`CATEGORY_DIPS` (0: consistent). The ranges are
the generator's; what the cameras see of an object can be smaller than the object (the far
side hidden, the bottom cut with the table) and a little larger (noise, voxels), so a size is
consistent with a category within :data:`LOWER_ALLOWANCE` below and :data:`UPPER_ALLOWANCE`
above its range.

:func:`find_category` reads the category a text names (``"coffee mug"`` -> ``"mug"``): the
categories' own names, plurals and a few synonyms (:data:`SYNONYMS`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from voxafford_core.data.shapes import CATEGORIES

# (height, long side, short side) of each category's footprint-and-height box, metres: the
# extremes over 100 shapes per category from make_shape (default_rng(0)), each measured as
# measure() measures a cluster. test/core/test_detector_categories.py checks fresh shapes.
CATEGORY_SIZES: dict[str, tuple[tuple[float, float], ...]] = {
    "mug": ((0.082, 0.112), (0.095, 0.124), (0.071, 0.093)),
    "cup": ((0.081, 0.121), (0.066, 0.090), (0.066, 0.090)),
    "bowl": ((0.052, 0.082), (0.130, 0.179), (0.130, 0.179)),
    "bottle": ((0.181, 0.278), (0.060, 0.089), (0.060, 0.089)),
    "knife": ((0.013, 0.019), (0.196, 0.318), (0.023, 0.049)),
    "scissors": ((0.009, 0.011), (0.131, 0.187), (0.053, 0.073)),
    "pan": ((0.048, 0.096), (0.332, 0.463), (0.182, 0.279)),
    "ladle": ((0.047, 0.077), (0.263, 0.369), (0.070, 0.099)),
    "fruit": ((0.056, 0.117), (0.061, 0.097), (0.056, 0.091)),
    "vase": ((0.205, 0.353), (0.092, 0.188), (0.092, 0.188)),
    "bag": ((0.357, 0.513), (0.250, 0.400), (0.082, 0.150)),
    "laptop": ((0.188, 0.261), (0.303, 0.392), (0.254, 0.367)),
    "door": ((2.015, 2.183), (0.883, 1.078), (0.174, 0.186)),
    "faucet": ((0.172, 0.276), (0.149, 0.238), (0.072, 0.096)),
    "chair": ((0.779, 0.961), (0.419, 0.560), (0.401, 0.500)),
    "table": ((0.700, 0.780), (0.803, 1.582), (0.603, 0.897)),
    "hat": ((0.082, 0.130), (0.237, 0.343), (0.237, 0.343)),
    "earphone": ((0.115, 0.144), (0.196, 0.248), (0.070, 0.090)),
    "keyboard": ((0.021, 0.033), (0.350, 0.450), (0.120, 0.160)),
    "display": ((0.378, 0.572), (0.453, 0.649), (0.150, 0.220)),
    "trashcan": ((0.252, 0.399), (0.200, 0.298), (0.200, 0.298)),
    "bed": ((0.500, 0.895), (1.950, 2.149), (0.954, 1.809)),
}

#: Each category's :func:`centre_dip` range: the extremes over 100 shapes per category from
#: make_shape (default_rng(0)), 4000 surface points each. It tells apart categories of one size:
#: an open cup (0.95 to 0.98) from a fruit (0.04 to 0.17), a bowl from a hat.
CATEGORY_DIPS: dict[str, tuple[float, float]] = {
    "mug": (0.94, 0.97),
    "cup": (0.95, 0.98),
    "bowl": (0.91, 0.96),
    "bottle": (0.00, 0.01),
    "knife": (0.03, 0.47),
    "scissors": (0.09, 0.34),
    "pan": (0.13, 0.97),
    "ladle": (0.59, 0.78),
    "fruit": (0.04, 0.17),
    "vase": (0.08, 0.99),
    "bag": (0.99, 1.00),
    "laptop": (0.88, 0.94),
    "door": (0.02, 0.19),
    "faucet": (0.01, 0.10),
    "chair": (0.42, 0.54),
    "table": (0.00, 0.00),
    "hat": (0.00, 0.02),
    "earphone": (0.00, 0.01),
    "keyboard": (0.00, 0.09),
    "display": (0.04, 0.18),
    "trashcan": (0.99, 0.99),
    "bed": (0.00, 0.52),
}
#: Radius of the middle of a footprint that :func:`centre_dip` looks at, as a fraction of the
#: footprint's short side (small enough that a mug's handle, which moves the footprint's centre
#: off the body's axis, leaves it inside the rim).
DIP_RADIUS: float = 0.15
#: How far outside its category's range a measured dip may be, for what cameras see (a
#: real bowl's inside bottom seen through its rim: 0.78 against the generator's 0.91).
DIP_ALLOWANCE: float = 0.25

#: What a cluster may lack of its object, as a factor on the lower end of each range (height,
#: long side, short side): the table cut takes the bottom few millimetres, a hidden back side
#: can halve the short side of a footprint, and the long side is seen whole from one side.
LOWER_ALLOWANCE: tuple[float, float, float] = (0.7, 0.8, 0.4)
#: What a cluster may have on top of its object: this factor on the upper end of each range,
#: plus :data:`UPPER_MARGIN_M` (depth noise and flying pixels at the silhouette).
UPPER_ALLOWANCE: float = 1.1
UPPER_MARGIN_M: float = 0.005

#: Other words for categories (the categories' own names need no entry).
SYNONYMS: dict[str, str] = {
    "glass": "cup",
    "teacup": "cup",
    "tumbler": "cup",
    "pot": "pan",
    "skillet": "pan",
    "spoon": "ladle",
    "apple": "fruit",
    "orange": "fruit",
    "lemon": "fruit",
    "peach": "fruit",
    "handbag": "bag",
    "headphone": "earphone",
    "headset": "earphone",
    "monitor": "display",
    "screen": "display",
    "bin": "trashcan",
    "dustbin": "trashcan",
}
#: Every word that names a category, mapped to it.
CATEGORY_WORDS: dict[str, str] = {**{c: c for c in CATEGORIES}, **SYNONYMS}
#: Words a free-form query names its object by: the categories that stand on a table top and
#: their synonyms (a query's "table" or "door" is where things are, not what to grasp).
TABLETOP_CATEGORIES: tuple[str, ...] = (
    "mug", "cup", "bowl", "bottle", "knife", "scissors", "pan", "ladle", "fruit", "vase", "bag",
    "laptop",
)  # fmt: skip
QUERY_WORDS: dict[str, str] = {
    w: c for w, c in CATEGORY_WORDS.items() if c in TABLETOP_CATEGORIES and w != "screen"
}


@dataclass(frozen=True)
class ObjectSize:
    """A cluster's size on the table, metres: ``height`` above the table plane, and the long
    and short sides (``major >= minor``) of its smallest footprint rectangle."""

    height: float
    major: float
    minor: float
    #: :func:`centre_dip` (0: the top is in the middle of the footprint, 1: open there); None:
    #: not measured, and not compared with the categories' :data:`CATEGORY_DIPS`.
    dip: float | None = None

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.height, self.major, self.minor)

    def describe(self) -> str:
        """``"12.3 x 9.1 cm footprint, 9.6 cm tall"``."""
        return (
            f"{self.major * 100:.1f} x {self.minor * 100:.1f} cm footprint, "
            f"{self.height * 100:.1f} cm tall"
        )


def _sides(xy: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.cos(angles), np.sin(angles)
    along = xy[:, :1] * c + xy[:, 1:] * s  # (N, A) coordinates along each direction
    across = xy[:, 1:] * c - xy[:, :1] * s
    return along.max(axis=0) - along.min(axis=0), across.max(axis=0) - across.min(axis=0)


def _footprint_frame(xy: np.ndarray) -> tuple[float, float, float]:
    """``(side along, side across, angle)`` of the smallest-area rectangle around ``xy``."""
    coarse = np.deg2rad(np.arange(0.0, 90.0, 3.0))
    a, b = _sides(xy, coarse)
    best = coarse[int(np.argmin(a * b))]
    fine = best + np.deg2rad(np.arange(-3.0, 3.01, 0.25))
    a, b = _sides(xy, fine)
    i = int(np.argmin(a * b))
    return float(a[i]), float(b[i]), float(fine[i])


def footprint(xy: np.ndarray) -> tuple[float, float]:
    """Long and short side of the smallest-area rectangle around ``xy (N, 2)``: rotations in
    3 degree steps over 90 degrees (a rectangle's sides repeat every 90), then 0.25 degree
    steps around the best."""
    if len(xy) == 0:
        return 0.0, 0.0
    a, b, _ = _footprint_frame(np.asarray(xy, dtype=np.float64))
    return max(a, b), min(a, b)


def centre_dip(
    heights: np.ndarray, xy: np.ndarray, frame: tuple[float, float, float] | None = None
) -> float:
    """How far below its top a cluster is in the middle of its footprint: ``1 - h_c / H``,
    where ``H`` is the highest point and ``h_c`` the 90th percentile height of the points
    within :data:`DIP_RADIUS` x the short side of the footprint rectangle's centre, 1 when no
    point is there (the cameras rarely see a cup's inside bottom through its rim). About 0 for
    a fruit or a bottle (the top is in the middle), about 1 for an open cup or a bowl.

    Args:
        heights: ``(N,)`` heights above the table, metres.
        xy: ``(N, 2)`` the same points' coordinates in the table plane, centred on their mean.
        frame: the footprint rectangle of ``xy`` as ``_footprint_frame`` gives it, when the
            caller has it already.
    """
    top = float(np.max(heights)) if len(heights) else 0.0
    if top <= 0.0:
        return 0.0
    xy = np.asarray(xy, dtype=np.float64)
    a, b, angle = frame if frame is not None else _footprint_frame(xy)
    c, s = math.cos(angle), math.sin(angle)
    along, across = xy[:, 0] * c + xy[:, 1] * s, xy[:, 1] * c - xy[:, 0] * s
    centre = np.array(
        [(along.max() + along.min()) / 2, (across.max() + across.min()) / 2], dtype=np.float64
    )
    offsets = np.stack([along, across], axis=1) - centre
    near = np.einsum("ij,ij->i", offsets, offsets) <= (DIP_RADIUS * min(a, b)) ** 2
    if not near.any():
        return 1.0
    return float(np.clip(1.0 - np.percentile(heights[near], 90) / top, 0.0, 1.0))


def measure(
    points: np.ndarray, plane: np.ndarray | None = None, voxel_size: float = 0.0
) -> ObjectSize:
    """The size of a cluster ``points (K, 3)`` standing on ``plane``.

    Args:
        points: the cluster, base frame, metres (voxel centroids or raw points).
        plane: ``(4,)`` table plane ``(a, b, c, d)`` with height ``a x + b y + c z + d`` and a
            unit normal; None measures height from the cluster's lowest point along z.
        voxel_size: edge of the voxels ``points`` are centroids of: centroids lie about half a
            voxel inside the surface, so sides grow by one voxel and the height by half.

    Raises:
        ValueError: ``points`` is not a non-empty ``(K, 3)`` array.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"a cluster must be a non-empty (K, 3) array, got shape {pts.shape}")
    if plane is None:
        normal, offset = np.array([0.0, 0.0, 1.0]), -float(pts[:, 2].min())
    else:
        plane = np.asarray(plane, dtype=np.float64)
        normal, offset = plane[:3], float(plane[3])
    height = float((pts @ normal + offset).max())
    # Two unit vectors spanning the plane: the footprint is the cluster seen from above it.
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    xy = pts @ np.stack([u, v], axis=1)
    xy -= xy.mean(axis=0)
    frame = _footprint_frame(xy)  # one rotation search for the sides and the dip
    major, minor = max(frame[:2]), min(frame[:2])
    dip = centre_dip(pts @ normal + offset, xy, frame)
    return ObjectSize(
        max(height, 0.0) + voxel_size / 2, major + voxel_size, minor + voxel_size, round(dip, 3)
    )


def size_mismatch(size: ObjectSize, category: str, *, allowances: bool = True) -> float:
    """How far ``size`` is from ``category``'s range: the largest factor by which a side falls
    outside it, as a natural log (0: consistent; 0.1: about 10 % off), or the amount by which
    its ``dip`` falls outside :data:`CATEGORY_DIPS` (0.1: a tenth of the height), if larger.

    With ``allowances`` (the default) the range is widened as :data:`LOWER_ALLOWANCE`,
    :data:`UPPER_ALLOWANCE` and :data:`DIP_ALLOWANCE` say, for what cameras see of an object;
    without, it is the generator's range itself (for ranking clusters that are all consistent).

    Raises:
        ValueError: an unknown category.
    """
    ranges = CATEGORY_SIZES.get(category)
    if ranges is None:
        raise ValueError(f"unknown category {category!r}; choose one of {list(CATEGORY_SIZES)}")
    worst = 0.0
    for value, (lo, hi), low_factor in zip(size.as_tuple(), ranges, LOWER_ALLOWANCE):
        if allowances:
            lo, hi = lo * low_factor, hi * UPPER_ALLOWANCE + UPPER_MARGIN_M
        value = max(value, 1e-6)
        worst = max(worst, math.log(lo / value), math.log(value / hi))
    if size.dip is not None:
        lo, hi = CATEGORY_DIPS[category]
        if allowances:
            lo, hi = lo - DIP_ALLOWANCE, hi + DIP_ALLOWANCE
        worst = max(worst, lo - size.dip, size.dip - hi)
    return worst


def consistent_categories(size: ObjectSize, categories: tuple[str, ...] | None = None) -> list[str]:
    """The categories ``size`` is consistent with (mismatch 0), closest range first."""
    names = categories if categories is not None else tuple(CATEGORY_SIZES)
    fits = [c for c in names if size_mismatch(size, c) == 0.0]
    return sorted(fits, key=lambda c: size_mismatch(size, c, allowances=False))


_WORD = re.compile(r"[^\W\d_]+")


def _singular(word: str, words: Mapping[str, str]) -> str | None:
    if word in words:
        return word
    for suffix, repl in (("ves", "fe"), ("ves", "f"), ("es", ""), ("s", "")):
        if word.endswith(suffix) and word[: -len(suffix)] + repl in words:
            return word[: -len(suffix)] + repl
    return None


def find_category(text: str, words: Mapping[str, str] = CATEGORY_WORDS) -> tuple[str, str] | None:
    """The first object word of ``text`` in ``words``, as ``(word, category)``; None if none.

    Case and plurals do not matter (``"Knives"`` -> ``("knife", "knife")``), and two words may
    spell one (``"trash can"`` -> ``"trashcan"``).
    """
    tokens = _WORD.findall(text.lower())
    for i, token in enumerate(tokens):
        for candidate in ((token + tokens[i + 1]) if i + 1 < len(tokens) else None, token):
            if candidate is None:
                continue
            word = _singular(candidate, words)
            if word is not None:
                return word, words[word]
    return None
