"""Procedural affordance data in the real data sets' own formats.

``python -m voxafford_core.data.generate --out DIR --seed N --shapes-per-class N`` writes

- ``DIR/affordancenet/``: 3D AffordanceNet pickles ``full_shape_{split}_data.pkl``,
  ``partial_{split}_data.pkl`` and ``rotate_{split}_data.pkl`` (splits train, val, test);
- ``DIR/openad/``: OpenAD pickles ``full_shape_{split}_data.pkl`` and
  ``partial_view_{split}_data.pkl`` with one integer label per point over 19 classes (train,
  val);
- ``DIR/adllm/``: 3D-ADLLM-style instruction/answer pickles ``instruction_{split}_data.pkl``;
- ``DIR/partnet/{Class}-1/{split}-00.npz``: part segmentation for stage-1 pre-training, with
  PartNet sem_seg's fields ``data`` (B, N, 3) and ``label_seg`` (B, N), plus ``part_names`` and
  ``shape_id`` (npz rather than h5, which would need h5py);
- ``DIR/manifest.json``: the configuration and the counts.

Every shape's randomness comes from ``(seed, category, index)``, so output is deterministic for
a seed and independent of the order of generation; a seed never used for training gives
held-out shapes.

Points: a dense area-weighted sample of the mesh is labelled once (soft scores, see
:mod:`voxafford_core.data.affordances`); the full shape is 2048 of those points and a partial
view is the subset a depth camera sees from a random viewpoint above the table (z-buffer on
the dense sample), resampled to 2048. Coordinates are normalised to the unit sphere (centroid
at the origin, largest norm 1) and jittered with Gaussian noise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from voxafford_core.config import check_positive, check_range, param, to_dict
from voxafford_core.data.affordances import (
    AFFORDANCES,
    CATEGORY_AFFORDANCES,
    OPENAD_CLASSES,
    SEMANTIC_CLASS,
    affordance_scores,
    hard_labels,
)
from voxafford_core.data.instructions import make_answer, make_instruction
from voxafford_core.data.shapes import CATEGORIES, PART_NAMES, make_shape

__all__ = ["GeneratorConfig", "generate", "main", "normalize", "render_partial", "split_of"]

SPLITS = ("train", "val", "test")


@dataclass
class GeneratorConfig:
    """Configuration of the procedural data generator."""

    out: str = param("data/procedural", description="output directory")
    seed: int = param(0, description="random seed; an unused seed gives held-out shapes")
    shapes_per_class: int = param(10, description="shapes generated per category")
    points: int = param(2048, description="points per full shape and per partial view")
    dense_points: int = param(8192, description="dense surface sample labelled once per shape")
    val_fraction: float = param(0.2, description="fraction of each category's shapes in val")
    test_fraction: float = param(0.0, description="fraction of each category's shapes in test")
    views_per_shape: int = param(4, description="partial views per shape")
    rotations_per_shape: int = param(4, description="rotation matrices per kind (z, so3)")
    noise_std: float = param(0.005, description="Gaussian jitter in unit-sphere units")
    band: float = param(0.1, description="soft-label boundary band width in unit-sphere units")
    random_yaw: bool = param(True, description="rotate each shape by a random yaw about z")
    view_resolution: int = param(80, description="z-buffer grid cells across the unit sphere")
    view_tolerance: float = param(0.025, description="depth tolerance of visibility (units)")
    categories: tuple[str, ...] = param(CATEGORIES, description="categories to generate")
    progress: bool = param(True, description="show a tqdm progress bar")

    def __post_init__(self) -> None:
        name = type(self).__name__
        for field in (
            "shapes_per_class",
            "points",
            "views_per_shape",
            "rotations_per_shape",
            "view_resolution",
            "band",
            "view_tolerance",
        ):
            check_positive(name, field, getattr(self, field))
        if self.dense_points < self.points:
            raise ValueError(
                f"{name}.dense_points must be >= points ({self.points}), got {self.dense_points}"
            )
        check_range(name, "val_fraction", self.val_fraction, 0.0, 1.0)
        check_range(name, "test_fraction", self.test_fraction, 0.0, 1.0 - self.val_fraction)
        check_range(name, "noise_std", self.noise_std, 0.0, 0.1)
        self.categories = tuple(self.categories)
        unknown = sorted(set(self.categories) - set(CATEGORIES))
        if unknown:
            raise ValueError(f"{name}.categories has unknown {unknown}; known: {list(CATEGORIES)}")


def normalize(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre ``(N, 3)`` points on their centroid and scale the largest norm to 1.

    Returns ``(normalised points, centroid (3,), scale)`` as AffordanceNet's ``pc_normalize``.
    """
    centroid = points.mean(axis=0)
    centred = points - centroid
    scale = float(np.linalg.norm(centred, axis=1).max())
    if not scale > 0:
        raise ValueError("cannot normalise a point cloud whose points all coincide")
    return centred / scale, centroid, scale


