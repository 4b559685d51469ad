"""Universal Robots e-Series over RTDE (ur_rtde): the robot driver and its kinematics.

- :mod:`drivers.ur.driver`: :class:`URRobot` (implements :class:`drivers.base.Robot`),
  :class:`URRobotConfig`, events, the watchdog, and :func:`make_ur_robot_from_config`.
- :mod:`drivers.ur.kinematics`: nominal DH forward kinematics and analytic inverse kinematics.
- :mod:`drivers.ur.errors`: one exception per cause a user can act on.
- :mod:`drivers.ur.wire`: bounded pure-Python probes of the RTDE and dashboard ports.

Importing this package does not import ur_rtde; connecting does.
"""

from drivers.ur.driver import (
    RECIPE,
    ConnectionState,
    URRobot,
    URRobotConfig,
    URRobotEvent,
    make_ur_robot_from_config,
    named_poses_from_robot_config,
)
from drivers.ur.errors import (
    URCommandError,
    URConfigError,
    URConnectionError,
    UREmergencyStopError,
    URError,
    URNotInRemoteControlError,
    URProgramNotRunningError,
    URProtectiveStopError,
    URRobotNotReadyError,
    URStaleDataError,
    URUnknownVariableError,
)

__all__ = [
    "RECIPE", "ConnectionState", "URRobot", "URRobotConfig", "URRobotEvent",
    "make_ur_robot_from_config", "named_poses_from_robot_config", "URCommandError",
    "URConfigError", "URConnectionError", "UREmergencyStopError", "URError",
    "URNotInRemoteControlError", "URProgramNotRunningError", "URProtectiveStopError",
    "URRobotNotReadyError", "URStaleDataError", "URUnknownVariableError",
]
