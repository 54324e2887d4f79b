"""The generator CLI writes the real formats; the readers load them (and hand-written fixtures)."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from voxafford_core.data.affordances import AFFORDANCES, CATEGORY_AFFORDANCES, OPENAD_CLASSES
from voxafford_core.data.datasets import (
    AffordanceDataset,
    AffordanceDatasetConfig,
    collate_affordance,
)
from voxafford_core.data.generate import GeneratorConfig, generate, main, render_partial
from voxafford_core.data.readers import (
    UnsafePickleError,
    openad_to_samples,
    read_adllm,
    read_affordancenet,
    read_openad,
    read_partnet,
    safe_load_pickle,
)
from voxafford_core.data.shapes import CATEGORIES, PART_NAMES, make_shape

N = 2048


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("procedural")
    main(["--out", str(out), "--seed", "5", "--shapes-per-class", "1", "--val-fraction", "0",
          "--dense-points", "3000", "--views-per-shape", "2", "--rotations-per-shape", "2",
          "--no-progress"])  # fmt: skip
    return out


def test_generator_writes_every_format(generated: Path) -> None:
    for name in ("full_shape", "partial", "rotate"):
        for split in ("train", "val", "test"):
            assert (generated / "affordancenet" / f"{name}_{split}_data.pkl").is_file()
    for name in ("full_shape", "partial_view"):
        for split in ("train", "val"):
            assert (generated / "openad" / f"{name}_{split}_data.pkl").is_file()
    assert (generated / "adllm" / "instruction_train_data.pkl").is_file()
    assert (generated / "partnet" / "Mug-1" / "train-00.npz").is_file()
    assert (generated / "manifest.json").is_file()
    raw = safe_load_pickle(generated / "affordancenet" / "full_shape_train_data.pkl")
    rec = raw[0]
    assert set(rec) == {"shape_id", "semantic class", "affordance", "full_shape"}
    assert rec["affordance"] == list(AFFORDANCES)
    assert rec["full_shape"]["coordinate"].shape == (N, 3)
    assert set(rec["full_shape"]["label"]) == set(AFFORDANCES)


def test_affordancenet_full_partial_rotate(generated: Path) -> None:
    full = read_affordancenet(generated / "affordancenet", "train", "full")
    assert len(full) == sum(len(t) for t in CATEGORY_AFFORDANCES.values())
    assert {s.category for s in full} == set(CATEGORIES)
    for s in full:
        assert s.points.shape == (N, 3) and s.points.dtype == np.float32
        assert s.scores.shape == (N,) and np.any(s.scores >= 0.5)
        assert np.linalg.norm(s.points, axis=1).max() == pytest.approx(1.0, abs=0.05)
        assert np.abs(s.points.mean(0)).max() < 0.05
    mug = {s.affordance: s for s in full if s.category == "mug"}
    assert set(mug) == set(CATEGORY_AFFORDANCES["mug"])
    partial = read_affordancenet(generated / "affordancenet", "train", "partial")
    assert {s.view for s in partial} == {"view_0", "view_1"}
    assert all(s.points.shape == (N, 3) for s in partial)
    rotated = read_affordancenet(generated / "affordancenet", "train", "rotate", rotate="so3")
    by_key = {(s.shape_id, s.affordance): s for s in full}
    for s in rotated[:10]:
        ref = by_key[(s.shape_id, s.affordance)]
        np.testing.assert_allclose(
            np.linalg.norm(s.points, axis=1), np.linalg.norm(ref.points, axis=1), atol=1e-5
        )
        np.testing.assert_array_equal(s.scores, ref.scores)
    assert read_affordancenet(generated / "affordancenet", "test", "full") == []


def test_partial_views_differ_from_the_full_shape(generated: Path) -> None:
    full = read_affordancenet(generated / "affordancenet", "train", "full")
    partial = read_affordancenet(generated / "affordancenet", "train", "partial")
    f = next(s for s in full if s.category == "mug")
    p = next(s for s in partial if s.category == "mug" and s.affordance == f.affordance)
    # A view sees roughly one side: the cloud is not the full shape resampled.
    assert not np.allclose(np.sort(p.points[:, 0]), np.sort(f.points[:, 0]), atol=0.02)


def test_openad_labels_and_vocabularies(generated: Path) -> None:
    shapes = read_openad(generated / "openad", "train")
    assert len(shapes) == len(CATEGORIES)
    for s in shapes:
        assert s.classes == OPENAD_CLASSES and s.labels.dtype == np.int64
        assert s.labels.min() >= 0 and s.labels.max() < 19 and s.points.shape == (N, 3)
    views = read_openad(generated / "openad", "train", partial=True)
    assert len(views) == 2 * len(CATEGORIES)
    closed = openad_to_samples(shapes)
    opened = openad_to_samples(shapes, vocabulary="open")
    assert len(closed) == len(opened)
    assert "grasp" in {s.affordance for s in closed} and "grab" in {s.affordance for s in opened}
    assert "none" not in {s.affordance for s in closed}
    mug = next(s for s in shapes if s.category == "mug")
    full = read_affordancenet(generated / "affordancenet", "train", "full")
    handle = next(s for s in full if s.category == "mug" and s.affordance == "grasp")
    # One label per point: grasp where the handle is, except where an overlapping region
    # (move covers body and handle) scores higher near the handle's ends.
    grasp = mug.labels == 0
    assert np.all(handle.scores[grasp] >= 0.5)
    assert grasp.sum() >= 0.7 * np.sum(handle.scores >= 0.5)


def test_adllm_and_partnet(generated: Path) -> None:
    samples = read_adllm(generated / "adllm" / "instruction_train_data.pkl")
    assert len(samples) == sum(len(t) for t in CATEGORY_AFFORDANCES.values())
    for s in samples:
        assert s.instruction and s.answer.endswith("[SEG].") and s.points.shape == (N, 3)
        assert s.affordance in AFFORDANCES and np.any(s.scores >= 0.5)
    parts = read_partnet(generated / "partnet", "train")
    assert len(parts) == len(CATEGORIES)
    for p in parts:
        assert p.part_names == PART_NAMES[p.category]
        assert p.points.shape == (N, 3) and p.part_ids.max() < len(p.part_names)
    with pytest.raises(FileNotFoundError, match="no val"):
        read_partnet(generated / "partnet", "val")


def test_generation_is_deterministic_for_a_seed(tmp_path: Path) -> None:
    cfg = dict(shapes_per_class=1, dense_points=2048, views_per_shape=1, rotations_per_shape=1,
               categories=("mug", "knife"), progress=False)  # fmt: skip
    generate(GeneratorConfig(out=str(tmp_path / "a"), seed=1, **cfg))
    generate(GeneratorConfig(out=str(tmp_path / "b"), seed=1, **cfg))
    generate(GeneratorConfig(out=str(tmp_path / "c"), seed=2, **cfg))
    name = "affordancenet/partial_train_data.pkl"
    a, b, c = ((tmp_path / d / name).read_bytes() for d in "abc")
    assert a == b and a != c


def test_generator_config_is_validated() -> None:
    with pytest.raises(ValueError, match="val_fraction"):
        GeneratorConfig(val_fraction=1.5)
    with pytest.raises(ValueError, match="dense_points"):
        GeneratorConfig(points=4096, dense_points=1000)
    with pytest.raises(ValueError, match="teapot"):
        GeneratorConfig(categories=("teapot",))


def test_render_partial_sees_the_near_side() -> None:
    bowl = make_shape("bowl", np.random.default_rng(0))
    pts, parts, normals = bowl.sample_points(6000, np.random.default_rng(0), with_normals=True)
    occ = bowl.sample_points(24000, np.random.default_rng(1))[0]
    centre, scale = pts.mean(0), np.linalg.norm(pts - pts.mean(0), axis=1).max()
    pts, occ = (pts - centre) / scale, (occ - centre) / scale
    bottom, inner = parts == bowl.part_id("bottom"), parts == bowl.part_id("inner")
    from_above = np.zeros(len(pts), bool)
    from_above[render_partial(pts, np.array([0, 0, 1.0]), 80, 0.025, occ, normals)] = True
    from_below = np.zeros(len(pts), bool)
    from_below[render_partial(pts, np.array([0, 0, -1.0]), 80, 0.025, occ, normals)] = True
    assert from_above[inner].mean() > 0.8 and from_above[bottom].mean() == 0.0
    assert from_below[bottom].mean() > 0.8 and from_below[inner].mean() == 0.0
    # Without normals a thin wall leaks a little, but occlusion alone still does most of it.
    leak = np.zeros(len(pts), bool)
    leak[render_partial(pts, np.array([0, 0, 1.0]), 80, 0.025, occ)] = True
    assert leak[inner].mean() > 0.8 and leak[bottom].mean() < 0.2


# --- fixtures written by hand in the real formats ---------------------------------------------


def test_readers_on_hand_written_fixtures(tmp_path: Path) -> None:
    coords = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32)
    labels = {a: np.zeros(4, np.float32) for a in AFFORDANCES}
    labels["grasp"] = np.array([1.0, 0.7, 0.2, 0.0], np.float32)
    rec = {"shape_id": "abc", "semantic class": "Mug", "affordance": list(AFFORDANCES),
           "full_shape": {"coordinate": coords, "label": labels}}  # fmt: skip
    with (tmp_path / "full_shape_val_data.pkl").open("wb") as f:
        pickle.dump([rec], f, protocol=2)  # old protocol, as older dumps use
    rot = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], np.float32)
    with (tmp_path / "rotate_val_data.pkl").open("wb") as f:
        pickle.dump([{"shape_id": "abc", "rotate": {"z": {"r0": rot}}}], f)
    (s,) = read_affordancenet(tmp_path, "val")
    assert (s.shape_id, s.category, s.affordance) == ("abc", "mug", "grasp")
    np.testing.assert_array_equal(s.scores, labels["grasp"])
    (r,) = read_affordancenet(tmp_path, "val", "rotate")
    np.testing.assert_allclose(r.points, coords @ rot.T)
    openad = {
        "shape_id": "x",
        "semantic class": "Chair",
        "affordance": list(OPENAD_CLASSES),
        "partial": {"v0": {"coordinate": coords, "label": np.array([5, 5, 18, 6])}},
    }
    with (tmp_path / "partial_view_val_data.pkl").open("wb") as f:
        pickle.dump([openad], f)
    (o,) = read_openad(tmp_path, "val", partial=True)
    assert o.view == "v0" and o.category == "chair"
    names = sorted(s.affordance for s in openad_to_samples([o], vocabulary="open"))
    assert names == ["bear", "take a seat"]
    adllm = {"instruction": "where to sit?", "answer": "here [SEG].", "full_shape_coordinate":
             coords, "GT": np.array([1, 0, 0, 1.0]), "shape_id": "y", "semantic_class": "Chair",
             "affordance_label": "sittable"}  # fmt: skip
    with (tmp_path / "adllm.pkl").open("wb") as f:
        pickle.dump([adllm], f)
    (a,) = read_adllm(tmp_path / "adllm.pkl")
    assert a.instruction == "where to sit?" and a.scores.tolist() == [1, 0, 0, 1]
    (tmp_path / "Chair-1").mkdir()
    np.savez(
        tmp_path / "Chair-1" / "test-00.npz", data=coords[None], label_seg=np.array([[0, 1, 1, 2]])
    )
    (p,) = read_partnet(tmp_path, "test")
    assert p.category == "chair" and p.part_ids.tolist() == [0, 1, 1, 2] and p.part_names == ()
    with (tmp_path / "bad_val_data.pkl").open("wb") as f:
        pickle.dump([{"shape_id": "z"}], f)
    os.replace(tmp_path / "bad_val_data.pkl", tmp_path / "full_shape_val_data.pkl")
    with pytest.raises(ValueError, match="lacks"):
        read_affordancenet(tmp_path, "val")


class _Evil:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_restricted_unpickler_refuses_code(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "full_shape_train_data.pkl"
    path.write_bytes(pickle.dumps([{"shape_id": _Evil(str(marker))}]))
    with pytest.raises(UnsafePickleError, match="refusing to load"):
        safe_load_pickle(path)
    with pytest.raises(UnsafePickleError):
        read_affordancenet(tmp_path, "train")
    assert not marker.exists()
    path.write_bytes(pickle.dumps(torch.nn.Linear(2, 2)))
    with pytest.raises(UnsafePickleError, match="torch"):
        safe_load_pickle(path)
    path.write_bytes(pickle.dumps({"a": np.arange(3), "b": np.float32(2.5), "c": (1, "x")}))
    data = safe_load_pickle(path)
    assert data["a"].tolist() == [0, 1, 2] and data["b"] == 2.5 and data["c"] == (1, "x")


def test_dataset_closed_and_open_set(generated: Path) -> None:
    samples = read_adllm(generated / "adllm" / "instruction_train_data.pkl")
    closed = AffordanceDataset(samples)
    item = closed[0]
    assert item["points"].shape == (N, 3) and item["points"].dtype == torch.float32
    assert item["instruction"] == samples[0].instruction
    assert torch.equal(item["target"], (item["scores"] >= 0.5).float())
    opened = AffordanceDataset(samples, AffordanceDatasetConfig(vocabulary="open", seed=3))
    grasp = [i for i, s in enumerate(samples) if s.affordance == "grasp"]
    texts = [opened[i]["instruction"].lower() for i in grasp]
    assert all("grab" in t and "grasp" not in t for t in texts)
    assert opened[grasp[0]]["instruction"] == opened[grasp[0]]["instruction"]  # fixed per index
    batch = collate_affordance([opened[i] for i in range(3)])
    assert batch["points"].shape == (3, N, 3) and batch["target"].shape == (3, N)
    assert len(batch["instruction"]) == 3
    with pytest.raises(ValueError, match="vocabulary"):
        AffordanceDatasetConfig(vocabulary="both")
    with pytest.raises(ValueError, match="at least one"):
        AffordanceDataset([])
