"""The robot side of embodiment canonicalization: a URDF robot posed by its joints, its mask rendered
in the camera, and the CER posed at its TCP (`RobotConfig` says which robot, gripper and camera)."""

from ved_data.robot.config import RobotConfig, RobotError
from ved_data.robot.description import RobotModel, packaged_urdf
from ved_data.robot.embodiment import RobotEmbodiment, RobotFrame

__all__ = ["RobotConfig", "RobotError", "RobotModel", "packaged_urdf", "RobotEmbodiment", "RobotFrame"]
