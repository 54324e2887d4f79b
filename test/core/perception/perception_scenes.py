"""Synthetic clouds for the perception tests (small, seeded, built in milliseconds)."""

from __future__ import annotations

import numpy as np

TABLE = 0
BOX_A = 1
BOX_B = 2


def table_points(
    rng: np.random.Generator,
    spacing: float = 0.002,
    noise: float = 0.001,
    x: tuple[float, float] = (0.22, 0.83),
    y: tuple[float, float] = (-0.43, 0.43),
) -> np.ndarray:
    """A noisy table top at z = 0 sampled on a grid, ``(P, 3)`` float32 in the base frame."""
    gx, gy = np.meshgrid(np.arange(x[0], x[1], spacing), np.arange(y[0], y[1], spacing))
    pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    pts[:, 2] += rng.normal(0.0, noise, len(pts))
    return pts.astype(np.float32)


def box_points(
    centre_xy: tuple[float, float], size: tuple[float, float, float], spacing: float = 0.002
) -> np.ndarray:
    """The top and four sides of a box standing on z = 0, ``(Q, 3)`` float32."""
    cx, cy = centre_xy
    sx, sy, sz = size
    xs = np.arange(cx - sx / 2, cx + sx / 2 + 1e-9, spacing)
    ys = np.arange(cy - sy / 2, cy + sy / 2 + 1e-9, spacing)
    zs = np.arange(spacing / 2, sz, spacing)
    faces = []
    gx, gy = np.meshgrid(xs, ys)
    faces.append(np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, sz)], axis=1))
    for x in (xs[0], xs[-1]):
        gy, gz = np.meshgrid(ys, zs)
        faces.append(np.stack([np.full(gy.size, x), gy.ravel(), gz.ravel()], axis=1))
    for y in (ys[0], ys[-1]):
        gx, gz = np.meshgrid(xs, zs)
        faces.append(np.stack([gx.ravel(), np.full(gx.size, y), gz.ravel()], axis=1))
    return np.concatenate(faces).astype(np.float32)


def tabletop(
    seed: int = 0, boxes: tuple = (((0.55, 0.05), (0.06, 0.06, 0.08)),)
) -> tuple[np.ndarray, np.ndarray]:
    """Table + boxes (label 1, 2, ... in order) in the base frame: points ``(N, 3)``, labels."""
    rng = np.random.default_rng(seed)
    table = table_points(rng)
    # No table under the boxes, as a camera would not see it.
    keep = np.ones(len(table), dtype=bool)
    for (cx, cy), (sx, sy, _) in boxes:
        keep &= ~((np.abs(table[:, 0] - cx) < sx / 2) & (np.abs(table[:, 1] - cy) < sy / 2))
    parts, labels = [table[keep]], [np.full(int(keep.sum()), TABLE)]
    for k, (centre, size) in enumerate(boxes, start=1):
        pts = box_points(centre, size)
        parts.append(pts)
        labels.append(np.full(len(pts), k))
    order = rng.permutation(sum(len(p) for p in parts))
    return np.concatenate(parts)[order], np.concatenate(labels)[order]
