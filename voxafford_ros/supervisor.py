"""Start the project's nodes as processes, as ``ros2 run`` or ``ros2 launch`` would.

``launch``/``launch_ros`` are not installable from PyPI, so the demo, the pick benchmark and the
end-to-end tests use this small supervisor: each node runs from its ament-index executable in
its own process group, logging to a file, and is stopped with SIGINT (then SIGKILL after a grace
period). :meth:`NodeProcesses.start_described` starts a node of a :mod:`voxafford_ros.system`
as the installed launch files do: the same parameter files, then the launch arguments' values.

    python -m voxafford_ros.supervisor affordance calibration_file:=cameras.yaml
    python -m voxafford_ros.supervisor demo --show-args

start a whole system as ``ros2 launch voxafford_ros <system>.launch.py NAME:=VALUE`` would.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import get_package_prefix

from voxafford_ros.system import PACKAGE, SYSTEMS, System, config_dir, flatten, nested


def executable(name: str, package: str = PACKAGE) -> str:
    """``<prefix>/lib/<package>/<name>``, which is what ``ros2 run package name`` runs."""
    path = Path(get_package_prefix(package)) / "lib" / package / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing; run `make setup`")
    return str(path)


class NodeProcesses:
    """Node processes logging to ``log_dir/<node>.log``."""

    def __init__(self, log_dir: str | Path) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}

    def start(
        self,
        name: str,
        *params: str,
        params_files: tuple[str | Path, ...] = (),
        remappings: tuple[tuple[str, str], ...] = (),
    ) -> subprocess.Popen:
        """Start node ``name`` with its ``params_files`` (later ones win), then ``params`` like
        ``"object:=mug"`` (which win over the files) and topic ``remappings``."""
        args = [executable(name), "--ros-args"]
        for f in params_files:
            args += ["--params-file", str(f)]
        for p in params:
            args += ["-p", p]
        for source, target in remappings:
            args += ["-r", f"{source}:={target}"]
        with open(self.log_dir / f"{name}.log", "w") as log:
            proc = subprocess.Popen(
                args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
            )
        self.procs[name] = proc
        return proc

    def start_described(
        self, system: System, node: str, values: Mapping[str, Any], *params: str
    ) -> subprocess.Popen:
        """Start ``node`` of ``system`` as its launch file does: its parameter files from the
        installed config folder, then what the arguments' ``values`` (from
        :meth:`System.argument_values`) set on it, then ``params``."""
        description = system.node(node)
        configs = config_dir()
        files: list[Path] = [configs / f for f in description.params_files]
        for f in files:
            if not f.is_file():
                raise FileNotFoundError(f"{f} is missing; run `make setup`")
        from_arguments = system.node_parameters(node, values)
        if from_arguments:
            generated = self.log_dir / f"{node}.arguments.yaml"
            generated.write_text(
                yaml.safe_dump({node: {"ros__parameters": nested(from_arguments)}})
            )
            files.append(generated)
        return self.start(
            description.executable,
            *params,
            params_files=tuple(files),
            remappings=description.remappings,
        )

    def check(self) -> None:
        """Raise ``RuntimeError`` with the log's tail if a node has exited."""
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                tail = (self.log_dir / f"{name}.log").read_text()[-2000:]
                raise RuntimeError(f"{name} exited with code {proc.returncode}:\n{tail}")

    def stop(self, grace_s: float = 20.0) -> dict[str, int]:
        """SIGINT every node, SIGKILL what is left after ``grace_s``; return the exit codes."""
        for proc in self.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        codes = {}
        for name, proc in self.procs.items():
            try:
                codes[name] = proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                codes[name] = proc.wait()
        return codes


def file_parameter(system: System, node: str, name: str, default: Any) -> Any:
    """Parameter ``name`` (dotted) of ``node`` as the system's parameter files set it (later
    files win), ``default`` when none does."""
    value = default
    for file in system.node(node).params_files:
        section = yaml.safe_load((config_dir() / file).read_text()) or {}
        value = flatten(section.get(node, {}).get("ros__parameters", {})).get(name, value)
    return value


