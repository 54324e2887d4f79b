"""run_node's shutdown: the executor's shutdown race is a clean exit, other errors are not."""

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

    def spin(self):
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
