"""Running a simulated world on its own thread, paced to the wall clock. Knows no ROS.

PyBullet (and its EGL context) belongs to the thread that creates it, so
:class:`SimulationThread` builds the world on its thread and makes every PyBullet call
there: other threads hand it work (:meth:`SimulationThread.call`) and wait for the result;
between commands it steps the world. :class:`RealTimePacer` keeps simulated time at a factor
of the wall clock, and :class:`Every` says when a periodic output (joint states, camera images,
ground truth) is due in simulated time.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any


class RealTimePacer:
    """Sleeps while simulated time runs ahead of ``factor`` x the wall clock.

    ``factor`` 1 is real time, 2 twice as fast, 0 as fast as the host allows (no pacing). A
    simulation that falls more than ``max_lag_s`` behind (rendering, a loaded host) does not
    try to catch up: pacing restarts from where it is. ``clock`` and ``sleep`` are the wall
    clock's (replaceable in tests).
    """

    def __init__(
        self,
        factor: float,
        *,
        max_sleep_s: float = 0.1,
        max_lag_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if factor < 0:
            raise ValueError(f"the real-time factor must be >= 0 (0: unpaced), got {factor}")
        self.factor = factor
        self.max_sleep_s, self.max_lag_s = max_sleep_s, max_lag_s
        self._clock, self._sleep = clock, sleep
        self._wall0: float | None = None
        self._sim0 = 0.0

    def pace(self, sim_time: float) -> None:
        """Called as the simulation reaches ``sim_time`` (s): sleeps at most ``max_sleep_s``."""
        if self.factor <= 0:
            return
        if self._wall0 is None:
            self._wall0, self._sim0 = self._clock(), sim_time
            return
        ahead = (sim_time - self._sim0) / self.factor - (self._clock() - self._wall0)
        if ahead > 0:
            self._sleep(min(ahead, self.max_sleep_s))
        elif ahead < -self.max_lag_s:
            self._wall0, self._sim0 = self._clock(), sim_time


class Every:
    """A period in simulated time: :meth:`due` is true once per ``period_s``, from time 0."""

    def __init__(self, period_s: float) -> None:
        if not period_s > 0:
            raise ValueError(f"a period must be positive, got {period_s}")
        self.period_s = period_s
        self._next = 0.0

    def due(self, sim_time: float) -> bool:
        if sim_time < self._next:
            return False
        self._next = sim_time + self.period_s
        return True


class SimulationThread:
    """A world built and stepped on one thread; other threads send it work.

    Args:
        build: makes the world, on the simulation thread (its exception ends the start, and
            :meth:`start` raises it).
        step: one simulation step (the world's, with its step hooks).
        close: releases the world, on the simulation thread, when the loop ends.
        running: the loop runs while this is true (e.g. the ROS context is ok) and
            :meth:`stop` was not called.
        on_error: told of each command that raised (the thread survives it).
    """

    def __init__(
        self,
        *,
        build: Callable[[], None],
        step: Callable[[], object],
        close: Callable[[], None],
        running: Callable[[], bool] = lambda: True,
        on_error: Callable[[Exception], None] = lambda exc: None,
    ) -> None:
        self._build, self._step, self._close = build, step, close
        self._running, self._on_error = running, on_error
        self._commands: queue.Queue[tuple[Callable[[], object], queue.Queue]] = queue.Queue()
        #: Set while a command runs (a trajectory, a gripper motion, a scene reset).
        self.busy = threading.Event()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="simulation", daemon=True)

    def start(self) -> None:
        """Start the thread and wait until the world is built; raises ``RuntimeError`` with
        the reason when it could not be."""
        self._thread.start()
        self._ready.wait()
        if self._start_error is not None:
            raise RuntimeError(f"the simulation did not start: {self._start_error}")

    @property
    def thread(self) -> threading.Thread:
        return self._thread

    def stopping(self) -> bool:
        return self._stop.is_set()

    def _run(self) -> None:
        try:
            self._build()
        except Exception as exc:
            self._start_error = exc
            return
        finally:
            self._ready.set()
        try:
            while not self._stop.is_set() and self._running():
                try:
                    work, reply = self._commands.get_nowait()
                except queue.Empty:
                    self._step()
                    continue
                self.busy.set()
                try:
                    reply.put(work())
                except Exception as exc:  # the simulation thread must survive any command
                    self._on_error(exc)
                    reply.put(exc)
                finally:
                    self.busy.clear()
        finally:
            self._close()

    def call(self, work: Callable[[], Any]) -> Any:
        """Run ``work`` on the simulation thread and return its result (or raise its error).

        Raises:
            RuntimeError: the simulation has stopped.
        """
        if not self._thread.is_alive():
            raise RuntimeError("the simulation is not running")
        reply: queue.Queue = queue.Queue(maxsize=1)
        self._commands.put((work, reply))
        while True:
            try:
                result = reply.get(timeout=0.5)
                break
            except queue.Empty:
                if not self._thread.is_alive():
                    raise RuntimeError("the simulation stopped before it ran the command") from None
        if isinstance(result, Exception):
            raise result
        return result

    def stop(self, timeout_s: float = 10.0) -> None:
        """End the loop after the current step or command and wait for the thread (from the
        simulation thread itself, e.g. a step hook: only end the loop)."""
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=timeout_s)