class SimPickSession:
    """sim_node + affordance_node + grasp_node as processes, and a client node to drive them.

    Used by ``make demo``, ``bench/pick.py`` and the end-to-end tests::

        with SimPickSession(out_dir, object="mug", seed=0) as session:
            reply = session.pick("grasp the mug by its handle")
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        object: str = "mug",
        seed: int = 0,
        model: tuple[str, ...] = (),
        camera_scale: float = 0.5,
        detect_service: str = "/affordance_node/detect_affordance",
        grasp_params: tuple[str, ...] = (),
        start_timeout_s: float = 240.0,
    ) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import String

        from voxafford_core.perception.config import PerceptionConfig
        from voxafford_interfaces.srv import DetectAffordance, Pick, ResetScene

        self.out_dir = Path(out_dir)
        self.procs = NodeProcesses(self.out_dir)
        self.latest: dict[str, object] = {}
        calibration = self.out_dir / "cameras.yaml"
        calibration.unlink(missing_ok=True)
        self._own_context = not rclpy.ok()
        if self._own_context:
            rclpy.init()
        self.node = rclpy.create_node("voxafford_session")
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        for topic, key, kind in (
            ("/affordance_node/affordance_cloud", "affordance", PointCloud2),
            ("/affordance_node/fused_cloud", "fused", PointCloud2),
            ("/sim_node/ground_truth", "truth", String),
        ):
            self.node.create_subscription(
                kind, topic, lambda m, k=key: self.latest.__setitem__(k, m), 1
            )
        self._pick = self.node.create_client(Pick, "/grasp_node/pick")
        self._detect = self.node.create_client(
            DetectAffordance, "/affordance_node/detect_affordance"
        )
        self._reset = self.node.create_client(ResetScene, "/sim_node/reset_scene")
        self._region = self.node.create_client(
            DetectAffordance, "/sim_node/ground_truth_affordance"
        )
        system = SYSTEMS["demo"]  # what `ros2 launch voxafford_ros demo.launch.py` starts
        #: After a reset, how long until a cloud rendered before it is too old to be fused.
        self.stale_after_s = (
            float(
                file_parameter(
                    system,
                    "affordance_node",
                    "perception.max_cloud_age_s",
                    PerceptionConfig().max_cloud_age_s,
                )
            )
            + 0.1
        )
        values = system.argument_values(
            {
                "object": object,
                "seed": str(seed),
                "camera_scale": str(camera_scale),
                # the file sim_node writes (config/sim_cameras.yaml for the default cameras)
                "calibration_file": str(calibration),
                "detect_service": detect_service,
            },
            config_dir(),
        )
        try:
            self.procs.start_described(
                system, "sim_node", values, f"calibration_file:={calibration}"
            )
            deadline = time.monotonic() + start_timeout_s
            while not calibration.is_file():  # written once the scene stands
                self._wait_step(deadline, "sim_node to write its calibration")
            self.procs.start_described(system, "affordance_node", values, *model)
            self.procs.start_described(system, "grasp_node", values, *grasp_params)
            for client in (self._reset, self._detect, self._pick):
                while not client.wait_for_service(timeout_sec=0.5):
                    self._wait_step(deadline, f"{client.srv_name}")
        except BaseException:
            self.close()
            raise

    def _wait_step(self, deadline: float, what: str) -> None:
        self.procs.check()
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        self.executor.spin_once(timeout_sec=0.2)

    def call(self, client, request, timeout_s: float):
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s
        while not future.done():
            self._wait_step(deadline, f"an answer from {client.srv_name}")
        for _ in range(5):  # the result topics published with the answer
            self.executor.spin_once(timeout_sec=0.05)
        return future.result()

    def reset(self, object: str = "", seed: int = 0, timeout_s: float = 120.0, **fields):
        """A new scene: ``~/reset_scene`` with ``object`` (or ``mesh=...``, ``clutter=[...]``,
        any other ResetScene field) and ``seed``."""
        from voxafford_interfaces.srv import ResetScene

        request = ResetScene.Request(object=object, seed=seed, **fields)
        reply = self.call(self._reset, request, timeout_s)
        self.latest.clear()
        if reply.success:
            # A cloud rendered just before the reset shows the old scene (the arm where the last
            # pick left it, holding the last object up) and stays younger than affordance_node's
            # max_cloud_age_s for a while: wait until every such cloud is stale.
            deadline = time.monotonic() + self.stale_after_s
            while time.monotonic() < deadline:
                self.executor.spin_once(timeout_sec=0.05)
        return reply

    def wait_for_clouds(self, timeout_s: float = 60.0) -> bool:
        """Until affordance_node answers a detection (its cameras are flowing)."""
        from voxafford_interfaces.srv import DetectAffordance

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            reply = self.call(self._detect, DetectAffordance.Request(query="grasp"), timeout_s)
            if "no fresh cloud" not in reply.message:
                return True
            time.sleep(0.5)
        return False

    def pick(self, query: str, object_name: str = "", timeout_s: float = 600.0):
        """grasp_node's ``~/pick`` service: the whole pick, answered when it ends."""
        from voxafford_interfaces.srv import Pick

        return self.call(self._pick, Pick.Request(query=query, object_name=object_name), timeout_s)

    def true_region(self, query: str, timeout_s: float = 60.0):
        """The object's points as the cameras see them ``(N, 3)`` (base frame) and its true
        affordance region ``(N,)`` bool, from sim_node's ground truth."""
        from msg_adapters.point_cloud2 import cloud_to_xyz, read_field
        from voxafford_interfaces.srv import DetectAffordance

        reply = self.call(self._region, DetectAffordance.Request(query=query), timeout_s)
        if not reply.success:
            raise RuntimeError(f"no ground-truth region from sim_node: {reply.message}")
        return cloud_to_xyz(reply.cloud, copy=True), read_field(reply.cloud, "mask").astype(bool)

    def truth(self) -> dict:
        """sim_node's newest ground truth (``{}`` before the first)."""
        msg = self.latest.get("truth")
        return json.loads(msg.data) if msg is not None else {}

    def fresh_truth(self, timeout_s: float = 10.0) -> dict:
        """sim_node's ground truth published after now (e.g. the state a pick left)."""
        self.latest.pop("truth", None)
        deadline = time.monotonic() + timeout_s
        while "truth" not in self.latest and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.1)
        return self.truth()

    def close(self) -> dict[str, int]:
        import rclpy

        codes = self.procs.stop()
        self.executor.shutdown()
        self.node.destroy_node()
        if self._own_context:
            rclpy.try_shutdown()
        return codes

    def __enter__(self) -> SimPickSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def launch(
    system: System, overrides: Mapping[str, str], log_dir: Path, *, poll_s: float = 0.5
) -> int:
    """Start every node of ``system`` with the arguments ``overrides`` (``{name: text}``) and
    supervise them until SIGINT or SIGTERM, or until a node exits; then stop them all.

    Returns 0 when every node stopped cleanly, 1 when one exited by itself or failed to stop.
    """
    values = system.argument_values(overrides, config_dir())
    procs = NodeProcesses(log_dir)

    def terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    # SIGINT explicitly too: a process started with SIGINT ignored (from a background shell,
    # nohup) would otherwise not stop on Ctrl-C or the launch system's SIGINT.
    previous = signal.signal(signal.SIGTERM, terminate)
    previous_int = signal.signal(signal.SIGINT, terminate)
    failed = False
    try:
        for node in system.nodes:
            procs.start_described(system, node.name, values)
        print(f"{system.name}: started {[n.name for n in system.nodes]}; logs in {log_dir}")
        while True:
            procs.check()
            time.sleep(poll_s)
    except KeyboardInterrupt:
        pass
    except RuntimeError as exc:  # a node exited
        print(f"error: {exc}", file=sys.stderr)
        failed = True
    finally:
        codes = procs.stop()
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
    print(f"{system.name}: stopped, exit codes {codes}")
    return 1 if failed or any(codes.values()) else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m voxafford_ros.supervisor demo object:=pan``: what
    ``ros2 launch voxafford_ros demo.launch.py object:=pan`` starts, where ``launch`` is not
    installed (the same description, :mod:`voxafford_ros.system`)."""
    parser = argparse.ArgumentParser(
        prog="python -m voxafford_ros.supervisor",
        description="Start a system's nodes as `ros2 launch voxafford_ros <system>.launch.py` "
        "does, and stop them on Ctrl-C",
    )
    parser.add_argument("system", choices=sorted(SYSTEMS))
    parser.add_argument("arguments", nargs="*", metavar="NAME:=VALUE", help="launch arguments")
    parser.add_argument("--show-args", action="store_true", help="list the arguments and exit")
    parser.add_argument(
        "--log-dir", type=Path, default=None, help="default: $ROS_HOME/log/voxafford_<system>"
    )
    args = parser.parse_args(argv)
    system = SYSTEMS[args.system]
    if args.show_args:
        for arg in system.arguments:
            print(f"{arg.name}:={arg.resolved_default(config_dir())!r} ({arg.type})")
            print(f"    {arg.description}")
        return 0
    overrides = {}
    for text in args.arguments:
        name, sep, value = text.partition(":=")
        if not sep:
            parser.error(f"expected NAME:=VALUE, got {text!r}")
        overrides[name] = value
    home = Path(os.environ.get("ROS_HOME") or Path.home() / ".ros")
    log_dir = args.log_dir or home / "log" / f"voxafford_{system.name}"
    try:
        return launch(system, overrides, log_dir)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
