"""Affordance detection on a tabletop scene: perception front end + VoxAfford predictor.

This is everything ``affordance_node`` does between decoding clouds and encoding the reply, so
the node stays a thin adapter and the logic is testable without ROS:

1. the perception pipeline fuses the cameras' clouds and returns the objects on the table
   (clusters) with a default target (``target_selection``);
2. when the request names an object (``object_name``, or an object word in the query), the
   target is the cluster whose size is that of the named category
   (:mod:`voxafford_core.perception.categories`), the closest one when several are; pieces
   of one object that perception found apart are measured together (:func:`choose_object`);
   a name no cluster matches fails with the sizes and categories of what was found, unless
   the table holds one object only, and a word that names no category the model knows fails
   with the known ones;
3. the predictor encodes that one object (``set_scene``, once per request) and answers the
   query;
4. scores are thresholded into a mask.

``Detection.timings`` has one entry per stage and ``total``; the stages follow one another
with no gap, so they add up to ``total``.

Bad requests and bad input never raise: :meth:`AffordanceDetector.detect` returns a
:class:`Detection` with ``success=False`` and a message that says what was wrong.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from voxafford_core.config import check_choice, param
from voxafford_core.cpu import LLM_PRECISIONS
from voxafford_core.perception.categories import (
    CATEGORY_SIZES,
    CATEGORY_WORDS,
    QUERY_WORDS,
    ObjectSize,
    consistent_categories,
    find_category,
    measure,
    size_mismatch,
)
from voxafford_core.perception.config import PerceptionConfig
from voxafford_core.perception.pipeline import PerceptionPipeline, PerceptionResult

DTYPES = ("float32", "bfloat16", "float16")

#: Object words a free-form query may name its object by, mapped to the category.
OBJECT_WORDS: dict[str, str] = QUERY_WORDS


class UnknownObjectError(ValueError):
    """An object name that names no category the model knows."""


def named_object(query: str, object_name: str = "") -> str:
    """The category a request names: ``object_name``'s if given, else an object word's in the
    query (:data:`OBJECT_WORDS`); ``""`` when neither names one.

    Raises:
        UnknownObjectError: ``object_name`` is given and names no known category.
    """
    if object_name.strip():
        found = find_category(object_name, CATEGORY_WORDS)
        if found is None:
            known = ", ".join(sorted(CATEGORY_SIZES))
            raise UnknownObjectError(
                f"object_name {object_name.strip()!r} names no object category the model "
                f"knows; name one of: {known} (or leave object_name empty)"
            )
        return found[1]
    found = find_category(query, OBJECT_WORDS)
    return found[1] if found is not None else ""


#: Clusters closer than this (metres, nearest points) may be pieces of one object: a handle
#: the cameras see apart from its body, a rim cut by an occlusion. When no single cluster has
#: the named category's size, such neighbours are measured together.
FRAGMENT_GAP_M: float = 0.03


@dataclass(frozen=True)
class ObjectChoice:
    """Which cluster a request's named category chose, and what every cluster looked like.

    ``index`` is the chosen cluster (-1: none matched); ``sizes`` and ``categories`` (the
    categories each cluster's size is consistent with, closest first) are per cluster.
    ``members``: the clusters that were joined into the chosen object when no single one had
    the category's size (empty: ``index`` alone); their joint size is ``size``. ``note`` says
    why a cluster was taken that does not have the category's size (empty when it has).
    """

    category: str
    index: int
    sizes: list[ObjectSize]
    categories: list[list[str]]
    members: tuple[int, ...] = ()
    size: ObjectSize | None = None
    note: str = ""

    def found(self) -> str:
        """What was found, for a message: ``"cluster 0 (12.0 x 9.6 cm footprint, 10.5 cm
        tall): mug, fruit; cluster 1 (...): no known category"``."""
        parts = []
        for i, (size, cats) in enumerate(zip(self.sizes, self.categories)):
            what = ", ".join(cats[:4]) if cats else "no known category"
            parts.append(f"cluster {i} ({size.describe()}): {what}")
        return "; ".join(parts)


