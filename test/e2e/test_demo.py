"""`make demo` end to end: three node processes, the shipped model (the untrained tiny preset
when none is shipped), rendered depth -> detection -> planning -> execution -> picture.

Whether the pick succeeds is the model's quality, measured by bench/pick.py; this test holds
the pipeline to answering: the demo either picks (exit 0) or reports why not (exit 2), never
dies (exit 1), and no node logs a traceback.
"""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_runs_the_whole_loop(tmp_path) -> None:
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "voxafford_ros.demo",
            "--out",
            str(tmp_path),
            "--camera-scale",
            "0.4",
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    out = result.stdout + result.stderr
    assert result.returncode in (0, 2), out[-4000:]
    assert "outcome:" in out and "timings:" in out, out[-4000:]
    assert "detection failed" not in out, out[-4000:]
    if result.returncode == 0:  # a lift is judged against the true region too
        assert "true affordance region: " in out, out[-4000:]
    assert (tmp_path / "pick.png").stat().st_size > 10_000
    for node in ("sim_node", "affordance_node", "grasp_node"):
        log = (tmp_path / f"{node}.log").read_text()
        assert "Traceback" not in log, f"{node}:\n{log[-3000:]}"
