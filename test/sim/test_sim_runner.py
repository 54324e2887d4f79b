"""sim.runner: the simulation thread that owns the world, the pacer and the output periods."""

from __future__ import annotations

import threading

import pytest

from sim.runner import Every, RealTimePacer, SimulationThread


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.now += s


def test_pacer_keeps_sim_time_at_the_factor_of_the_wall_clock() -> None:
    clock = FakeClock()
    pacer = RealTimePacer(2.0, clock=clock, sleep=clock.sleep)
    pacer.pace(0.0)  # starts the reference
    pacer.pace(0.1)  # 0.1 s of sim at 2x: 0.05 s of wall time ahead
    assert clock.slept == [pytest.approx(0.05)]
    clock.now += 1.0  # the host stalled: 1 s behind
    pacer.pace(0.2)
    assert len(clock.slept) == 1  # no sleep, and no catching up ...
    pacer.pace(0.3)
    assert clock.slept[-1] == pytest.approx(0.05)  # ... paced again from where it was
    unpaced = RealTimePacer(0.0, clock=clock, sleep=clock.sleep)
    unpaced.pace(0.0)
    unpaced.pace(10.0)
    assert len(clock.slept) == 2
    with pytest.raises(ValueError, match="real-time factor must be >= 0"):
        RealTimePacer(-1.0)


def test_every_is_due_once_per_period() -> None:
    every = Every(0.1)
    times = [i * 0.025 for i in range(17)]  # 0 .. 0.4 s
    assert sum(every.due(t) for t in times) == 5
    with pytest.raises(ValueError, match="period must be positive"):
        Every(0.0)


def test_world_is_built_stepped_and_called_on_one_thread_and_survives_a_bad_command() -> None:
    seen: dict[str, set] = {"build": set(), "step": set(), "call": set(), "close": set()}
    errors: list[Exception] = []

    def mark(what: str) -> None:
        seen[what].add(threading.get_ident())

    sim = SimulationThread(
        build=lambda: mark("build"),
        step=lambda: mark("step"),
        close=lambda: mark("close"),
        on_error=errors.append,
    )
    sim.start()
    assert sim.call(lambda: (mark("call"), 42)[1]) == 42
    with pytest.raises(ZeroDivisionError):
        sim.call(lambda: 1 / 0)
    assert len(errors) == 1 and not sim.busy.is_set()
    assert sim.call(lambda: sim.busy.is_set())  # busy while a command runs
    sim.stop()
    assert not sim.thread.is_alive()
    threads = set().union(*seen.values())
    assert len(threads) == 1 and threading.get_ident() not in threads
    with pytest.raises(RuntimeError, match="not running"):
        sim.call(lambda: None)


def test_a_world_that_cannot_be_built_says_why() -> None:
    def build() -> None:
        raise OSError("no EGL display")

    sim = SimulationThread(build=build, step=lambda: None, close=lambda: None)
    with pytest.raises(RuntimeError, match="the simulation did not start: no EGL display"):
        sim.start()
