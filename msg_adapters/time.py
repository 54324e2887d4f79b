"""builtin_interfaces Time / Duration <-> integer nanoseconds and float seconds."""

from __future__ import annotations

from builtin_interfaces.msg import Duration, Time

_NS = 1_000_000_000


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    if ns < 0:
        raise ValueError(f"a ROS time stamp cannot be negative, got {ns} ns")
    return Time(sec=int(ns // _NS), nanosec=int(ns % _NS))


def duration_to_seconds(duration: Duration) -> float:
    return float(duration.sec) + float(duration.nanosec) * 1e-9


def seconds_to_duration(seconds: float) -> Duration:
    ns = round(seconds * _NS)
    return Duration(sec=int(ns // _NS), nanosec=int(ns % _NS))
