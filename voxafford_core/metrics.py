"""Affordance metrics as OpenAD (class level) and 3D-ADLLM (instance level) compute them.

Class level (OpenAD ``utils/eval.py``): one label per point (argmax over classes), counts
accumulated over the whole data set; IoU per class = TP / union and mIoU their mean; Acc =
point accuracy; mAcc = mean over classes of TP / class count. As in the paper, the ``none``
class is excluded: it is left out of the class means, and Acc counts the points whose ground
truth is not ``none``. Classes keep OpenAD's ``+1e-6`` denominators, so a class that neither
occurs nor is predicted counts as 0 unless ``skip_absent`` is set.

A prediction may also give each point a *set* of classes (:meth:`ClassMetrics.update_masks`,
one boolean mask per class): TP, union and count are taken per class as before, and a point
counts as correct for Acc when its set is exactly its true class. One label per point is the
case of singleton sets, and gives the same numbers. The all-positive baseline, every point
positive for every queried affordance, is such a prediction: each class's IoU is its share of
the points, mAcc is 100 over the classes present, and Acc is 0.

Instance level (3D-ADLLM): one predicted mask per ground-truth mask (query), each metric
computed per mask and averaged over masks, x100: IoU; point accuracy; precision = TP /
predicted positives (0 when nothing is predicted); recall = TP / ground-truth positives;
mAP50 = true positives over predictions, where a prediction is a true positive when its IoU
is >= 0.5 (every query makes one prediction, so this is the fraction of masks with IoU >= 0.5).
Predicted masks are ``probability > 0.4`` (3D-ADLLM's ``sigmoid > 0.4``); ground truth is the
soft score >= 0.5.

All results are plain dicts of floats in percent.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

__all__ = [
    "ClassMetrics",
    "InstanceMetrics",
    "affordance_metrics",
    "all_positive_masks",
    "check_relative",
    "class_level",
    "instance_level",
    "relative_mask",
]

NONE_CLASS = 18
"""OpenAD's ``none`` class index (after the 18 affordances)."""


def _as_labels(pred: np.ndarray) -> np.ndarray:
    """Per-point labels from ``(..., N)`` integer labels or ``(..., N, C)`` class scores."""
    pred = np.asarray(pred)
    if np.issubdtype(pred.dtype, np.floating):
        return np.argmax(pred, axis=-1)
    return pred