def _neighbour_groups(clusters: list[np.ndarray], gap: float) -> list[list[int]]:
    """Clusters joined where their nearest points are within ``gap`` (transitively), each
    group in cluster order; groups of one are left out."""
    n = len(clusters)
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    boxes = [(c.min(axis=0) - gap, c.max(axis=0) + gap) for c in clusters]
    for i in range(n):
        for j in range(i + 1, n):
            if np.any(boxes[i][1] < boxes[j][0]) or np.any(boxes[j][1] < boxes[i][0]):
                continue
            a, b = clusters[i].astype(np.float64), clusters[j].astype(np.float64)
            near = min(
                float(np.min(np.sum((a[k : k + 256, None] - b[None]) ** 2, axis=-1)))
                for k in range(0, len(a), 256)
            )
            if near <= gap * gap:
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    return [g for g in groups.values() if len(g) > 1]


def choose_object(
    clusters: list[np.ndarray],
    category: str,
    plane: np.ndarray | None,
    voxel_size: float,
    default: int,
    fragment_gap: float = FRAGMENT_GAP_M,
) -> ObjectChoice:
    """The cluster whose size fits ``category`` (see :mod:`voxafford_core.perception.categories`).

    Of the clusters consistent with the category, the one closest to its size range wins;
    among equally close ones (e.g. all inside the range), ``default`` (the perception's own
    choice) if it is one of them, else the first (the largest). When none is, neighbouring
    clusters (within ``fragment_gap``) are measured together, as pieces of one object, and
    the closest consistent group wins (``members``). When nothing fits and the table holds one
    object only (one cluster, or one group of neighbours), that object is taken, with a
    ``note``: the request cannot mean another, and real objects can be larger or smaller than
    the shapes the model was trained on. Cost: one footprint per cluster or group, no model.
    """
    sizes = [measure(c, plane, voxel_size) for c in clusters]
    categories = [consistent_categories(s) for s in sizes]
    fits = [i for i, cats in enumerate(categories) if category in cats]
    if fits:
        closeness = {i: round(size_mismatch(sizes[i], category, allowances=False), 3) for i in fits}
        best = min(closeness.values())
        tied = [i for i in fits if closeness[i] == best]
        index = default if default in tied else tied[0]
        return ObjectChoice(category, index, sizes, categories, size=sizes[index])
    groups = _neighbour_groups(clusters, fragment_gap) if len(clusters) > 1 else []
    joined = []
    for group in groups:
        size = measure(np.concatenate([clusters[i] for i in group]), plane, voxel_size)
        if size_mismatch(size, category) == 0.0:
            joined.append((round(size_mismatch(size, category, allowances=False), 3), group, size))
    if joined:
        _, group, size = min(joined, key=lambda t: t[0])
        return ObjectChoice(category, group[0], sizes, categories, tuple(group), size)
    if len(clusters) == 1:
        note = (
            f"the only object on the table ({sizes[0].describe()}) is outside a {category}'s "
            "size range; answered for it"
        )
        return ObjectChoice(category, 0, sizes, categories, size=sizes[0], note=note)
    if len(groups) == 1 and len(groups[0]) == len(clusters):
        size = measure(np.concatenate(clusters), plane, voxel_size)
        note = (
            f"the only object on the table ({size.describe()}, in {len(clusters)} pieces) is "
            f"outside a {category}'s size range; answered for it"
        )
        return ObjectChoice(category, 0, sizes, categories, tuple(groups[0]), size, note)
    return ObjectChoice(category, -1, sizes, categories)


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
    llm_precision: str = param(
        "auto",
        description="Precision of the LLM's layers: auto (bfloat16 where the CPU multiplies "
        "bf16 in hardware, AVX512-BF16 or AMX, else float32; $VOXAFFORD_LLM_PRECISION where "
        "set), float32, bfloat16, or plain (the Hugging Face modules as trained); "
        "AffordancePredictor.llm_precision",
    )
    llm_compile: bool = param(
        False,
        description="Compile the LLM's layers (torch.compile, needs g++): a new query 5-15 % "
        "faster, but the first one waits for the compilation (about 27 s with the kernels "
        "cached in $VOXAFFORD_CACHE/inductor, 1-2 min without, on 2 cores); "
        "AffordancePredictor.llm_compile",
    )
    max_query_length: int = param(300, description="Longest accepted query, characters")
    min_presence: float = param(
        0.0,
        description="Refuse a request whose presence probability (the model's estimate that the "
        "object affords it at all; models with a presence head) is below this, with the reason "
        "and no mask; 0: report the probability in the message only",
    )
    category_hint: bool = param(
        True,
        description="Tell the model the object's category when the query names no object "
        "('grasp it by the handle'): the category object_name gives, else the presence head's "
        "most probable category among those the object's size on the table fits "
        "(AffordancePredictor.category_hint)",
    )
    blas_threads: int = param(
        1,
        description="Threads of NumPy's BLAS (OpenBLAS) in this process; 0: leave them as they "
        "are. After each product its idle threads keep spinning for a while, which on a few "
        "cores slows the model's torch threads that run next (set_scene about 1.5x here); the "
        "perception's products are small enough for one",
    )
    perception: PerceptionConfig = param(
        factory=PerceptionConfig, description="Perception front end"
    )

    def __post_init__(self) -> None:
        check_choice("DetectorConfig", "dtype", self.dtype, DTYPES)
        check_choice("DetectorConfig", "llm_precision", self.llm_precision, LLM_PRECISIONS)
        if self.checkpoint and self.preset:
            raise ValueError(
                f"DetectorConfig: checkpoint {self.checkpoint!r} and preset {self.preset!r} are "
                "both set; give one (a preset builds random weights, ignoring any checkpoint)"
            )
        if self.samplings < 1:
            raise ValueError(f"DetectorConfig.samplings must be >= 1, got {self.samplings}")
        if self.blas_threads < 0:
            raise ValueError(
                f"DetectorConfig.blas_threads must be >= 0 (0: unchanged), got {self.blas_threads}"
            )
        if self.max_query_length < 1:
            raise ValueError(
                f"DetectorConfig.max_query_length must be >= 1, got {self.max_query_length}"
            )
        if not 0.0 <= self.min_presence <= 1.0:
            raise ValueError(
                f"DetectorConfig.min_presence must be in [0, 1], got {self.min_presence!r}"
            )


