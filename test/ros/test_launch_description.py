"""The one description of nodes, parameter files and launch arguments (voxafford_ros.system).

The launch files (launch/*.launch.py) and the supervisor (make demo) both read it. Here: every
parameter file names only parameters the nodes declare, with values of the declared type that
the configuration dataclasses accept; the real nodes read them through ``--params-file``; the
supervisor starts a node with them; and the launch files build one launch_ros ``Node`` per
node (``launch`` itself is not installable here, so a recording stand-in takes its place).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import runpy
import signal
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from rclpy.parameter import Parameter

from voxafford_ros import parameters as ros_parameters
from voxafford_ros import system as system_module
from voxafford_ros.system import SYSTEMS, Argument, System, config_dir, flatten, nested

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "test" / "data" / "sim_mug"
NODES = sorted({(s.name, n.name) for s in SYSTEMS.values() for n in s.nodes})


def config_classes(node) -> list[type]:
    classes = []
    for ref in node.configs:
        module, _, name = ref.partition(":")
        classes.append(getattr(importlib.import_module(module), name))
    return classes


def specs_of(node) -> dict[str, Any]:
    """``{dotted name: spec}`` of every parameter the node's config dataclasses declare."""
    specs = {}
    for cls in config_classes(node):
        for spec in ros_parameters.parameter_specs(cls):
            assert spec.name not in specs, f"{node.name}: {spec.name} declared twice"
            specs[spec.name] = spec
    return specs


def section(path: Path, node: str) -> dict[str, Any]:
    """The dotted parameters that ``path`` gives ``node`` (its own section, or ``/**``)."""
    data = yaml.safe_load(path.read_text()) or {}
    params: dict[str, Any] = {}
    for key in ("/**", node, f"/{node}"):
        params.update(flatten((data.get(key) or {}).get("ros__parameters", {})))
    return params


def layered(system: System, node_name: str, overrides=None) -> dict[str, Any]:
    """What the node is given, in launch order: its files, then the arguments' values."""
    node = system.node(node_name)
    params: dict[str, Any] = {}
    for f in node.params_files:
        params.update(section(ROOT / "config" / f, node_name))
    values = system.argument_values(overrides, ROOT / "config")
    params.update(system.node_parameters(node_name, values))
    return params


def check_type(name: str, value: Any, spec) -> None:
    """As rcl sees it: a double parameter refuses an integer, an integer refuses a bool."""
    scalar = {
        Parameter.Type.BOOL: bool,
        Parameter.Type.INTEGER: int,
        Parameter.Type.DOUBLE: float,
        Parameter.Type.STRING: str,
    }
    array = {
        Parameter.Type.BOOL_ARRAY: bool,
        Parameter.Type.INTEGER_ARRAY: int,
        Parameter.Type.DOUBLE_ARRAY: float,
        Parameter.Type.STRING_ARRAY: str,
    }
    if spec.ptype in scalar:
        want = scalar[spec.ptype]
        assert type(value) is want, f"{name}: {value!r} is not a {want.__name__}"
    else:
        want = array[spec.ptype]
        assert isinstance(value, list) and value, f"{name}: {value!r} is not a non-empty list"
        bad = [v for v in value if type(v) is not want]
        assert not bad, f"{name}: {bad} in {value!r} are not {want.__name__}"


def test_every_system_has_its_launch_file_and_installed_executables() -> None:
    assert {"demo", "affordance"} <= set(SYSTEMS)
    for system in SYSTEMS.values():
        assert (ROOT / "launch" / f"{system.name}.launch.py").is_file()
        for node in system.nodes:
            exe = Path(get_package_prefix(node.package)) / "lib" / node.package / node.executable
            assert exe.is_file() and os.access(exe, os.X_OK), exe
            for f in node.params_files:
                assert (ROOT / "config" / f).is_file(), f"{system.name}/{node.name}: {f}"


def test_config_and_launch_files_are_installed_as_in_the_source_tree() -> None:
    share = Path(get_package_share_directory("voxafford_ros"))
    assert config_dir() == share / "config"
    for folder in ("config", "launch"):
        sources = sorted(p.name for p in (ROOT / folder).iterdir() if p.is_file())
        assert sources, folder
        for name in sources:
            installed = share / folder / name
            assert installed.read_bytes() == (ROOT / folder / name).read_bytes(), (
                f"{installed} differs from {folder}/{name}; run `make setup`"
            )


