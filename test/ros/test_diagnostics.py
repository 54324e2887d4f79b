"""affordance_node's /diagnostics over DDS: each camera's rate and age, the model, the last request.

The node (tiny preset, built by the node itself) runs on its own Context; the cameras and a
/diagnostics subscriber run on another, so the DiagnosticArray messages cross DDS.
"""

from __future__ import annotations

import threading

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from node_rig import NodeRig, wait_until
from rclpy.parameter import Parameter

from voxafford_core.perception.synthetic import render_scene


@pytest.fixture(scope="module")
def rig():
    r = NodeRig(
        render_scene(width=240, height=216, seed=1),
        None,  # the node builds its model from the parameters
        overrides=[Parameter("preset", value="tiny")],
    )
    r.received: list[DiagnosticArray] = []
    r.lock = threading.Lock()

    def keep(msg: DiagnosticArray) -> None:
        with r.lock:
            r.received.append(msg)

    r.outside.create_subscription(DiagnosticArray, "/diagnostics", keep, 10)
    r.wait_for_clouds()
    yield r
    r.close()


def _statuses(msg: DiagnosticArray) -> dict[str, DiagnosticStatus]:
    return {s.name: s for s in msg.status}


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _next(rig, predicate, timeout_s: float = 30.0) -> DiagnosticArray:
    """The first DiagnosticArray received from now on that satisfies ``predicate``."""
    with rig.lock:
        start = len(rig.received)
    found: list[DiagnosticArray] = []

    def seen() -> bool:
        with rig.lock:
            found.extend(m for m in rig.received[start:] if predicate(m))
            return bool(found)

    assert wait_until(seen, timeout_s), "no matching /diagnostics message"
    return found[0]


def _name(rig, what: str) -> str:
    return f"{rig.namespace.lstrip('/')}/affordance_node: {what}"


def test_cameras_report_rate_and_age(rig) -> None:
    names = [_name(rig, f"camera {t}") for t in rig.topics]

    def all_ok(msg: DiagnosticArray) -> bool:
        # OK, and enough clouds for a rate (a loaded machine may report after the first one).
        statuses = _statuses(msg)
        return all(
            n in statuses
            and statuses[n].level == DiagnosticStatus.OK
            and int(_values(statuses[n])["received"]) >= 3
            for n in names
        )

    statuses = _statuses(_next(rig, all_ok))
    for topic, name in zip(rig.topics, names):
        status = statuses[name]
        values = _values(status)
        assert (
            values["topic"] == topic
            and status.hardware_id == f"{rig.namespace[1:]}/affordance_node"
        )
        # The cameras publish every 0.1 s (slower when the machine is busy).
        assert 2.0 < float(values["rate_hz"]) < 12.0, values
        assert 0.0 <= float(values["age_s"]) < 1.0, values  # max_cloud_age_s is 1 s
        assert values["stale"] == "false" and int(values["received"]) >= 2
        assert values["malformed_dropped"] == "0"
        assert "Hz" in status.message


def test_model_name_and_device(rig) -> None:
    msg = _next(rig, lambda m: _name(rig, "model") in _statuses(m))
    status = _statuses(msg)[_name(rig, "model")]
    values = _values(status)
    assert values["name"] == "preset tiny (random weights)"
    assert values["device"] == "cpu" and values["dtype"] == "float32"
    assert values["llm_compile"] == "false"  # the default: no compilation before a query
    assert int(values["parameters"]) == sum(
        t.numel() for t in rig.node.detector.predictor.model.parameters()
    )
    assert status.message == "preset tiny (random weights) on cpu (float32)"


def test_last_request_stage_timings(rig) -> None:
    reply = rig.detect("grasp the mug by its handle")
    assert reply.success, reply.message
    name = _name(rig, "last request")

    def answered(msg: DiagnosticArray) -> bool:
        status = _statuses(msg).get(name)
        return status is not None and _values(status).get("query") == "grasp the mug by its handle"

    status = _statuses(_next(rig, answered))[name]
    values = _values(status)
    assert status.level == DiagnosticStatus.OK and values["success"] == "true"
    assert reply.message.startswith(status.message)  # the reply may add warnings
    timings = {k[: -len("_ms")]: float(v) for k, v in values.items() if k.endswith("_ms")}
    replied = {t.stage: t.ms for t in reply.timings}
    # The detector's stages, as the reply gives them; the reply adds the time spent in the
    # service handler around them (its "clouds", "reply" and so "total" are a little larger).
    stages = set(timings) - {"total", "clouds"}
    assert {"set_scene", "query"} <= stages <= set(replied)
    assert {k: timings[k] for k in stages} == pytest.approx(
        {k: replied[k] for k in stages}, abs=0.01
    )
    assert 0 < timings["total"] <= replied["total"] + 0.01
    assert "flat_voxels" not in values  # the rig's clouds carry no colour

    bad = rig.detect("")
    assert not bad.success

    def failed(msg: DiagnosticArray) -> bool:
        status = _statuses(msg).get(name)
        return status is not None and _values(status).get("success") == "false"

    status = _statuses(_next(rig, failed))[name]
    assert status.level == DiagnosticStatus.WARN and "query is empty" in status.message


def test_a_stopped_camera_is_reported_stale(rig) -> None:
    name = _name(rig, f"camera {rig.topics[2]}")
    rig.live.discard(2)
    try:

        def stale(msg: DiagnosticArray) -> bool:
            status = _statuses(msg).get(name)
            return status is not None and status.level == DiagnosticStatus.WARN

        status = _statuses(_next(rig, stale))[name]
        values = _values(status)
        # Stale: older than max_cloud_age_s (1 s). The age is reported to the millisecond, so a
        # cloud just past the limit reads 1.000.
        assert values["stale"] == "true" and float(values["age_s"]) >= 1.0
        assert "stale" in status.message
        # The cameras still publishing are OK beside it (on a loaded machine one of their clouds
        # may be late for a report or two: wait for a report of the stopped camera that shows
        # them fresh).
        live = [_name(rig, f"camera {t}") for t in rig.topics[:2]]

        def others_fresh(msg: DiagnosticArray) -> bool:
            statuses = _statuses(msg)
            return stale(msg) and all(
                n in statuses and statuses[n].level == DiagnosticStatus.OK for n in live
            )

        _next(rig, others_fresh)
    finally:
        rig.live.add(2)


def test_published_about_once_a_second(rig) -> None:
    first = _next(rig, lambda m: True)
    second = _next(rig, lambda m: m.header.stamp != first.header.stamp)
    gap = (second.header.stamp.sec - first.header.stamp.sec) + (
        second.header.stamp.nanosec - first.header.stamp.nanosec
    ) * 1e-9
    assert 0.5 < gap < 3.0, gap  # 1 s apart; a loaded machine may delay one
