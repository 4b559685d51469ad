"""Errors of the UR driver, one class per cause a user can act on.

Every message names the controller (host) and says what to do. All derive from
:class:`drivers.base.DeviceError`, so a caller that only cares that the robot failed can catch
that; the cell controller catches the subclasses to tell the operator what to fix.
"""

from __future__ import annotations

from collections.abc import Sequence

from drivers.base import DeviceError

__all__ = [
    "URCommandError",
    "URConfigError",
    "URConnectionError",
    "UREmergencyStopError",
    "URError",
    "URNotInRemoteControlError",
    "URProgramNotRunningError",
    "URProtectiveStopError",
    "URRobotNotReadyError",
    "URStaleDataError",
    "URUnknownVariableError",
]


class URError(DeviceError):
    """A UR controller problem; ``host`` names the controller."""

    def __init__(self, host: str, message: str) -> None:
        self.host = host
        super().__init__(f"UR controller {host}: {message}")


class URConnectionError(URError):
    """The controller cannot be reached, refuses the connection, or stopped sending data."""


class URNotInRemoteControlError(URError):
    """The teach pendant is in local control: the controller ignores remote programs."""


class URProgramNotRunningError(URError):
    """The control program (ur_rtde's script) is not running on the controller."""


class URProtectiveStopError(URError):
    """The robot is in a protective stop."""


class UREmergencyStopError(URError):
    """An emergency stop is active (or was, and the arm is still powered off)."""


class URRobotNotReadyError(URError):
    """The arm is not powered on with its brakes released (robot mode is not RUNNING)."""


class URUnknownVariableError(URError):
    """The controller does not know an RTDE variable the driver asked for (older PolyScope,
    or a name it rejects)."""

    def __init__(self, host: str, variables: Sequence[str], detail: str = "") -> None:
        self.variables = list(variables)
        msg = (f"the controller does not know the RTDE variable(s) {', '.join(self.variables)}"
               f" (PolyScope too old for them, or misspelt)")
        super().__init__(host, msg + (f"; {detail}" if detail else ""))


class URStaleDataError(URError):
    """The newest reading is older than the configured limit."""


class URCommandError(URError):
    """The controller refused or did not acknowledge a command."""


class URConfigError(URError, ValueError):
    """A driver setting is invalid; the message names the field."""

    def __init__(self, source: str, field: str, message: str) -> None:
        self.source, self.field = source, field
        DeviceError.__init__(self, f"{source}: {field}: {message}")
        self.host = ""