@pytest.mark.parametrize(("system_name", "node_name"), NODES)
def test_parameter_files_name_declared_parameters_with_valid_values(
    system_name: str, node_name: str
) -> None:
    system = SYSTEMS[system_name]
    node = system.node(node_name)
    specs = specs_of(node)
    from_files: dict[str, Any] = {}
    for f in node.params_files:
        given = section(ROOT / "config" / f, node_name)
        unknown = sorted(set(given) - set(specs))
        assert not unknown, f"config/{f} gives {node_name} undeclared parameters {unknown}"
        from_files.update(given)
    for name, value in layered(system, node_name).items():
        assert name in specs, f"{system_name}: {node_name} does not declare {name}"
        check_type(name, value, specs[name])
    # Launch arguments set what the files do not, so a file's value is never silently lost.
    by_arguments = set(system.node_parameters(node_name, system.argument_values()))
    assert not by_arguments & set(from_files), by_arguments & set(from_files)
    # The dataclasses accept the values (their __post_init__ says what is valid).
    values = {tuple(k.split(".")): v for k, v in layered(system, node_name).items()}
    for cls in config_classes(node):
        paths = {s.path: s for s in ros_parameters.parameter_specs(cls)}
        mine = {k: tuple(v) if paths[k].is_tuple else v for k, v in values.items() if k in paths}
        ros_parameters._build(cls, mine)


def test_a_bad_value_in_a_parameter_file_is_caught(tmp_path) -> None:
    """The check above fails where the node would: a wrong type, a value out of range."""
    node = SYSTEMS["affordance"].node("affordance_node")
    specs = specs_of(node)
    with pytest.raises(AssertionError, match="is not a float"):
        check_type("perception.voxel_size", 0, specs["perception.voxel_size"])
    from voxafford_core.detector import DetectorConfig

    with pytest.raises(ValueError, match="samplings"):
        ros_parameters._build(DetectorConfig, {("samplings",): 0})


def test_every_section_of_a_parameter_file_is_a_node_that_reads_it() -> None:
    readers: dict[str, set[str]] = {}
    for system in SYSTEMS.values():
        for node in system.nodes:
            for f in node.params_files:
                readers.setdefault(f, set()).add(node.name)
    for f, nodes in readers.items():
        sections = set(yaml.safe_load((ROOT / "config" / f).read_text()))
        assert sections <= nodes, f"config/{f} has sections {sorted(sections - nodes)}"


