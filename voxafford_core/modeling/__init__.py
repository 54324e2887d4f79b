"""The VoxAfford model, one module per paper component."""

from voxafford_core.modeling.config import VoxAffordConfig
from voxafford_core.modeling.language_model import DEFAULT_ANSWER, default_answer
from voxafford_core.modeling.voxafford import SceneEncoding, VoxAfford, VoxAffordOutput

__all__ = [
    "DEFAULT_ANSWER",
    "SceneEncoding",
    "VoxAfford",
    "VoxAffordConfig",
    "VoxAffordOutput",
    "default_answer",
]
