"""Small simulation configurations for tests: TinyRenderer at 320x288."""

from sim.cameras import CameraConfig, CameraRigConfig
from sim.world import SimWorldConfig


def small_world_config(**kwargs) -> SimWorldConfig:
    options = {"renderer": "tiny"}
    options.update(kwargs)
    rig = CameraRigConfig(camera=CameraConfig().scaled(320, 288))
    return SimWorldConfig(cameras=rig, **options)
