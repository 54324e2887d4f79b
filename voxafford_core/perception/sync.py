"""Approximate-time synchronisation of several stamped inputs, without ROS.

:class:`ApproximateTimeSync` behaves as ``message_filters.ApproximateTimeSynchronizer`` (its
Python implementation), over plain ``(input index, stamp_ns, item)`` triples, so the node can
use it when ``message_filters`` is not installed:

- each input keeps a queue keyed by stamp (a second item with the same stamp replaces the
  first), at most ``queue_size`` long, dropping the oldest;
- when an item arrives, the other inputs' queued items within ``slop`` of its stamp are the
  candidates, nearest first; the first combination (in that order) whose stamps span strictly
  less than ``slop`` is emitted, and exactly those items leave their queues;
- an input with no candidate means no set yet.

On top of that it remembers every input's newest item, so that when a camera stops the node can
work on the others (:meth:`latest`) and say which one is missing (:meth:`stale_inputs`), and
each input's recent stamps, for its rate (:meth:`input_stats`).

Time that jumps back (a bag that loops, a simulation that restarts) would leave the newest items
of the old timeline in place forever, since older stamps never replace them. The owner calls
:meth:`reset` when its clock jumps back; on its own the synchroniser treats an item stamped more
than ``max_age_s`` before its input's newest as a restart of that input (its queue, newest item
and the last set are forgotten), and an item stamped more than ``max_age_s`` ahead of the clock
as unusable (stale), so a late item of the old timeline cannot pass for a fresh one.
"""

from __future__ import annotations

import itertools
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class LatestSet:
    """The newest usable item of every fresh input.

    Attributes:
        items: input index -> item, for the inputs not stale at ``now_ns``.
        stamps_ns: input index -> stamp of that item.
        stale: indices of the inputs with no item newer than ``max_age_s`` (or none at all).
        synchronised: True when ``items`` is the last synchronised set (all inputs, stamps within
            the slop), False when it is assembled from each input's newest item.
    """

    items: dict[int, Any]
    stamps_ns: dict[int, int]
    stale: list[int]
    synchronised: bool


@dataclass(frozen=True)
class InputStats:
    """What one input has delivered, for diagnostics.

    Attributes:
        name: the input's name (e.g. its topic).
        received: items added since the start or the last :meth:`ApproximateTimeSync.reset`.
        rate_hz: items per second over the recent stamps (up to ``RATE_WINDOW``); 0.0 with
            fewer than two.
        age_s: ``now - newest stamp``, seconds (negative: stamped ahead of the clock); None when
            nothing was received.
        stale: True when the newest item is not usable at ``now`` (see ``stale_inputs``).
    """

    name: str
    received: int
    rate_hz: float
    age_s: float | None
    stale: bool


#: Stamps per input that :meth:`ApproximateTimeSync.input_stats` measures the rate over.
RATE_WINDOW = 20