class ClassMetrics:
    """Accumulates OpenAD's class-level counts over batches."""

    def __init__(self, num_classes: int = 19, exclude: Sequence[int] = (NONE_CLASS,)):
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        self.num_classes = num_classes
        self.exclude = tuple(exclude)
        self.tp = np.zeros(num_classes, dtype=np.int64)
        self.union = np.zeros(num_classes, dtype=np.int64)
        self.count = np.zeros(num_classes, dtype=np.int64)
        self.correct = 0
        self.seen = 0

    def update(self, pred: np.ndarray, gt: np.ndarray) -> None:
        """Add predictions (``(..., N)`` labels or ``(..., N, C)`` scores) and labels."""
        p, g = _as_labels(pred).reshape(-1), np.asarray(gt).reshape(-1).astype(np.int64)
        if p.shape != g.shape:
            raise ValueError(f"prediction has {p.shape[0]} points but ground truth {g.shape[0]}")
        if g.size and (g.min() < 0 or g.max() >= self.num_classes):
            raise ValueError(
                f"ground-truth labels must be in [0, {self.num_classes}), "
                f"got [{g.min()}, {g.max()}]"
            )
        for c in range(self.num_classes):
            pc, gc = p == c, g == c
            self.tp[c] += int(np.sum(pc & gc))
            self.union[c] += int(np.sum(pc | gc))
            self.count[c] += int(np.sum(gc))
        keep = ~np.isin(g, self.exclude)
        self.correct += int(np.sum((p == g) & keep))
        self.seen += int(np.sum(keep))

    def update_masks(self, masks: np.ndarray, gt: np.ndarray) -> None:
        """Add a prediction that gives each point a set of classes: ``masks`` ``(C, N)``
        booleans, one row per class, or ``(C - 1, N)`` without the last (``none``) row, which
        is then the points no other class claims. ``gt`` ``(N,)`` labels."""
        m, g = np.asarray(masks, dtype=bool), np.asarray(gt).reshape(-1).astype(np.int64)
        if m.ndim != 2 or m.shape[0] not in (self.num_classes, self.num_classes - 1):
            raise ValueError(
                f"masks must be ({self.num_classes}, N) or ({self.num_classes - 1}, N) "
                f"booleans, got shape {m.shape}"
            )
        if m.shape[1] != g.shape[0]:
            raise ValueError(f"masks have {m.shape[1]} points but ground truth {g.shape[0]}")
        if g.size and (g.min() < 0 or g.max() >= self.num_classes):
            raise ValueError(
                f"ground-truth labels must be in [0, {self.num_classes}), "
                f"got [{g.min()}, {g.max()}]"
            )
        if m.shape[0] == self.num_classes - 1:
            m = np.concatenate([m, ~m.any(axis=0, keepdims=True)])
        for c in range(self.num_classes):
            gc = g == c
            self.tp[c] += int(np.sum(m[c] & gc))
            self.union[c] += int(np.sum(m[c] | gc))
            self.count[c] += int(np.sum(gc))
        keep = ~np.isin(g, self.exclude)
        single = m.sum(axis=0) == 1
        own = m[g, np.arange(g.shape[0])]
        self.correct += int(np.sum(single & own & keep))
        self.seen += int(np.sum(keep))

    def compute(self, *, skip_absent: bool = False) -> dict[str, float]:
        """``{"mIoU", "Acc", "mAcc"}`` in percent."""
        classes = np.array([c for c in range(self.num_classes) if c not in self.exclude])
        if skip_absent:
            classes = classes[self.union[classes] > 0]
        if len(classes) == 0:
            return {"mIoU": 0.0, "Acc": 0.0, "mAcc": 0.0}
        iou = self.tp[classes] / (self.union[classes] + 1e-6)
        acc_c = self.tp[classes] / (self.count[classes] + 1e-6)
        acc = self.correct / self.seen if self.seen else 0.0
        return {
            "mIoU": 100.0 * float(iou.mean()),
            "Acc": 100.0 * float(acc),
            "mAcc": 100.0 * float(acc_c.mean()),
        }


def all_positive_masks(num_points: int, num_affordances: int = NONE_CLASS) -> np.ndarray:
    """The all-positive baseline's prediction for one cloud: every one of ``num_points``
    points positive for each of ``num_affordances`` queried affordances, ``(A, N)`` booleans
    (:meth:`ClassMetrics.update_masks`; one row of it is an instance's all-positive mask)."""
    return np.ones((num_affordances, num_points), dtype=bool)


def check_relative(relative: float) -> None:
    """Raise ``ValueError`` unless ``relative`` is a factor of :func:`relative_mask` (in [0, 1])."""
    if not np.isfinite(relative) or not 0.0 <= relative <= 1.0:
        raise ValueError(f"relative must be in [0, 1], got {relative!r}")


def relative_mask(scores: np.ndarray, threshold: float, relative: float) -> np.ndarray:
    """A mask whose threshold follows each query's best score: ``scores > min(threshold,
    relative * max(scores))`` along the last axis (one query a row); ``relative`` 0 is the fixed
    ``scores > threshold``. A query whose best point scores at least ``threshold / relative``
    keeps the fixed threshold; on one that scores lower everywhere (an object unlike the
    training shapes) the threshold drops with it."""
    scores = np.asarray(scores)
    check_relative(relative)
    if relative == 0.0 or scores.shape[-1] == 0:
        return scores > threshold
    best = scores.max(axis=-1, keepdims=True)
    return scores > np.minimum(threshold, relative * best)


