"""Paired comparison of two models' evaluation records (voxafford_core.compare)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from voxafford_core.compare import compare, main, paired_bootstrap, read_records


def _write(path, rows):
    path.write_text(
        "".join(
            json.dumps(
                {"split": s, "shape_id": c, "category": "mug", "view": v, "affordance": f, "iou": x}
            )
            + "\n"
            for s, v, c, f, x in rows
        )
    )
    return path


def test_hand_computed_difference_and_groups(tmp_path):
    keys = [
        ("open", "full", "s1", "grasp"),
        ("open", "full", "s1", "contain"),
        ("open", "full", "s2", "grasp"),
        ("closed", "full", "s1", "grasp"),
    ]
    a = _write(tmp_path / "a.jsonl", [(*k, x) for k, x in zip(keys, [0.8, 0.4, 0.6, 0.5])])
    b = _write(tmp_path / "b.jsonl", [(*k, x) for k, x in zip(keys, [0.6, 0.4, 0.3, 0.5])])
    rows = {r.group: r for r in compare(read_records([a]), read_records([b]), resamples=2000)}
    assert list(rows) == ["closed full", "open full", "all"]
    op = rows["open full"]
    assert (op.instances, op.clouds) == (3, 2)
    assert op.a == pytest.approx(60.0) and op.b == pytest.approx(130.0 / 3)
    assert op.diff == pytest.approx(50.0 / 3)
    # Two clouds: their mean differences are 10 (s1: +20, 0) and 30 (s2); every resample lies
    # between, none at or below 0.
    assert 10.0 - 1e-9 <= op.low <= op.diff <= op.high <= 30.0 + 1e-9
    assert op.p_not_ahead == 0.0
    cl = rows["closed full"]
    assert cl.diff == 0.0 and cl.low == 0.0 and cl.high == 0.0 and cl.p_not_ahead == 1.0
    assert rows["all"].instances == 4 and rows["all"].diff == pytest.approx(12.5)


def test_bootstrap_resamples_whole_clouds():
    # One cloud far ahead, many level: the interval is wide because it is one cloud, and the
    # share of resamples without it is the share not ahead.
    a = np.array([1.0] * 10 + [0.5] * 9)
    b = np.array([0.0] * 10 + [0.5] * 9)
    cloud = np.array(["x"] * 10 + [f"c{i}" for i in range(9)])
    low, high, p = paired_bootstrap(a, b, cloud, resamples=20000, seed=1)
    assert low == 0.0 and high > 50.0
    assert p == pytest.approx((9 / 10) ** 10, abs=0.01)  # no draw of the 10 picks cloud x


def test_mismatched_or_bad_records_are_refused(tmp_path, capsys):
    a = _write(tmp_path / "a.jsonl", [("open", "full", "s1", "grasp", 0.8)])
    b = _write(tmp_path / "b.jsonl", [("open", "full", "s2", "grasp", 0.8)])
    with pytest.raises(SystemExit, match="same instances"):
        main(["--a", str(a), "--b", str(b)])
    with pytest.raises(ValueError, match="twice"):
        read_records([a, a])
    (tmp_path / "bad.jsonl").write_text('{"split": "open"}\n')
    with pytest.raises(ValueError, match=r"bad\.jsonl:1"):
        read_records([tmp_path / "bad.jsonl"])
    high = _write(tmp_path / "h.jsonl", [("open", "full", "s1", "grasp", 1.5)])
    with pytest.raises(ValueError, match="outside"):
        read_records([high])
    with pytest.raises(SystemExit, match=r"No such file|no records|not"):
        main(["--a", str(tmp_path / "missing.jsonl"), "--b", str(b)])


def test_cli_prints_and_writes(tmp_path, capsys):
    rows = [("open", "full", f"s{i}", "grasp", 0.5 + 0.01 * i) for i in range(5)]
    a = _write(tmp_path / "a.jsonl", rows)
    b = _write(tmp_path / "b.jsonl", [(*r[:4], 0.5) for r in rows])
    out = tmp_path / "cmp" / "rows.json"
    main(["--a", str(a), "--b", str(b), "--names", "full", "ablation", "--out", str(out)])
    printed = capsys.readouterr().out
    assert "| full - ablation |" in printed and "| open full | 5 | 5 |" in printed
    saved = json.loads(out.read_text())
    assert [r["group"] for r in saved] == ["open full", "all"]
    # s0 is level, so only a resample of s0 alone (5 ** -4 of them) is not ahead.
    assert saved[0]["diff"] == pytest.approx(2.0) and saved[0]["p_not_ahead"] < 0.005
