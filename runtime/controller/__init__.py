"""The cell controller: the state machine that runs the cell on site.

- :mod:`runtime.controller.machine`: the python-statemachine machine (states, transitions).
- :mod:`runtime.controller.core`: :class:`CellController`, its guards, actions and the tick.
- :mod:`runtime.controller.planner`: decisions off the tick (worker thread in real time).
- :mod:`runtime.controller.loop`: the tick loop (real time on hardware, virtual in the sim).
- :mod:`runtime.controller.settings`: the station file (HMI, buttons, timeouts, links).
"""

from runtime.controller.core import CellController, ControllerError, FallbackPolicy, TaskSummary
from runtime.controller.loop import LoopResult, run_loop
from runtime.controller.machine import ACTIVE_STATES, RECORDING_STATES, CellMachine
from runtime.controller.settings import ControllerSettings, StationConfig, load_station

__all__ = ["ACTIVE_STATES", "RECORDING_STATES", "CellController", "CellMachine",
           "ControllerError", "ControllerSettings", "FallbackPolicy", "LoopResult",
           "StationConfig", "TaskSummary", "load_station", "run_loop"]
