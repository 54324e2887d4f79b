"""Compare two models instance by instance: is one ahead of the other beyond the noise?

    python -m voxafford_core.compare --a A.jsonl [A2.jsonl ...] --b B.jsonl [B2.jsonl ...]
        [--names NAME_A NAME_B] [--resamples N] [--seed S] [--out FILE]

The inputs are ``python -m voxafford_core.evaluate --records`` files of the same clouds and
queries (one per split and view, any number). Instances are paired by (split, view, shape,
partial view, affordance). For every (split, view) and for all of them together it prints
mIoU^i of both models, their difference, a 95 % confidence interval of that difference from a
paired bootstrap over clouds (the instances of one cloud are resampled together, since they
share its points), and the bootstrap's share of resamples in which A is not ahead. The
interval covers which clouds the benchmark happened to draw; the wording of the queries
(``evaluate --seed``) and the training run's own seed are further sources of spread, measured
only by evaluating again with another ``--seed`` and by training again.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

Key = tuple[str, str, str, str, str]


def instance_key(record: dict) -> Key:
    """What pairs two models' records of one instance: (split, view, shape_id, view_id,
    affordance)."""
    return (
        record["split"],
        record["view"],
        record["shape_id"],
        record.get("view_id", ""),
        record["affordance"],
    )


def read_records(paths: Sequence[str | Path]) -> dict[Key, float]:
    """{(split, view, shape_id, view_id, affordance): IoU} from ``evaluate --records`` files."""
    out: dict[Key, float] = {}
    for path in paths:
        for n, line in enumerate(Path(path).read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                key = instance_key(rec)
                iou = float(rec["iou"])
            except (ValueError, KeyError, TypeError) as exc:
                raise ValueError(f"{path}:{n}: not an evaluate --records line ({exc})") from exc
            if key in out:
                raise ValueError(f"{path}:{n}: instance {key} appears twice")
            if not 0.0 <= iou <= 1.0:
                raise ValueError(f"{path}:{n}: IoU {iou} outside [0, 1]")
            out[key] = iou
    if not out:
        raise ValueError(f"no records in {', '.join(map(str, paths))}")
    return out


@dataclass
class Comparison:
    """mIoU^i of A and B (percent), ``diff`` = A - B with its bootstrap ``low``/``high`` 95 %
    interval and ``p_not_ahead``, the share of resamples with A - B <= 0."""

    group: str
    instances: int
    clouds: int
    a: float
    b: float
    diff: float
    low: float
    high: float
    p_not_ahead: float


def paired_bootstrap(
    a: np.ndarray, b: np.ndarray, cloud: np.ndarray, *, resamples: int, seed: int
) -> tuple[float, float, float]:
    """95 % interval of ``mean(a - b)`` (percent) and the share of resamples <= 0, resampling
    whole clouds (``cloud`` labels each instance) with replacement."""
    ids, inverse = np.unique(cloud, return_inverse=True)
    sums = np.bincount(inverse, weights=a - b, minlength=len(ids))
    counts = np.bincount(inverse, minlength=len(ids)).astype(np.float64)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(ids), size=(resamples, len(ids)))
    means = 100.0 * sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high), float(np.mean(means <= 0.0))


def compare(
    a: dict[Key, float], b: dict[Key, float], *, resamples: int = 10000, seed: int = 0
) -> list[Comparison]:
    """One :class:`Comparison` per (split, view) present, then ``all`` of them together."""
    if a.keys() != b.keys():
        only_a, only_b = len(a.keys() - b.keys()), len(b.keys() - a.keys())
        raise ValueError(
            f"the two models were not evaluated on the same instances ({only_a} only in A, "
            f"{only_b} only in B): use the same --data, --split, --view, --max-clouds and --seed"
        )
    if resamples < 1:
        raise ValueError(f"resamples must be at least 1, got {resamples}")
    keys = sorted(a)
    groups = sorted({(k[0], k[1]) for k in keys})
    out = []
    for label, members in [(f"{s} {v}", [(s, v)]) for s, v in groups] + [("all", groups)]:
        chosen = [k for k in keys if (k[0], k[1]) in members]
        va = np.array([a[k] for k in chosen])
        vb = np.array([b[k] for k in chosen])
        cloud = np.array(["/".join(k[:4]) for k in chosen])
        low, high, p = paired_bootstrap(va, vb, cloud, resamples=resamples, seed=seed)
        out.append(
            Comparison(
                group=label,
                instances=len(chosen),
                clouds=len(set(cloud)),
                a=100.0 * float(va.mean()),
                b=100.0 * float(vb.mean()),
                diff=100.0 * float((va - vb).mean()),
                low=low,
                high=high,
                p_not_ahead=p,
            )
        )
    return out


def format_comparison(rows: Sequence[Comparison], names: tuple[str, str] = ("A", "B")) -> str:
    """A markdown table of :func:`compare`'s rows."""
    na, nb = names
    lines = [
        f"| split, view | instances | clouds | {na} | {nb} | {na} - {nb} | 95 % CI | "
        f"P({na} not ahead) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | --- | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r.group} | {r.instances} | {r.clouds} | {r.a:.2f} | {r.b:.2f} | {r.diff:+.2f} | "
            f"[{r.low:+.2f}, {r.high:+.2f}] | {r.p_not_ahead:.3f} |"
        )
    return "\n".join(lines)


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m voxafford_core.compare", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--a", nargs="+", required=True, help="model A's evaluate --records files")
    parser.add_argument("--b", nargs="+", required=True, help="model B's, of the same instances")
    parser.add_argument(
        "--names", nargs=2, default=("A", "B"), metavar=("NAME_A", "NAME_B"), help="table labels"
    )
    parser.add_argument("--resamples", type=int, default=10000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> list[Comparison]:
    args = _parse(argv)
    try:
        rows = compare(
            read_records(args.a), read_records(args.b), resamples=args.resamples, seed=args.seed
        )
    except (OSError, ValueError) as exc:
        raise SystemExit(f"compare: {exc}") from exc
    print(format_comparison(rows, tuple(args.names)))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps([asdict(r) for r in rows], indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main()
