"""Perception front end: fused depth clouds -> the target object's points (no ROS).

``PerceptionPipeline(config, calibration).process(clouds)`` does the work; ``ApproximateTimeSync``
pairs the cameras' clouds in time; ``load_calibration`` / ``save_calibration`` read and write the
camera extrinsics. ``synthetic.render_scene`` renders a tabletop scene for tests and benchmarks.
"""

from voxafford_core.perception.calibration import (
    Calibration,
    CameraExtrinsics,
    calibration_from_dict,
    calibration_to_dict,
    load_calibration,
    save_calibration,
)
from voxafford_core.perception.config import PerceptionConfig
from voxafford_core.perception.errors import (
    CalibrationError,
    CloudError,
    PerceptionError,
    UnknownFrameError,
)
from voxafford_core.perception.pipeline import PerceptionPipeline, PerceptionResult
from voxafford_core.perception.stages import choose_target, transfer_scores
from voxafford_core.perception.sync import ApproximateTimeSync, LatestSet

__all__ = [
    "ApproximateTimeSync",
    "Calibration",
    "CalibrationError",
    "CameraExtrinsics",
    "CloudError",
    "LatestSet",
    "PerceptionConfig",
    "PerceptionError",
    "PerceptionPipeline",
    "PerceptionResult",
    "UnknownFrameError",
    "calibration_from_dict",
    "calibration_to_dict",
    "choose_target",
    "load_calibration",
    "save_calibration",
    "transfer_scores",
]
