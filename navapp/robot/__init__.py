"""navapp.robot: the BRP robot protocol, a needle-guide robot model, both ends of the link.

- :mod:`navapp.robot.protocol`: workphases, the transition table, codes, query ids.
- :mod:`navapp.robot.kinematics`: :class:`NeedleGuideKinematics` (base x/y, pitch/yaw,
  insertion), workspace and speed limits, reachability, motion paths.
- :mod:`navapp.robot.virtual_robot`: :class:`VirtualRobot`, the robot side on an
  OpenIGTLink server (``navapp sim-robot``).
- :mod:`navapp.robot.link`: :class:`RobotLink`, the navigation side; every request
  returns a :class:`CommandOutcome`.
"""

from navapp.robot.kinematics import JointState, NeedleGuideKinematics, SpeedLimits, WorkspaceLimits
from navapp.robot.link import CommandOutcome, LinkLogEntry, Outcome, RobotLink, RobotPosition
from navapp.robot.protocol import Code, Workphase
from navapp.robot.virtual_robot import NeedleState, RobotSnapshot, VirtualRobot

__all__ = [
    "Code",
    "CommandOutcome",
    "JointState",
    "LinkLogEntry",
    "NeedleGuideKinematics",
    "NeedleState",
    "Outcome",
    "RobotLink",
    "RobotPosition",
    "RobotSnapshot",
    "SpeedLimits",
    "VirtualRobot",
    "Workphase",
    "WorkspaceLimits",
]
