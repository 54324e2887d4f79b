"""Grasp planning: candidates on the affordance region → IK → checked Ruckig trajectories.

A candidate's straight approach is checked against the cloud when it is generated; the transfer
from the arm's state to the pre-grasp is a joint-space motion whose path nobody chose, so each of
its samples is checked too (``check_transfer``): the open hand's boxes must hold at most
``candidates.max_collision_points`` of the object's and the obstacles' points, else the next
finger order or candidate is tried.

:meth:`GraspPlanner.plan` never raises for an ordinary failure (no grasp, IK unreachable,
limits exceeded); it returns a :class:`GraspPlan` with ``success = False`` and a message
that says which stage failed and why. Every trajectory in a successful plan has passed
:func:`check_limits`.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from voxafford_core.config import check_positive, check_range, param
from voxafford_core.grasping.candidates import (
    CandidateConfig,
    GraspCandidate,
    generate_candidates,
    open_hand_hits,
    voxel_downsample,
)
from voxafford_core.grasping.ik import IKConfig, PandaKinematics
from voxafford_core.grasping.trajectory import (
    JointTrajectoryData,
    TrajectoryConfig,
    TrajectoryGenerationError,
    check_limits,
    plan_segment,
    plan_through,
)

# Rotation by pi about the TCP z axis: the same grasp with the fingers swapped.
_FLIP = np.diag([-1.0, -1.0, 1.0, 1.0])


@dataclass
class GraspPlannerConfig:
    """Grasp planner: candidate search, IK, trajectory generation and the grasp motion."""

    candidates: CandidateConfig = param(
        description="Grasp candidate search", factory=CandidateConfig
    )
    ik: IKConfig = param(description="Inverse kinematics", factory=IKConfig)
    trajectory: TrajectoryConfig = param(
        description="Transfer motions (to the pre-grasp)", factory=TrajectoryConfig
    )
    approach_velocity_scale: float = param(
        0.15, description="Velocity scale of the final approach and the lift (fraction of limits)"
    )
    pregrasp_distance: float = param(
        0.10, description="Pre-grasp offset back along the approach (m)"
    )
    lift_height: float = param(0.15, description="Lift distance straight up in the base frame (m)")
    max_ik_candidates: int = param(20, description="Candidates tried with IK, best first")
    max_joint_jump_rad: float = param(
        1.0, description="Largest joint change allowed between pre-grasp, grasp and lift (rad)"
    )
    path_subdivisions: int = param(
        4, description="Pieces a straight approach/lift is split into when one joint line strays"
    )
    max_path_deviation: float = param(
        0.012, description="Largest TCP deviation from the straight approach/lift line (m)"
    )
    check_transfer: bool = param(
        True,
        description="Reject a grasp whose transfer motion to the pre-grasp would sweep the open "
        "hand through the object's or the obstacles' points (the straight approach after it is "
        "checked with the candidate)",
    )
    fallback_thresholds: tuple[float, ...] = param(
        (0.3,),
        description="When the mask admits no grasp, plan again on the points whose affordance "
        "score reaches each of these (highest first; plan_scored only); () turns it off",
    )

    def __post_init__(self) -> None:
        check_range(
            "GraspPlannerConfig", "approach_velocity_scale", self.approach_velocity_scale, 1e-3, 1.0
        )
        check_positive("GraspPlannerConfig", "pregrasp_distance", self.pregrasp_distance)
        check_positive("GraspPlannerConfig", "lift_height", self.lift_height)
        check_range("GraspPlannerConfig", "max_ik_candidates", self.max_ik_candidates, 1, 1000)
        check_positive("GraspPlannerConfig", "max_joint_jump_rad", self.max_joint_jump_rad)
        check_positive("GraspPlannerConfig", "max_path_deviation", self.max_path_deviation)
        check_range("GraspPlannerConfig", "path_subdivisions", self.path_subdivisions, 1, 50)
        for t in self.fallback_thresholds:
            check_range("GraspPlannerConfig", "fallback_thresholds", t, 1e-3, 1.0)
        if self.pregrasp_distance > self.candidates.approach_distance + 1e-9:
            raise ValueError(
                "GraspPlannerConfig.pregrasp_distance must not exceed candidates.approach_distance "
                f"({self.candidates.approach_distance}), the approach the collision check sweeps"
            )


@dataclass
class GraspPlan:
    """Outcome of :meth:`GraspPlanner.plan`.

    On success: ``grasp_pose (4, 4)`` TCP pose in the base frame, ``width`` the expected
    object width between the fingers (m), ``approach`` (current → pre-grasp → grasp) and
    ``lift`` (grasp → lift) trajectories, both checked; ``q_pregrasp``, ``q_grasp``, ``q_lift``
    ``(7,)``. ``timings`` in seconds per stage. ``region`` is empty for a plan on the mask and
    says which wider region it is on otherwise (:meth:`GraspPlanner.plan_scored`).
    """

    success: bool
    message: str
    stage: str = ""
    grasp_pose: np.ndarray | None = None
    width: float = 0.0
    approach: JointTrajectoryData | None = None
    lift: JointTrajectoryData | None = None
    q_pregrasp: np.ndarray | None = None
    q_grasp: np.ndarray | None = None
    q_lift: np.ndarray | None = None
    candidate: GraspCandidate | None = None
    num_candidates: int = 0
    timings: dict[str, float] = field(default_factory=dict)
    region: str = ""


@dataclass
class RankedGrasp:
    """One grasp of :meth:`GraspPlanner.rank`, checked but not executed.

    ``pose (4, 4)`` is the TCP in the base frame (with the finger order IK reached, when it
    did), ``width`` the expected contact width (m), ``score`` and ``quality`` the candidate's
    ranking score and antipodal quality. ``ik_ok``: the pre-grasp, grasp and lift are reachable
    along straight lines within Franka's joint position limits. ``limits_ok``: the approach
    from the current state and the lift pass :func:`check_limits` and the transfer to the
    pre-grasp keeps the open hand clear of the cloud (False when IK failed, as there was
    nothing to check). ``q_grasp (7,)`` is the arm at the grasp, None when IK failed.
    """

    pose: np.ndarray
    width: float
    score: float
    quality: float
    ik_ok: bool
    limits_ok: bool
    message: str
    q_grasp: np.ndarray | None = None


@dataclass
class GraspRanking:
    """Outcome of :meth:`GraspPlanner.rank`: ``grasps`` best first (at most ``count``),
    ``num_candidates`` found in all, ``region`` as in :class:`GraspPlan`, ``timings`` in
    seconds per stage. ``message`` says why there is no grasp when ``grasps`` is empty."""

    grasps: list[RankedGrasp]
    message: str
    num_candidates: int = 0
    region: str = ""
    timings: dict[str, float] = field(default_factory=dict)


class GraspPlanner:
    """Plans a grasp of the masked region of an object cloud, from the arm's current state."""

    def __init__(self, config: GraspPlannerConfig | None = None) -> None:
        self.config = config or GraspPlannerConfig()
        self.kinematics = PandaKinematics(self.config.ik)
        slow = self.config.trajectory
        self._slow = TrajectoryConfig(
            limits=slow.limits,
            velocity_scale=min(slow.velocity_scale, self.config.approach_velocity_scale),
            acceleration_scale=slow.acceleration_scale,
            jerk_scale=slow.jerk_scale,
            sample_rate_hz=slow.sample_rate_hz,
            max_sample_gap_s=slow.max_sample_gap_s,
            start_tolerance_rad=slow.start_tolerance_rad,
        )

    def plan(
        self,
        points: np.ndarray,
        mask: np.ndarray,
        current_q: np.ndarray,
        obstacles: np.ndarray | None = None,
    ) -> GraspPlan:
        """Plan a grasp.

        Args:
            points: ``(N, 3)`` object cloud in the base frame ``panda_link0``.
            mask: ``(N,)`` bool affordance mask (the region to grasp).
            current_q: ``(7,)`` current arm joint positions (rad).
            obstacles: ``(M, 3)`` points of the other objects on the table, which the hand
                must not touch (None: the object is alone).
        """
        cfg = self.config
        timings: dict[str, float] = {}
        current_q = np.asarray(current_q, dtype=float).reshape(-1)
        if current_q.shape != (7,):
            raise ValueError(f"current_q must have 7 joint positions, got {current_q.shape[0]}")
        points, mask = _points_and_mask(points, mask)
        if int(mask.sum()) == 0:
            return GraspPlan(
                False, "no grasp found: the affordance mask is empty", stage="candidates"
            )
        t0 = time.perf_counter()
        cands, stats = generate_candidates(points, mask, cfg.candidates, obstacles=obstacles)
        timings["candidates"] = time.perf_counter() - t0
        if not cands:
            return GraspPlan(
                False,
                f"no grasp found on the {int(mask.sum())} masked points: {stats.summary()}",
                stage="candidates",
                timings=timings,
            )
        t0 = time.perf_counter()
        scene = self._scene_points(points, obstacles)
        last_reason = ""
        failures = {"ik": 0, "limits": 0, "transfer": 0}
        for cand in cands[: cfg.max_ik_candidates]:
            attempt = self._plan_candidate(cand, current_q, scene)
            if isinstance(attempt, GraspPlan):
                timings["ik_and_trajectory"] = time.perf_counter() - t0
                attempt.timings = timings
                attempt.num_candidates = len(cands)
                return attempt
            kind, last_reason = attempt
            failures[kind] += 1
        timings["ik_and_trajectory"] = time.perf_counter() - t0
        tried = min(len(cands), cfg.max_ik_candidates)
        if failures["ik"]:
            stage, what = "ik", "IK unreachable"
        elif failures["limits"]:
            stage, what = "trajectory", "every trajectory was over the joint limits"
            if failures["transfer"]:
                what += " or swept the hand through the cloud"
        else:
            stage = "transfer"
            what = "every transfer to a pre-grasp swept the hand through the cloud"
        return GraspPlan(
            False,
            f"{what} for all {tried} grasp candidates (last: {last_reason})",
            stage=stage,
            num_candidates=len(cands),
            timings=timings,
        )

    def plan_scored(
        self,
        points: np.ndarray,
        mask: np.ndarray,
        scores: np.ndarray,
        current_q: np.ndarray,
        obstacles: np.ndarray | None = None,
    ) -> GraspPlan:
        """:meth:`plan` on ``mask``; when that finds no grasp candidate, again on the wider
        regions ``mask | (scores >= t)`` for each ``t`` of ``fallback_thresholds`` that adds
        points, highest first. A depth camera's view of a fruit often gets a confident mask on
        one side only, too narrow for two opposed fingers; the less confident points around
        it complete the region. The message says which region the grasp is on."""
        mask = np.asarray(mask, dtype=bool).reshape(-1)
        scores = np.asarray(scores, dtype=float).reshape(-1)
        if scores.shape != mask.shape:
            raise ValueError(f"scores has {scores.shape[0]} entries for {mask.shape[0]} points")
        plan = self.plan(points, mask, current_q, obstacles)
        if plan.success or plan.stage != "candidates" or not self.config.fallback_thresholds:
            return plan
        tried = []
        region = mask
        for t in sorted(self.config.fallback_thresholds, reverse=True):
            wider = region | (np.nan_to_num(scores, nan=0.0) >= t)
            if wider.sum() == region.sum():
                continue
            region = wider
            tried.append(f"{int(region.sum())} points at score >= {t:g}")
            retry = self.plan(points, region, current_q, obstacles)
            if retry.success or retry.stage != "candidates":
                retry.region = (
                    f"on the {int(region.sum())} points scoring >= {t:g}: the "
                    f"{int(mask.sum())} masked points had no grasp"
                )
                retry.message += f" ({retry.region})"
                return retry
        if tried:
            plan.message += f"; none either on the wider region ({', '.join(tried)})"
        return plan

    def rank(
        self,
        points: np.ndarray,
        mask: np.ndarray,
        current_q: np.ndarray,
        count: int,
        scores: np.ndarray | None = None,
        obstacles: np.ndarray | None = None,
    ) -> GraspRanking:
        """The ``count`` best grasp candidates on ``mask``, each checked with IK and the joint
        limits from ``current_q (7,)`` as :meth:`plan` would check it, none executed.

        ``points (N, 3)`` in the base frame, ``mask (N,)`` bool. With ``scores (N,)``, a mask
        that admits no candidate is widened as in :meth:`plan_scored`. Candidates are ranked by
        their score alone; whether IK and the limits pass is reported, not used to reorder.
        """
        cfg = self.config
        if int(count) < 1:
            raise ValueError(f"count must be at least 1, got {count}")
        current_q = np.asarray(current_q, dtype=float).reshape(-1)
        if current_q.shape != (7,) or not np.isfinite(current_q).all():
            raise ValueError(f"current_q must be 7 finite joint positions, got {current_q.shape}")
        points, mask = _points_and_mask(points, mask)
        if scores is not None:
            scores = np.nan_to_num(np.asarray(scores, dtype=float).reshape(-1), nan=0.0)
            if scores.shape != mask.shape:
                raise ValueError(f"scores has {scores.shape[0]} entries for {mask.shape[0]} points")
        timings: dict[str, float] = {}
        if int(mask.sum()) == 0 and scores is None:
            return GraspRanking([], "no grasp found: the affordance mask is empty")
        t0 = time.perf_counter()
        cands, stats = generate_candidates(points, mask, cfg.candidates, obstacles=obstacles)
        region, note = mask, ""
        if not cands and scores is not None:
            for t in sorted(cfg.fallback_thresholds, reverse=True):
                wider = region | (scores >= t)
                if wider.sum() == region.sum():
                    continue
                region = wider
                cands, stats = generate_candidates(
                    points, region, cfg.candidates, obstacles=obstacles
                )
                if cands:
                    note = (
                        f"on the {int(region.sum())} points scoring >= {t:g}: the "
                        f"{int(mask.sum())} masked points had no grasp"
                    )
                    break
        timings["candidates"] = time.perf_counter() - t0
        if not cands:
            return GraspRanking(
                [],
                f"no grasp found on the {int(region.sum())} region points: {stats.summary()}",
                timings=timings,
            )
        t0 = time.perf_counter()
        scene = self._scene_points(points, obstacles)
        grasps = []
        for cand in cands[: int(count)]:
            attempt = self._plan_candidate(cand, current_q, scene)
            base = dict(
                width=float(cand.width), score=float(cand.score), quality=float(cand.quality)
            )
            if isinstance(attempt, GraspPlan):
                grasps.append(
                    RankedGrasp(
                        pose=attempt.grasp_pose,
                        ik_ok=True,
                        limits_ok=True,
                        message="IK and joint limits pass",
                        q_grasp=attempt.q_grasp,
                        **base,
                    )
                )
                continue
            kind, reason = attempt
            # A limits or transfer failure comes after IK has passed for pre-grasp, grasp and
            # lift.
            grasps.append(
                RankedGrasp(
                    pose=cand.pose.copy(),
                    ik_ok=kind in ("limits", "transfer"),
                    limits_ok=False,
                    message=reason,
                    **base,
                )
            )
        timings["ik_and_trajectory"] = time.perf_counter() - t0
        feasible = sum(g.ik_ok and g.limits_ok for g in grasps)
        message = (
            f"{len(grasps)} of {len(cands)} grasp candidates checked, {feasible} pass IK and "
            "the joint limits"
        )
        if note:
            message += f" ({note})"
        return GraspRanking(grasps, message, len(cands), note, timings)

    def plan_lift(self, current_q: np.ndarray) -> JointTrajectoryData | str:
        """A checked lift straight up by ``lift_height`` from ``current_q (7,)``, or the reason
        there is none. For a grasp that left the arm away from the planned grasp configuration
        (the hand pushed aside by the object or the table while closing)."""
        cfg = self.config
        q = np.asarray(current_q, dtype=float).reshape(-1)
        if q.shape != (7,) or not np.isfinite(q).all():
            return f"current_q must be 7 finite joint positions, got {q.tolist()}"
        start = self.kinematics.fk(q)
        goal = start.copy()
        goal[2, 3] += cfg.lift_height
        up = self._cartesian_path(q, start, goal)
        if isinstance(up, str):
            return f"no straight lift from the current state: {up}"
        try:
            lift = plan_through(up, self._slow)
        except TrajectoryGenerationError as exc:
            return str(exc)
        check = check_limits(lift, cfg.trajectory.limits, cfg.trajectory.max_sample_gap_s)
        if not check.ok:
            return f"lift trajectory: {check.message}"
        return lift

    def _scene_points(self, points: np.ndarray, obstacles: np.ndarray | None) -> np.ndarray:
        """What the transfer check keeps the open hand clear of: the object's and the
        obstacles' finite points, one per candidate voxel."""
        if not self.config.check_transfer:
            return np.zeros((0, 3))
        parts = [np.asarray(points, dtype=float).reshape(-1, 3)]
        if obstacles is not None and len(obstacles):
            parts.append(np.asarray(obstacles, dtype=float).reshape(-1, 3))
        scene = np.concatenate(parts)
        scene = scene[np.isfinite(scene).all(axis=1)]
        voxel = self.config.candidates.voxel_size
        if voxel > 0 and len(scene):
            scene = voxel_downsample(scene, np.zeros(len(scene), bool), voxel)[0]
        return scene

    def _transfer_hits(self, transfer: JointTrajectoryData, scene: np.ndarray) -> int:
        """The most ``scene`` points inside the open hand at any sample of ``transfer``."""
        if not len(scene):
            return 0
        poses = np.stack([self.kinematics.fk(q) for q in transfer.positions])
        cand = self.config.candidates
        hits = open_hand_hits(poses, scene, cand.gripper, cand.collision_margin)
        return int(hits.max())

    def _plan_candidate(
        self, cand: GraspCandidate, current_q: np.ndarray, scene: np.ndarray | None = None
    ) -> GraspPlan | tuple[str, str]:
        """The plan for one candidate, trying both finger orders (the one with the shorter
        transfer wins), or ``(kind, reason)``: ``kind`` is ``ik``, ``transfer`` (the transfer
        to the pre-grasp sweeps the hand through ``scene (M, 3)``) or ``limits``."""
        cfg = self.config
        kin = self.kinematics
        best: (
            tuple[float, np.ndarray, list[np.ndarray], list[np.ndarray], JointTrajectoryData | None]
            | None
        ) = None
        reason = swept = ""
        for flip in (np.eye(4), _FLIP):
            grasp = cand.pose @ flip
            pre = grasp.copy()
            pre[:3, 3] -= cfg.pregrasp_distance * grasp[:3, 2]
            lift = grasp.copy()
            lift[2, 3] += cfg.lift_height
            r_pre = kin.solve(pre, seeds=[current_q])
            if not r_pre.success:
                reason = f"pre-grasp: {r_pre.message}"
                continue
            down = self._cartesian_path(r_pre.q, pre, grasp)
            if isinstance(down, str):
                reason = f"approach: {down}"
                continue
            up = self._cartesian_path(down[-1], grasp, lift)
            if isinstance(up, str):
                reason = f"lift: {up}"
                continue
            travel = float(np.abs(r_pre.q - current_q).sum())
            if best is not None and travel >= best[0]:
                continue
            transfer = None
            if scene is not None and len(scene):
                try:
                    transfer = plan_segment(current_q, down[0], cfg.trajectory)
                except TrajectoryGenerationError as exc:
                    return "limits", str(exc)
                hits = self._transfer_hits(transfer, scene)
                if hits > cfg.candidates.max_collision_points:
                    swept = (
                        f"transfer: the open hand would sweep through {hits} cloud points on "
                        "the way to the pre-grasp"
                    )
                    continue
            best = (travel, grasp, down, up, transfer)
        if best is None:
            return ("transfer", swept) if swept else ("ik", reason)
        _, grasp, down, up, transfer = best
        q_pre, q_grasp, q_lift = down[0], down[-1], up[-1]
        try:
            if transfer is None:
                transfer = plan_segment(current_q, q_pre, cfg.trajectory)
            approach = JointTrajectoryData.concatenate(
                [transfer] + [plan_segment(a, b, self._slow) for a, b in itertools.pairwise(down)]
            )
            lift_traj = plan_through(up, self._slow)
        except TrajectoryGenerationError as exc:
            return "limits", str(exc)
        for name, traj in (("approach", approach), ("lift", lift_traj)):
            check = check_limits(traj, cfg.trajectory.limits, cfg.trajectory.max_sample_gap_s)
            if not check.ok:
                return "limits", f"{name} trajectory: {check.message}"
        return GraspPlan(
            True,
            f"grasp planned: width {cand.width * 1000:.1f} mm, quality {cand.quality:.2f}, "
            f"approach {np.round(grasp[:3, 2], 2).tolist()}",
            stage="done",
            grasp_pose=grasp,
            width=cand.width,
            approach=approach,
            lift=lift_traj,
            q_pregrasp=q_pre,
            q_grasp=q_grasp,
            q_lift=q_lift,
            candidate=cand,
        )

    def _cartesian_path(
        self, q_start: np.ndarray, t_start: np.ndarray, t_end: np.ndarray
    ) -> list[np.ndarray] | str:
        """Joint waypoints ``[q_start, ..., q_end]`` moving the TCP straight ``t_start → t_end``.

        One joint-space segment when it stays near the line, else the line split into
        ``config.path_subdivisions`` pieces, each solved by IK from the previous one. Returns
        the reason as a string when neither works.
        """
        kin = self.kinematics
        cfg = self.config
        reason = ""
        for pieces in (1, cfg.path_subdivisions):
            qs = [q_start]
            ok = True
            for k in range(1, pieces + 1):
                target = t_end.copy()
                target[:3, 3] = t_start[:3, 3] + (t_end[:3, 3] - t_start[:3, 3]) * k / pieces
                res = kin.solve(target, seeds=[qs[-1]])
                if not res.success:
                    return res.message
                if np.abs(res.q - qs[-1]).max() > cfg.max_joint_jump_rad:
                    reason = "IK jumped to another arm configuration"
                    ok = False
                    break
                start = t_end.copy()
                start[:3, 3] = t_start[:3, 3] + (t_end[:3, 3] - t_start[:3, 3]) * (k - 1) / pieces
                if not self._straight(qs[-1], res.q, start, target):
                    reason = "the joint-space path strays from the straight line"
                    ok = False
                    break
                qs.append(res.q)
            if ok:
                return qs
        return reason

    def _straight(self, qa: np.ndarray, qb: np.ndarray, ta: np.ndarray, tb: np.ndarray) -> bool:
        """Whether the joint-space line ``qa → qb`` keeps the TCP near the segment ``ta → tb``."""
        a, b = ta[:3, 3], tb[:3, 3]
        ab = b - a
        length2 = max(float(ab @ ab), 1e-12)
        for s in np.linspace(0.0, 1.0, 9)[1:-1]:
            p = self.kinematics.fk(qa + s * (qb - qa))[:3, 3]
            u = np.clip((p - a) @ ab / length2, 0.0, 1.0)
            if np.linalg.norm(p - (a + u * ab)) > self.config.max_path_deviation:
                return False
        return True


def _points_and_mask(points: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``points (N, 3)`` as float and ``mask (N,)`` as bool, or a ValueError naming the shapes."""
    points = np.asarray(points, dtype=float)
    mask = np.asarray(mask, dtype=bool).reshape(-1)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] != mask.shape[0]:
        raise ValueError(
            f"points must be (N, 3) with a mask of N entries; got {points.shape} and {mask.shape}"
        )
    return points, mask
