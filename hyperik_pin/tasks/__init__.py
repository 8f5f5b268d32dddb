"""Tasks: each maps the tick's kinematics to matrices, knowing nothing of priorities."""

from .activation import binary_activation, cosine_activation
from .joint_limits import JointLimitTask, JointVelocityBounds
from .obstacle_avoidance import ObstacleAvoidanceTask
from .pose import PoseError, PoseTask

__all__ = [
    "JointLimitTask",
    "JointVelocityBounds",
    "ObstacleAvoidanceTask",
    "PoseError",
    "PoseTask",
    "binary_activation",
    "cosine_activation",
]
