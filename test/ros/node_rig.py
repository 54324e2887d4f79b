"""affordance_node on its own rclpy Context, and the outside world on another.

The node spins in a multi-threaded executor of one Context; three synthetic depth cameras, the
service clients and any subscribers live on a second Context with its own executor. The two are
separate DDS participants, so every cloud, request and parameter change crosses DDS (loopback),
as it would between processes. Used by the parameter and diagnostics tests.

``stops_cleanly`` interrupts a node started as its own process, for the tests that start one.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
from rclpy.context import Context
from rclpy.executors import Executor, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

from msg_adapters.point_cloud2 import create_cloud
from msg_adapters.time import ns_to_stamp
from voxafford_interfaces.srv import DetectAffordance
from voxafford_ros.affordance_node import AffordanceNode

_RIGS = itertools.count()


def wait_until(predicate: Callable[[], bool], timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def stop_process_group(proc: subprocess.Popen, timeout_s: float = 30.0) -> tuple[str, bool]:
    """SIGINT ``proc``'s process group (started with ``start_new_session=True``, output piped
    as text) and collect its output; a group still running after ``timeout_s`` is aborted (the
    nodes' faulthandler prints every thread's stack into the output) and killed, so that no
    node outlives its test on the test session's ROS domain.

    Returns:
        ``(output, stopped)``: ``stopped`` is False when the group had to be killed.
    """

    def signal_group(sig: signal.Signals) -> None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:  # already gone
            pass

    signal_group(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
        return out or "", True
    except subprocess.TimeoutExpired:
        # How the group's processes take signals (a SIGINT ignored or blocked, inherited from
        # the test process, would explain a node that does not stop).
        states = []
        for pid in _group_pids(proc.pid):
            try:
                status = Path(f"/proc/{pid}/status").read_text().splitlines()
            except OSError:
                continue
            sig = " ".join(line for line in status if line.startswith(("Name", "Sig")))
            states.append(f"{pid}: {sig}")
        # The nodes enable faulthandler: SIGABRT makes them print every thread's stack, which
        # says where the shutdown hung; then the group is killed.
        signal_group(signal.SIGABRT)
        try:
            out, _ = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            signal_group(signal.SIGKILL)
            out, _ = proc.communicate(timeout=30)
        return (out or "") + "\nsignal state at the timeout:\n" + "\n".join(states), False


def _group_pids(pgid: int) -> list[int]:
    """The processes of process group ``pgid``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(fields[2]) == pgid:  # after the state and the parent: the group
                pids.append(int(entry.name))
    return pids


@contextmanager
def stops_cleanly(proc: subprocess.Popen, executor: Executor, node: Node) -> Iterator[None]:
    """Run the block, then stop ``proc``'s process group (:func:`stop_process_group`), shut
    ``executor`` down and destroy ``node``. When the block succeeded, assert that the process
    stopped on SIGINT within 30 s, exited with code 0 and printed no traceback (the assertion
    shows the last 3000 characters of output).
    """
    try:
        yield
    finally:
        out, stopped = stop_process_group(proc, 30.0)
        executor.shutdown()
        node.destroy_node()
    assert stopped, f"the process did not stop within 30 s of SIGINT (killed):\n{out[-3000:]}"
    assert proc.returncode == 0, out[-3000:]
    assert "Traceback" not in out, out[-3000:]


