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
work on the others (:meth:`latest`) and say which one is missing (:meth:`stale_inputs`).
"""

from __future__ import annotations

import itertools
import threading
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
        if not slop_s > 0:
            raise ValueError(f"slop_s must be > 0 seconds, got {slop_s!r}")
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise ValueError(f"queue_size must be an integer >= 1, got {queue_size!r}")
        if not max_age_s > 0:
            raise ValueError(f"max_age_s must be > 0 seconds, got {max_age_s!r}")
        if names is not None and len(names) != n_inputs:
            raise ValueError(f"names must give {n_inputs} names, got {len(names)}")
        self.n_inputs = n_inputs
        self.slop_ns = round(slop_s * 1e9)
        self.queue_size = queue_size
        self.max_age_ns = round(max_age_s * 1e9)
        self.names = list(names) if names is not None else [f"input {i}" for i in range(n_inputs)]
        self._queues: list[dict[int, Any]] = [{} for _ in range(n_inputs)]
        self._newest: list[tuple[int, Any] | None] = [None] * n_inputs
        self._last_set: tuple[tuple[int, ...], tuple[Any, ...]] | None = None
        self._lock = threading.Lock()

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
            if newest is None or stamp >= newest[0]:
                self._newest[i] = (stamp, item)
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
                    self._last_set = (tuple(stamps), items)
                    return items
            return None

    def record_set(self, stamps_ns: Sequence[int], items: Sequence[Any]) -> None:
        """Remember a set synchronised elsewhere (one stamp and item per input, in input order)."""
        if len(stamps_ns) != self.n_inputs or len(items) != self.n_inputs:
            raise ValueError(f"a synchronised set has {self.n_inputs} items, got {len(items)}")
        with self._lock:
            self._last_set = (tuple(int(s) for s in stamps_ns), tuple(items))

    def stale_inputs(self, now_ns: int) -> list[int]:
        """Indices of inputs whose newest item is older than ``max_age_s`` at ``now_ns``, or that
        never sent one."""
        with self._lock:
            return [
                i
                for i, newest in enumerate(self._newest)
                if newest is None or int(now_ns) - newest[0] > self.max_age_ns
            ]

    def stale_message(self, now_ns: int) -> str | None:
        """A warning naming the stale inputs and their age, or None when all are fresh."""
        stale = self.stale_inputs(now_ns)
        if not stale:
            return None
        parts = []
        for i in stale:
            newest = self._newest[i]
            age = "never received" if newest is None else f"{(now_ns - newest[0]) * 1e-9:.2f} s old"
            parts.append(f"{self.names[i]} ({age})")
        return "stale inputs, working on the others: " + ", ".join(parts)

    def latest(self, now_ns: int) -> LatestSet:
        """The set to work on at ``now_ns``: the last synchronised set if all of it is fresh,
        else each fresh input's newest item (a camera that stopped is left out and listed in
        ``stale``)."""
        stale = self.stale_inputs(now_ns)
        with self._lock:
            last = self._last_set
            if last is not None and not stale:
                stamps, items = last
                if all(int(now_ns) - s <= self.max_age_ns for s in stamps):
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
