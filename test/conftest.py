"""Shared fixtures. The ROS environment comes from the Makefile (the one place that sets it)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator

import pytest


def pytest_configure(config: pytest.Config) -> None:
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or not os.environ.get(
        "ROS_DOMAIN_ID"
    ):
        pytest.exit(
            "run the tests with `make test` (or `make test PYTEST_ARGS=...`): it sets "
            "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_DOMAIN_ID so that DDS "
            "traffic stays on loopback",
            returncode=2,
        )


@pytest.fixture
def ros_context() -> Iterator[object]:
    """A private, initialised rclpy Context, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        context.try_shutdown()


def _spin_until(
    executor, predicate: Callable[[], bool], timeout_s: float = 10.0, step_s: float = 0.05
) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=step_s)
    return predicate()


@pytest.fixture
def spin_until() -> Callable[..., bool]:
    """``spin_until(executor, predicate, timeout_s=10)``: spin until the predicate holds."""
    return _spin_until


def _wait_until(
    predicate: Callable[[], bool], timeout_s: float = 30.0, step_s: float = 0.02
) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


@pytest.fixture
def wait_until() -> Callable[..., bool]:
    """``wait_until(predicate, timeout_s=30)``: poll (while an executor spins in a thread)."""
    return _wait_until
