"""AffordanceDetector on the synthetic tabletop (mug, box, ball, can) with the tiny model: the
object a request names is chosen by its size, once encoded; stage timings add up."""

from __future__ import annotations

import numpy as np
import pytest

from voxafford_core.detector import AffordanceDetector, DetectorConfig, named_object
from voxafford_core.perception.synthetic import render_scene
from voxafford_core.predictor import AffordancePredictor

MUG, BALL, CAN = (0.55, 0.04), (0.70, 0.27), (0.36, 0.25)


class CountingPredictor:
    """The real predictor, counting scene encodings."""

    def __init__(self, predictor: AffordancePredictor) -> None:
        self.predictor = predictor
        self.scenes = 0

    def set_scene(self, points: np.ndarray) -> None:
        self.scenes += 1
        self.predictor.set_scene(points)

    def query(self, text: str) -> np.ndarray:
        return self.predictor.query(text)


@pytest.fixture(scope="module")
def scene():
    return render_scene(width=240, height=216, seed=1)


@pytest.fixture(scope="module")
def detector(scene):
    predictor = CountingPredictor(AffordancePredictor.from_preset("tiny", seed=0))
    return AffordanceDetector(DetectorConfig(), predictor, scene.calibration)


def _near(points: np.ndarray, xy: tuple[float, float]) -> bool:
    return bool(np.linalg.norm(points[:, :2].mean(axis=0) - xy) < 0.02)


def _stages_add_up(timings: dict[str, float]) -> None:
    stages = sum(v for k, v in timings.items() if k != "total")
    assert timings["total"] == pytest.approx(stages, rel=1e-9)
    assert all(v >= 0 for v in timings.values())


@pytest.mark.parametrize(
    ("query", "object_name", "xy", "category"),
    [
        ("grasp it", "cup", CAN, "cup"),
        ("grasp it", "apple", BALL, "fruit"),
        ("grasp it", "Coffee Mug", MUG, "mug"),
        ("grasp the cup", "", CAN, "cup"),  # the query names it
        ("grasp the mug by its handle", "", MUG, "mug"),
        ("grasp it by the handle", "", MUG, ""),  # nothing named: nearest the centre
    ],
)
def test_the_named_object_is_chosen_and_encoded_once(
    detector, scene, query: str, object_name: str, xy, category: str
) -> None:
    before = detector.predictor.scenes
    d = detector.detect(scene.clouds, query, object_name=object_name)
    assert d.success, d.message
    assert _near(d.points, xy), d.points.mean(axis=0)
    assert d.category == category
    assert detector.predictor.scenes - before == 1  # one scene encoding per request
    assert "3 cameras fused" in d.message
    assert sorted(d.cameras) == sorted(scene.clouds)
    _stages_add_up(d.timings)
    assert {"check", "perception_cluster", "set_scene", "query", "mask"} <= set(d.timings)
    assert ("choose_object" in d.timings) == bool(category)


def test_a_name_no_cluster_matches_names_what_was_found(detector, scene) -> None:
    before = detector.predictor.scenes
    d = detector.detect(scene.clouds, "grasp it", object_name="bottle")
    assert not d.success
    assert d.message.startswith("no bottle on the table"), d.message
    assert "none of the 4 object(s)" in d.message
    assert "mug" in d.message and "cup" in d.message and "cm footprint" in d.message
    assert detector.predictor.scenes == before  # nothing encoded
    assert d.choice is not None and d.choice.index == -1 and len(d.choice.sizes) == 4
    _stages_add_up(d.timings)
    # Named in the query instead: the same choice, and the reply says where to change it.
    d = detector.detect(scene.clouds, "grasp the bottle by its neck")
    assert not d.success and "no bottle on the table" in d.message
    assert "in the query" in d.message


@pytest.mark.parametrize("name", ["teapot", "🙂", "\x00", "x" * 50])
def test_unknown_words_get_the_known_categories(detector, scene, name: str) -> None:
    d = detector.detect(scene.clouds, "grasp it", object_name=name)
    assert not d.success
    assert "names no object category the model knows" in d.message
    assert "mug" in d.message and "bottle" in d.message
    assert d.perception is None  # refused before any work
    _stages_add_up(d.timings)


def test_bad_requests_still_time_their_stages(detector, scene) -> None:
    d = detector.detect(scene.clouds, "grasp it", object_name="m" * 400)
    assert not d.success and "object_name has 400 characters" in d.message
    d = detector.detect({}, "grasp the mug")
    assert not d.success and "no clouds" in d.message
    _stages_add_up(d.timings)


def test_named_object() -> None:
    assert named_object("grasp the mug by its handle") == "mug"
    assert named_object("grasp the mug", "glass") == "cup"  # object_name wins
    assert named_object("put it on the table") == ""  # a table is not the object
    assert named_object("grasp it", " ") == ""
    with pytest.raises(ValueError, match="teapot"):
        named_object("grasp it", "teapot")
