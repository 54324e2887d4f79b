"""VoxAfford core library: model, data, training, evaluation, perception and grasping.

Nothing in this package imports ROS; ``test/core/test_imports.py`` proves it.
"""

__version__ = "0.1.0"
