"""Write ``config/sim_cameras.yaml``: the simulated cameras' extrinsics as ``sim_node`` writes them.

``ros2 launch voxafford_ros demo.launch.py`` starts ``affordance_node`` beside ``sim_node``, before
the simulator has written its calibration file, so the demo reads this shipped copy. It is what
``sim_node`` writes for its default camera rig (a test checks that it still is); after changing
the rig (``sim/cameras.py`` ``CameraRigConfig``), regenerate it::

    .venv/bin/python tools/write_sim_calibration.py config/sim_cameras.yaml
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pybullet

from sim.cameras import CameraRig, write_calibration_yaml
from voxafford_ros.sim_node import SimNodeConfig


def write(path: str | Path) -> None:
    """Write the default rig's calibration YAML (``voxafford_core.perception`` schema) to
    ``path``."""
    client = pybullet.connect(pybullet.DIRECT)
    try:
        rig = CameraRig(client, SimNodeConfig().world.cameras, np.eye(4))
        write_calibration_yaml(str(path), rig)
    finally:
        pybullet.disconnect(client)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="the YAML file to write")
    write(parser.parse_args(argv).out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
