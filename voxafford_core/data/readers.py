"""Readers for the real affordance and part data formats, into one sample type.

- 3D AffordanceNet: ``full_shape_{split}_data.pkl``, ``partial_{split}_data.pkl``,
  ``rotate_{split}_data.pkl`` (rotation matrices applied to the full shapes, as its loader does).
- OpenAD: ``full_shape_{split}_data.pkl``, ``partial_view_{split}_data.pkl`` (one integer
  label per point over 19 classes).
- 3D-ADLLM instruction/answer pickles (``instruction``, ``answer``, ``full_shape_coordinate``,
  ``GT``, ``shape_id``, ``semantic_class``, ``affordance_label``).
- PartNet part segmentation: sem_seg-style ``data`` / ``label_seg`` arrays in ``.npz``, or in
  ``.h5`` when h5py is installed.

Pickles are the formats' own, so they are loaded with :func:`safe_load_pickle`, which admits
only builtin containers and numpy arrays / dtypes / scalars: a pickle that would construct
anything else (and so could run code) is refused with :class:`UnsafePickleError`.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from voxafford_core.data.affordances import (
    OPENAD_CLASSES,
    OPENAD_OPEN_NAMES,
    category_of_semantic_class,
)

__all__ = [
    "AffordanceSample",
    "OpenADShape",
    "PartSample",
    "UnsafePickleError",
    "openad_to_samples",
    "read_adllm",
    "read_affordancenet",
    "read_openad",
    "read_partnet",
    "safe_load_pickle",
]


class UnsafePickleError(pickle.UnpicklingError):
    """A pickle asked for a global outside the allow-list."""


_ALLOWED_GLOBALS = {
    ("builtins", name)
    for name in (
        "dict",
        "list",
        "tuple",
        "set",
        "frozenset",
        "str",
        "bytes",
        "bytearray",
        "int",
        "float",
        "complex",
        "bool",
        "slice",
        "range",
    )
} | {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    # Python 2 era pickles store array bytes as latin-1 text re-encoded with _codecs.encode.
    ("_codecs", "encode"),
}


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> object:
        if (module, name) in _ALLOWED_GLOBALS:
            return super().find_class(module, name)
        raise UnsafePickleError(
            f"refusing to load {module}.{name} from a data pickle: only builtin containers and "
            "numpy arrays are allowed. If this file is trusted and really needs it, convert it "
            "to plain dicts/lists/numpy arrays first."
        )


def safe_load_pickle(path: str | Path) -> object:
    """Load a data pickle, allowing only builtin containers and numpy arrays."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such data file: {path}")
    with path.open("rb") as f:
        data = f.read()
    return _RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()


@dataclass
class AffordanceSample:
    """One (point cloud, affordance) pair.

    ``points`` ``(N, 3)`` float32; ``scores`` ``(N,)`` float32 soft ground truth (>= 0.5 is
    positive); ``view`` names a partial view or rotation ("" for the full shape).
    """

    shape_id: str
    category: str
    points: np.ndarray
    affordance: str
    scores: np.ndarray
    instruction: str = ""
    answer: str = ""
    view: str = ""
    source: str = ""


@dataclass
class OpenADShape:
    """One OpenAD cloud: ``points`` ``(N, 3)`` float32, ``labels`` ``(N,)`` int64 class ids."""

    shape_id: str
    category: str
    points: np.ndarray
    labels: np.ndarray
    classes: tuple[str, ...]
    view: str = ""


@dataclass
class PartSample:
    """Part segmentation: ``points`` (N, 3) float32, ``part_ids`` (N,) into ``part_names``."""

    shape_id: str
    category: str
    points: np.ndarray
    part_ids: np.ndarray
    part_names: tuple[str, ...]


def _require(record: object, keys: tuple[str, ...], path: Path, index: int) -> dict:
    if not isinstance(record, dict):
        raise ValueError(f"{path}: entry {index} is a {type(record).__name__}, expected a dict")
    missing = [k for k in keys if k not in record]
    if missing:
        raise ValueError(f"{path}: entry {index} lacks {missing}; it has {sorted(record)}")
    return record


def _as_list(data: object, path: Path) -> list:
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of shape records, got {type(data).__name__}")
    return data


