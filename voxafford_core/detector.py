"""Affordance detection on a tabletop scene: perception front end + VoxAfford predictor.

This is everything ``affordance_node`` does between decoding clouds and encoding the reply, so
the node stays a thin adapter and the logic is testable without ROS:

1. the perception pipeline fuses the cameras' clouds and chooses the target object (when the
   request names an object, or the query names a known object category, and several objects
   are on the table, each candidate is scored by the model and the best one wins);
2. the predictor encodes the object once (``set_scene``) and answers the query;
3. scores are thresholded into a mask.

Bad requests and bad input never raise: :meth:`AffordanceDetector.detect` returns a
:class:`Detection` with ``success=False`` and a message that says what was wrong.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from voxafford_core.config import check_choice, param
from voxafford_core.perception.config import PerceptionConfig
from voxafford_core.perception.pipeline import PerceptionPipeline, PerceptionResult

DTYPES = ("float32", "bfloat16", "float16")

#: Object words a query may name, mapped to the category the model knows them by.
OBJECT_WORDS: dict[str, str] = {
    "mug": "mug",
    "cup": "cup",
    "glass": "cup",
    "bowl": "bowl",
    "bottle": "bottle",
    "knife": "knife",
    "scissors": "scissors",
    "pan": "pan",
    "pot": "pan",
    "ladle": "ladle",
    "spoon": "ladle",
    "fruit": "fruit",
    "apple": "fruit",
    "orange": "fruit",
    "vase": "vase",
    "bag": "bag",
    "laptop": "laptop",
}


def named_object(query: str, object_name: str = "") -> str:
    """The object a request names: ``object_name`` if given, else an object word in the query."""
    if object_name.strip():
        return object_name.strip().lower()
    for word in re.findall(r"[a-z]+", query.lower()):
        if word in OBJECT_WORDS:
            return word
        if word.endswith("s") and word[:-1] in OBJECT_WORDS:
            return word[:-1]
    return ""


@dataclass
class DetectorConfig:
    """The model side of ``affordance_node`` (the perception side is ``perception``)."""

    checkpoint: str = param(
        "",
        description="Checkpoint directory (model.safetensors + config.json); empty: the "
        "shipped default model",
    )
    preset: str = param(
        "",
        description="Build this preset with random weights instead of loading a checkpoint "
        "(for tests: 'tiny'); empty: load the checkpoint",
    )
    device: str = param("cpu", description="Torch device of the model, e.g. cpu or cuda:0")
    dtype: str = param("float32", description="Model dtype: float32, bfloat16 or float16")
    samplings: int = param(
        1,
        description="Average the scores of this many farthest-point samplings of the object "
        "(steadier masks, this many times the model time; AffordancePredictor.samplings)",
    )
    max_query_length: int = param(300, description="Longest accepted query, characters")
    candidate_top_fraction: float = param(
        0.1,
        description="When choosing among objects, each is scored by the mean of its top "
        "fraction of per-point scores for the query",
    )
    perception: PerceptionConfig = param(
        factory=PerceptionConfig, description="Perception front end"
    )

    def __post_init__(self) -> None:
        check_choice("DetectorConfig", "dtype", self.dtype, DTYPES)
        if self.samplings < 1:
            raise ValueError(f"DetectorConfig.samplings must be >= 1, got {self.samplings}")
        if self.max_query_length < 1:
            raise ValueError(
                f"DetectorConfig.max_query_length must be >= 1, got {self.max_query_length}"
            )
        if not 0.0 < self.candidate_top_fraction <= 1.0:
            raise ValueError(
                "DetectorConfig.candidate_top_fraction must be in (0, 1], got "
                f"{self.candidate_top_fraction}"
            )


@dataclass
class Detection:
    """The answer to one request.

    ``points (K, 3)`` float32 are the target object's points in the base frame, ``scores (K,)``
    float32 in [0, 1] and ``mask (K,)`` bool (``scores >= threshold``). ``perception`` is the
    front end's result (fused cloud, clusters), present whenever perception ran.
    """

    success: bool
    message: str
    query: str = ""
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    mask: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    threshold: float = 0.0
    perception: PerceptionResult | None = None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def num_masked(self) -> int:
        return int(self.mask.sum())

    @property
    def masked_centroid(self) -> np.ndarray:
        """``(3,)`` centroid of the masked points; zeros when nothing is masked."""
        if not self.mask.any():
            return np.zeros(3)
        return self.points[self.mask].mean(axis=0).astype(np.float64)


def load_predictor(config: DetectorConfig):
    """The predictor ``config`` asks for (a checkpoint, the shipped default, or a preset)."""
    import torch

    from voxafford_core.predictor import AffordancePredictor

    dtype = getattr(torch, config.dtype)
    if config.preset:
        return AffordancePredictor.from_preset(
            config.preset, device=config.device, dtype=dtype, samplings=config.samplings
        )
    return AffordancePredictor.from_checkpoint(
        config.checkpoint or None, device=config.device, dtype=dtype, samplings=config.samplings
    )


class AffordanceDetector:
    """Clouds + a language request -> the target object's per-point affordance mask."""

    def __init__(self, config: DetectorConfig, predictor=None, calibration=None) -> None:
        self.config = config
        self.pipeline = PerceptionPipeline(config.perception, calibration)
        self.predictor = predictor if predictor is not None else load_predictor(config)

    def check_query(self, query: str) -> str | None:
        """Why ``query`` cannot be answered, or None when it is acceptable."""
        if not isinstance(query, str) or not query.strip():
            return "the query is empty; ask e.g. 'grasp the mug by its handle'"
        if len(query) > self.config.max_query_length:
            return (
                f"the query has {len(query)} characters; the limit is "
                f"{self.config.max_query_length} (parameter max_query_length)"
            )
        return None

    def _candidate_score(self, query: str) -> Callable[[np.ndarray], float]:
        top = self.config.candidate_top_fraction

        def score(points: np.ndarray) -> float:
            self.predictor.set_scene(points)
            s = np.sort(self.predictor.query(query))
            return float(s[-max(1, int(len(s) * top)) :].mean())

        return score

    def detect(
        self,
        clouds: Mapping[str, np.ndarray],
        query: str,
        *,
        object_name: str = "",
        threshold: float = 0.0,
        stamps_ns: Mapping[str, int] | None = None,
        now_ns: int | None = None,
        transforms: Mapping[str, np.ndarray] | None = None,
    ) -> Detection:
        """Answer one request. ``threshold`` <= 0 uses ``perception.default_threshold``."""
        start = time.perf_counter()
        problem = self.check_query(query)
        if problem is None and (not np.isfinite(threshold) or not 0.0 <= threshold <= 1.0):
            problem = f"threshold must be in (0, 1], or 0 for the default; got {threshold}"
        if problem is not None:
            return Detection(False, problem, query=query if isinstance(query, str) else "")
        threshold = threshold if threshold > 0 else self.config.perception.default_threshold
        query = query.strip()

        target = named_object(query, object_name)
        scorer = self._candidate_score(query) if target else None
        result = self.pipeline.process(
            clouds, stamps_ns=stamps_ns, now_ns=now_ns, transforms=transforms, scorer=scorer
        )
        timings = {f"perception_{k}": v for k, v in result.timings.items()}
        if not result.success:
            timings["total"] = (time.perf_counter() - start) * 1e3
            return Detection(
                False,
                result.message,
                query=query,
                perception=result,
                timings=timings,
                warnings=list(result.warnings),
                threshold=threshold,
            )
        points = result.object_points
        t0 = time.perf_counter()
        try:
            self.predictor.set_scene(points)
            t1 = time.perf_counter()
            scores = np.asarray(self.predictor.query(query), dtype=np.float32)
        except ValueError as exc:
            return Detection(
                False,
                f"the model rejected the input: {exc}",
                query=query,
                perception=result,
                warnings=list(result.warnings),
            )
        t2 = time.perf_counter()
        timings["set_scene"] = (t1 - t0) * 1e3
        timings["query"] = (t2 - t1) * 1e3
        timings["total"] = (t2 - start) * 1e3
        mask = scores >= threshold
        what = f" ({target})" if target else ""
        message = (
            f"{int(mask.sum())} of {len(points)} object points{what} afford '{query}' at "
            f"threshold {threshold:.2f}"
        )
        return Detection(
            True,
            message,
            query=query,
            points=points,
            scores=scores,
            mask=mask,
            threshold=threshold,
            perception=result,
            timings=timings,
            warnings=list(result.warnings),
        )
