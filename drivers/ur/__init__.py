"""Universal Robots e-Series over RTDE (ur_rtde): the robot driver and its kinematics.

- :mod:`drivers.ur.driver`: :class:`URRobot` (implements :class:`drivers.base.Robot`),
  events and :func:`make_ur_robot_from_config`; the class is put together from
  :mod:`drivers.ur.readings` (the reader thread, the getters), :mod:`drivers.ur.connection`
  (connect, the interface processes, the command worker, disconnect, the watchdog and
  reconnection) and :mod:`drivers.ur.motion` (moves, stop, recovery, the speed slider);
  :mod:`drivers.ur.config`: :class:`URRobotConfig`.
- :mod:`drivers.ur.client`, :mod:`drivers.ur.remote`: ur_rtde's interfaces, each in a process
  of its own.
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