def _points(coords: object, path: Path, index: int) -> np.ndarray:
    arr = np.asarray(coords, dtype=np.float32)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(
            f"{path}: entry {index} has coordinates of shape {arr.shape}, expected (N, 3)"
        )
    return arr


def read_affordancenet(
    directory: str | Path,
    split: str,
    kind: str = "full",
    *,
    rotate: str = "z",
    only_present: bool = True,
) -> list[AffordanceSample]:
    """3D AffordanceNet samples of ``split``, one per (cloud, affordance).

    ``kind`` is ``"full"``, ``"partial"`` or ``"rotate"`` (the full shapes under each stored
    rotation of type ``rotate``, "z" or "so3"). With ``only_present``, affordances with no
    positive point are skipped.
    """
    directory = Path(directory)
    if kind not in ("full", "partial", "rotate"):
        raise ValueError(f"kind must be 'full', 'partial' or 'rotate', got {kind!r}")
    name = {"full": "full_shape", "partial": "partial", "rotate": "full_shape"}[kind]
    path = directory / f"{name}_{split}_data.pkl"
    records = _as_list(safe_load_pickle(path), path)
    rotations: list | None = None
    if kind == "rotate":
        rpath = directory / f"rotate_{split}_data.pkl"
        rotations = _as_list(safe_load_pickle(rpath), rpath)
        if len(rotations) != len(records):
            raise ValueError(
                f"{rpath} has {len(rotations)} entries but {path} {len(records)}; "
                "they must align index by index"
            )
    samples: list[AffordanceSample] = []
    for i, rec in enumerate(records):
        _require(rec, ("shape_id", "semantic class", "affordance"), path, i)
        category = category_of_semantic_class(str(rec["semantic class"]))
        if kind == "partial":
            views = _require(rec, ("partial",), path, i)["partial"]
            clouds = [(str(v), d) for v, d in views.items()]
        else:
            full = _require(rec, ("full_shape",), path, i)["full_shape"]
            clouds = [("", full)]
            if rotations is not None:
                mats = rotations[i].get("rotate", {}).get(rotate)
                if mats is None:
                    raise ValueError(f"rotate entry {i} has no rotations of type {rotate!r}")
                clouds = [
                    (
                        str(r),
                        {
                            "coordinate": _points(full["coordinate"], path, i)
                            @ np.asarray(m, np.float32).T,
                            "label": full["label"],
                        },
                    )
                    for r, m in mats.items()
                ]
        for view, cloud in clouds:
            pts = _points(cloud["coordinate"], path, i)
            for aff in rec["affordance"]:
                scores = np.asarray(cloud["label"][aff], dtype=np.float32).reshape(-1)
                if scores.shape[0] != pts.shape[0]:
                    raise ValueError(
                        f"{path}: entry {i} label {aff!r} has {scores.shape[0]} "
                        f"values for {pts.shape[0]} points"
                    )
                if only_present and not np.any(scores >= 0.5):
                    continue
                samples.append(
                    AffordanceSample(
                        shape_id=str(rec["shape_id"]),
                        category=category,
                        points=pts,
                        affordance=str(aff),
                        scores=scores,
                        view=view,
                        source=f"affordancenet:{kind}",
                    )
                )
    return samples


def read_openad(directory: str | Path, split: str, *, partial: bool = False) -> list[OpenADShape]:
    """OpenAD clouds of ``split`` (``partial_view_`` files when ``partial``)."""
    directory = Path(directory)
    path = directory / f"{'partial_view' if partial else 'full_shape'}_{split}_data.pkl"
    records = _as_list(safe_load_pickle(path), path)
    out: list[OpenADShape] = []
    for i, rec in enumerate(records):
        _require(rec, ("shape_id", "semantic class", "affordance"), path, i)
        classes = tuple(str(a) for a in rec["affordance"])
        if partial:
            views = _require(rec, ("partial",), path, i)["partial"]
            clouds = [(str(v), d) for v, d in views.items()]
        else:
            clouds = [("", _require(rec, ("full_shape",), path, i)["full_shape"])]
        for view, cloud in clouds:
            pts = _points(cloud["coordinate"], path, i)
            labels = np.asarray(cloud["label"]).reshape(-1).astype(np.int64)
            if labels.shape[0] != pts.shape[0]:
                raise ValueError(
                    f"{path}: entry {i} has {labels.shape[0]} labels for {pts.shape[0]} points"
                )
            if labels.size and (labels.min() < 0 or labels.max() >= len(classes)):
                raise ValueError(f"{path}: entry {i} has labels outside [0, {len(classes)})")
            out.append(
                OpenADShape(
                    str(rec["shape_id"]),
                    category_of_semantic_class(str(rec["semantic class"])),
                    pts,
                    labels,
                    classes,
                    view,
                )
            )
    return out


