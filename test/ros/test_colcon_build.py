"""The README's colcon command builds both packages in a workspace, and the installed
affordance_node starts from install/setup.bash and answers over DDS.

The workspace is the README's: this repository at src/voxafford_ros. The shell is clean
(``env -i``) with the venv's ROS environment (``source .venv/setup.bash``, colcon from PyPI).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from rclpy.executors import SingleThreadedExecutor

ROOT = Path(__file__).resolve().parents[2]
SETUP_BASH = Path(sys.prefix) / "setup.bash"
# What `ros2 run` resolves (the ament index), and where the Python packages come from.
FIND = "from ament_index_python.packages import get_package_prefix as p; "
WHERE = FIND + (
    "import voxafford_ros, voxafford_interfaces; "
    'print(p("voxafford_ros")); print(p("voxafford_interfaces")); '
    "print(voxafford_ros.__file__); print(voxafford_interfaces.__file__)"
)
PREFIX = FIND + 'print(p("voxafford_ros"))'


def readme_colcon_command(text: str) -> str:
    """The one ``colcon build`` command of the README's bash blocks (continuations joined)."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in re.sub(r"\\\n\s*", " ", block).splitlines():
            line = " ".join(re.sub(r"\s+#.*$", "", line).split())
            if line.startswith("colcon build"):
                commands.append(line)
    assert commands, "README.md gives no `colcon build` command in a ```bash block"
    assert len(set(commands)) == 1, f"README.md gives different colcon commands: {commands}"
    return commands[0]


def test_the_readme_command_is_found() -> None:
    text = "```bash\ncd ~/ws\ncolcon build --a \\\n  --b  # why\nls\n```\n"
    assert readme_colcon_command(text) == "colcon build --a --b"
    with pytest.raises(AssertionError, match="different colcon commands"):
        readme_colcon_command(text + "```bash\ncolcon build --c\n```\n")
    with pytest.raises(AssertionError, match="no `colcon build`"):
        readme_colcon_command("```text\ncolcon build\n```\n")


def _clean_env(home: Path) -> list[str]:
    return ["env", "-i", f"HOME={home}", f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}"]


@pytest.mark.slow
def test_readme_colcon_build_then_the_installed_node_answers(
    tmp_path, ros_context, spin_until
) -> None:
    import rclpy
    from node_rig import stops_cleanly

    from voxafford_interfaces.srv import DetectAffordance

    assert SETUP_BASH.is_file(), f"{SETUP_BASH} is missing; run `make setup`"
    command = readme_colcon_command((ROOT / "README.md").read_text())
    ws = tmp_path / "ws"
    (ws / "src").mkdir(parents=True)
    (ws / "src" / "voxafford_ros").symlink_to(ROOT)
    egg_info_before = set(ROOT.glob("*.egg-info"))
    build = subprocess.run(
        [*_clean_env(tmp_path), "bash", "-c", f"source {SETUP_BASH} && cd {ws} && {command}"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    log = build.stdout[-4000:] + build.stderr[-4000:]
    assert build.returncode == 0, f"{command}\n{log}"
    assert "Summary: 2 packages finished" in build.stdout, log
    install = ws / "install"
    for package in ("voxafford_interfaces", "voxafford_ros"):
        marker = install / package / "share/ament_index/resource_index/packages" / package
        assert marker.is_file(), marker
    share = install / "voxafford_ros/share/voxafford_ros"
    for name in ("package.xml", "config/affordance.yaml", "launch/demo.launch.py"):
        assert (share / name).read_bytes() == (ROOT / name).read_bytes(), name
    assert set(ROOT.glob("*.egg-info")) == egg_info_before  # build output stays in the workspace

    sourced = f"source {SETUP_BASH} && source {install / 'setup.bash'}"
    # Run outside the repository: `python -c` imports from its working folder first.
    where = subprocess.run(
        [*_clean_env(tmp_path), "bash", "-c", f"{sourced} && python -c '{WHERE}'"],
        capture_output=True, text=True, timeout=120, check=True, cwd=tmp_path,
    ).stdout.split()  # fmt: skip
    assert where[:2] == [str(install / "voxafford_ros"), str(install / "voxafford_interfaces")]
    assert all(Path(f).is_relative_to(install) for f in where[2:]), where

    start = (
        f"{sourced} && prefix=$(python -c '{PREFIX}') && "
        'exec "$prefix/lib/voxafford_ros/affordance_node" --ros-args -p preset:=tiny'
    )
    proc = subprocess.Popen(
        [*_clean_env(tmp_path), "bash", "-c", start], cwd=tmp_path, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    node = rclpy.create_node("colcon_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    detect = node.create_client(DetectAffordance, "/affordance_node/detect_affordance")
    with stops_cleanly(proc, executor, node):
        up = spin_until(
            executor, lambda: proc.poll() is None and detect.service_is_ready(), timeout_s=120.0
        )
        assert up, f"the installed affordance_node did not offer its service ({proc.poll()})"
        reply = detect.call_async(DetectAffordance.Request(query="grasp the mug by its handle"))
        assert spin_until(executor, reply.done, timeout_s=60.0)
        assert not reply.result().success and reply.result().message  # no camera cloud yet
