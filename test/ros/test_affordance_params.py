"""affordance_node's parameters over DDS: a change is applied fully, or refused with the reason.

The node runs on its own Context; a client on another Context sets parameters through the
node's ``~/set_parameters`` services, as ``ros2 param set`` does. Every bad value is refused with
a reason, the parameter keeps its value, the loaded model stays, and the node still answers
``~/detect_affordance``. The parameters that can change take effect at once.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from node_rig import NodeRig, wait_until
from rclpy.parameter import Parameter

from msg_adapters.point_cloud2 import create_cloud, pack_rgb
from voxafford_core.perception.calibration import Calibration, save_calibration
from voxafford_core.perception.synthetic import LABEL_BACKGROUND, render_scene
from voxafford_core.predictor import AffordancePredictor
from voxafford_ros.affordance_node import AffordanceNode


@pytest.fixture(scope="module")
def scene():
    return render_scene(width=240, height=216, seed=1)


@pytest.fixture(scope="module")
def predictor():
    return AffordancePredictor.from_preset("tiny", seed=0)


@pytest.fixture(scope="module")
def rig(scene, predictor):
    # preset tiny: what the injected predictor is, so a change that rebuilds the model is quick.
    r = NodeRig(scene, predictor, overrides=[Parameter("preset", value="tiny")])
    r.wait_for_clouds()
    yield r
    r.close()


@pytest.fixture
def fresh_rig(scene, predictor):
    r = NodeRig(scene, predictor, overrides=[Parameter("preset", value="tiny")])
    r.wait_for_clouds()
    yield r
    r.close()


def _write(path, text: str) -> str:
    path.write_text(text)
    return str(path)


# The project's torch is a CPU build; where CUDA works, cuda:0 is a good value.
NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="this torch has CUDA")

BAD_VALUES = [
    # (parameter, bad value, words the refusal's reason contains)
    ("preset", "bogus", ["preset", "unknown preset 'bogus'"]),
    pytest.param(
        "device", "cuda:0", ["device='cuda:0'", "CUDA"], marks=NO_CUDA, id="device='cuda:0'"
    ),
    ("device", "warp-drive", ["device='warp-drive'", "device"]),
    ("dtype", "float64", ["dtype must be one of"]),
    ("checkpoint", "/nonexistent/dir", ["both set"]),  # the preset would ignore it
    ("perception.base_frame", "world", ["'world'", "'panda_link0'"]),
    ("perception.base_frame", "", ["base_frame must be a non-empty"]),
    ("perception.calibration_file", "/nonexistent/cameras.yaml", ["does not exist"]),
    ("perception.voxel_size", -0.1, ["voxel_size must be in"]),
    ("perception.voxel_size", "big", ["type"]),  # refused by ROS: the parameter is a double
    ("perception.workspace_min", [0.9, 0.0, 0.0], ["workspace_min must be below"]),
    ("perception.sync_slop_s", 0.0, ["sync_slop_s must be > 0"]),
    ("perception.sync_queue_size", 0, ["sync_queue_size must be in [1, 1000]"]),
    ("perception.max_cloud_age_s", -1.0, ["max_cloud_age_s must be > 0"]),
    ("perception.colour_distance", 2.0, ["colour_distance must be in"]),
    ("samplings", 0, ["samplings must be >= 1"]),
    ("cloud_topics", ["/other/points"], ["read-only"]),
    ("use_tf", False, ["read-only"]),
]


@pytest.mark.parametrize(
    ("name", "value", "words"),
    BAD_VALUES,
    ids=[None if hasattr(c, "marks") else f"{c[0]}={c[1]!r}" for c in BAD_VALUES],
)
def test_bad_value_is_refused_and_the_node_still_answers(rig, name, value, words) -> None:
    before = rig.get(name)
    model = rig.node.detector.predictor.model
    result = rig.set(name, value)
    assert not result.successful, f"{name}:={value!r} was accepted"
    for word in words:
        assert word in result.reason, result.reason
    assert rig.get(name) == before
    assert rig.node.detector.predictor.model is model  # the loaded model stays
    reply = rig.detect()
    assert reply.success, reply.message


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("cameras: [1, 2\n", ["cannot read calibration file"]),
        ("base_frame: panda_link0\ncameras: 7\n", ["cameras"]),
    ],
    ids=["not yaml", "bad schema"],
)
def test_calibration_file_that_does_not_load_is_refused(rig, tmp_path, text, words) -> None:
    calibration = rig.node.detector.pipeline.calibration
    result = rig.set("perception.calibration_file", _write(tmp_path / "bad.yaml", text))
    assert not result.successful
    for word in words:
        assert word in result.reason, result.reason
    assert rig.get("perception.calibration_file") == ""
    assert rig.node.detector.pipeline.calibration is calibration
    assert rig.detect().success


def test_calibration_in_another_base_frame_is_refused(rig, scene, tmp_path) -> None:
    save_calibration(Calibration("world", scene.calibration.cameras), tmp_path / "world.yaml")
    result = rig.set("perception.calibration_file", str(tmp_path / "world.yaml"))
    assert not result.successful
    assert "expressed in frame 'world'" in result.reason and "'panda_link0'" in result.reason
    assert rig.node.detector.pipeline.calibration.base_frame == "panda_link0"
    assert rig.detect().success


def test_a_refused_set_of_several_changes_nothing(rig) -> None:
    # Atomically: the checkpoint would be used (preset cleared), but it does not exist.
    result = rig.set_atomically(
        {"preset": "", "checkpoint": "/nonexistent/dir", "perception.voxel_size": 0.006}
    )
    assert not result.successful and "no VoxAfford checkpoint at /nonexistent/dir" in result.reason
    assert rig.get("preset") == "tiny" and rig.get("checkpoint") == ""
    assert rig.get("perception.voxel_size") == 0.005
    assert rig.node.detector.pipeline.config.voxel_size == 0.005
    assert rig.detect().success


def test_max_cloud_age_takes_effect_live(fresh_rig) -> None:
    rig = fresh_rig
    assert rig.set("perception.max_cloud_age_s", 0.001).successful
    assert rig.node.sync.max_age_ns == 1_000_000
    reply = rig.detect()  # the cameras send every 0.1 s: their clouds are older than 1 ms
    assert not reply.success and "no fresh cloud" in reply.message
    assert rig.set("perception.max_cloud_age_s", 1.0).successful
    reply = rig.detect()
    assert reply.success and "stale" not in reply.message, reply.message


def test_coloured_clouds_reach_perception_and_colour_distance_takes_effect(
    fresh_rig, scene
) -> None:
    rig = fresh_rig
    table, other = np.array([191, 140, 89]), np.array([40, 90, 200])
    for i in range(3):
        frame = f"camera_{i}_depth_optical_frame"
        rgb = np.where((scene.labels[frame] == LABEL_BACKGROUND)[:, None], table, other)
        rig.msgs[i] = create_cloud(
            scene.clouds[frame], frame_id=frame, fields={"rgb": pack_rgb(rgb.astype(np.uint8))}
        )
    answers = []

    def answered(check) -> bool:
        answers.append(rig.node.detect("grasp the mug by its handle"))
        return check(answers[-1])

    # Until the coloured clouds have replaced the plain ones at the node.
    assert wait_until(lambda: answered(lambda d: d.perception.table_colour is not None), 10.0)
    coloured = answers[-1]
    assert coloured.success, coloured.message
    perception = coloured.perception
    np.testing.assert_array_equal(perception.table_colour, table)
    assert perception.colour_voxels > 0  # the objects' bottom layers, which depth took for table
    assert rig.set("perception.colour_distance", 0.0).successful
    plain = rig.node.detect("grasp the mug by its handle")
    assert plain.success and plain.perception.colour_voxels == 0
    assert plain.perception.table_colour is None
    assert len(plain.perception.fused) == len(perception.fused)
    # A field named rgb that is not a packed colour: the points alone, with a warning.
    assert rig.set("perception.colour_distance", 0.035).successful
    for i in range(3):
        frame = f"camera_{i}_depth_optical_frame"
        wrong = np.zeros(len(scene.clouds[frame]), dtype=np.float64)
        rig.msgs[i] = create_cloud(scene.clouds[frame], frame_id=frame, fields={"rgb": wrong})
    assert wait_until(lambda: answered(lambda d: d.perception.table_colour is None), 10.0)
    odd = answers[-1]
    assert odd.success and odd.perception.colour_voxels == 0, odd.message
    assert any("ignoring the 'rgb' field" in w for w in odd.warnings), odd.warnings


def test_sync_slop_and_queue_take_effect_live(fresh_rig) -> None:
    rig = fresh_rig
    node = rig.node
    # The cameras' stamps 60 ms apart: a 120 ms spread, more than the default 50 ms slop.
    rig.offsets_ns = {0: 0, 1: -60_000_000, 2: -120_000_000}
    rig.wait_for_clouds()
    assert wait_until(lambda: node.sync.stale_inputs(node.get_clock().now().nanoseconds) == [])
    node.sync.reset()
    rig.wait_for_clouds()
    assert not node.sync.latest(node.get_clock().now().nanoseconds).synchronised
    assert rig.set("perception.sync_slop_s", 0.2).successful
    assert node.sync.slop_ns == 200_000_000

    def synchronised() -> bool:
        return node.sync.latest(node.get_clock().now().nanoseconds).synchronised

    assert wait_until(synchronised, 10.0), "no synchronised set with a 200 ms slop"
    assert rig.set("perception.sync_queue_size", 3).successful
    assert node.sync.queue_size == 3
    assert all(len(q) <= 3 for q in node.sync._queues)
    assert rig.detect().success


def test_calibration_file_takes_effect_live(fresh_rig, scene, tmp_path) -> None:
    rig = fresh_rig
    two = Calibration("panda_link0", scene.calibration.cameras[:2])
    save_calibration(two, tmp_path / "two.yaml")
    save_calibration(scene.calibration, tmp_path / "three.yaml")
    assert rig.set("perception.calibration_file", str(tmp_path / "two.yaml")).successful
    assert rig.node.detector.pipeline.calibration.frame_ids == two.frame_ids
    reply = rig.detect()  # camera 2 is no longer calibrated
    assert not reply.success and "no calibration for frame 'camera_2_depth_optical_frame'" in (
        reply.message
    )
    assert rig.set("perception.calibration_file", str(tmp_path / "three.yaml")).successful
    assert rig.get("perception.calibration_file") == str(tmp_path / "three.yaml")
    assert rig.detect().success


def test_base_frame_changes_with_its_calibration(fresh_rig, scene, tmp_path) -> None:
    rig = fresh_rig
    world = Calibration("world", scene.calibration.cameras)
    save_calibration(world, tmp_path / "world.yaml")
    result = rig.set_atomically(
        {
            "perception.base_frame": "world",
            "perception.calibration_file": str(tmp_path / "world.yaml"),
        }
    )
    assert result.successful, result.reason
    reply = rig.detect()
    assert reply.success, reply.message
    assert reply.cloud.header.frame_id == "world"


def test_a_model_change_that_works_replaces_the_model(fresh_rig) -> None:
    rig = fresh_rig
    model = rig.node.detector.predictor.model
    assert rig.set("dtype", "bfloat16").successful
    predictor = rig.node.detector.predictor
    assert predictor.model is not model and str(predictor.dtype) == "torch.bfloat16"
    assert rig.detect().success


@NO_CUDA
def test_a_bad_start_up_value_stops_with_a_message(ros_context) -> None:
    # The runner turns these (ValueError, RuntimeError) into a fatal log and exit code 1.
    with pytest.raises(RuntimeError, match=r"device='cuda:0'.*CUDA"):
        AffordanceNode(
            context=ros_context,
            parameter_overrides=[
                Parameter("preset", value="tiny"),
                Parameter("device", value="cuda:0"),
            ],
        )
    with pytest.raises(ValueError, match="unknown preset 'bogus'"):
        AffordanceNode(
            context=ros_context, parameter_overrides=[Parameter("preset", value="bogus")]
        )
