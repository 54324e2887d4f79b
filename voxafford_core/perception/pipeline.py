"""From the cameras' clouds to the target object's points: the perception front end.

``PerceptionPipeline.process`` fuses the clouds in the base frame, crops them to the workspace
box, voxel-downsamples, removes the table plane and isolated voxels, clusters what is left and
chooses a default target object (``target_selection``; a caller that knows which object it
wants, e.g. by its category, takes another cluster with :meth:`PerceptionResult.with_target`).
Clouds that come with colours (RGB-D cameras) also keep what lies flat on the table: voxels on
the table plane whose colour is not the table's (``colour_distance``), which depth alone cannot
tell from the table (a table knife is 2 mm thick, under the depth noise).
The object cloud the affordance model sees is
``PerceptionResult.object_points``: the voxel centroids of the target, so a model's per-point
scores for those points need no mapping. For the raw (not downsampled) points of the object,
``raw_object_points()`` and ``map_scores()`` give every raw point the score of its voxel; for a
model that resamples the object, ``transfer_scores`` maps scores by nearest neighbour.

Bad input never raises from ``process``: it returns ``success=False`` with a message that says
what was wrong. Recoverable problems (a stale camera, a camera that sees nothing in the
workspace, no table plane) are reported in ``warnings`` and the others are used.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from voxafford_core.geometry import check_homogeneous
from voxafford_core.perception.calibration import Calibration, load_calibration
from voxafford_core.perception.config import PerceptionConfig
from voxafford_core.perception.errors import CalibrationError, CloudError, UnknownFrameError
from voxafford_core.perception.stages import (
    KeyIndex,
    VoxelGrid,
    as_colours,
    as_points,
    choose_target,
    connected_components,
    fit_table_plane,
    off_table_colour,
    transform_crop,
    transform_crop_coloured,
    voxel_colours,
)


def _empty() -> np.ndarray:
    return np.zeros((0, 3), dtype=np.float32)


@dataclass
class PerceptionResult:
    """What :meth:`PerceptionPipeline.process` found.

    Attributes:
        success: True when a target object was chosen.
        message: what happened, or why it failed (for the service reply).
        fused: ``(M, 3)`` float32 downsampled fused cloud in the base frame (voxel centroids).
        object_points: ``(K, 3)`` float32 the target's voxel centroids, the model's input.
        clusters: every candidate object, ``(K_j, 3)`` float32 each, largest first.
        object_index: index of the target in ``clusters``; -1 on failure.
        cluster_indices: for each cluster, its rows ``(K_j,)`` in ``fused``.
        plane: ``(4,)`` table plane ``(a, b, c, d)``, height ``= a x + b y + c z + d``; or None.
        timings: stage name -> wall-clock milliseconds; the stages follow one another with no
            gap, from the call (waiting for a concurrent call included) to the return, so they
            add up to ``total``, which is included.
        warnings: recoverable problems, for the node to log (a stale camera is named here).
        frames: frame ids of the clouds that were used.
        table_colour: ``(3,)`` the table's colour (8-bit RGB) where the clouds had colours and a
            table plane was found, else None.
        colour_voxels: voxels on the table plane kept as objects for their colour.
    """

    success: bool
    message: str
    fused: np.ndarray = field(default_factory=_empty)
    object_points: np.ndarray = field(default_factory=_empty)
    clusters: list[np.ndarray] = field(default_factory=list)
    object_index: int = -1
    cluster_indices: list[np.ndarray] = field(default_factory=list)
    plane: np.ndarray | None = None
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    frames: list[str] = field(default_factory=list)
    table_colour: np.ndarray | None = None
    colour_voxels: int = 0
    # Cropped raw points (3, n) and their voxel rows in ``fused`` (n,), for raw_object_points().
    _raw: np.ndarray | None = field(default=None, repr=False)
    _inverse: np.ndarray | None = field(default=None, repr=False)

    def with_target(self, index: int) -> PerceptionResult:
        """This result with cluster ``index`` as the target object (same clusters and cloud).

        Raises:
            ValueError: the result has no clusters or ``index`` is not one of them.
        """
        if not self.success or not 0 <= index < len(self.clusters):
            raise ValueError(
                f"cluster index {index} is not one of the {len(self.clusters)} clusters found"
            )
        target = self.clusters[index]
        centroid = np.round(target.mean(axis=0, dtype=np.float64), 3).tolist()
        return dataclasses.replace(
            self,
            object_index=index,
            object_points=target,
            message=f"target object: cluster {index} of {len(self.clusters)}, {len(target)} "
            f"points, centroid {centroid}",
        )

    def with_merged(self, members: tuple[int, ...] | list[int]) -> PerceptionResult:
        """This result with clusters ``members`` joined into one, the target: the joined
        cluster takes the place of the first member, the others are removed.

        Raises:
            ValueError: the result has no clusters, or a member is not one of them.
        """
        members = sorted(set(int(m) for m in members))
        if not self.success or not members or not all(0 <= m < len(self.clusters) for m in members):
            raise ValueError(
                f"clusters {members} are not all among the {len(self.clusters)} clusters found"
            )
        if len(members) == 1:
            return self.with_target(members[0])
        first, rest = members[0], set(members[1:])
        clusters, rows = [], []
        for i, (c, r) in enumerate(zip(self.clusters, self.cluster_indices)):
            if i == first:
                clusters.append(np.concatenate([self.clusters[m] for m in members]))
                rows.append(np.concatenate([self.cluster_indices[m] for m in members]))
            elif i not in rest:
                clusters.append(c)
                rows.append(r)
        index = first
        joined = dataclasses.replace(self, clusters=clusters, cluster_indices=rows)
        result = joined.with_target(index)
        result.message += f" (clusters {members} joined)"
        return result

    @property
    def object_voxels(self) -> np.ndarray:
        """Rows ``(K,)`` of ``fused`` that are the target (empty on failure)."""
        if self.object_index < 0:
            return np.zeros(0, dtype=np.int64)
        return self.cluster_indices[self.object_index]

    def _raw_mask(self) -> np.ndarray:
        if self._raw is None or self._inverse is None or self.object_index < 0:
            raise ValueError("no target object: raw points exist only for a successful result")
        on_object = np.zeros(len(self.fused), dtype=bool)
        on_object[self.object_voxels] = True
        return on_object[self._inverse]

    def raw_object_points(self) -> np.ndarray:
        """``(R, 3)`` float32 every cropped input point that falls in a voxel of the target."""
        assert self._raw is not None
        return np.ascontiguousarray(self._raw[:, self._raw_mask()].T)

    def map_scores(self, scores: np.ndarray) -> np.ndarray:
        """Scores ``(K,)`` of ``object_points`` -> ``(R,)`` scores of ``raw_object_points()``.

        Each raw point takes the score of its voxel (same order as ``raw_object_points()``).
        """
        scores = np.asarray(scores)
        if scores.shape != (len(self.object_points),):
            raise ValueError(
                f"expected one score per object point, shape ({len(self.object_points)},), got "
                f"{scores.shape}"
            )
        mask = self._raw_mask()
        per_voxel = np.zeros(len(self.fused), dtype=scores.dtype)
        per_voxel[self.object_voxels] = scores
        assert self._inverse is not None
        return per_voxel[self._inverse[mask]]


class PerceptionPipeline:
    """Clouds from calibrated cameras -> the target object's points (see the module docstring).

    Args:
        config: the parameters.
        calibration: the camera extrinsics; None loads ``config.calibration_file``, or, when that
            is empty, knows no camera (clouds must come in ``base_frame`` or with ``transforms``).

    Raises:
        CalibrationError: the calibration cannot be loaded or is in another base frame.
    """

    def __init__(self, config: PerceptionConfig, calibration: Calibration | None = None) -> None:
        self.config = config
        if calibration is None:
            if config.calibration_file:
                calibration = load_calibration(config.calibration_file)
            else:
                calibration = Calibration(config.base_frame, [])
        if calibration.base_frame != config.base_frame:
            raise CalibrationError(
                f"the calibration is expressed in frame {calibration.base_frame!r} but "
                f"PerceptionConfig.base_frame is {config.base_frame!r}; make them the same"
            )
        self.calibration = calibration
        self._lo = np.asarray(config.workspace_min, dtype=np.float32)
        self._hi = np.asarray(config.workspace_max, dtype=np.float32)
        self._grid = VoxelGrid.over_box(
            config.workspace_min, config.workspace_max, config.voxel_size
        )
        self._index = KeyIndex(self._grid)
        self._outlier_offsets = self._grid.offset_keys(math.sqrt(3.0))
        # Half of the symmetric neighbourhood lists every edge once, which is all clustering needs.
        offsets = self._grid.offset_keys(config.cluster_eps / config.voxel_size)
        self._cluster_offsets = offsets[offsets > 0]
        self._rng = np.random.default_rng(config.random_seed)
        # The lookup table and the RNG are shared state: one process() at a time.
        self._lock = threading.Lock()

    def process(
        self,
        clouds: Mapping[str, np.ndarray],
        *,
        stamps_ns: Mapping[str, int] | None = None,
        now_ns: int | None = None,
        transforms: Mapping[str, np.ndarray] | None = None,
        colours: Mapping[str, np.ndarray] | None = None,
    ) -> PerceptionResult:
        """Find the target object in ``clouds``.

        Args:
            clouds: frame id -> ``(N_i, 3)`` (or organised ``(H, W, 3)``) points in that frame;
                NaN / inf points are allowed and dropped.
            stamps_ns, now_ns: acquisition stamps per frame and the current time, nanoseconds;
                with both, clouds older than ``max_cloud_age_s`` are skipped with a warning.
            transforms: frame id -> ``(4, 4)`` ``T_base_frame`` (e.g. from TF), overriding the
                calibration for those frames.
            colours: frame id -> each point's colour: ``(N_i, 3)`` 8-bit RGB or ``(N_i,)``
                packed ``0x00RRGGBB`` (PointCloud2's ``rgb`` field), organised like the cloud
                or not. Used to keep what lies flat on the table (``colour_distance``); a
                frame without colours, or with colours that do not fit its cloud (a warning
                says so), is used without.

        Returns:
            A :class:`PerceptionResult`; ``success=False`` with a message on bad input.

        Thread-safe: concurrent calls run one after the other.
        """
        start = time.perf_counter()
        with self._lock:
            return self._process(clouds, stamps_ns, now_ns, transforms, colours, start)

    def _process(
        self,
        clouds: Mapping[str, np.ndarray],
        stamps_ns: Mapping[str, int] | None,
        now_ns: int | None,
        transforms: Mapping[str, np.ndarray] | None,
        colours: Mapping[str, np.ndarray] | None,
        start: float,
    ) -> PerceptionResult:
        cfg = self.config
        timings: dict[str, float] = {}
        warnings: list[str] = []
        last = [start]

        def lap(stage: str) -> None:
            # Each stage runs from the end of the one before, so the stages add up to the total.
            now = time.perf_counter()
            timings[stage] = (now - last[0]) * 1e3
            last[0] = now

        def fail(message: str, **kw: object) -> PerceptionResult:
            lap("failed")
            timings["total"] = (last[0] - start) * 1e3
            return PerceptionResult(False, message, timings=timings, warnings=warnings, **kw)

        if not isinstance(clouds, Mapping) or len(clouds) == 0:
            return fail("no clouds to process: pass {frame_id: (N, 3) points}")
        stale = self._stale(clouds, stamps_ns, now_ns)
        if isinstance(stale, str):
            return fail(stale)
        parts: list[np.ndarray] = []
        part_colours: list[np.ndarray | None] = []
        frames: list[str] = []
        received = 0
        use_colour = cfg.colour_distance > 0 and isinstance(colours, Mapping)
        for frame, cloud in clouds.items():
            if frame in stale:
                warnings.append(stale[frame])
                continue
            try:
                transform = self._transform(frame, transforms)
                points = as_points(cloud, f"cloud in frame {frame!r}")
            except (UnknownFrameError, CloudError, CalibrationError) as exc:
                return fail(str(exc))
            received += len(points)
            colour = None
            if use_colour and frame in colours:  # type: ignore[operator]
                try:
                    colour = as_colours(
                        colours[frame],  # type: ignore[index]
                        len(points),
                        f"colours of frame {frame!r}",
                    )
                except CloudError as exc:
                    warnings.append(f"{exc}; using the cloud without colours")
            if colour is None:
                cropped = transform_crop(points, transform, self._lo, self._hi)
            else:
                cropped, colour = transform_crop_coloured(
                    points, colour, transform, self._lo, self._hi
                )
            part_colours.append(colour)
            if cropped.shape[1] == 0:
                warnings.append(
                    f"camera frame {frame!r}: none of its {len(points)} points is finite and "
                    "inside the workspace box; check the camera and its calibration"
                )
            parts.append(cropped)
            frames.append(frame)
        if not frames:
            return fail(
                "every cloud is older than max_cloud_age_s = "
                f"{cfg.max_cloud_age_s} s: " + "; ".join(warnings)
            )
        raw = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
        raw_colours, coloured = _join_colours(parts, part_colours)
        lap("transform_crop")
        if raw.shape[1] == 0:
            return fail(
                f"no finite points inside the workspace box {list(cfg.workspace_min)} .. "
                f"{list(cfg.workspace_max)} ({received} points received from {frames}); check "
                "workspace_min / workspace_max and the calibration",
                frames=frames,
            )

        fused, keys, counts, inverse = self._index.downsample(raw)
        lap("voxelize")

        plane, inliers = fit_table_plane(
            fused,
            distance_threshold=cfg.plane_distance_threshold,
            iterations=cfg.plane_iterations,
            sample_points=cfg.plane_sample_points,
            max_tilt_deg=cfg.plane_max_tilt_deg,
            min_inliers=cfg.plane_min_inliers,
            rng=self._rng,
        )
        height = None
        if plane is None:
            warnings.append(
                f"no table plane found (best had {inliers} inlier voxels, plane_min_inliers = "
                f"{cfg.plane_min_inliers}); clustering everything in the workspace"
            )
            above = np.arange(len(fused))
        else:
            height = fused @ plane[:3].astype(np.float32) + np.float32(plane[3])
            above = np.flatnonzero(height > cfg.table_clearance)
        lap("plane")

        table_colour, flat = None, 0
        if height is not None and raw_colours is not None:
            kept, table_colour = off_table_colour(
                height,
                voxel_colours(inverse, raw_colours, coloured, len(fused), counts),
                band=(-cfg.plane_distance_threshold, cfg.table_clearance),
                inlier_distance=cfg.plane_distance_threshold,
                min_distance=cfg.colour_distance,
            )
            if len(kept):
                flat = len(kept)
                above = np.union1d(above, kept)
        lap("colour")

        if cfg.outlier_min_neighbors > 0 and len(above):
            counts = (self._index.neighbours(keys[above], self._outlier_offsets) >= 0).sum(axis=1)
            above = above[counts >= cfg.outlier_min_neighbors]
        lap("outliers")

        labels = connected_components(self._index.neighbours(keys[above], self._cluster_offsets))
        roots, member_of, sizes = np.unique(labels, return_inverse=True, return_counts=True)
        order = np.argsort(-sizes, kind="stable")
        by_member = np.argsort(member_of, kind="stable")
        bounds = np.concatenate([[0], np.cumsum(np.bincount(member_of, minlength=len(roots)))])
        cluster_indices: list[np.ndarray] = []
        too_big = []
        for c in order:
            size = int(sizes[c])
            if size < cfg.cluster_min_points:
                break  # sorted by size: the rest are smaller still
            if size > cfg.cluster_max_points:
                too_big.append(size)
                continue
            cluster_indices.append(above[by_member[bounds[c] : bounds[c + 1]]])
        if too_big:
            warnings.append(
                f"skipped {len(too_big)} cluster(s) of {too_big} voxels, more than "
                f"cluster_max_points = {cfg.cluster_max_points}"
            )
        clusters = [fused[idx] for idx in cluster_indices]
        lap("cluster")
        common = dict(
            fused=fused,
            clusters=clusters,
            cluster_indices=cluster_indices,
            plane=plane,
            frames=frames,
            table_colour=table_colour,
            colour_voxels=flat,
        )
        if not clusters:
            return fail(
                f"no object found: {len(above)} voxels above the table, no cluster of "
                f"{cfg.cluster_min_points} to {cfg.cluster_max_points} voxels (cluster_eps = "
                f"{cfg.cluster_eps} m)",
                **common,
            )

        index = choose_target(clusters, cfg.workspace_centre, None, cfg.target_selection)
        target = clusters[index]
        message = (
            f"target object: cluster {index} of {len(clusters)}, {len(target)} points, centroid "
            f"{np.round(target.mean(axis=0, dtype=np.float64), 3).tolist()} in {cfg.base_frame}"
        )
        lap("select")
        timings["total"] = (last[0] - start) * 1e3
        return PerceptionResult(
            True,
            message,
            object_points=target,
            object_index=index,
            timings=timings,
            warnings=warnings,
            _raw=raw,
            _inverse=inverse,
            **common,  # type: ignore[arg-type]
        )

    def _transform(self, frame: object, transforms: Mapping[str, np.ndarray] | None) -> np.ndarray:
        if not isinstance(frame, str):
            raise UnknownFrameError(f"frame ids must be strings, got {frame!r}")
        if transforms is not None and frame in transforms:
            try:
                return check_homogeneous(transforms[frame])
            except ValueError as exc:
                raise CalibrationError(f"transform given for frame {frame!r}: {exc}") from None
        return self.calibration.transform(frame)

    def _stale(
        self,
        clouds: Mapping[str, object],
        stamps_ns: Mapping[str, int] | None,
        now_ns: int | None,
    ) -> dict[str, str] | str:
        """Frame -> warning for each stale cloud, or a failure message for bad stamps."""
        if stamps_ns is None or now_ns is None:
            return {}
        if not _is_int(now_ns) or not isinstance(stamps_ns, Mapping):
            return f"now_ns must be an integer and stamps_ns a mapping, got {now_ns!r}"
        out = {}
        for frame in clouds:
            if frame not in stamps_ns:
                continue  # an unstamped cloud cannot be judged stale
            stamp = stamps_ns[frame]
            if not _is_int(stamp):
                return f"stamp of frame {frame!r} must be integer nanoseconds, got {stamp!r}"
            age = (int(now_ns) - int(stamp)) * 1e-9
            if age > self.config.max_cloud_age_s:
                out[frame] = (
                    f"camera frame {frame!r} is stale: its latest cloud is {age:.3f} s old "
                    f"(max_cloud_age_s = {self.config.max_cloud_age_s}); using the others"
                )
        return out


def _join_colours(
    parts: list[np.ndarray], colours: list[np.ndarray | None]
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The cropped clouds' colours as one ``(n, 3)`` uint8 array beside the joined points, and
    which points have one (None: all do); ``(None, None)`` when no cloud has colours."""
    if all(c is None for c in colours):
        return None, None
    if all(c is not None for c in colours):
        return (colours[0] if len(colours) == 1 else np.concatenate(colours)), None  # type: ignore[arg-type]
    joined = [
        c if c is not None else np.zeros((p.shape[1], 3), dtype=np.uint8)
        for p, c in zip(parts, colours)
    ]
    has = [np.full(p.shape[1], c is not None) for p, c in zip(parts, colours)]
    return np.concatenate(joined), np.concatenate(has)


def _is_int(value: object) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool)
