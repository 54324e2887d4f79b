"""run_node's shutdown: the executor's shutdown race is a clean exit, other errors are not."""

import threading
import time
from typing import ClassVar

import pytest
import rclpy
from rclpy.node import Node

import voxafford_ros.runner as runner


class _RacingExecutor:
    """Spins like an executor whose wait set is built just after a signal shut rclpy down."""

    shutdown_first = True

    instances: ClassVar[list["_RacingExecutor"]] = []

    def __init__(self, num_threads=1):
        self.nodes = []
        self.shut_down = False
        _RacingExecutor.instances.append(self)

    def add_node(self, node):
        self.nodes.append(node)

    def shutdown(self, timeout_sec=None):
        self.shut_down = True
        return True

    def spin_once(self, timeout_sec=None):
        if self.shutdown_first:
            rclpy.shutdown()
        raise RuntimeError("failed to initialize wait set: the given context is not valid")


def test_wait_set_error_after_shutdown_is_a_clean_exit(monkeypatch):
    monkeypatch.setattr(runner, "MultiThreadedExecutor", _RacingExecutor)
    closed = []

    class Probe(Node):
        def close(self):
            closed.append(True)

    runner.run_node(lambda: Probe("runner_probe"), "runner_probe")
    assert closed == [True] and not rclpy.ok()
    assert _RacingExecutor.instances[-1].shut_down  # its threads are joined before exit


def test_the_same_error_while_running_is_raised(monkeypatch):
    monkeypatch.setattr(_RacingExecutor, "shutdown_first", False)
    monkeypatch.setattr(runner, "MultiThreadedExecutor", _RacingExecutor)
    with pytest.raises(RuntimeError, match="wait set"):
        runner.run_node(lambda: Node("runner_probe2"), "runner_probe2")
    assert not rclpy.ok()  # the finally block still shut rclpy down


def test_the_node_outlives_the_callback_in_flight():
    """Shut down while a callback runs: the node is destroyed after it returns, not under it
    (rclpy's own executor shutdown does not wait, and the node's callbacks then crash in
    native code)."""
    events: list[str] = []
    started = threading.Event()

    class Slow(Node):
        def __init__(self):
            super().__init__("runner_slow")
            self.create_timer(0.01, self.tick)

        def tick(self):
            events.append("start")
            started.set()
            time.sleep(0.5)
            events.append("end")

        def destroy_node(self):
            events.append("destroy")
            return super().destroy_node()

    def stop():
        assert started.wait(30.0)
        rclpy.shutdown()  # as the SIGINT handler does

    stopper = threading.Thread(target=stop)
    stopper.start()
    runner.run_node(Slow, "runner_slow", threads=2)
    stopper.join()
    assert events[-1] == "destroy" and events[-2] == "end", events
    assert events.count("destroy") == 1


def _signal_masks(pid: int) -> dict[str, int]:
    """``SigIgn`` and ``SigCgt`` of process ``pid`` (bit ``n - 1``: signal ``n``)."""
    with open(f"/proc/{pid}/status") as f:
        fields = dict(line.split(":", 1) for line in f.read().splitlines() if ":" in line)
    return {k: int(fields[k].strip(), 16) for k in ("SigIgn", "SigCgt")}


def test_a_node_that_inherits_sigint_ignored_still_stops_on_it():
    """A node started with SIGINT ignored (as the background of a non-interactive shell starts
    it) stops on the SIGINT that launch and the supervisor send, as rclpy's handlers would."""
    import signal
    import subprocess
    import sys

    from node_rig import stop_process_group

    from voxafford_ros.supervisor import executable

    ignore_then_exec = (
        "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
        "os.execv(sys.argv[1], sys.argv[1:])"
    )
    argv = [executable("cloud_inspector"), "--ros-args", "-p", "topic:=/ignored/points"]
    proc = subprocess.Popen(
        [sys.executable, "-c", ignore_then_exec, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    bit = 1 << (signal.SIGINT - 1)
    taken = False
    deadline = time.monotonic() + 60.0
    while not taken and proc.poll() is None and time.monotonic() < deadline:
        masks = _signal_masks(proc.pid)
        taken = bool(masks["SigCgt"] & bit) and not masks["SigIgn"] & bit
        time.sleep(0.1)
    assert taken, f"run_node never took SIGINT over (exit code {proc.poll()})"
    out, stopped = stop_process_group(proc, 30.0)
    assert stopped and proc.returncode == 0, out