def test_every_config_file_is_used() -> None:
    """Parameter files of the systems, and files that an argument's default names."""
    used = {f for s in SYSTEMS.values() for n in s.nodes for f in n.params_files}
    for system in SYSTEMS.values():
        for arg in system.arguments:
            if arg.default.startswith(system_module.CONFIG_TOKEN):
                path = Path(arg.resolved_default(ROOT / "config"))
                assert path.is_file(), f"{system.name}: {arg.name} defaults to missing {path}"
                used.add(path.name)
    # And the Fast DDS profile that the project's ROS environment names.
    profile = Path(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert profile.parent == ROOT / "config" and profile.is_file()
    used.add(profile.name)
    assert used == {p.name for p in (ROOT / "config").iterdir()}


def test_arguments_set_declared_parameters_of_their_type() -> None:
    for system in SYSTEMS.values():
        for arg in system.arguments:
            value = arg.parse(arg.resolved_default(ROOT / "config"))
            for target in arg.sets:
                node_name, name = target.split("/")
                spec = specs_of(system.node(node_name)).get(name)
                assert spec is not None, f"{system.name}: {arg.name} sets undeclared {target}"
                check_type(f"{arg.name} -> {target}", value, spec)


def test_argument_values_parse_and_refuse() -> None:
    demo = SYSTEMS["demo"]
    values = demo.argument_values({"object": "pan", "seed": "3"}, "/share/config")
    assert values["object"] == "pan" and values["seed"] == 3 and values["camera_scale"] == 0.5
    assert values["calibration_file"] == "/share/config/sim_cameras.yaml"
    assert demo.node_parameters("sim_node", values) == {
        "object": "pan",
        "seed": 3,
        "camera_scale": 0.5,
    }
    assert demo.node_parameters("affordance_node", values)["perception.calibration_file"] == (
        "/share/config/sim_cameras.yaml"
    )
    with pytest.raises(ValueError, match=r"no argument \['objetc'\].*'object'"):
        demo.argument_values({"objetc": "pan"})
    with pytest.raises(ValueError, match="seed:='three' must be a int"):
        demo.argument_values({"seed": "three"})
    flag = Argument("use_tf", "true", "bool", "", ("affordance_node/use_tf",))
    assert flag.parse("True") is True and flag.parse("false") is False
    with pytest.raises(ValueError, match="true or false"):
        flag.parse("yes")
    with pytest.raises(ValueError, match="sets 'grasp_node/x', but the system's nodes"):
        bad = Argument("x", "", "str", "", ("grasp_node/x",))
        System("s", "", SYSTEMS["affordance"].nodes, (bad,))
    with pytest.raises(KeyError, match="no node 'sim_node'"):
        SYSTEMS["affordance"].node("sim_node")
    tree = {"a": 1, "perception": {"voxel_size": 0.01, "deeper": {"x": [1]}}}
    assert nested(flatten(tree)) == tree


def test_shipped_sim_calibration_is_what_sim_node_writes(tmp_path) -> None:
    from voxafford_core.perception.calibration import load_calibration

    tool = runpy.run_path(str(ROOT / "tools" / "write_sim_calibration.py"))
    tool["write"](tmp_path / "cameras.yaml")
    written = load_calibration(tmp_path / "cameras.yaml")
    shipped = load_calibration(ROOT / "config" / "sim_cameras.yaml")
    assert shipped.base_frame == written.base_frame == "panda_link0"
    assert [c.name for c in shipped.cameras] == [c.name for c in written.cameras]
    for a, b in zip(shipped.cameras, written.cameras):
        assert a.frame_id == b.frame_id
        np.testing.assert_allclose(a.T_base_camera, b.T_base_camera, atol=1e-9)
    assert shipped.cameras and len(shipped.cameras) == 3


def _node_in_process(node_name: str, args: list[str]):
    """The real node class built on a private context whose command line is ``args``."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, args=["node", "--ros-args", *args])
    module = importlib.import_module(f"voxafford_ros.{node_name}")
    cls = {
        "affordance_node": "AffordanceNode",
        "grasp_node": "GraspNode",
        "sim_node": "SimNode",
    }[node_name]
    return getattr(module, cls)(context=context), context


@pytest.mark.slow
@pytest.mark.parametrize(("system_name", "node_name"), NODES)
def test_real_nodes_read_the_parameter_files(tmp_path, system_name: str, node_name: str) -> None:
    """Through ``--params-file``, as ros2 launch passes them: every value arrives, and the
    description's config dataclasses are what the node declares."""
    system = SYSTEMS[system_name]
    node = system.node(node_name)
    values = system.argument_values({}, config_dir())
    arguments = tmp_path / "arguments.yaml"
    arguments.write_text(
        yaml.safe_dump({node_name: {"ros__parameters": system.node_parameters(node_name, values)}})
    )
    args = [a for f in node.params_files for a in ("--params-file", str(config_dir() / f))]
    args += ["--params-file", str(arguments)]
    expected = layered(system, node_name)
    expected.update(system.node_parameters(node_name, values))
    if node_name == "affordance_node":  # a random model is enough to read parameters
        args += ["-p", "preset:=tiny"]
        expected["preset"] = "tiny"
    if node_name == "sim_node":
        args += ["-p", f"calibration_file:={tmp_path / 'cameras.yaml'}"]
    ros_node, context = _node_in_process(node_name, args)
    try:
        declared = set(ros_node._parameters)
        missing = sorted(set(specs_of(node)) - declared)
        assert not missing, f"{node_name} does not declare {missing} (system.py configs)"
        for name, value in expected.items():
            got = ros_node.get_parameter(name).value
            got = list(got) if isinstance(value, list) else got
            assert got == value, f"{node_name} {name}: {got!r}, given {value!r}"
    finally:
        close = getattr(ros_node, "close", None)
        if close is not None:
            close()
        ros_node.destroy_node()
        context.try_shutdown()


@pytest.mark.slow
def _children(pid: int) -> list[int]:
    """The process ids whose parent is ``pid`` (each node the supervisor started leads a
    session of its own)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def test_supervisor_launches_a_system_and_stops_it(ros_context, spin_until, tmp_path) -> None:
    """``python -m voxafford_ros.supervisor affordance NAME:=VALUE``, the venv's ``ros2
    launch``: the node gets the files' values and the arguments', and Ctrl-C stops it."""
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    calibration = str(DATA / "cameras.yaml")
    proc = subprocess.Popen(
        [sys.executable, "-m", "voxafford_ros.supervisor", "affordance", "preset:=tiny",
         f"calibration_file:={calibration}", "--log-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )  # fmt: skip
    client_node = rclpy.create_node("param_client", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(client_node)
    client = client_node.create_client(GetParameters, "/affordance_node/get_parameters")
    names = ["preset", "perception.calibration_file", "perception.max_cloud_age_s"]
    names += ["device", "cloud_topics"]
    try:
        ready = spin_until(
            executor, lambda: proc.poll() is None and client.service_is_ready(), 120.0
        )
        assert ready, f"affordance_node never offered its parameter service ({proc.poll()})"
        # A service can be discovered before its reply path is matched (DDS discovery is not
        # atomic), and a first request then goes unanswered: ask again.
        for _ in range(3):
            future = client.call_async(GetParameters.Request(names=names))
            if spin_until(executor, future.done, 10.0):
                break
        assert future.done(), "affordance_node's parameter service never answered"
        replies = zip(names, future.result().values)
        got = [Parameter.from_parameter_msg(_msg(n, v)).value for n, v in replies]
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            # Leave nothing behind for the next tests to meet on this ROS domain.
            for child in _children(proc.pid):
                os.killpg(child, signal.SIGKILL)
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
            pytest.fail(f"the supervisor did not stop within 60 s of Ctrl-C:\n{out[-3000:]}")
        finally:
            executor.shutdown()
            client_node.destroy_node()
    files = section(ROOT / "config" / "affordance.yaml", "affordance_node")
    assert got[:2] == ["tiny", calibration]
    assert got[2] == files["perception.max_cloud_age_s"]
    assert got[3] == "cpu"  # an argument's default
    assert list(got[4]) == files["cloud_topics"]
    generated = yaml.safe_load((tmp_path / "affordance_node.arguments.yaml").read_text())
    assert generated["affordance_node"]["ros__parameters"]["preset"] == "tiny"
    node_log = (tmp_path / "affordance_node.log").read_text()
    assert proc.returncode == 0, out + node_log[-3000:]
    assert "exit codes {'affordance_node': 0}" in out, out


def test_supervisor_refuses_unknown_arguments(capsys) -> None:
    from voxafford_ros.supervisor import main

    assert main(["affordance", "calibraton_file:=x.yaml"]) == 2
    assert "no argument ['calibraton_file']" in capsys.readouterr().err
    assert main(["demo", "--show-args"]) == 0
    shown = capsys.readouterr().out
    assert all(f"{a.name}:=" in shown for a in SYSTEMS["demo"].arguments), shown
    with pytest.raises(SystemExit):
        main(["affordance", "preset=tiny"])


def _msg(name, value):
    from rcl_interfaces.msg import Parameter as ParameterMsg

    return ParameterMsg(name=name, value=value)


# --- the launch files, over a recording stand-in for launch / launch_ros ------------------------


@dataclasses.dataclass
class _Recorded:
    kind: str
    args: tuple
    kwargs: dict


def _recording_launch_modules() -> dict[str, types.ModuleType]:
    def recorder(kind):
        return lambda *args, **kwargs: _Recorded(kind, args, kwargs)

    modules = {}
    for name, attrs in {
        "launch": {"LaunchDescription": recorder("LaunchDescription")},
        "launch.actions": {"DeclareLaunchArgument": recorder("DeclareLaunchArgument")},
        "launch.substitutions": {"LaunchConfiguration": recorder("LaunchConfiguration")},
        "launch_ros": {},
        "launch_ros.actions": {"Node": recorder("Node")},
        "launch_ros.parameter_descriptions": {"ParameterValue": recorder("ParameterValue")},
    }.items():
        module = types.ModuleType(name)
        for attr, value in attrs.items():
            setattr(module, attr, value)
        modules[name] = module
    return modules


def test_without_launch_the_error_says_what_to_do(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "launch", None)
    with pytest.raises(ImportError, match=r"voxafford_ros\.supervisor"):
        system_module.launch_description("demo")


@pytest.mark.parametrize("system_name", sorted(SYSTEMS))
def test_launch_file_builds_the_described_nodes(monkeypatch, system_name: str) -> None:
    for name, module in _recording_launch_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    launch_file = ROOT / "launch" / f"{system_name}.launch.py"
    description = runpy.run_path(str(launch_file))["generate_launch_description"]()
    system = SYSTEMS[system_name]
    assert description.kind == "LaunchDescription"
    actions = description.args[0]
    declared = [a for a in actions if a.kind == "DeclareLaunchArgument"]
    nodes = [a for a in actions if a.kind == "Node"]
    assert [a.args[0] for a in declared] == [a.name for a in system.arguments]
    for action, arg in zip(declared, system.arguments):
        assert action.kwargs["default_value"] == arg.resolved_default(config_dir())
        assert action.kwargs["description"] == arg.description
    assert [n.kwargs["executable"] for n in nodes] == [n.executable for n in system.nodes]
    for action, node in zip(nodes, system.nodes):
        assert action.kwargs["package"] == "voxafford_ros"
        assert action.kwargs["name"] == node.name
        *files, from_arguments = action.kwargs["parameters"]
        assert files == [str(config_dir() / f) for f in node.params_files]
        assert all(Path(f).is_file() for f in files)
        expected = system.node_parameters(node.name, system.argument_values())
        assert set(from_arguments) == set(expected)
        for name, value in from_arguments.items():
            assert value.kind == "ParameterValue"
            (configuration,) = value.args
            arg = next(a for a in system.arguments if f"{node.name}/{name}" in a.sets)
            assert configuration.args == (arg.name,)
            assert value.kwargs["value_type"] is type(expected[name])


def test_the_demo_connects_grasp_node_to_the_simulator_as_sim_node_says() -> None:
    from voxafford_ros.grasp_node import GraspNodeConfig
    from voxafford_ros.sim_node import GRASP_NODE_PARAMETERS

    demo = yaml.safe_load((config_dir() / "demo.yaml").read_text())
    grasp = flatten(demo["grasp_node"]["ros__parameters"])
    assert {k: grasp[k] for k in GRASP_NODE_PARAMETERS} == GRASP_NODE_PARAMETERS
    # The node's own defaults are a real robot's: no simulator topics.
    defaults = GraspNodeConfig()
    assert defaults.ground_truth_topic == "" and defaults.arm.result_topic == ""
    assert defaults.arm.gripper_result_topic == ""


def test_a_pick_session_waits_out_the_clouds_of_the_scene_before_a_reset(
    monkeypatch, tmp_path
) -> None:
    # The simulated cameras' clouds stay fresh for the demo's max_cloud_age_s: after a reset a
    # session waits that long, so no detection fuses a cloud of the old scene. The age is what
    # the demo's parameter files give affordance_node, the later file winning.
    from voxafford_ros import supervisor

    demo = yaml.safe_load((supervisor.config_dir() / "demo.yaml").read_text())
    age = demo["affordance_node"]["ros__parameters"]["perception"]["max_cloud_age_s"]
    system, name = SYSTEMS["demo"], "perception.max_cloud_age_s"
    assert supervisor.file_parameter(system, "affordance_node", name, 0.0) == pytest.approx(age)
    monkeypatch.setattr(supervisor, "config_dir", lambda: tmp_path)
    (tmp_path / "affordance.yaml").write_text(
        "affordance_node:\n  ros__parameters:\n    perception:\n      max_cloud_age_s: 0.75\n"
    )
    (tmp_path / "demo.yaml").write_text("affordance_node:\n  ros__parameters: {}\n")
    assert supervisor.file_parameter(system, "affordance_node", name, 9.0) == 0.75
    (tmp_path / "affordance.yaml").write_text("affordance_node:\n  ros__parameters: {}\n")
    assert supervisor.file_parameter(system, "affordance_node", name, 9.0) == 9.0