def class_level(
    preds: Iterable[np.ndarray],
    gts: Iterable[np.ndarray],
    num_classes: int = 19,
    *,
    exclude: Sequence[int] = (NONE_CLASS,),
    skip_absent: bool = False,
) -> dict[str, float]:
    """Class-level metrics over paired predictions and ground-truth label arrays."""
    acc = ClassMetrics(num_classes, exclude)
    for p, g in zip(preds, gts):
        acc.update(p, g)
    return acc.compute(skip_absent=skip_absent)


class InstanceMetrics:
    """Accumulates 3D-ADLLM's per-mask instance metrics."""

    def __init__(self, pred_threshold: float = 0.4, gt_threshold: float = 0.5):
        self.pred_threshold = pred_threshold
        self.gt_threshold = gt_threshold
        self._rows: list[tuple[float, float, float, float]] = []

    def update(self, pred: np.ndarray, gt: np.ndarray, *, from_logits: bool = False) -> list[float]:
        """Add masks: ``pred`` ``(N,)`` or ``(B, N)`` probabilities (or logits, or booleans),
        ``gt`` the same shape, soft scores (>= 0.5 is positive) or booleans. Returns the IoU of
        each mask added, as mIoU counts it."""
        pred, gt = np.asarray(pred), np.asarray(gt)
        if pred.shape != gt.shape:
            raise ValueError(f"prediction shape {pred.shape} != ground truth shape {gt.shape}")
        if pred.ndim == 1:
            pred, gt = pred[None], gt[None]
        if pred.dtype == bool:
            p = pred
        else:
            prob = 1.0 / (1.0 + np.exp(-pred.astype(np.float64))) if from_logits else pred
            p = prob > self.pred_threshold
        g = gt if gt.dtype == bool else gt >= self.gt_threshold
        ious = []
        for pm, gm in zip(p, g):
            tp = float(np.sum(pm & gm))
            fp = float(np.sum(pm & ~gm))
            fn = float(np.sum(~pm & gm))
            union = tp + fp + fn
            iou = tp / union if union > 0 else 1.0
            acc = float(np.mean(pm == gm))
            prec = tp / (tp + fp) if tp + fp > 0 else 0.0
            rec = tp / (tp + fn) if tp + fn > 0 else 0.0
            self._rows.append((iou, acc, prec, rec))
            ious.append(iou)
        return ious

    def compute(self) -> dict[str, float]:
        """``{"mIoU", "mAcc", "mPrec", "mRec", "mAP50"}`` in percent."""
        if not self._rows:
            return {k: 0.0 for k in ("mIoU", "mAcc", "mPrec", "mRec", "mAP50")}
        rows = np.array(self._rows)
        return {
            "mIoU": 100.0 * float(rows[:, 0].mean()),
            "mAcc": 100.0 * float(rows[:, 1].mean()),
            "mPrec": 100.0 * float(rows[:, 2].mean()),
            "mRec": 100.0 * float(rows[:, 3].mean()),
            "mAP50": 100.0 * float(np.mean(rows[:, 0] >= 0.5)),
        }


def instance_level(
    preds: Iterable[np.ndarray],
    gts: Iterable[np.ndarray],
    *,
    from_logits: bool = False,
    pred_threshold: float = 0.4,
) -> dict[str, float]:
    """Instance-level metrics over paired predicted and ground-truth masks."""
    acc = InstanceMetrics(pred_threshold)
    for p, g in zip(preds, gts):
        acc.update(p, g, from_logits=from_logits)
    return acc.compute()


def affordance_metrics(
    class_preds: Iterable[np.ndarray],
    class_gts: Iterable[np.ndarray],
    mask_preds: Iterable[np.ndarray],
    mask_gts: Iterable[np.ndarray],
    *,
    from_logits: bool = False,
) -> dict[str, dict[str, float]]:
    """Both levels: ``{"class": {"mIoU", "Acc", "mAcc"}, "instance": {...5 keys}}``."""
    return {
        "class": class_level(class_preds, class_gts),
        "instance": instance_level(mask_preds, mask_gts, from_logits=from_logits),
    }