class NodeRig:
    """The node (``self.node``) and, over DDS, cameras, clients and a helper node ``outside``.

    Each rig has its own namespace (``/rig<n>``: the node, its services and the camera topics
    ``/rig<n>/camera_<i>/points``), so two rigs alive at once do not see each other's traffic.
    """

    def __init__(self, scene, predictor, overrides: Sequence[Parameter] = ()) -> None:
        self.namespace = f"/rig{next(_RIGS)}"
        self.topics = [f"{self.namespace}/camera_{i}/points" for i in range(3)]
        node = f"{self.namespace}/affordance_node"
        self.node_context = Context()
        rclpy.init(context=self.node_context)
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = AffordanceNode(
            context=self.node_context,
            namespace=self.namespace,
            predictor=predictor,
            calibration=scene.calibration,
            parameter_overrides=[
                Parameter("cloud_topics", value=self.topics),
                Parameter("perception.max_cloud_age_s", value=1.0),
                *overrides,
            ],
        )
        self.node_executor = MultiThreadedExecutor(num_threads=4, context=self.node_context)
        self.node_executor.add_node(self.node)

        self.outside = rclpy.create_node("outside", context=self.context)
        self.pubs = [
            self.outside.create_publisher(PointCloud2, t, qos_profile_sensor_data)
            for t in self.topics
        ]
        self.detect_client = self.outside.create_client(
            DetectAffordance, f"{node}/detect_affordance"
        )
        self.set_client = self.outside.create_client(SetParameters, f"{node}/set_parameters")
        self.atomic_client = self.outside.create_client(
            SetParametersAtomically, f"{node}/set_parameters_atomically"
        )
        self.get_client = self.outside.create_client(GetParameters, f"{node}/get_parameters")
        self.msgs = {
            i: create_cloud(
                scene.clouds[f"camera_{i}_depth_optical_frame"],
                frame_id=f"camera_{i}_depth_optical_frame",
            )
            for i in range(3)
        }
        self.live = {0, 1, 2}  # the cameras that publish (10 Hz)
        self.offsets_ns: dict[int, int] = {}  # camera -> added to its stamps
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.outside)
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self.node_executor.spin, daemon=True),
            threading.Thread(target=self.executor.spin, daemon=True),
            threading.Thread(target=self._publish_loop, daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _publish_loop(self) -> None:
        while not self._stop.is_set():
            now = self.outside.get_clock().now().nanoseconds
            for i in sorted(self.live):
                self.msgs[i].header.stamp = ns_to_stamp(now + self.offsets_ns.get(i, 0))
                self.pubs[i].publish(self.msgs[i])
            time.sleep(0.1)

    def _call(self, client, request, timeout_s: float = 120.0):
        assert client.wait_for_service(timeout_sec=30.0), f"no service {client.srv_name}"
        future = client.call_async(request)
        assert wait_until(future.done, timeout_s), f"no reply from {client.srv_name}"
        return future.result()

    def detect(self, query: str = "grasp the mug by its handle", threshold: float = 0.0):
        """A ~/detect_affordance reply."""
        return self._call(
            self.detect_client, DetectAffordance.Request(query=query, threshold=threshold)
        )

    def set(self, name: str, value: Any) -> SetParametersResult:
        """Set one parameter over ``~/set_parameters``, as ``ros2 param set`` does."""
        params = [Parameter(name, value=value).to_parameter_msg()]
        return self._call(self.set_client, SetParameters.Request(parameters=params)).results[0]

    def set_atomically(self, values: dict[str, Any]) -> SetParametersResult:
        params = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        request = SetParametersAtomically.Request(parameters=params)
        return self._call(self.atomic_client, request).result

    def get(self, name: str) -> Any:
        reply = self._call(self.get_client, GetParameters.Request(names=[name]))
        return parameter_value_to_python(reply.values[0])

    def wait_for_clouds(self, timeout_s: float = 30.0) -> None:
        def fresh() -> bool:
            return not self.node.sync.stale_inputs(self.node.get_clock().now().nanoseconds)

        assert wait_until(fresh, timeout_s), "the node never received every camera"

    def close(self) -> None:
        self._stop.set()
        self._threads[2].join(timeout=5)
        self.executor.shutdown(timeout_sec=5)
        self.node_executor.shutdown(timeout_sec=5)
        self.outside.destroy_node()
        self.node.destroy_node()
        self.context.try_shutdown()
        self.node_context.try_shutdown()
