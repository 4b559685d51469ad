"""Sessions: every input stream of a run recorded into one MCAP file, and replayed through the
same interfaces.

A *session* is a directory holding ``session.mcap`` (written with the ``mcap`` library,
chunked, zstd) and, for a camera session, the RealSense recording beside it. The file holds:

- a metadata record ``hrc-cell.session`` first: the format, its version (3) and the
  *manifest* (JSON): the versions of hrc-cell and its libraries, the cell and station config,
  the calibration, the model, the start time, the camera recording's file name, the cell's
  layout (for the scene), and what a replay must know (``scenario``, ``backend``,
  ``realtime``, ``box_replacement``, ``initial_op``, the robot driver's ``robot_extras`` and
  whether it reconnects by itself, and ``session``: how the run was set up, the replay's
  defaults);
- one channel per recorded call kind, ``/calls/<device>.<method>`` (JSON with a JSON schema,
  :mod:`.schemas`): every call the controller made on its devices, in order (the message's
  ``sequence`` is its number in the session), with what it returned (:mod:`.codec`) or the
  error it raised: the clock's ``now_s``, the robot's readings, motion status and commands,
  the tracker's estimates, the buttons' polls, connects and recoveries; and the
  ``controller`` device: the operator commands taken each tick, the policy switch applied at
  a task boundary, and what the tick took from work done off it, when it took it (a
  scheduling decision, a background job's result);
- the channels people look at (:mod:`.views`): ``/cell/scene`` (Foxglove ``SceneUpdate``),
  ``/cell/state``, ``/cell/decision``, ``/cell/model_check``, derived from the controller's
  status snapshot on the writer's thread.

A chunk is written (and the file flushed) every 1 MB of messages or 30 s: a crash loses at
most the chunk being filled, and the reader keeps every complete chunk and says what it set
aside (:mod:`.mcapfile`).

Replay is strict (:mod:`.replay`): every call must be the next one recorded (same device,
method and, for a command, the same arguments); the first call that differs raises
:class:`StreamDivergence` naming the file, the call's number and both calls. So a replay with
the recorded policy and seed reproduces the session, and a replay with another model stops
where that model first decides otherwise. The replay runs the tick loop as it was recorded
(real time or virtual time) but as fast as the CPU allows, since the clock is the recorded
one. A scheduling decision is taken at the tick the recording took it (the replay waits for
the policy if it is slower here, and holds its result if it is faster), and it must choose the
recorded box. An anytime policy (Monte Carlo) is given the rollout count the live decision
reached instead of its time budget (``DecisionContext.budget_rollouts``). A background job (a
recovery or a reconnect) is replayed where its device call was recorded, and its result is
given at the tick that took it live. A shadow replay (``StreamReplay.shadow``) hands each
decision's context the recorded decision, for a policy that only watches.

Version-2 JSON-lines recordings (``streams.jsonl``) are refused by name and converted by
:func:`.legacy.convert` (``hrc-cell streams DIR --convert``); version 1 ones (before decisions
were recorded) cannot be converted. Nothing here imports ``runtime``.
"""

from drivers.streams.codec import CALLS, JOB_CALLS, ROBOT_EXTRAS
from drivers.streams.errors import RecordedError, StreamDivergence, StreamEnd, StreamError
from drivers.streams.mcapfile import FILE, FORMAT, VERSION, read_manifest, read_session, resolve
from drivers.streams.replay import LEGACY_FILE, StreamReplay, check_camera, read_meta
from drivers.streams.writer import StreamWriter, robot_extras, robot_meta, tap

__all__ = [
    "CALLS", "FILE", "FORMAT", "JOB_CALLS", "LEGACY_FILE", "ROBOT_EXTRAS", "VERSION",
    "RecordedError", "StreamDivergence", "StreamEnd", "StreamError", "StreamReplay",
    "StreamWriter", "check_camera", "read_manifest", "read_meta", "read_session", "resolve",
    "robot_extras", "robot_meta", "tap",
]
