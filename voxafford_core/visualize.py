"""PNG renders of predicted against ground-truth affordance masks (matplotlib, Agg backend).

A grid with one row per instance: the ground-truth mask and the predicted score, both as 3D
scatter plots from the same fixed viewpoint (positive / high-score points in red).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from voxafford_core.data.affordances import AFFORDANCES, OPENAD_OPEN_NAMES

ELEVATION, AZIMUTH = 25.0, -60.0
"""The fixed viewpoint (degrees) of every panel."""


def square_3d_axes(ax, lim: float, elev: float, azim: float) -> None:
    """Set a 3D matplotlib axes ``ax`` to the view ``elev`` / ``azim`` (degrees), equal axes
    over ``[-lim, lim]`` on x, y and z, with no axis lines or ticks."""
    ax.view_init(elev=elev, azim=azim)
    ax.set_box_aspect((1, 1, 1))
    for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        setter(-lim, lim)
    ax.set_axis_off()


def save_figure(fig, path: str | Path) -> Path:
    """Lay out matplotlib figure ``fig``, write it to ``path`` (creating its folder) and close
    it. Returns the path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def render_masks(
    points: Sequence[np.ndarray],
    gts: Sequence[np.ndarray],
    preds: Sequence[np.ndarray],
    titles: Sequence[str],
    path: str | Path,
) -> Path:
    """Write a grid PNG: row ``r`` shows ``points[r] (N, 3)`` coloured by ``gts[r] (N,)`` (left)
    and by ``preds[r] (N,)`` scores in [0, 1] (right). Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = len(points)
    if rows == 0:
        raise ValueError("render_masks needs at least one cloud")
    if not (len(gts) == len(preds) == len(titles) == rows):
        raise ValueError(
            f"got {rows} clouds, {len(gts)} masks, {len(preds)} predictions, {len(titles)} titles"
        )
    fig = plt.figure(figsize=(6.4, 3.0 * rows), dpi=80)
    for r, (pts, gt, pred, title) in enumerate(zip(points, gts, preds, titles)):
        pts = np.asarray(pts)
        for c, (values, label) in enumerate(
            ((np.asarray(gt) >= 0.5, "ground truth"), (np.asarray(pred), "prediction"))
        ):
            ax = fig.add_subplot(rows, 2, 2 * r + c + 1, projection="3d")
            ax.scatter(
                pts[:, 0],
                pts[:, 1],
                pts[:, 2],
                c=np.asarray(values, dtype=float),
                cmap="coolwarm",
                vmin=0.0,
                vmax=1.0,
                s=2,
                linewidths=0,
            )
            lim = float(np.abs(pts).max()) or 1.0
            square_3d_axes(ax, lim, ELEVATION, AZIMUTH)
            ax.set_title(f"{title}\n{label}" if c == 0 else label, fontsize=8)
    return save_figure(fig, path)


def render_instances(
    clouds: Sequence,
    records: Sequence[dict],
    path: str | Path,
    *,
    num: int = 6,
    split: str = "closed",
) -> Path | None:
    """Render ``num`` evaluation instances spread over the records of
    :func:`voxafford_core.evaluate.evaluate` (one per cloud where possible)."""
    if not records or num < 1:
        return None
    picked, seen = [], set()
    step = max(1, len(records) // num)
    for rec in records[::step]:
        if rec["index"] not in seen:
            picked.append(rec)
            seen.add(rec["index"])
        if len(picked) == num:
            break
    names = dict(zip(AFFORDANCES, OPENAD_OPEN_NAMES)) if split == "open" else {}
    pts, gts, preds, titles = [], [], [], []
    for rec in picked:
        cloud = clouds[rec["index"]]
        pts.append(cloud.points)
        gts.append(cloud.masks[rec["affordance"]])
        preds.append(rec["scores"])
        query = names.get(rec["affordance"], rec["affordance"])
        titles.append(f"{cloud.category} '{query}' IoU {100 * rec['iou']:.0f}")
    return render_masks(pts, gts, preds, titles, path)
