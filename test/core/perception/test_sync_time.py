"""ApproximateTimeSync when time jumps back, when its settings change, and the per-input rates."""

from __future__ import annotations

import pytest

from voxafford_core.perception.sync import RATE_WINDOW, ApproximateTimeSync

MS = 1_000_000
S = 1_000_000_000


def _pass(sync: ApproximateTimeSync, start_ns: int, n: int, tag: str) -> None:
    """``n`` synchronised sets at 10 Hz from ``start_ns``, items tagged ``tag``."""
    for k in range(n):
        for i in range(sync.n_inputs):
            sync.add(i, start_ns + k * 100 * MS + i * MS, f"{tag}{k}/{i}")


def test_a_loop_without_reset_is_taken_as_a_restart() -> None:
    # A 3 s bag played twice: the second pass's stamps are 3 s older than the first's newest.
    sync = ApproximateTimeSync(2, 0.05, 10, max_age_s=1.0)
    _pass(sync, 100 * S, 30, "first")
    assert sync.latest(100 * S + 2950 * MS).items == {0: "first29/0", 1: "first29/1"}
    _pass(sync, 100 * S, 3, "second")
    latest = sync.latest(100 * S + 250 * MS)
    assert latest.synchronised and latest.items == {0: "second2/0", 1: "second2/1"}
    assert latest.stamps_ns == {0: 100 * S + 200 * MS, 1: 100 * S + 201 * MS}


def test_small_reordering_is_not_a_restart() -> None:
    sync = ApproximateTimeSync(1, 0.05, 10, max_age_s=1.0)
    sync.add(0, 10 * S, "new")
    sync.add(0, 10 * S - 300 * MS, "late")  # late but within max_age: the newest stays
    assert sync.latest(10 * S + 100 * MS).items == {0: "new"}


def test_items_stamped_ahead_of_the_clock_are_stale() -> None:
    # After the clock jumped back, an item of the old timeline is far in the future.
    sync = ApproximateTimeSync(2, 0.05, 10, max_age_s=1.0, names=["cam0", "cam1"])
    _pass(sync, 50 * S, 1, "a")
    now = 47 * S
    assert sync.stale_inputs(now) == [0, 1]
    latest = sync.latest(now)
    assert latest.items == {} and not latest.synchronised
    message = sync.stale_message(now)
    assert message is not None and "cam0 (stamped 3.00 s ahead of the clock)" in message
    # A little ahead (clock skew between machines) is fine.
    assert sync.latest(50 * S - 200 * MS).synchronised


def test_reset_forgets_everything_including_rates() -> None:
    sync = ApproximateTimeSync(2, 0.05, 10, max_age_s=1.0)
    _pass(sync, 0, 5, "a")
    assert [s.received for s in sync.input_stats(500 * MS)] == [5, 5]
    sync.reset()
    stats = sync.input_stats(500 * MS)
    assert [(s.received, s.rate_hz, s.age_s, s.stale) for s in stats] == [(0, 0.0, None, True)] * 2
    _pass(sync, 0, 2, "b")
    assert sync.latest(150 * MS).items == {0: "b1/0", 1: "b1/1"}


def test_input_stats_rate_age_and_stale() -> None:
    sync = ApproximateTimeSync(3, 0.05, 10, max_age_s=1.0, names=["a", "b", "c"])
    for k in range(40):  # input 0 at 10 Hz, input 1 at 4 Hz, input 2 never
        sync.add(0, k * 100 * MS, k, match=False)
    for k in range(16):
        sync.add(1, k * 250 * MS, k, match=False)
    now = 3900 * MS + 50 * MS
    a, b, c = sync.input_stats(now)
    assert a.name == "a" and a.received == 40
    assert a.rate_hz == pytest.approx(10.0) and a.age_s == pytest.approx(0.05) and not a.stale
    assert b.rate_hz == pytest.approx(4.0) and b.age_s == pytest.approx(0.2)
    assert b.received == 16 and not b.stale
    assert (c.received, c.rate_hz, c.age_s, c.stale) == (0, 0.0, None, True)
    assert RATE_WINDOW >= 2


def test_configure_changes_slop_queue_and_age_live() -> None:
    sync = ApproximateTimeSync(2, 0.01, 10, max_age_s=1.0)
    sync.add(0, 0, "a")
    assert sync.add(1, 20 * MS, "b") is None  # 20 ms apart: more than the 10 ms slop
    sync.configure(slop_s=0.05)
    assert sync.add(1, 21 * MS, "b2") == ("a", "b2")

    for k in range(5):
        sync.add(0, (100 + k) * MS, f"q{k}")
    sync.configure(queue_size=2, slop_s=0.0025)  # keeps the two newest, q3 and q4
    assert sync.queue_size == 2
    assert sync.add(1, 100 * MS, "x") is None  # q0 was dropped; q3 is 3 ms away
    assert sync.add(1, 103 * MS - MS // 10, "y") == ("q3", "y")

    assert sync.stale_inputs(2500 * MS) == [0, 1]
    sync.configure(max_age_s=5.0)
    assert sync.stale_inputs(2500 * MS) == []


def test_configure_checks_everything_before_changing_anything() -> None:
    sync = ApproximateTimeSync(2, 0.05, 10, max_age_s=1.0)
    with pytest.raises(ValueError, match="queue_size must be an integer >= 1"):
        sync.configure(slop_s=0.2, queue_size=0)
    assert (sync.slop_ns, sync.queue_size, sync.max_age_ns) == (50 * MS, 10, S)
    with pytest.raises(ValueError, match="max_age_s must be > 0"):
        sync.configure(max_age_s=float("nan"))
    with pytest.raises(ValueError, match="slop_s must be > 0"):
        sync.configure(slop_s=-1.0)
    assert (sync.slop_ns, sync.queue_size, sync.max_age_ns) == (50 * MS, 10, S)