@dataclass
class Detection:
    """The answer to one request.

    ``points (K, 3)`` float32 are the target object's points in the base frame, ``scores (K,)``
    float32 in [0, 1] and ``mask (K,)`` bool (``scores >= threshold``). ``perception`` is the
    front end's result (fused cloud, clusters, ``frames``: the cameras fused), present whenever
    perception ran; ``category`` is the object category the request named (``""``: none) and
    ``choice`` how the clusters matched it. ``timings``: stage -> milliseconds, stages adding
    up to ``total``. ``presence``: the model's probability that the object affords the request
    at all (the scores are the mask's alone; ``None`` for a model without a presence head).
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
    category: str = ""
    choice: ObjectChoice | None = None
    presence: float | None = None
    told: str = ""

    @property
    def cameras(self) -> list[str]:
        """Frame ids of the camera clouds fused for this answer."""
        return list(self.perception.frames) if self.perception is not None else []

    @property
    def num_masked(self) -> int:
        return int(self.mask.sum())

    @property
    def obstacles(self) -> np.ndarray:
        """``(M, 3)`` float32: the points of every other object on the table (base frame),
        which a grasp of the target must not touch; empty when it stands alone."""
        result = self.perception
        if result is None or result.object_index < 0:
            return np.zeros((0, 3), np.float32)
        others = [c for i, c in enumerate(result.clusters) if i != result.object_index]
        return np.concatenate(others).astype(np.float32) if others else np.zeros((0, 3), np.float32)

    @property
    def masked_centroid(self) -> np.ndarray:
        """``(3,)`` centroid of the masked points; zeros when nothing is masked."""
        if not self.mask.any():
            return np.zeros(3)
        return self.points[self.mask].mean(axis=0).astype(np.float64)


#: DetectorConfig fields whose change needs a new model; other changes keep the loaded one.
MODEL_FIELDS = ("checkpoint", "preset", "device", "dtype", "llm_precision", "llm_compile")


def limit_blas_threads(threads: int) -> None:
    """Cap NumPy's BLAS at ``threads`` threads for the whole process (torch's own BLAS is not
    touched: it is linked into torch and runs on torch's threads)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=threads, user_api="blas")


