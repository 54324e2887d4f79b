"""ApproximateTimeSync: message_filters' approximate-time semantics, and stale inputs."""

from __future__ import annotations

import pytest

from voxafford_core.perception import ApproximateTimeSync

MS = 1_000_000


def test_three_inputs_within_slop_make_a_set() -> None:
    sync = ApproximateTimeSync(3, 0.05, 10)
    assert sync.add(0, 100 * MS, "a") is None
    assert sync.add(1, 110 * MS, "b") is None
    assert sync.add(2, 120 * MS, "c") == ("a", "b", "c")  # in input order
    # Used items leave the queues: the same set is not produced twice.
    assert sync.add(2, 121 * MS, "c2") is None


def test_spread_equal_to_slop_is_not_a_set() -> None:
    sync = ApproximateTimeSync(2, 0.01, 10)
    assert sync.add(0, 0, "a") is None
    assert sync.add(1, 10 * MS, "b") is None  # strict, as message_filters
    assert sync.add(1, 9 * MS, "b2") == ("a", "b2")


def test_nearest_partner_wins_and_others_stay_queued() -> None:
    sync = ApproximateTimeSync(2, 0.05, 10)
    sync.add(0, 100 * MS, "old")
    sync.add(0, 130 * MS, "new")
    assert sync.add(1, 128 * MS, "x") == ("new", "x")
    assert sync.add(1, 101 * MS, "y") == ("old", "y")


def test_queue_size_drops_the_oldest() -> None:
    sync = ApproximateTimeSync(2, 0.0005, 2)
    for k in range(3):
        sync.add(0, k * MS, f"a{k}")
    assert sync.add(1, 0, "b") is None  # a0 was dropped
    assert sync.add(1, 1 * MS, "b1") == ("a1", "b1")


def test_same_stamp_replaces() -> None:
    sync = ApproximateTimeSync(2, 0.05, 10)
    sync.add(0, 5 * MS, "first")
    sync.add(0, 5 * MS, "second")
    assert sync.add(1, 5 * MS, "b") == ("second", "b")


def test_single_input_passes_through() -> None:
    sync = ApproximateTimeSync(1, 0.05, 10)
    assert sync.add(0, 1, "only") == ("only",)


def test_a_stopped_camera_is_stale_and_left_out() -> None:
    sync = ApproximateTimeSync(3, 0.05, 10, max_age_s=1.0, names=["cam0", "cam1", "cam2"])
    assert sync.stale_inputs(0) == [0, 1, 2]  # nothing received yet
    assert sync.add(0, 0, "a0") is None
    assert sync.add(1, 0, "b0") is None
    assert sync.add(2, 0, "c0") == ("a0", "b0", "c0")
    latest = sync.latest(500 * MS)
    assert latest.synchronised and latest.items == {0: "a0", 1: "b0", 2: "c0"}
    # cam2 stops; the others keep publishing.
    for k in range(1, 20):
        sync.add(0, k * 100 * MS, f"a{k}")
        sync.add(1, k * 100 * MS + MS, f"b{k}")
    now = 1900 * MS + 2 * MS
    assert sync.stale_inputs(now) == [2]
    message = sync.stale_message(now)
    assert message is not None and "cam2 (1.90 s old)" in message
    latest = sync.latest(now)
    assert not latest.synchronised
    assert latest.items == {0: "a19", 1: "b19"} and latest.stale == [2]
    assert latest.stamps_ns == {0: 1900 * MS, 1: 1901 * MS}
    sync.reset()
    assert sync.stale_inputs(now) == [0, 1, 2]


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError, match="n_inputs"):
        ApproximateTimeSync(0, 0.05, 10)
    with pytest.raises(ValueError, match="slop_s"):
        ApproximateTimeSync(2, 0.0, 10)
    with pytest.raises(ValueError, match="queue_size"):
        ApproximateTimeSync(2, 0.05, 0)
    with pytest.raises(ValueError, match="names must give 2"):
        ApproximateTimeSync(2, 0.05, 10, names=["a"])
    sync = ApproximateTimeSync(2, 0.05, 10)
    with pytest.raises(ValueError, match=r"input index must be in \[0, 1\]"):
        sync.add(2, 0, "x")


def test_sets_formed_elsewhere_and_newest_only_tracking() -> None:
    from voxafford_core.perception.sync import ApproximateTimeSync

    sync = ApproximateTimeSync(2, 0.05, 5, max_age_s=1.0, names=["a", "b"])
    assert sync.add(0, 1_000_000_000, "a0", match=False) is None
    assert sync.add(1, 1_010_000_000, "b0", match=False) is None  # no matching of its own
    latest = sync.latest(1_100_000_000)
    assert latest.items == {0: "a0", 1: "b0"} and not latest.synchronised
    sync.record_set([1_000_000_000, 1_010_000_000], ["a0", "b0"])
    latest = sync.latest(1_100_000_000)
    assert latest.synchronised and latest.items == {0: "a0", 1: "b0"}
    import pytest

    with pytest.raises(ValueError, match="has 2 items"):
        sync.record_set([1], ["a0"])
