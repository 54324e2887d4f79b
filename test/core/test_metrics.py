"""Class-level (OpenAD) and instance-level (3D-ADLLM) metrics on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from voxafford_core.metrics import (
    ClassMetrics,
    InstanceMetrics,
    affordance_metrics,
    class_level,
    instance_level,
    relative_mask,
)


def test_class_level_hand_computed() -> None:
    # 3 classes, class 2 is "none" (excluded).
    gt = np.array([0, 0, 0, 1, 1, 2, 2, 2])
    pred = np.array([0, 0, 1, 1, 2, 2, 0, 2])
    # class 0: TP 2, union |{0,1,2,6}| = 4, count 3; class 1: TP 1, union |{2,3,4}| = 3, count 2
    out = class_level([pred], [gt], num_classes=3, exclude=(2,))
    assert out["mIoU"] == pytest.approx(100 * (2 / 4 + 1 / 3) / 2, abs=1e-3)
    assert out["mAcc"] == pytest.approx(100 * (2 / 3 + 1 / 2) / 2, abs=1e-3)
    # Acc over points whose ground truth is not "none": 3 right of 5.
    assert out["Acc"] == pytest.approx(60.0)


def test_class_level_accumulates_over_batches_and_takes_argmax() -> None:
    gt = [np.array([0, 1]), np.array([1, 1])]
    logits = [np.array([[2.0, 1.0], [0.0, 3.0]]), np.array([[5.0, 1.0], [0.0, 1.0]])]
    acc = ClassMetrics(num_classes=2, exclude=())
    for p, g in zip(logits, gt):
        acc.update(p, g)
    out = acc.compute()
    # preds: [0, 1, 0, 1]; class 0: TP 1 union 2; class 1: TP 2 union 3.
    assert out["mIoU"] == pytest.approx(100 * (1 / 2 + 2 / 3) / 2, abs=1e-3)
    assert out["Acc"] == pytest.approx(75.0)
    assert out["mAcc"] == pytest.approx(100 * (1 / 1 + 2 / 3) / 2, abs=1e-3)


def test_absent_classes_count_as_zero_like_openad_unless_skipped() -> None:
    gt, pred = np.array([0, 0]), np.array([0, 0])
    assert class_level([pred], [gt], num_classes=3, exclude=(2,))["mIoU"] == pytest.approx(50.0)
    assert class_level([pred], [gt], 3, exclude=(2,), skip_absent=True)["mIoU"] == pytest.approx(
        100.0
    )
    with pytest.raises(ValueError, match="points"):
        class_level([np.zeros(3, int)], [np.zeros(2, int)], 3)
    with pytest.raises(ValueError, match="labels must be in"):
        class_level([np.zeros(2, int)], [np.array([0, 5])], 3)


def test_instance_level_hand_computed() -> None:
    gt1 = np.array([1, 1, 1, 1, 0, 0, 0, 0], dtype=float)
    p1 = np.array([0.9, 0.8, 0.7, 0.1, 0.5, 0.0, 0.0, 0.0])  # > 0.4: [1,1,1,0,1,0,0,0]
    gt2 = np.array([0.6, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.7])  # >= 0.5: points 0 and 7
    p2 = np.zeros(8)  # nothing predicted
    out = instance_level([p1, p2], [gt1, gt2])
    # mask 1: TP 3 FP 1 FN 1 -> IoU 3/5, acc 6/8, prec 3/4, rec 3/4; mask 2: IoU 0, acc 6/8.
    assert out["mIoU"] == pytest.approx(100 * (0.6 + 0.0) / 2)
    assert out["mAcc"] == pytest.approx(75.0)
    assert out["mPrec"] == pytest.approx(100 * (0.75 + 0.0) / 2)
    assert out["mRec"] == pytest.approx(100 * (0.75 + 0.0) / 2)
    assert out["mAP50"] == pytest.approx(50.0)  # one of two predictions has IoU >= 0.5
    # update returns each mask's IoU as the mean counts it; an empty union counts 1.
    acc = InstanceMetrics()
    assert acc.update(np.stack([p1, p2]), np.stack([gt1, gt2])) == pytest.approx([0.6, 0.0])
    assert acc.update(np.zeros(8), np.zeros(8)) == [1.0]


def test_instance_level_thresholds_and_logits() -> None:
    gt = np.array([[True, False]])
    acc = InstanceMetrics()
    acc.update(np.array([[0.41, 0.4]]), gt)  # 0.41 > 0.4 but 0.4 is not
    assert acc.compute()["mIoU"] == pytest.approx(100.0)
    logits = np.array([np.log(0.45 / 0.55), np.log(0.35 / 0.65)])  # sigmoid 0.45, 0.35
    out = instance_level([logits], [gt[0]], from_logits=True)
    assert out["mIoU"] == pytest.approx(100.0) and out["mAP50"] == pytest.approx(100.0)
    with pytest.raises(ValueError, match="shape"):
        acc.update(np.zeros(3), np.zeros(2))


def test_combined_keys() -> None:
    out = affordance_metrics(
        [np.array([0, 18])], [np.array([0, 18])], [np.array([0.9, 0.1])], [np.array([1.0, 0.0])]
    )
    assert set(out) == {"class", "instance"}
    assert set(out["class"]) == {"mIoU", "Acc", "mAcc"}
    assert set(out["instance"]) == {"mIoU", "mAcc", "mPrec", "mRec", "mAP50"}
    assert all(isinstance(v, float) for d in out.values() for v in d.values())
    assert out["instance"]["mIoU"] == pytest.approx(100.0)


def test_class_masks_generalise_labels_and_score_the_all_positive_baseline() -> None:
    from voxafford_core.metrics import all_positive_masks

    # One label per point is the singleton-set case: the same numbers either way.
    gt = np.array([0, 0, 0, 1, 1, 2, 2, 2])
    pred = np.array([0, 0, 1, 1, 2, 2, 0, 2])
    by_labels, by_masks = ClassMetrics(3, exclude=(2,)), ClassMetrics(3, exclude=(2,))
    by_labels.update(pred, gt)
    by_masks.update_masks(np.stack([pred == c for c in range(3)]), gt)
    assert by_masks.compute() == pytest.approx(by_labels.compute())
    # Without the last (none) row, none is what no other class claims.
    no_none = ClassMetrics(3, exclude=(2,))
    no_none.update_masks(np.stack([pred == 0, pred == 1]), gt)
    assert no_none.compute() == pytest.approx(by_labels.compute())
    # All positive: each class's IoU is its share of the points; every point of a class is
    # found (mAcc 100 over the classes present); no point's set is its class alone (Acc 0).
    base = ClassMetrics(3, exclude=(2,))
    base.update_masks(all_positive_masks(8, 2), gt)
    out = base.compute()
    assert out["mIoU"] == pytest.approx(100 * (3 / 8 + 2 / 8) / 2, abs=1e-3)
    assert out["mAcc"] == pytest.approx(100.0, abs=1e-3) and out["Acc"] == 0.0
    assert all_positive_masks(5).shape == (18, 5) and all_positive_masks(5).all()
    # Instance level: IoU = precision = the mask's share of the points, recall 1.
    inst = InstanceMetrics()
    inst.update(all_positive_masks(4, 1)[0], np.array([1.0, 0.0, 0.0, 0.0]))
    inst.update(all_positive_masks(4, 1)[0], np.array([1.0, 1.0, 0.6, 0.0]))
    assert inst.compute() == pytest.approx(
        {"mIoU": 50.0, "mAcc": 50.0, "mPrec": 50.0, "mRec": 100.0, "mAP50": 50.0}
    )
    with pytest.raises(ValueError, match="masks must be"):
        base.update_masks(np.ones((5, 8), bool), gt)
    with pytest.raises(ValueError, match="points"):
        base.update_masks(np.ones((3, 7), bool), gt)


def test_a_relative_mask_follows_the_best_score_only_below_twice_the_threshold() -> None:
    scores = np.array([[0.9, 0.5, 0.41, 0.3], [0.3, 0.2, 0.14, 0.0], [0.0, 0.0, 0.0, 0.0]])
    got = relative_mask(scores, 0.4, 0.5)
    assert got[0].tolist() == [True, True, True, False]  # best 0.9: the fixed 0.4
    assert got[1].tolist() == [True, True, False, False]  # best 0.3: above 0.15
    assert not got[2].any()  # nothing scores: nothing marked
    assert (relative_mask(scores, 0.4, 0.0) == (scores > 0.4)).all()
    assert relative_mask(scores[1], 0.4, 0.5).tolist() == got[1].tolist()  # one query
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="relative must be in"):
            relative_mask(scores, 0.4, bad)
