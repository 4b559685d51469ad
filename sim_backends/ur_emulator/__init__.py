"""A UR e-Series controller emulator that the real ur_rtde client talks to over loopback.

There is no URSim here, so this stands in for the controller: RTDE v2 on port 30004, the
dashboard subset on 29999, a script sink on 30003 with ur_rtde's control script emulated at
its register level, and a JSON control channel for fault injection. The robot inside is the
simulated cell's (:mod:`sim_backends.cell`): same motion law, same safety function, same
operator model, stepped in real time at the RTDE rate.

It must run in its own process (ur_rtde's constructors hold the GIL, so an in-process server
deadlocks): start it with ``hrc-cell emulator --host 127.0.0.2`` or, from Python, with
:class:`sim_backends.ur_emulator.process.EmulatorProcess`.

Modules: ``protocol`` (framing and types), ``controller`` (the controller model, no sockets),
``server`` (sockets and the real-time loop), ``process`` (launch and control-channel client),
``cli`` (the command).
"""

from sim_backends.ur_emulator.human import EmulatedHuman
from sim_backends.ur_emulator.process import EmulatorControl, EmulatorError, EmulatorProcess

__all__ = ["EmulatedHuman", "EmulatorControl", "EmulatorError", "EmulatorProcess"]