class ApproximateTimeSync:
    """Match items of ``n_inputs`` streams whose stamps lie within ``slop_s`` of each other.

    Args:
        n_inputs: number of streams (at least 1).
        slop_s: largest stamp spread of a set, seconds (exclusive, as message_filters).
        queue_size: items kept per stream while waiting for partners.
        max_age_s: an input whose newest item is older than this is stale.
        names: one name per input for messages (e.g. the topics); default ``input 0`` ...

    Thread-safe: ``add`` may be called from several callback threads.
    """

    def __init__(
        self,
        n_inputs: int,
        slop_s: float,
        queue_size: int,
        *,
        max_age_s: float = 1.0,
        names: Sequence[str] | None = None,
    ) -> None:
        if isinstance(n_inputs, bool) or not isinstance(n_inputs, int) or n_inputs < 1:
            raise ValueError(f"n_inputs must be an integer >= 1, got {n_inputs!r}")
        if names is not None and len(names) != n_inputs:
            raise ValueError(f"names must give {n_inputs} names, got {len(names)}")
        _check_settings(slop_s, queue_size, max_age_s)
        self.n_inputs = n_inputs
        self.slop_ns = round(slop_s * 1e9)
        self.queue_size = queue_size
        self.max_age_ns = round(max_age_s * 1e9)
        self.names = list(names) if names is not None else [f"input {i}" for i in range(n_inputs)]
        self._queues: list[dict[int, Any]] = [{} for _ in range(n_inputs)]
        self._newest: list[tuple[int, Any] | None] = [None] * n_inputs
        self._last_set: tuple[tuple[int, ...], tuple[Any, ...]] | None = None
        self._recent: list[deque[int]] = [deque(maxlen=RATE_WINDOW) for _ in range(n_inputs)]
        self._received = [0] * n_inputs
        self._lock = threading.Lock()

    def configure(
        self,
        *,
        slop_s: float | None = None,
        queue_size: int | None = None,
        max_age_s: float | None = None,
    ) -> None:
        """Change the slop, the queue size or the maximum age while running (None: keep).

        All values are checked before any is applied, so a ``ValueError`` changes nothing. A
        smaller queue drops each input's oldest queued items at once.
        """
        slop_s = self.slop_ns * 1e-9 if slop_s is None else slop_s
        queue_size = self.queue_size if queue_size is None else queue_size
        max_age_s = self.max_age_ns * 1e-9 if max_age_s is None else max_age_s
        _check_settings(slop_s, queue_size, max_age_s)
        with self._lock:
            self.slop_ns = round(slop_s * 1e9)
            self.queue_size = queue_size
            self.max_age_ns = round(max_age_s * 1e9)
            for queue in self._queues:
                while len(queue) > queue_size:
                    del queue[min(queue)]

    def add(
        self, i: int, stamp_ns: int, item: Any, *, match: bool = True
    ) -> tuple[Any, ...] | None:
        """Queue ``item`` of input ``i``; return a synchronised set (one item per input, in input
        order) if this arrival completes one, else None.

        With ``match=False`` only the input's newest item is remembered (for :meth:`latest` and
        the stale checks), for when another synchroniser (message_filters) forms the sets and
        reports them with :meth:`record_set`.
        """
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i < self.n_inputs:
            raise ValueError(f"input index must be in [0, {self.n_inputs - 1}], got {i!r}")
        stamp = int(stamp_ns)
        with self._lock:
            newest = self._newest[i]
            if newest is not None and stamp < newest[0] - self.max_age_ns:
                # The input's time went back by more than an item may age: it restarted (a bag
                # loop). What it sent on the old timeline would never be replaced: forget it.
                self._queues[i].clear()
                self._recent[i].clear()
                self._last_set = None
                newest = None
            if newest is None or stamp >= newest[0]:
                self._newest[i] = (stamp, item)
            self._received[i] += 1
            if not self._recent[i] or stamp > self._recent[i][-1]:
                self._recent[i].append(stamp)
            if not match:
                return None
            queue = self._queues[i]
            queue[stamp] = item
            while len(queue) > self.queue_size:
                del queue[min(queue)]
            candidates: list[list[int]] = []
            for j, other in enumerate(self._queues):
                if j == i:
                    continue
                near = sorted(
                    (s for s in other if abs(s - stamp) <= self.slop_ns),
                    key=lambda s: abs(s - stamp),
                )
                if not near:
                    return None
                candidates.append(near)
            for combo in itertools.product(*candidates):
                stamps = list(combo)
                stamps.insert(i, stamp)
                if max(stamps) - min(stamps) < self.slop_ns:
                    items = tuple(self._queues[j].pop(s) for j, s in enumerate(stamps))
                    self._remember_set(tuple(stamps), items)
                    return items
            return None

    def record_set(self, stamps_ns: Sequence[int], items: Sequence[Any]) -> None:
        """Remember a set synchronised elsewhere (one stamp and item per input, in input order)."""
        if len(stamps_ns) != self.n_inputs or len(items) != self.n_inputs:
            raise ValueError(f"a synchronised set has {self.n_inputs} items, got {len(items)}")
        with self._lock:
            self._remember_set(tuple(int(s) for s in stamps_ns), tuple(items))

    def _remember_set(self, stamps: tuple[int, ...], items: tuple[Any, ...]) -> None:
        # The newest set wins: a set completed late by a delayed item does not replace it.
        if self._last_set is None or max(stamps) >= max(self._last_set[0]):
            self._last_set = (stamps, items)

    def _is_stale(self, stamp_ns: int, now_ns: int) -> bool:
        # Too old, or stamped further ahead of the clock than an item may age (the clock jumped
        # back, or the camera's clock is wrong).
        return abs(int(now_ns) - stamp_ns) > self.max_age_ns

    def stale_inputs(self, now_ns: int) -> list[int]:
        """Indices of inputs whose newest item is older than ``max_age_s`` at ``now_ns`` (or
        stamped more than ``max_age_s`` ahead of it), or that never sent one."""
        with self._lock:
            return [
                i
                for i, newest in enumerate(self._newest)
                if newest is None or self._is_stale(newest[0], now_ns)
            ]

    def stale_message(self, now_ns: int) -> str | None:
        """A warning naming the stale inputs and their age, or None when all are fresh."""
        stale = self.stale_inputs(now_ns)
        if not stale:
            return None
        parts = []
        for i in stale:
            newest = self._newest[i]
            if newest is None:
                age = "never received"
            elif now_ns >= newest[0]:
                age = f"{(now_ns - newest[0]) * 1e-9:.2f} s old"
            else:
                age = f"stamped {(newest[0] - now_ns) * 1e-9:.2f} s ahead of the clock"
            parts.append(f"{self.names[i]} ({age})")
        return "stale inputs, working on the others: " + ", ".join(parts)

    def input_stats(self, now_ns: int) -> list[InputStats]:
        """Per input, in input order: items received, rate, age of the newest and staleness."""
        stale = set(self.stale_inputs(now_ns))
        with self._lock:
            out = []
            for i in range(self.n_inputs):
                recent, newest = self._recent[i], self._newest[i]
                span = recent[-1] - recent[0] if len(recent) > 1 else 0
                out.append(
                    InputStats(
                        name=self.names[i],
                        received=self._received[i],
                        rate_hz=(len(recent) - 1) / (span * 1e-9) if span > 0 else 0.0,
                        age_s=None if newest is None else (int(now_ns) - newest[0]) * 1e-9,
                        stale=i in stale,
                    )
                )
            return out

    def latest(self, now_ns: int) -> LatestSet:
        """The set to work on at ``now_ns``: the last synchronised set if all of it is fresh,
        else each fresh input's newest item (a camera that stopped is left out and listed in
        ``stale``)."""
        stale = self.stale_inputs(now_ns)
        with self._lock:
            last = self._last_set
            if last is not None and not stale:
                stamps, items = last
                if not any(self._is_stale(s, now_ns) for s in stamps):
                    return LatestSet(
                        dict(enumerate(items)), dict(enumerate(stamps)), [], synchronised=True
                    )
            items_d: dict[int, Any] = {}
            stamps_d: dict[int, int] = {}
            for i, newest in enumerate(self._newest):
                if i not in stale and newest is not None:
                    stamps_d[i], items_d[i] = newest
            return LatestSet(items_d, stamps_d, stale, synchronised=False)

    def reset(self) -> None:
        """Forget everything (e.g. after the clock jumped back during a bag replay)."""
        with self._lock:
            self._queues = [{} for _ in range(self.n_inputs)]
            self._newest = [None] * self.n_inputs
            self._last_set = None
            self._recent = [deque(maxlen=RATE_WINDOW) for _ in range(self.n_inputs)]
            self._received = [0] * self.n_inputs


def _check_settings(slop_s: float, queue_size: int, max_age_s: float) -> None:
    if not slop_s > 0:
        raise ValueError(f"slop_s must be > 0 seconds, got {slop_s!r}")
    if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
        raise ValueError(f"queue_size must be an integer >= 1, got {queue_size!r}")
    if not max_age_s > 0:
        raise ValueError(f"max_age_s must be > 0 seconds, got {max_age_s!r}")
