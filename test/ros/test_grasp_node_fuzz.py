"""grasp_node in process under hostile input, over DDS: malformed affordance clouds (on the topic,
in ~/plan_grasps requests and in detection replies), broken ground-truth JSON, joint states and
controller results, bad requests, and a bad value for every parameter. Each is answered with a
reason or dropped with a warning, and the node keeps answering afterwards.

A stand-in for affordance_node (a DetectAffordance service on this test's node) returns the
detection replies; a timer publishes the arm's joint states at the ready pose.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
from action_msgs.msg import GoalStatus
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.action import ActionClient
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import String

from msg_adapters.joints import arrays_to_joint_state
from msg_adapters.point_cloud2 import cloud_to_xyz, create_cloud
from voxafford_core.grasping.ik import PANDA_READY_Q
from voxafford_core.robot import PANDA_FINGER_JOINT_NAMES, PANDA_JOINT_NAMES
from voxafford_interfaces.action import Pick as PickAction
from voxafford_interfaces.srv import DetectAffordance, Pick, PlanGrasps
from voxafford_ros.grasp_node import READ_ONLY_PARAMETERS, GraspNode, GraspNodeConfig
from voxafford_ros.parameters import parameter_specs

DETECT = "/fuzz/detect_affordance"
TRUTH = "/fuzz/ground_truth"
NAMES = (*PANDA_JOINT_NAMES, *PANDA_FINGER_JOINT_NAMES)


def box_cloud(center=(0.5, 0.0, 0.0), frame_id: str = "panda_link0") -> PointCloud2:
    """A 4 x 4 x 8 cm box on the table (sides and top, 4 mm apart), all of it masked, with an
    affordance score per point: an object any parallel gripper can take."""
    a = np.arange(-0.02, 0.0201, 0.004)
    u, z = (g.ravel() for g in np.meshgrid(a, np.arange(0.0, 0.0801, 0.004)))
    sides = [np.stack([np.full_like(u, s), u, z], 1) for s in (-0.02, 0.02)]
    sides += [np.stack([u, np.full_like(u, s), z], 1) for s in (-0.02, 0.02)]
    x, y = (g.ravel() for g in np.meshgrid(a, a))
    points = np.concatenate([*sides, np.stack([x, y, np.full_like(x, 0.08)], 1)]) + center
    n = len(points)
    return create_cloud(
        points,
        fields={"affordance": np.full(n, 0.9, np.float32), "mask": np.ones(n, np.uint8)},
        frame_id=frame_id,
    )


def malformed_clouds() -> list[tuple[str, PointCloud2, str]]:
    """``(label, cloud, phrase the refusal must contain)`` for clouds no grasp can come from."""
    good = box_cloud()
    out: list[tuple[str, PointCloud2, str]] = []

    def variant(label: str, phrase: str, **changes) -> None:
        msg = box_cloud()
        for key, value in changes.items():
            setattr(msg, key, value)
        out.append((label, msg, phrase))

    n = good.width
    variant("truncated data", "bytes", data=bytes(good.data)[: len(good.data) // 2])
    variant("zero point_step", "point_step", point_step=0)
    variant("row_step too small", "row_step", row_step=10)
    variant("width beyond the limit", "max_cloud_points", width=5_000_000)
    variant("height and width disagree with the data", "bytes", height=7)
    variant("camera frame", "in frame 'camera_0_optical_frame'")
    out[-1][1].header.frame_id = "camera_0_optical_frame"
    no_mask = create_cloud(np.zeros((n, 3)) + 0.5, frame_id="panda_link0")
    out.append(("no mask field", no_mask, "no 'mask' field"))
    no_z = box_cloud()
    no_z.fields = [f for f in no_z.fields if f.name != "z"]
    out.append(("no z field", no_z, "no field 'z'"))
    twice = box_cloud()
    twice.fields = [*twice.fields, twice.fields[0]]
    out.append(("x twice", twice, "twice"))
    bad_type = box_cloud()
    bad_type.fields = [
        PointField(name=f.name, offset=f.offset, datatype=99, count=1) for f in bad_type.fields
    ]
    out.append(("unknown datatype", bad_type, "datatype"))
    counted = create_cloud(
        np.zeros((n, 3)) + 0.5,
        fields={"mask": np.ones((n, 3), np.uint8)},
        frame_id="panda_link0",
    )
    out.append(("mask with count 3", counted, "one value per point"))
    nan = create_cloud(
        np.full((n, 3), np.nan), fields={"mask": np.ones(n, np.uint8)}, frame_id="panda_link0"
    )
    out.append(("all NaN", nan, "no finite points"))
    far = create_cloud(
        np.full((n, 3), 1e30), fields={"mask": np.ones(n, np.uint8)}, frame_id="panda_link0"
    )
    out.append(("1e30 m away", far, "max_point_distance"))
    empty_mask = create_cloud(
        np.random.default_rng(0).normal(0.5, 0.02, (n, 3)),
        fields={"mask": np.zeros(n, np.uint8)},
        frame_id="panda_link0",
    )
    out.append(("empty mask", empty_mask, "mask is empty"))
    return out


class Rig:
    """grasp_node and a fuzzing node (publishers, clients, the detection stand-in) on one
    executor thread; exceptions that reach the executor are recorded, not lost."""

    def __init__(self, context) -> None:
        import rclpy

        self.node = GraspNode(
            context=context,
            parameter_overrides=[
                Parameter("detect_service", value=DETECT),
                Parameter("ground_truth_topic", value=TRUTH),
                Parameter("detect_timeout_s", value=30.0),
            ],
        )
        self.fuzz = rclpy.create_node("grasp_fuzzer", context=context)
        f = self.fuzz
        self.cloud_pub = f.create_publisher(PointCloud2, "/grasp_node/affordance_cloud", 10)
        self.truth_pub = f.create_publisher(String, TRUTH, 10)
        self.joint_pub = f.create_publisher(JointState, "/joint_states", 10)
        self.result_pub = f.create_publisher(String, "/sim_node/trajectory_result", 10)
        self.gripper_result_pub = f.create_publisher(String, "/sim_node/gripper_result", 10)
        self.plan = f.create_client(PlanGrasps, "/grasp_node/plan_grasps")
        self.pick = f.create_client(Pick, "/grasp_node/pick")
        self.pick_action = ActionClient(f, PickAction, "/grasp_node/pick")
        self.set_params = f.create_client(SetParameters, "/grasp_node/set_parameters")
        self.get_params = f.create_client(GetParameters, "/grasp_node/get_parameters")
        self.detections: list[DetectAffordance.Response] = []
        self.hold_detection = threading.Event()  # set: detections wait for release
        self.release = threading.Event()
        f.create_service(
            DetectAffordance, DETECT, self._on_detect, callback_group=ReentrantCallbackGroup()
        )
        self.publish_joints = True
        ready = arrays_to_joint_state(NAMES, np.array([*PANDA_READY_Q, 0.04, 0.04]))
        f.create_timer(0.05, lambda: self.publish_joints and self.joint_pub.publish(ready))
        self.executor = MultiThreadedExecutor(num_threads=8, context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(f)
        self.errors: list[BaseException] = []
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        for client in (self.plan, self.pick, self.set_params, self.get_params):
            assert client.wait_for_service(timeout_sec=20.0), client.srv_name
        assert self.pick_action.wait_for_server(timeout_sec=20.0)
        assert self.node.arm.wait_for_state(20.0)

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except BaseException as exc:  # the node must not get here
            self.errors.append(exc)

    def _on_detect(self, request, response):
        if self.hold_detection.is_set():
            self.release.wait(30.0)
        if self.detections:
            return self.detections.pop(0)
        response.success, response.message = False, "no detection queued"
        return response

    def wait(self, future, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done(), "no answer"
        return future.result()

    def plan_grasps(self, **fields) -> PlanGrasps.Response:
        return self.wait(self.plan.call_async(PlanGrasps.Request(**fields)))

    def pick_goal(self, query: str) -> tuple[int, PickAction.Result]:
        handle = self.wait(self.pick_action.send_goal_async(PickAction.Goal(query=query)))
        assert handle.accepted
        result = self.wait(handle.get_result_async())
        return result.status, result.result

    def alive(self) -> None:
        """The node still plans a good cloud, and nothing has reached the executor."""
        reply = self.plan_grasps(cloud=box_cloud(), count=2)
        assert reply.success, reply.message
        assert len(reply.grasps) == 2
        assert not self.errors, self.errors
        assert self._thread.is_alive()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=5)
        self.pick_action.destroy()
        self.node.destroy_node()
        self.fuzz.destroy_node()


@pytest.fixture(scope="module")
def rig() -> Iterator[Rig]:
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    r = Rig(context)
    try:
        yield r
    finally:
        r.close()
        context.try_shutdown()


def test_plans_ranked_grasps_on_a_good_cloud(rig) -> None:
    reply = rig.plan_grasps(cloud=box_cloud(), count=3)
    assert reply.success, reply.message
    assert len(reply.grasps) == 3 and reply.num_candidates >= 3
    scores = [g.score for g in reply.grasps]
    assert scores == sorted(scores, reverse=True)
    for g in reply.grasps:
        assert g.pose.header.frame_id == "panda_link0"
        p = g.pose.pose.position
        assert abs(p.x - 0.5) < 0.05 and abs(p.y) < 0.05 and -0.01 < p.z < 0.1
        assert 0.035 < g.width < 0.058  # 4 cm across its faces, 5.7 cm across its corners
        assert g.ik_ok and g.limits_ok, g.message
        assert len(g.joint_positions) == 7
    assert {t.stage for t in reply.timings} == {"plan", "total"}


@pytest.mark.parametrize(
    ("label", "cloud", "phrase"), malformed_clouds(), ids=[c[0] for c in malformed_clouds()]
)
def test_malformed_cloud_in_a_request_gets_a_reason(rig, label, cloud, phrase) -> None:
    reply = rig.plan_grasps(cloud=cloud)
    assert not reply.success, label
    assert phrase in reply.message, reply.message
    assert not reply.grasps


def test_malformed_clouds_on_the_topic_and_in_detections(rig) -> None:
    for _, cloud, _ in malformed_clouds():
        rig.cloud_pub.publish(cloud)
        time.sleep(0.02)
    rig.cloud_pub.publish(PointCloud2())
    # The same clouds as affordance_node's replies: a pick stops at planning with the reason,
    # ~/plan_grasps with a query too; nothing moves.
    for label, cloud, phrase in malformed_clouds()[:6]:
        rig.detections.append(
            DetectAffordance.Response(success=True, message="ok", cloud=cloud, num_masked=10)
        )
        status, result = rig.pick_goal("grasp the box")
        assert status == GoalStatus.STATUS_ABORTED, label
        assert result.stage == "planning" and phrase in result.message, result.message
        assert not result.canceled
        rig.detections.append(
            DetectAffordance.Response(success=True, message="ok", cloud=cloud, num_masked=10)
        )
        reply = rig.plan_grasps(query="grasp the box")
        assert not reply.success and phrase in reply.message, reply.message
    rig.alive()


def test_bad_requests_get_reasons(rig) -> None:
    for fields, phrase in [
        ({}, "give a query"),
        ({"query": "   "}, "give a query"),
        ({"query": "grasp the box", "cloud": box_cloud()}, "not both"),
        ({"cloud": box_cloud(), "count": 101}, "at most 100"),
        ({"query": "grasp the box"}, "detection failed: no detection queued"),
    ]:
        reply = rig.plan_grasps(**fields)
        assert not reply.success and phrase in reply.message, (fields, reply.message)
    status, result = rig.pick_goal("")
    assert status == GoalStatus.STATUS_ABORTED and "query is empty" in result.message
    assert result.stage == "detecting"
    status, result = rig.pick_goal("grasp the box")
    assert status == GoalStatus.STATUS_ABORTED and "detection failed" in result.message
    rig.detections.append(DetectAffordance.Response(success=True, message="none", num_masked=0))
    reply = rig.wait(rig.pick.call_async(Pick.Request(query="grasp the box")))
    assert not reply.success and "nothing on the object affords" in reply.message
    assert reply.stage == "detecting"
    rig.alive()


def test_an_empty_mask_counts_the_points_at_the_fallback_threshold(rig) -> None:
    """grasp_node counts the points of an empty mask's cloud that reach its planner's lowest
    fallback threshold (0.3): PickTask plans on those (tested with the task); with none, the
    pick stops at detecting."""
    box = box_cloud()
    n = box.width * box.height
    for score, expected in ((0.35, n), (0.1, 0)):
        cloud = create_cloud(
            cloud_to_xyz(box, copy=True),
            fields={"affordance": np.full(n, score, np.float32), "mask": np.zeros(n, np.uint8)},
            frame_id="panda_link0",
        )
        reply = DetectAffordance.Response(success=True, message="0 of n", num_masked=0, cloud=cloud)
        rig.detections.append(reply)
        detection = rig.node._detect_mask("grasp the box", "")
        assert detection.num_masked == 0 and detection.fallback_threshold == pytest.approx(0.3)
        assert detection.fallback_points == expected
    rig.detections.append(reply)
    result = rig.wait(rig.pick.call_async(Pick.Request(query="grasp the box")))
    assert not result.success and "nothing on the object affords" in result.message
    assert result.stage == "detecting"
    rig.alive()


def test_broken_json_joint_states_and_results_are_dropped(rig) -> None:
    rig.truth_pub.publish(String(data='{"held": false, "lifted": false}'))
    deadline = time.monotonic() + 10
    while rig.node._truth.latest is None and time.monotonic() < deadline:
        time.sleep(0.02)
    good = rig.node._truth.latest
    assert good == {"held": False, "lifted": False}
    for text in ["", "not json", "[1, 2]", "null", '{"held": ', "\x7f" * 1000, "7"]:
        for pub in (rig.truth_pub, rig.result_pub, rig.gripper_result_pub):
            pub.publish(String(data=text))
    rig.publish_joints = False
    time.sleep(0.2)
    q_before = rig.node.arm.joint_positions()
    nan = [math.nan] * 9
    for state in [
        JointState(name=["a", "b"], position=[0.0, 1.0]),
        JointState(name=list(NAMES), position=[0.0]),
        JointState(name=list(NAMES), position=nan),
        JointState(name=list(NAMES), position=[0.0] * 9, velocity=[0.0] * 3),
        JointState(),
    ]:
        rig.joint_pub.publish(state)
    time.sleep(0.5)
    np.testing.assert_array_equal(rig.node.arm.joint_positions(), q_before)
    assert rig.node._truth.latest == good
    rig.publish_joints = True
    rig.alive()


def _bad_value(name: str, ptype: Parameter.Type) -> ParameterValue:
    if name in READ_ONLY_PARAMETERS:
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="/elsewhere")
    strings = {
        "base_frame": "",
        "planner.ik.urdf_path": "/nonexistent/panda.urdf",
        "planner.ik.tip_frame": "no_such_frame",
    }
    if ptype == Parameter.Type.STRING:
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=strings[name])
    if ptype == Parameter.Type.DOUBLE:
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=math.nan)
    if ptype == Parameter.Type.INTEGER:
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=-(10**9))
    if ptype == Parameter.Type.BOOL:
        # No value of a bool's own type is bad: one of another type must be refused.
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="sometimes")
    if ptype == Parameter.Type.DOUBLE_ARRAY:
        return ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[math.nan]
        )
    raise AssertionError(f"no bad value for {name} ({ptype})")


def test_every_parameter_refuses_a_bad_value_and_keeps_the_old_one(rig) -> None:
    specs = parameter_specs(GraspNodeConfig)
    names = [s.name for s in specs]
    before = rig.wait(rig.get_params.call_async(GetParameters.Request(names=names))).values
    refusals = {}
    for spec in specs:
        request = SetParameters.Request(
            parameters=[ParameterMsg(name=spec.name, value=_bad_value(spec.name, spec.ptype))]
        )
        (result,) = rig.wait(rig.set_params.call_async(request)).results
        assert not result.successful, f"{spec.name} accepted a bad value"
        assert result.reason, spec.name
        refusals[spec.name] = result.reason
    # A value of the wrong type is refused by ROS itself.
    wrong = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="fast")
    request = SetParameters.Request(
        parameters=[ParameterMsg(name="planner.lift_height", value=wrong)]
    )
    (result,) = rig.wait(rig.set_params.call_async(request)).results
    assert not result.successful and result.reason
    after = rig.wait(rig.get_params.call_async(GetParameters.Request(names=names))).values

    def values(msgs) -> list:
        return [
            Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
            for n, v in zip(names, msgs)
        ]

    assert values(after) == values(before)
    assert "read-only" in refusals["detect_service"]
    assert "must be > 0" in refusals["detect_timeout_s"]
    assert "finite" in refusals["planner.candidates.table_z"]
    assert "panda.urdf" in refusals["planner.ik.urdf_path"]
    assert "no frame 'no_such_frame'" in refusals["planner.ik.tip_frame"]
    assert "normal_max_nn" in refusals["planner.candidates.normal_max_nn"]
    assert rig.node.config == GraspNodeConfig(
        detect_service=DETECT, ground_truth_topic=TRUTH, detect_timeout_s=30.0
    )
    rig.alive()


def test_good_changes_take_effect_live(rig) -> None:
    def set_value(name: str, value) -> bool:
        msg = Parameter(name, value=value).to_parameter_msg()
        request = SetParameters.Request(parameters=[msg])
        return rig.wait(rig.set_params.call_async(request)).results[0].successful

    try:
        assert set_value("plan_grasps_count", 2)
        assert len(rig.plan_grasps(cloud=box_cloud()).grasps) == 2
        # A planner change builds a new planner: the box moved out of reach fails IK with it.
        assert set_value("planner.ik.restarts", 0)
        assert rig.node.planner.config.ik.restarts == 0
        reply = rig.plan_grasps(cloud=box_cloud(center=(1.4, 0.0, 0.0)))
        assert reply.success and reply.grasps, reply.message
        assert not any(g.ik_ok or g.limits_ok for g in reply.grasps)
        assert all("IK did not converge" in g.message for g in reply.grasps)
    finally:
        assert set_value("plan_grasps_count", 5)
        assert set_value("planner.ik.restarts", 10)
    rig.alive()


def test_cancel_while_detecting_sends_nothing(rig) -> None:
    rig.hold_detection.set()
    rig.release.clear()
    try:
        feedback: list[PickAction.Feedback] = []
        handle = rig.wait(
            rig.pick_action.send_goal_async(
                PickAction.Goal(query="grasp the box"),
                feedback_callback=lambda m: feedback.append(m.feedback),
            )
        )
        deadline = time.monotonic() + 30
        while not feedback and time.monotonic() < deadline:
            time.sleep(0.02)
        assert feedback and feedback[0].stage == "detecting"
        assert rig.wait(handle.cancel_goal_async()).goals_canceling
        result = rig.wait(handle.get_result_async())
    finally:
        rig.hold_detection.clear()
        rig.release.set()
    assert result.status == GoalStatus.STATUS_CANCELED
    assert result.result.canceled and result.result.stage == "detecting"
    assert "nothing was sent to the arm" in result.result.message
    assert [f.stage for f in feedback] == ["detecting"]
    rig.alive()


def test_a_failed_pick_after_a_good_one_is_reported(rig, monkeypatch) -> None:
    """Picks that alternate between success and failure are each answered: the outcome is
    logged at its own severity without ending the node."""
    from voxafford_core.grasping.task import PickReport

    outcomes = iter([True, False, True])

    def fake_run(query, object_name, **_kw) -> PickReport:
        success = next(outcomes)
        return PickReport(success, "lifted" if success else "nothing in the gripper")

    monkeypatch.setattr(rig.node.task, "run", fake_run)
    reports = [rig.node.run_pick("grasp the box") for _ in range(3)]
    assert [r.success for r in reports] == [True, False, True]
    assert [r.message for r in reports] == ["lifted", "nothing in the gripper", "lifted"]
    rig.alive()


def test_the_detection_obstacles_keep_the_hand_off_other_objects(rig) -> None:
    def plan(obstacles: PointCloud2 | None) -> PlanGrasps.Response:
        fields = {} if obstacles is None else {"obstacles": obstacles}
        rig.detections.append(
            DetectAffordance.Response(
                success=True, message="ok", cloud=box_cloud(), num_masked=10, **fields
            )
        )
        return rig.plan_grasps(query="grasp the box", count=100)

    alone = plan(None)
    assert alone.success, alone.message
    # A shell of points 3 mm around the box and above it: no hand fits in, so nothing is left.
    shell = cloud_to_xyz(box_cloud()).astype(np.float64)
    shell = np.concatenate(
        [
            shell + d
            for d in ([0.003, 0, 0], [-0.003, 0, 0], [0, 0.003, 0], [0, -0.003, 0], [0, 0, 0.003])
        ]
    )
    outside = np.abs(shell - [0.5, 0.0, 0.04]) > [0.0205, 0.0205, 0.0405]
    shell = shell[outside.any(axis=1)]
    boxed = plan(create_cloud(shell.astype(np.float32), frame_id="panda_link0"))
    assert not boxed.success and "touching another object" in boxed.message, boxed.message
    bad = plan(create_cloud(cloud_to_xyz(box_cloud()), frame_id="camera_1"))
    assert not bad.success and "obstacle cloud is in frame 'camera_1'" in bad.message
    rig.alive()


def test_a_trajectory_the_arm_stops_short_of_is_reported_as_blocked(rig) -> None:
    """The controller says it finished, but the joints stay where they were (the hand pressed
    against something): the motion fails and says by how much the arm fell short, not that it
    ran out of time."""
    from voxafford_core.grasping.trajectory import TrajectoryConfig, plan_segment
    from voxafford_ros.ros_arm import RosArm, RosArmConfig

    config = RosArmConfig(
        trajectory_topic="/blocked_arm/trajectory", result_topic="/blocked_arm/result"
    )
    arm = RosArm(rig.fuzz, config, callback_group=ReentrantCallbackGroup())
    results = rig.fuzz.create_publisher(String, config.result_topic, 10)
    assert arm.wait_for_state(10.0)
    start = arm.joint_positions()
    goal = start + np.array([0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0])
    trajectory = plan_segment(start, goal, TrajectoryConfig())

    def report_success() -> None:
        time.sleep(0.5)
        results.publish(String(data='{"success": true, "message": "executed"}'))

    threading.Thread(target=report_success, daemon=True).start()
    result = arm.execute(trajectory)
    assert not result.success
    assert "stopped 0.050 rad from its end" in result.message, result.message
    assert "within" not in result.message
    rig.alive()