def load_predictor(config: DetectorConfig):
    """The predictor ``config`` asks for (a checkpoint, the shipped default, or a preset)."""
    import torch

    from voxafford_core.predictor import AffordancePredictor

    dtype = getattr(torch, config.dtype)
    # auto: the environment variable where set, else what the CPU offers.
    llm_precision = None if config.llm_precision == "auto" else config.llm_precision
    if config.preset:
        return AffordancePredictor.from_preset(
            config.preset,
            device=config.device,
            dtype=dtype,
            samplings=config.samplings,
            category_hint=config.category_hint,
            llm_precision=llm_precision,
            llm_compile=config.llm_compile,
        )
    return AffordancePredictor.from_checkpoint(
        config.checkpoint or None,
        device=config.device,
        dtype=dtype,
        samplings=config.samplings,
        category_hint=config.category_hint,
        llm_precision=llm_precision,
        llm_compile=config.llm_compile,
    )


class AffordanceDetector:
    """Clouds + a language request -> the target object's per-point affordance mask."""

    def __init__(self, config: DetectorConfig, predictor=None, calibration=None) -> None:
        self.config = config
        self.pipeline = PerceptionPipeline(config.perception, calibration)
        self.predictor = predictor if predictor is not None else load_predictor(config)
        if config.blas_threads:
            limit_blas_threads(config.blas_threads)

    def reconfigured(self, config: DetectorConfig) -> AffordanceDetector:
        """A detector for ``config`` that keeps what the change leaves alone.

        The loaded model is kept unless a field of :data:`MODEL_FIELDS` changed (its
        ``samplings`` follows ``config``); the calibration is kept unless
        ``perception.calibration_file`` changed (then the file is loaded; an empty name with no
        cameras follows ``perception.base_frame``). Everything new is built before anything is
        shared, so if building fails (a checkpoint that does not load, a device this torch
        lacks, a calibration in another base frame) the exception says why and this detector,
        its model included, is unchanged.
        """
        old = self.config
        same_model = all(getattr(config, f) == getattr(old, f) for f in MODEL_FIELDS)
        calibration = self.pipeline.calibration
        if config.perception.calibration_file != old.perception.calibration_file or (
            not config.perception.calibration_file and not calibration.cameras
        ):
            calibration = None  # PerceptionPipeline loads the file (or starts empty)
        try:
            detector = AffordanceDetector(
                config, self.predictor if same_model else None, calibration
            )
        except Exception as exc:
            what = "the perception pipeline"
            if not same_model:
                model = ", ".join(f"{f}={getattr(config, f)!r}" for f in MODEL_FIELDS)
                what = f"the model ({model}) or {what}"
            raise RuntimeError(f"cannot build {what}: {type(exc).__name__}: {exc}") from exc
        if same_model:
            self.predictor.samplings = config.samplings  # read at the next set_scene
            self.predictor.category_hint = config.category_hint
        return detector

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
        colours: Mapping[str, np.ndarray] | None = None,
    ) -> Detection:
        """Answer one request. ``threshold`` <= 0 uses ``perception.default_threshold``.
        ``colours`` (frame id -> each point's colour, as
        :meth:`~voxafford_core.perception.PerceptionPipeline.process` takes them) lets
        perception keep what lies flat on the table.

        ``object_name`` (or, when it is empty, an object word of ``query``) chooses the object:
        see the module docstring. The model encodes one object per request.
        """
        laps = _Laps()
        timings = laps.timings
        if not isinstance(object_name, str):
            object_name = ""
        problem = self.check_query(query)
        if problem is None and (not np.isfinite(threshold) or not 0.0 <= threshold <= 1.0):
            problem = f"threshold must be in (0, 1], or 0 for the default; got {threshold}"
        if problem is None and len(object_name) > self.config.max_query_length:
            problem = (
                f"object_name has {len(object_name)} characters; the limit is "
                f"{self.config.max_query_length} (parameter max_query_length)"
            )
        category = ""
        if problem is None:
            try:
                category = named_object(query, object_name)
            except UnknownObjectError as exc:
                problem = str(exc)
        laps.lap("check")
        if problem is not None:
            laps.finish()
            return Detection(
                False, problem, query=query if isinstance(query, str) else "", timings=timings
            )
        threshold = threshold if threshold > 0 else self.config.perception.default_threshold
        query = query.strip()

        result = self.pipeline.process(
            clouds, stamps_ns=stamps_ns, now_ns=now_ns, transforms=transforms, colours=colours
        )
        laps.add_stages(result.timings, "perception_")

        def failure(message: str, **kw: object) -> Detection:
            laps.finish()
            return Detection(
                False,
                message,
                query=query,
                perception=result,
                timings=timings,
                warnings=list(result.warnings),
                threshold=threshold,
                category=category,
                **kw,  # type: ignore[arg-type]
            )

        if not result.success:
            return failure(result.message)
        choice = None
        if category:
            choice = choose_object(
                result.clusters,
                category,
                result.plane,
                self.config.perception.voxel_size,
                result.object_index,
            )
            laps.lap("choose_object")
            if choice.index < 0:
                n = len(result.clusters)
                where = "object_name" if object_name.strip() else "the query"
                return failure(
                    f"no {category} on the table: none of the {n} object(s) found has the size "
                    f"of a {category}; found {choice.found()}. Name one of those in {where}, "
                    "or name no object to take the default target "
                    f"(perception.target_selection = {self.config.perception.target_selection!r})",
                    choice=choice,
                )
            result = (
                result.with_merged(choice.members)
                if choice.members
                else result.with_target(choice.index)
            )
            if choice.note:
                result = dataclasses.replace(result, warnings=[*result.warnings, choice.note])
        points = result.object_points
        # What the object can be: the named category, else those its size on the table fits
        # (the model sees its shape at unit scale only); the presence head chooses among them.
        kinds = [category] if category else self._size_categories(points, result)
        named = category or None  # told to a query that names no object; None: the head's
        try:
            self.predictor.set_scene(points, categories=kinds)
            laps.lap("set_scene")
            presence = None
            told = self.predictor.hint(query, named) or ""
            if getattr(self.predictor, "has_presence", False):
                scores, presence = self.predictor.query(query, return_presence=True, category=named)
            else:
                scores = self.predictor.query(query, category=named)
            scores = np.asarray(scores, dtype=np.float32)
            laps.lap("query")
        except ValueError as exc:
            return failure(f"the model rejected the input: {exc}", choice=choice)
        if presence is not None and presence < self.config.min_presence:
            return failure(
                f"the model judges that the {category or 'object'} does not afford '{query}' "
                f"(presence {presence:.2f}, below min_presence {self.config.min_presence:.2f}); "
                "ask for another part or object, or lower min_presence",
                choice=choice,
                presence=presence,
            )
        mask = scores >= threshold
        what = ""
        if choice is not None and choice.size is not None:
            what = f" ({category}: {choice.size.describe()})"
        cameras = len(result.frames)
        message = (
            f"{int(mask.sum())} of {len(points)} object points{what} afford '{query}' at "
            f"threshold {threshold:.2f}; cluster {result.object_index} of "
            f"{len(result.clusters)}, {cameras} camera{'s' if cameras != 1 else ''} fused"
        )
        if told:
            message += f"; the query names no object: the model was told it is a {told}"
        if presence is not None:
            message += f"; presence {presence:.2f}"
            if presence < 0.5:
                message += " (the model judges that this object does not afford the request)"
        laps.lap("mask")
        laps.finish()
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
            category=category,
            choice=choice,
            presence=presence,
            told=told,
        )

    def _size_categories(self, points: np.ndarray, result: PerceptionResult) -> list[str]:
        """The categories the object's size on the table is consistent with (none without a
        table plane)."""
        if result.plane is None or not len(points):
            return []
        return consistent_categories(
            measure(points, result.plane, self.config.perception.voxel_size)
        )


class _Laps:
    """Stage timings that cover a request with no gap: each stage runs from the end of the one
    before, so they add up to ``total`` (milliseconds)."""

    def __init__(self) -> None:
        self.start = self.last = time.perf_counter()
        self.timings: dict[str, float] = {}

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + (now - self.last) * 1e3
        self.last = now

    def add_stages(self, stages: Mapping[str, float], prefix: str) -> None:
        """Take a callee's own gapless stages (its ``total`` left out); the call's overhead
        around them goes to ``prefix + "call"``."""
        inner = {k: v for k, v in stages.items() if k != "total"}
        now = time.perf_counter()
        elapsed = (now - self.last) * 1e3
        for k, v in inner.items():
            self.timings[prefix + k] = float(v)
        self.timings[prefix + "call"] = max(elapsed - sum(inner.values()), 0.0)
        self.last = now

    def finish(self) -> None:
        self.timings["total"] = sum(v for k, v in self.timings.items() if k != "total")