def openad_to_samples(
    shapes: list[OpenADShape], *, vocabulary: str = "closed"
) -> list[AffordanceSample]:
    """One sample per (cloud, class present), ``none`` excluded; affordance names are the
    closed-set ones or, with ``vocabulary="open"``, OpenAD's open-set names."""
    if vocabulary not in ("closed", "open"):
        raise ValueError(f"vocabulary must be 'closed' or 'open', got {vocabulary!r}")
    out = []
    for shape in shapes:
        for c in np.unique(shape.labels):
            name = shape.classes[int(c)]
            if name == "none":
                continue
            if vocabulary == "open" and name in OPENAD_CLASSES:
                name = OPENAD_OPEN_NAMES[OPENAD_CLASSES.index(name)]
            out.append(
                AffordanceSample(
                    shape.shape_id,
                    shape.category,
                    shape.points,
                    name,
                    (shape.labels == c).astype(np.float32),
                    view=shape.view,
                    source="openad",
                )
            )
    return out


def read_adllm(path: str | Path) -> list[AffordanceSample]:
    """3D-ADLLM-style instruction/answer samples from one pickle."""
    path = Path(path)
    records = _as_list(safe_load_pickle(path), path)
    keys = (
        "instruction",
        "answer",
        "full_shape_coordinate",
        "GT",
        "shape_id",
        "semantic_class",
        "affordance_label",
    )
    out = []
    for i, rec in enumerate(records):
        _require(rec, keys, path, i)
        pts = _points(rec["full_shape_coordinate"], path, i)
        gt = np.asarray(rec["GT"], dtype=np.float32).reshape(-1)
        if gt.shape[0] != pts.shape[0]:
            raise ValueError(
                f"{path}: entry {i} GT has {gt.shape[0]} values for {pts.shape[0]} points"
            )
        out.append(
            AffordanceSample(
                str(rec["shape_id"]),
                category_of_semantic_class(str(rec["semantic_class"])),
                pts,
                str(rec["affordance_label"]),
                gt,
                instruction=str(rec["instruction"]),
                answer=str(rec["answer"]),
                source="adllm",
            )
        )
    return out


def read_partnet(directory: str | Path, split: str) -> list[PartSample]:
    """Part segmentation samples of ``split`` from ``{Class}-{level}/{split}-NN.npz|h5``."""
    directory = Path(directory)
    files = sorted(directory.glob(f"*/{split}-*.npz")) + sorted(directory.glob(f"*/{split}-*.h5"))
    if not files:
        raise FileNotFoundError(f"no {split}-*.npz or {split}-*.h5 files under {directory}/*/")
    out = []
    for path in files:
        category = category_of_semantic_class(path.parent.name.rsplit("-", 1)[0])
        if path.suffix == ".h5":
            try:
                import h5py
            except ImportError as exc:
                raise ImportError(
                    f"reading {path} needs h5py (pip install h5py), or convert "
                    "it to .npz with the same fields"
                ) from exc
            with h5py.File(path, "r") as f:
                data, labels = np.asarray(f["data"]), np.asarray(f["label_seg"])
                ids = [f"{path.stem}_{k}" for k in range(len(data))]
                names: tuple[str, ...] = ()
        else:
            with np.load(path, allow_pickle=False) as f:
                data, labels = f["data"], f["label_seg"]
                ids = (
                    [str(s) for s in f["shape_id"]]
                    if "shape_id" in f
                    else [f"{path.stem}_{k}" for k in range(len(data))]
                )
                names = tuple(str(n) for n in f["part_names"]) if "part_names" in f else ()
        if data.ndim != 3 or data.shape[2] != 3 or labels.shape != data.shape[:2]:
            raise ValueError(
                f"{path}: data {data.shape} / label_seg {labels.shape} must be (B, N, 3) / (B, N)"
            )
        for k in range(len(data)):
            out.append(
                PartSample(
                    ids[k], category, data[k].astype(np.float32), labels[k].astype(np.int64), names
                )
            )
    return out
