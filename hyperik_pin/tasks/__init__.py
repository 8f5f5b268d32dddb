"""Tasks: each maps the tick's kinematics to matrices, knowing nothing of priorities."""

from .activation import cosine_activation, binary_activation
from .joint_limits import JointLimitTask, JointVelocityBounds
from .obstacle_avoidance import ObstacleAvoidanceTask
from .pose import PoseTask, PoseError

__all__ = [
    "JointLimitTask",
    "JointVelocityBounds",
    "ObstacleAvoidanceTask",
    "PoseError",
    "PoseTask",
    "binary_activation",
    "cosine_activation",
]
