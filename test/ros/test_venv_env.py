"""`source .venv/setup.bash`: a clean shell gets the Makefile's ROS environment, and every node
starts by its name and answers over DDS."""

from __future__ import annotations

import os
import runpy
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from rclpy.executors import SingleThreadedExecutor

ROOT = Path(__file__).resolve().parents[2]
VENV = Path(sys.prefix)
SETUP_BASH = VENV / "setup.bash"
# What the Makefile exports to every process and writes to setup.bash (its ROS_ENV).
FIXED = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "RMW_IMPLEMENTATION", "HF_HUB_OFFLINE")
FIXED += ("TRANSFORMERS_OFFLINE", "FASTRTPS_DEFAULT_PROFILES_FILE")


def clean_shell(script: str, **env: str) -> subprocess.CompletedProcess:
    """``script`` in ``env -i bash`` (only ``env`` set) after sourcing setup.bash."""
    assert SETUP_BASH.is_file(), f"{SETUP_BASH} is missing; run `make setup`"
    return subprocess.run(
        ["env", "-i", *(f"{k}={v}" for k, v in env.items()), "bash", "-c",
         f"source {SETUP_BASH} && {script}"],
        capture_output=True, text=True, timeout=60, check=True, cwd="/",
    )  # fmt: skip


def clean_shell_of(setup: Path, script: str) -> str:
    return subprocess.run(
        ["env", "-i", "bash", "-c", f"source {setup} && {script}"],
        capture_output=True, text=True, timeout=60, check=True,
    ).stdout.strip()  # fmt: skip


def environment(**env: str) -> dict[str, str]:
    out = clean_shell("env -0", **env).stdout
    return dict(item.split("=", 1) for item in out.split("\0") if "=" in item)


def test_setup_bash_has_the_makefiles_environment() -> None:
    got = environment()
    for name in FIXED:  # make exported these to this test
        assert got.get(name) == os.environ[name], name
    assert got["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert got["ROS_HOME"] == os.environ["ROS_HOME"]
    for name in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        assert got[name] == str(VENV), name
    assert got["PATH"].split(":")[0] == str(VENV / "bin")
    assert "ROS_DOMAIN_ID" not in got  # the shell's own choice (0 when unset)
    # colcon builds against the wheels with the include fix the Makefile's cmake build uses.
    assert got["COLCON_DEFAULTS_FILE"] == str(VENV / "colcon_defaults.yaml")
    defaults = yaml.safe_load(Path(got["COLCON_DEFAULTS_FILE"]).read_text())
    include = ROOT / "tools" / "cmake" / "fix_wheel_includes.cmake"
    assert defaults == {"build": {"cmake-args": [f"-DCMAKE_PROJECT_INCLUDE={include}"]}}


def test_sourcing_twice_adds_nothing_and_keeps_the_shells_own_values() -> None:
    once = environment(AMENT_PREFIX_PATH="/opt/ros/jazzy", ROS_HOME="/home/robot/.ros")
    twice = clean_shell(
        f"source {SETUP_BASH} && echo $PATH && echo $AMENT_PREFIX_PATH",
        AMENT_PREFIX_PATH="/opt/ros/jazzy",
    ).stdout.split()
    assert once["AMENT_PREFIX_PATH"] == f"{VENV}:/opt/ros/jazzy" == twice[1]
    assert once["PATH"] == twice[0]
    assert once["ROS_HOME"] == "/home/robot/.ros"


def test_every_node_is_on_path_by_its_name() -> None:
    scripts = sorted(
        ep.name
        for ep in metadata.distribution("voxafford_ros").entry_points
        if ep.group == "console_scripts"
    )
    assert {"affordance_node", "grasp_node", "sim_node"} <= set(scripts)
    found = clean_shell(" && ".join(f"command -v {s}" for s in scripts)).stdout.split()
    assert found == [str(VENV / "bin" / s) for s in scripts]


def test_the_writer_quotes_values_and_refuses_bad_input(capsys, tmp_path) -> None:
    tool = runpy.run_path(str(ROOT / "tools" / "write_setup_bash.py"))
    assert tool["parse_assignment"]("A_B=x=y") == ("A_B", "x=y")
    with pytest.raises(ValueError, match="NAME=value"):
        tool["parse_assignment"]("lower=1")
    args = ["--venv", str(tmp_path), "--ros-home", "h", "--cmake-include"]
    assert tool["main"]([*args, "missing.cmake", "A=1"]) == 2
    assert "missing.cmake does not exist" in capsys.readouterr().err
    include = ROOT / "tools" / "cmake" / "fix_wheel_includes.cmake"
    assert tool["main"]([*args, str(include), "NOEQUALS"]) == 2
    assert "NOEQUALS" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written
    assert tool["main"]([*args, str(include), "A=it's"]) == 0
    text = (tmp_path / "setup.bash").read_text()
    assert clean_shell_of(tmp_path / "setup.bash", "echo $A") == "it's"
    assert "A=" in text and (tmp_path / "colcon_defaults.yaml").is_file()


@pytest.mark.slow
def test_affordance_node_starts_by_name_in_a_clean_shell(ros_context, spin_until) -> None:
    import rclpy
    from node_rig import stops_cleanly
    from rcl_interfaces.srv import GetParameters

    from voxafford_interfaces.srv import DetectAffordance

    proc = subprocess.Popen(
        ["env", "-i", f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']}", "bash", "-c",
         f"source {SETUP_BASH} && exec affordance_node --ros-args -p preset:=tiny"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        cwd="/",
    )  # fmt: skip
    node = rclpy.create_node("venv_env_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    params = node.create_client(GetParameters, "/affordance_node/get_parameters")
    detect = node.create_client(DetectAffordance, "/affordance_node/detect_affordance")
    with stops_cleanly(proc, executor, node):
        up = spin_until(
            executor, lambda: proc.poll() is None and detect.service_is_ready(), timeout_s=120.0
        )
        assert up, f"affordance_node did not offer its service (exit code {proc.poll()})"
        assert spin_until(executor, params.service_is_ready, timeout_s=30.0)
        got = params.call_async(GetParameters.Request(names=["preset"]))
        reply = detect.call_async(DetectAffordance.Request(query="grasp the mug by its handle"))
        assert spin_until(executor, lambda: got.done() and reply.done(), timeout_s=60.0)
        assert got.result().values[0].string_value == "tiny"
        assert not reply.result().success and reply.result().message  # no camera cloud yet
