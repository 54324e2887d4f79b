"""AffordanceDetector on the synthetic tabletop (mug, box, ball, cup) with the tiny model: the
object a request names is chosen by its size, once encoded; stage timings add up."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from voxafford_core.cpu import PRECISION_ENV
from voxafford_core.detector import AffordanceDetector, DetectorConfig, named_object
from voxafford_core.perception.synthetic import render_scene
from voxafford_core.predictor import AffordancePredictor

MUG, BALL, CUP = (0.55, 0.04), (0.70, 0.27), (0.36, 0.25)


class CountingPredictor:
    """The real predictor, counting scene encodings."""

    def __init__(self, predictor: AffordancePredictor) -> None:
        self.predictor = predictor
        self.scenes = 0

    def set_scene(self, points: np.ndarray, *, categories=None) -> None:
        self.scenes += 1
        self.categories = categories
        self.predictor.set_scene(points, categories=categories)

    def query(self, text: str, *, category: str | None = None) -> np.ndarray:
        return self.predictor.query(text, category=category)

    def hint(self, text: str, category: str | None = None) -> str | None:
        return self.predictor.hint(text, category)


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
        ("grasp it", "cup", CUP, "cup"),
        ("grasp it", "apple", BALL, "fruit"),
        ("grasp it", "Coffee Mug", MUG, "mug"),
        ("grasp the cup", "", CUP, "cup"),  # the query names it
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
    # A query that names no object is told the category object_name gives (this model has no
    # presence head to guess one).
    told = category if query.startswith("grasp it") else ""
    assert d.told == told
    assert (f"the model was told it is a {told}" in d.message) == bool(told), d.message
    # The model is told what the object can be: the named category, else those its size fits.
    kinds = detector.predictor.categories
    if category:
        assert kinds == [category]
    else:
        assert "mug" in kinds and "pan" not in kinds, kinds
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


def _box(lo: tuple[float, float, float], hi: tuple[float, float, float], step: float = 0.005):
    axes = [np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid.astype(np.float32)


def _open_box(lo: tuple[float, float, float], hi: tuple[float, float, float]):
    """The walls and the bottom of a box, open at the top (a container)."""
    grid = _box(lo, hi)
    xy = grid[:, :2]
    on_wall = np.isclose(xy, lo[:2], atol=1e-6) | np.isclose(xy, hi[:2], atol=1e-6)
    return grid[on_wall.any(axis=1) | np.isclose(grid[:, 2], lo[2], atol=1e-6)]


# A mug seen in two pieces: a 7 x 7 cm open body (a cup's size alone) and its handle 1 cm beside
# it; together 10.5 x 7 cm, 9.5 cm tall: a mug. A ball (a solid) 30 cm away.
BODY = _open_box((0.0, 0.0, 0.0), (0.07, 0.07, 0.095))
HANDLE = _box((0.08, 0.025, 0.02), (0.105, 0.045, 0.075))
FAR_BALL = _box((0.40, 0.0, 0.0), (0.47, 0.07, 0.07))


def test_pieces_of_the_named_object_are_measured_together() -> None:
    from voxafford_core.detector import choose_object

    clusters = [BODY, FAR_BALL, HANDLE]
    choice = choose_object(clusters, "mug", None, 0.0, default=0)
    assert choice.index == 0 and choice.members == (0, 2) and not choice.note
    assert choice.size is not None and 0.10 < choice.size.major < 0.11
    assert "mug" not in choice.categories[0]  # the body alone is no mug ...
    assert "cup" in choice.categories[0]  # ... but a cup, which it still is alone
    cup = choose_object(clusters, "cup", None, 0.0, default=0)
    assert cup.index == 0 and cup.members == ()
    # Pieces farther apart than the gap are different objects.
    apart = [BODY, FAR_BALL, HANDLE + np.float32([0.05, 0.0, 0.0])]
    assert choose_object(apart, "mug", None, 0.0, default=0).index == -1


def test_a_cup_and_a_fruit_of_one_size_are_told_apart_by_their_tops() -> None:
    from voxafford_core.detector import choose_object

    rng = np.random.default_rng(0)
    d = rng.normal(size=(3000, 3))
    fruit = d / np.linalg.norm(d, axis=1, keepdims=True) * 0.036 + [0.3, 0.0, 0.036]
    cup = _open_box((0.0, 0.0, 0.0), (0.07, 0.07, 0.08))
    clusters = [cup, fruit.astype(np.float32)]
    # Both the footprint and the height of each fit either category; the perception's default
    # (the cup, cluster 0) does not decide it.
    assert choose_object(clusters, "fruit", None, 0.0, default=0).index == 1
    assert choose_object(clusters, "cup", None, 0.0, default=1).index == 0


def test_the_only_object_on_the_table_is_taken_whatever_its_size() -> None:
    from voxafford_core.detector import choose_object

    big_mug = _open_box((0.0, 0.0, 0.0), (0.16, 0.12, 0.14))  # larger than any generated mug
    one = choose_object([big_mug], "mug", None, 0.0, default=0)
    assert one.index == 0 and "outside a mug's size range" in one.note
    pieces = choose_object([BODY, HANDLE], "bottle", None, 0.0, default=0)
    assert pieces.index == 0 and pieces.members == (0, 1) and "in 2 pieces" in pieces.note
    # With two objects on the table, a name neither fits is refused.
    assert choose_object([big_mug, FAR_BALL], "mug", None, 0.0, default=0).index == -1


def test_joined_clusters_become_one_target_with_its_raw_points() -> None:
    from voxafford_core.perception.pipeline import PerceptionResult

    clusters = [BODY, FAR_BALL, HANDLE]
    fused = np.concatenate(clusters)
    bounds = np.cumsum([0] + [len(c) for c in clusters])
    rows = [np.arange(a, b) for a, b in itertools.pairwise(bounds)]
    result = PerceptionResult(
        True, "", fused=fused, object_points=BODY, clusters=clusters, object_index=0,
        cluster_indices=rows, _raw=fused.T.copy(), _inverse=np.arange(len(fused)),
    )  # fmt: skip
    joined = result.with_merged((2, 0))
    assert len(joined.clusters) == 2 and joined.object_index == 0
    assert len(joined.object_points) == len(BODY) + len(HANDLE)
    np.testing.assert_array_equal(joined.clusters[1], FAR_BALL)
    assert len(joined.raw_object_points()) == len(BODY) + len(HANDLE)
    assert "clusters [0, 2] joined" in joined.message
    with pytest.raises(ValueError, match="not all among the 3 clusters"):
        result.with_merged((0, 5))


def test_blas_threads_cap_numpy_blas_and_reject_negatives(scene, detector):
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads() -> set[int]:
        return {p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"}

    predictor = detector.predictor
    with threadpool_limits(limits=2, user_api="blas"):  # restored afterwards
        assert blas_threads() == {2}
        AffordanceDetector(DetectorConfig(blas_threads=1), predictor, scene.calibration)
        assert blas_threads() == {1}
        threadpool_limits(limits=2, user_api="blas")
        AffordanceDetector(DetectorConfig(blas_threads=0), predictor, scene.calibration)
        assert blas_threads() == {2}
    with pytest.raises(ValueError, match="blas_threads"):
        DetectorConfig(blas_threads=-1)


class PresencePredictor(CountingPredictor):
    """The real predictor's masks with a fixed presence probability."""

    has_presence = True

    def __init__(self, predictor: AffordancePredictor, presence: float) -> None:
        super().__init__(predictor)
        self.presence = presence

    def query(self, text: str, *, return_presence: bool = False, category: str | None = None):
        scores = self.predictor.query(text, category=category)
        return (scores, self.presence) if return_presence else scores