def render_partial(
    points: np.ndarray,
    direction: np.ndarray,
    resolution: int,
    tolerance: float,
    occluders: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> np.ndarray:
    """Indices of the points a camera looking along ``-direction`` sees (z-buffer).

    ``points`` ``(N, 3)`` lie in the unit sphere; ``direction`` points from the object towards
    the camera. A point is visible within ``tolerance`` of the front depth of its cell, and
    within ``4 * tolerance`` of the front depth of the 3x3 cells around it: the wider test
    closes holes between samples (a far surface showing through an empty front cell) without
    hiding steep surfaces, whose depth changes a lot across neighbouring cells. ``occluders``
    ``(M, 3)``, a denser sample of the same surface, fill the depth buffer too, so that front
    cells are rarely empty (a few samples per cell are needed for a thin wall to hide what is
    behind it). With ``normals`` ``(N, 3)`` (outward), points facing away from the camera are
    culled: the far side of a wall thinner than the depth tolerance (a pan's bottom under its
    cooking surface) is never seen.
    """
    d = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(helper, d)
    right /= np.linalg.norm(right)
    up = np.cross(d, right)

    def project(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uv = np.stack([p @ right, p @ up], axis=1)
        cell = np.clip(((uv + 1.0) / 2.0 * resolution).astype(np.int64), 0, resolution - 1)
        return cell[:, 0] * resolution + cell[:, 1], -(p @ d)  # smaller depth is nearer

    flat, depth = project(points)
    zbuf = np.full(resolution * resolution, np.inf)
    np.minimum.at(zbuf, flat, depth)
    if occluders is not None:
        np.minimum.at(zbuf, *project(occluders))
    zimg = zbuf.reshape(resolution, resolution)
    padded = np.pad(zimg, 1, constant_values=np.inf)
    filtered = np.min(
        [padded[i : i + resolution, j : j + resolution] for i in range(3) for j in range(3)], 0
    )
    visible = (depth <= zbuf[flat] + tolerance) & (
        depth <= filtered.reshape(-1)[flat] + 4 * tolerance
    )
    if normals is not None:
        visible &= normals @ d > 0.0
    return np.nonzero(visible)[0]


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def split_of(index: int, count: int, val_fraction: float, test_fraction: float) -> str:
    """The split of shape ``index`` of ``count``: the last shapes go to val, then test."""
    n_val, n_test = round(count * val_fraction), round(count * test_fraction)
    if index >= count - n_test:
        return "test"
    if index >= count - n_test - n_val:
        return "val"
    return "train"


def _sample(rng: np.random.Generator, n_from: int, n: int) -> np.ndarray:
    return rng.choice(n_from, size=n, replace=n_from < n)


def _shape_records(config: GeneratorConfig, category: str, index: int) -> dict:
    """Everything generated for one shape (all formats), as plain numpy."""
    rng = np.random.default_rng([config.seed, CATEGORIES.index(category), index])
    mesh = make_shape(category, rng)
    dense, dense_parts, normals = mesh.sample_points(config.dense_points, rng, with_normals=True)
    if config.random_yaw:
        yaw = _yaw(rng.uniform(0.0, 2.0 * np.pi))
        dense, normals = dense @ yaw.T, normals @ yaw.T
    dense, centroid, scale = normalize(dense)
    occluders = mesh.sample_points(3 * config.dense_points, rng)[0]
    if config.random_yaw:
        occluders = occluders @ yaw.T
    occluders = (occluders - centroid) / scale
    scores = affordance_scores(category, dense, dense_parts, band=config.band, normals=normals)
    labels = hard_labels(scores)

    def cloud(idx: np.ndarray) -> dict:
        coords, _, _ = normalize(dense[idx])
        coords = coords + rng.normal(0.0, config.noise_std, coords.shape)
        return {
            "coordinate": coords.astype(np.float32),
            "scores": {a: scores[a][idx] for a in AFFORDANCES},
            "label": labels[idx],
            "parts": dense_parts[idx],
        }

    full = cloud(_sample(rng, len(dense), config.points))
    views = {}
    for v in range(config.views_per_shape):
        elevation = rng.uniform(math.radians(10.0), math.radians(70.0))
        azimuth = rng.uniform(0.0, 2.0 * np.pi)
        direction = np.array(
            [
                math.cos(elevation) * math.cos(azimuth),
                math.cos(elevation) * math.sin(azimuth),
                math.sin(elevation),
            ]
        )
        visible = render_partial(
            dense, direction, config.view_resolution, config.view_tolerance, occluders, normals
        )
        views[f"view_{v}"] = cloud(visible[_sample(rng, len(visible), config.points)])
    rotations = {
        "z": {
            f"r{r}": _yaw(rng.uniform(0, 2 * np.pi)).astype(np.float32)
            for r in range(config.rotations_per_shape)
        },
        "so3": {
            f"r{r}": _random_rotation(rng).astype(np.float32)
            for r in range(config.rotations_per_shape)
        },
    }
    instructions = {a: make_instruction(category, a, rng) for a in CATEGORY_AFFORDANCES[category]}
    return {"full": full, "views": views, "rotations": rotations, "instructions": instructions}


def _dump(path: Path, obj: object) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        pickle.dump(obj, f, protocol=4)


def generate(config: GeneratorConfig) -> dict:
    """Generate the data set into ``config.out``; returns the manifest (also written)."""
    from tqdm import tqdm

    out = Path(config.out)
    aff_full: dict[str, list] = {s: [] for s in SPLITS}
    aff_partial: dict[str, list] = {s: [] for s in SPLITS}
    aff_rotate: dict[str, list] = {s: [] for s in SPLITS}
    open_full: dict[str, list] = {s: [] for s in SPLITS}
    open_partial: dict[str, list] = {s: [] for s in SPLITS}
    adllm: dict[str, list] = {s: [] for s in SPLITS}
    partnet: dict[tuple[str, str], list] = {}
    jobs = [(c, i) for c in config.categories for i in range(config.shapes_per_class)]
    for category, index in tqdm(jobs, desc="shapes", disable=not config.progress):
        rec = _shape_records(config, category, index)
        split = split_of(index, config.shapes_per_class, config.val_fraction, config.test_fraction)
        shape_id = f"{category}_s{config.seed}_{index:05d}"
        semantic = SEMANTIC_CLASS[category]
        head = {"shape_id": shape_id, "semantic class": semantic}
        full, views = rec["full"], rec["views"]
        aff_full[split].append(
            {
                **head,
                "affordance": list(AFFORDANCES),
                "full_shape": {"coordinate": full["coordinate"], "label": full["scores"]},
            }
        )
        aff_partial[split].append(
            {
                **head,
                "affordance": list(AFFORDANCES),
                "partial": {
                    k: {"coordinate": v["coordinate"], "label": v["scores"]}
                    for k, v in views.items()
                },
            }
        )
        aff_rotate[split].append(
            {**head, "affordance": list(AFFORDANCES), "rotate": rec["rotations"]}
        )
        open_full[split].append(
            {
                **head,
                "affordance": list(OPENAD_CLASSES),
                "full_shape": {"coordinate": full["coordinate"], "label": full["label"]},
            }
        )
        open_partial[split].append(
            {
                **head,
                "affordance": list(OPENAD_CLASSES),
                "partial": {
                    k: {"coordinate": v["coordinate"], "label": v["label"]}
                    for k, v in views.items()
                },
            }
        )
        for aff, instruction in rec["instructions"].items():
            adllm[split].append(
                {
                    "shape_id": shape_id,
                    "semantic_class": semantic,
                    "affordance_label": aff,
                    "instruction": instruction,
                    "answer": make_answer(category, aff),
                    "full_shape_coordinate": full["coordinate"],
                    "GT": full["scores"][aff],
                }
            )
        partnet.setdefault((semantic, split), []).append((shape_id, full))

    counts: dict[str, dict[str, int]] = {}
    for split in SPLITS:
        _dump(out / "affordancenet" / f"full_shape_{split}_data.pkl", aff_full[split])
        _dump(out / "affordancenet" / f"partial_{split}_data.pkl", aff_partial[split])
        _dump(out / "affordancenet" / f"rotate_{split}_data.pkl", aff_rotate[split])
        _dump(out / "adllm" / f"instruction_{split}_data.pkl", adllm[split])
        counts[split] = {"shapes": len(aff_full[split]), "instructions": len(adllm[split])}
    # OpenAD ships train and val only; val is its evaluation split.
    for split in ("train", "val"):
        _dump(out / "openad" / f"full_shape_{split}_data.pkl", open_full[split])
        _dump(out / "openad" / f"partial_view_{split}_data.pkl", open_partial[split])
    for (semantic, split), items in partnet.items():
        category = next(c for c, s in SEMANTIC_CLASS.items() if s == semantic)
        path = out / "partnet" / f"{semantic}-1" / f"{split}-00.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            path,
            data=np.stack([f["coordinate"] for _, f in items]).astype(np.float32),
            label_seg=np.stack([f["parts"] for _, f in items]).astype(np.int64),
            shape_id=np.array([s for s, _ in items]),
            part_names=np.array(PART_NAMES[category]),
        )
    manifest = {
        "config": to_dict(config),
        "counts": counts,
        "categories": list(config.categories),
        "affordances": list(AFFORDANCES),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return manifest


def _parse(argv: Sequence[str] | None) -> GeneratorConfig:
    parser = argparse.ArgumentParser(
        prog="python -m voxafford_core.data.generate", description=__doc__.split("\n\n")[0]
    )
    for f in dataclasses.fields(GeneratorConfig):
        flag = "--" + f.name.replace("_", "-")
        help_text = f.metadata["description"]
        if f.name == "categories":
            parser.add_argument(flag, nargs="+", default=list(f.default), help=help_text)
        elif f.type in ("bool", bool):
            parser.add_argument(
                flag, action=argparse.BooleanOptionalAction, default=f.default, help=help_text
            )
        else:
            kind = {"int": int, "float": float, "str": str}[str(f.type)]
            parser.add_argument(flag, type=kind, default=f.default, help=help_text)
    args = parser.parse_args(argv)
    return GeneratorConfig(**{k: v for k, v in vars(args).items()})


def main(argv: Sequence[str] | None = None) -> None:
    manifest = generate(_parse(argv))
    print(json.dumps(manifest["counts"]))


if __name__ == "__main__":
    main()
