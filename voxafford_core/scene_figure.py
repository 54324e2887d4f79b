"""A picture of one pick: the fused scene, the object's affordance scores, the mask and the grasp.

Pure matplotlib (Agg), so it works headless; used by ``make demo`` and the pick benchmark.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Panda hand geometry for drawing (metres): finger length, palm offset behind the TCP.
_FINGER = 0.045
_PALM = 0.06


def gripper_lines(grasp_pose: np.ndarray, width: float) -> list[np.ndarray]:
    """Polylines ``(k, 3)`` of a parallel gripper at TCP pose ``(4, 4)`` opened to ``width``.

    The TCP's z axis is the approach direction and its y axis the closing direction, as for the
    Panda's ``panda_grasptarget``.
    """
    r, t = grasp_pose[:3, :3], grasp_pose[:3, 3]
    y, z = r[:, 1], r[:, 2]
    half = max(width, 0.01) / 2 + 0.005
    tips = [t + s * half * y for s in (-1, 1)]
    bases = [p - _FINGER * z for p in tips]
    palm = t - _FINGER * z
    return [
        np.array([tips[0], bases[0], bases[1], tips[1]]),
        np.array([palm, palm - _PALM * z]),
    ]


def save_pick_figure(
    path: str | Path,
    *,
    scene: np.ndarray | None,
    object_points: np.ndarray,
    scores: np.ndarray,
    mask: np.ndarray,
    grasp_pose: np.ndarray | None,
    grasp_width: float,
    title: str,
) -> Path:
    """Write a two-view PNG (scene overview and close-up of the object) and return its path.

    ``scene (M, 3)``, ``object_points (K, 3)``, ``scores (K,)`` in [0, 1], ``mask (K,)`` bool,
    ``grasp_pose (4, 4)`` or None, all in the base frame.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(12, 5.5), dpi=110)
    views = [("scene", 35, -150), ("object (affordance score)", 30, -120)]
    centre = object_points.mean(axis=0) if len(object_points) else np.zeros(3)
    for k, (name, elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        if k == 0 and scene is not None and len(scene):
            sub = scene[:: max(1, len(scene) // 15000)]
            ax.scatter(*sub.T, s=0.3, c="0.65", alpha=0.5, linewidths=0)
        if len(object_points):
            sc = ax.scatter(
                *object_points.T,
                s=2 if k == 0 else 5,
                c=scores,
                cmap="viridis",
                vmin=0,
                vmax=1,
                linewidths=0,
            )
            if mask.any():
                ax.scatter(
                    *object_points[mask].T,
                    s=6 if k else 2,
                    facecolors="none",
                    edgecolors="red",
                    linewidths=0.4,
                )
            if k == 1:
                fig.colorbar(sc, ax=ax, shrink=0.6, label="affordance score")
        if grasp_pose is not None:
            for line in gripper_lines(grasp_pose, grasp_width):
                ax.plot(*line.T, color="orange", linewidth=2.5)
        half = 0.35 if k == 0 else 0.09
        for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            setter(c - half, c + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.set_title(name)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