@pytest.mark.parametrize(("presence", "judged_absent"), [(0.93, False), (0.07, True)])
def test_the_answer_says_how_likely_the_object_affords_the_request(
    scene, presence: float, judged_absent: bool
) -> None:
    predictor = PresencePredictor(AffordancePredictor.from_preset("tiny", seed=0), presence)
    detector = AffordanceDetector(DetectorConfig(), predictor, scene.calibration)
    d = detector.detect(scene.clouds, "cut with the mug")
    assert d.success, d.message
    assert d.presence == pytest.approx(presence)
    assert f"presence {presence:.2f}" in d.message
    assert ("does not afford" in d.message) == judged_absent
    # The mask is the model's, whatever the presence: the caller decides what to do with it.
    np.testing.assert_array_equal(d.mask, d.scores >= d.threshold)


def test_a_request_below_min_presence_is_refused_with_the_reason(scene) -> None:
    predictor = PresencePredictor(AffordancePredictor.from_preset("tiny", seed=0), 0.07)
    detector = AffordanceDetector(DetectorConfig(min_presence=0.2), predictor, scene.calibration)
    d = detector.detect(scene.clouds, "cut with the mug")
    assert not d.success and d.num_masked == 0
    assert "does not afford 'cut with the mug'" in d.message and "min_presence" in d.message
    assert d.presence == pytest.approx(0.07)
    predictor.presence = 0.5
    assert detector.detect(scene.clouds, "cut with the mug").success
    with pytest.raises(ValueError, match="min_presence"):
        DetectorConfig(min_presence=1.5)


def test_llm_precision_is_a_model_field_checked_and_passed_to_the_predictor(monkeypatch, scene):
    with pytest.raises(ValueError, match="llm_precision"):
        DetectorConfig(llm_precision="half")
    monkeypatch.delenv(PRECISION_ENV, raising=False)
    plain = AffordanceDetector(
        DetectorConfig(preset="tiny", llm_precision="plain"), calibration=scene.calibration
    )
    assert plain.predictor.llm_precision == "plain"
    # A change of precision loads the model again; another field keeps the loaded one.
    fused = plain.reconfigured(DetectorConfig(preset="tiny", llm_precision="float32"))
    assert fused.predictor.llm_precision == "float32"
    assert fused.predictor is not plain.predictor
    kept = fused.reconfigured(DetectorConfig(preset="tiny", llm_precision="float32", samplings=2))
    assert kept.predictor is fused.predictor
    # auto reads the environment where it is set, else what the CPU offers.
    monkeypatch.setenv(PRECISION_ENV, "plain")
    auto = AffordanceDetector(DetectorConfig(preset="tiny"), calibration=scene.calibration)
    assert auto.predictor.llm_precision == "plain"
