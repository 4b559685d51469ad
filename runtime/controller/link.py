"""What the controller makes of a motion the robot driver refused or ended because of the link.

The UR driver refuses to start a motion while its newest reading is stale, and fails the
running one when the connection is lost. The controller then re-reads the robot: a lost link
is a pause, resumed after ``fresh_s`` of fresh readings. On a loaded machine the tick that
sees the failure can come after the link is fine again (measured: readings 260 ms old for one
tick, fresh 100 ms later), and a motion that failed for the link must still be that pause,
not a fault that needs the operator.
"""

from __future__ import annotations

LINK_REASONS = ("readings are stale", "connection lost")  # drivers/ur/driver.py's wording


def failed_for_the_link(error: BaseException) -> bool:
    """The motion failed or was refused because of the link, not the robot or the task."""
    text = str(error)
    return any(reason in text for reason in LINK_REASONS)
