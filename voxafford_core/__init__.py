"""VoxAfford core library: model, data, training, evaluation, perception and grasping.

Nothing in this package imports ROS; ``test/core/test_imports.py`` proves it.
"""

from pathlib import Path

__version__ = "0.1.0"

#: The shipped default model (config.json + model.safetensors); defined here, free of torch,
#: so that ROS clients can check for it without importing the model code.
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "checkpoints" / "small"
