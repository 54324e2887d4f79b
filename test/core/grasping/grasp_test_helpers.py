"""Point clouds for the grasping tests."""

import numpy as np


def box_cloud(lo, hi, spacing=0.003, seed=0):
    """Points on the surface of an axis-aligned box, with 1 mm noise."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts = []
    for axis in range(3):
        for side in (lo[axis], hi[axis]):
            others = [a for a in range(3) if a != axis]
            g = np.meshgrid(
                *[np.arange(lo[a], hi[a] + 1e-9, spacing) for a in others], indexing="ij"
            )
            face = np.zeros((g[0].size, 3))
            face[:, others[0]], face[:, others[1]], face[:, axis] = g[0].ravel(), g[1].ravel(), side
            pts.append(face)
    pts = np.vstack(pts)
    return pts + rng.normal(scale=0.001, size=pts.shape)
