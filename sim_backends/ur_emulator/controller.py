"""The UR controller inside the emulator, without any sockets: robot and safety modes, the
program that ur_rtde uploads (emulated at the level of its register protocol), the RTDE
registers, and the world the robot lives in.

The world is :class:`sim_backends.cell.SimCell` stepped once per control cycle (2 ms at 500 Hz):
the same robot motion law (TCP at commanded speed x s, joints for moveJ), the same safety
function of the robot-human distance, the same operator model. So a UR5e in the emulator
moves, slows and stops exactly as in the simulated cell. The human is either *fed* (its
position set through the emulator's control channel) or *walks* (the scenario's SimHuman).

What a real controller does that this one emulates (see the server for the wire side):
- runtime state STOPPED/PLAYING/PAUSED; robot mode RUNNING/POWER_OFF/IDLE; safety mode and
  status bits for protective stop (bit 2) and emergency stop (bits 6 and 7);
- a protective stop halts the arm and stops the program; unlocking it (dashboard, after a
  configurable delay as on e-Series, or the pendant through the control channel) does not
  restart the program: the client re-uploads its script;
- an emergency stop also powers the arm off: after release it needs power on + brake release;
- ur_rtde's control script: command in ``input_int_register_0`` (+offset), parameters in
  ``input_double_register_0..``, async flag in ``input_int_register_1``; the script answers in
  ``output_int_register_0`` (1 ready, 2 done) and reports asynchronous operations in
  ``output_int_register_2`` (operation id, write count, running bit), as the real script does.
  Emulated commands: moveJ (1), moveJ_IK (2), moveL (3), moveL_FK (4), protective stop (31),
  stopL (33), stopJ (34), stop script (255). Any other command stops the program with a
  "not emulated" message (a real controller would run it; the emulator will not pretend).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from drivers.base import MotionState
from drivers.ur.kinematics import IKError, SeededIK, URKinematics, pose_to_matrix
from sim_backends.cell import SimCell, SimRobot
from sim_backends.ur_emulator import protocol as P

RUNNING, POWER_OFF, IDLE = 7, 3, 5
NORMAL, PROTECTIVE_STOP, ROBOT_EMERGENCY_STOP = 1, 3, 7
STOPPED, PLAYING, PAUSED = 1, 2, 4

# commands of ur_rtde's control script (RTDE::RobotCommand::Type)
CMD_NO_CMD, CMD_MOVEJ, CMD_MOVEJ_IK, CMD_MOVEL, CMD_MOVEL_FK = 0, 1, 2, 3, 4
CMD_PROTECTIVE_STOP, CMD_STOPL, CMD_STOPJ, CMD_STOP_SCRIPT = 31, 33, 34, 255
EMULATED_COMMANDS = {CMD_MOVEJ, CMD_MOVEJ_IK, CMD_MOVEL, CMD_MOVEL_FK, CMD_PROTECTIVE_STOP,
                     CMD_STOPL, CMD_STOPJ, CMD_STOP_SCRIPT}
# the script answers these "real-time" commands with ready, not done
REALTIME_COMMANDS = {6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
# in an async op the real script reports: bit 15 running, bits 16-23 write count, 24-30 op id
ASYNC_RUNNING_BIT = 32768

COMMAND_NAMES = {1: "moveJ", 2: "moveJ_IK", 3: "moveL", 4: "moveL_FK", 31: "protective_stop",
                 33: "stopL", 34: "stopJ", 255: "stop_script"}


@dataclass
class ControllerSettings:
    """What the emulated controller is; every field can be set from the CLI."""

    frequency_hz: float = 500.0
    version: tuple[int, int, int, int] = (5, 15, 0, 0)
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    serial_number: str = "20235500001"
    remote_control: bool = True
    pstop_unlock_delay_s: float = 5.0  # e-Series refuses to unlock a protective stop sooner
    script_start_delay_s: float = 0.05  # from upload to PLAYING
    seed: int = 0
    human: str = "fed"  # "fed": position set through the control channel; "walk": SimHuman
    human_position_m: tuple[float, float, float] | None = None  # fed start; None: start area
    history_s: float = 10.0  # how much of the sent stream the control channel can return

    def __post_init__(self) -> None:
        if self.frequency_hz <= 0 or self.frequency_hz > 1000:
            raise ValueError(f"frequency_hz must be in (0, 1000], got {self.frequency_hz}")
        if self.human not in ("fed", "walk"):
            raise ValueError(f"human must be 'fed' or 'walk', got {self.human!r}")
        if len(self.tcp_offset) != 6:
            raise ValueError(f"tcp_offset needs 6 values, got {len(self.tcp_offset)}")

    @property
    def polyscope_version(self) -> str:
        return ".".join(str(v) for v in self.version)


class FedHuman:
    """The operator as the control channel places it (same interface as SimHuman)."""

    def __init__(self, position_m: Sequence[float]) -> None:
        self.pos = np.array(position_m, dtype=float)
        self._prev = self.pos.copy()
        self.speed_mps = 0.0
        self.hidden = False
        self.walking = False

    def set_position(self, position_m: Sequence[float]) -> None:
        p = np.array(position_m, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"human position must be 3 finite numbers, got {position_m!r}")
        self.pos = p

    def step(self, t_s: float, dt_s: float) -> None:
        d = self.pos - self._prev
        self.speed_mps = float(math.sqrt(float(d @ d))) / dt_s
        self._prev = self.pos.copy()

    def pop_events(self) -> list:
        return []


class EmulatedRobot(SimRobot):
    """The simulated cell's robot, plus what a program pause needs."""

    paused = False

    def step(self, dt_s: float, s: float) -> None:
        if self.paused:
            self.s = s
            return
        super().step(dt_s, s)


@dataclass
class MotionRecord:
    """One motion the program executed (for the control channel's ``motion_log``)."""

    command: str
    target: list[float]
    speed: float
    asynchronous: bool
    start_timestamp: float
    end_timestamp: float | None = None
    outcome: str = "moving"  # done, stopped, aborted


@dataclass
class TextMessage:
    timestamp: float
    text: str


class ControlScript:
    """ur_rtde's control script, emulated: one :meth:`step` per control cycle (the script's
    ``sync()``)."""

    name = "rtde_control"

    def __init__(self, ctl: Controller, int_offset: int = 0, float_offset: int = 0) -> None:
        self.ctl = ctl
        self.ioff = int_offset
        self.foff = float_offset
        self.executing = False
        self.sync_motion = False
        self.async_motion = False
        self.async_wr_count = 0
        self.async_op_id = 0
        self.keep_running = True

    # registers as the script sees them
    def _in_int(self, i: int) -> int:
        return int(self.ctl.inputs.get(f"input_int_register_{i + self.ioff}", 0))

    def _in_float(self, i: int) -> float:
        return float(self.ctl.inputs.get(f"input_double_register_{i + self.foff}", 0.0))

    def _out_int(self, i: int, v: int) -> None:
        self.ctl.out_int[i + self.ioff] = int(v)

    def _floats(self, start: int, n: int) -> list[float]:
        return [self._in_float(start + k) for k in range(n)]

    def write_async_progress(self, value: int) -> None:
        self.async_wr_count = self.async_wr_count + 1 if self.async_wr_count < 127 else 0
        if value == 0:
            self.async_op_id = self.async_op_id + 1 if self.async_op_id < 127 else 0
        reg = self.async_wr_count * 65536 + self.async_op_id * 16777216
        if value >= 0:
            reg += min(value, 32767) + ASYNC_RUNNING_BIT
        self._out_int(2, reg)

    def start(self) -> None:
        self.write_async_progress(-1)  # reset_async_progress()
        self._out_int(0, 1)  # signal_ready()
        self.ctl.textmsg("RTDE Control Script Loaded (emulated)")

    def stop_async_move(self, outcome: str = "aborted") -> None:
        if self.async_motion:
            self.ctl.robot_stop(outcome)
            self.async_motion = False
            self.write_async_progress(-1)

    def step(self) -> None:
        ctl = self.ctl
        if self.sync_motion:
            if ctl.robot.motion_status().state is MotionState.MOVING:
                return  # the script is blocked in movel()/movej()
            self.sync_motion = False
            ctl.finish_motion_record()
            self._out_int(0, 2)  # signal_done_with_cmd()
            return
        if self.async_motion and ctl.robot.motion_status().state is not MotionState.MOVING:
            self.async_motion = False
            ctl.finish_motion_record()
            self.write_async_progress(-1)
        cmd = self._in_int(0)
        if cmd in REALTIME_COMMANDS:
            ctl.program_error(f"command {cmd} is not emulated")
            return
        if cmd == CMD_NO_CMD:
            self.executing = False
            self._out_int(0, 1)
            return
        if self.executing:
            return
        self.executing = True
        self.process(cmd)

    def process(self, cmd: int) -> None:
        ctl = self.ctl
        if cmd not in EMULATED_COMMANDS:
            ctl.program_error(f"command {cmd} is not emulated")
            return
        name = COMMAND_NAMES[cmd]
        ctl.textmsg(name)
        if cmd in (CMD_MOVEJ, CMD_MOVEJ_IK, CMD_MOVEL, CMD_MOVEL_FK):
            values = self._floats(0, 6)
            speed, accel = self._in_float(6), self._in_float(7)
            asynchronous = self._in_int(1) == 1
            self.stop_async_move()
            ok = ctl.start_motion(cmd, values, speed, accel, asynchronous)
            if not ok:
                return  # program_error() stopped the program
            if asynchronous:
                self.async_motion = True
                self.write_async_progress(0)
            else:
                self.sync_motion = True
                return  # done is signalled when the motion ends
        elif cmd in (CMD_STOPL, CMD_STOPJ):
            asynchronous = self._in_int(1) == 1
            self.stop_async_move("stopped")
            ctl.robot_stop("stopped")
            if asynchronous:
                # the stop thread starts and (the emulated arm stops at once) finishes
                self.write_async_progress(0)
                self.write_async_progress(-1)
        elif cmd == CMD_PROTECTIVE_STOP:
            ctl.protective_stop("protective_stop() called by the program")
            return
        elif cmd == CMD_STOP_SCRIPT:
            ctl.textmsg("Received stop script!")
            self.keep_running = False
            ctl.stop_program("stop script command")
            return
        self._out_int(0, 2)


_OFFSET_RE = {
    "int": re.compile(r"reg_offset_int\s*=\s*(?:#[^\n]*\n\s*)?(\d+)"),
    "float": re.compile(r"reg_offset_float\s*=\s*(?:#[^\n]*\n\s*)?(\d+)"),
}


def parse_control_script(text: str) -> tuple[int, int] | None:
    """(int register offset, float register offset) if ``text`` is ur_rtde's control script."""
    if "def rtde_control():" not in text or "read_input_integer_reg" not in text:
        return None
    offs = []
    for key in ("int", "float"):
        m = _OFFSET_RE[key].search(text)
        offs.append(int(m.group(1)) if m else 0)
    return offs[0], offs[1]


@dataclass
class _Timer:
    t_s: float
    action: str
    args: dict = field(default_factory=dict)


class Controller:
    """State and behaviour of the emulated controller. ``tick()`` advances one control cycle."""

    def __init__(self, cfg, settings: ControllerSettings | None = None) -> None:
        self.settings = settings or ControllerSettings()
        st = self.settings
        if cfg.robot.model not in ("UR3e", "UR5e", "UR10e", "UR16e"):
            raise ValueError(f"{cfg.source}: robot.model: the UR emulator needs a UR e-Series "
                             f"model, got {cfg.robot.model!r}")
        self.cfg = cfg
        self.dt_s = 1.0 / st.frequency_hz
        world_cfg = dataclasses.replace(cfg, dt_s=self.dt_s)
        self.cell = SimCell(world_cfg, seed=st.seed)
        self.kin = URKinematics(cfg.robot.model, st.tcp_offset)
        self.cell.kinematics = self.kin
        self.cell.ik = SeededIK(self.kin)
        start = self.cell.robot.pos.copy()
        self.robot = EmulatedRobot(self.cell, start, cfg.robot.tool_orientation_rad)
        self.cell.robot = self.robot
        self.robot.connect()
        if st.human == "fed":
            if st.human_position_m is not None:
                pos = st.human_position_m
            else:
                pos = cfg.human.areas[cfg.human.start_area].position_m
            self.cell.human = FedHuman(pos)
        self.cell.s = self.cell.safety(self.robot.pos, self.cell.human.pos)

        self.tick_count = 0
        self.robot_mode = RUNNING
        self.safety_mode = NORMAL
        self.runtime_state = STOPPED
        self.program: ControlScript | None = None
        self.program_name = "<unnamed>"
        self.speed_slider = 1.0
        self.digital_inputs = 0
        self.digital_outputs = 0
        self.inputs: dict[str, object] = {}
        self.out_int: dict[int, int] = {}
        self.out_double: dict[int, float] = {}
        self.pstop_since_s: float | None = None
        self.refuse_scripts = False
        self.timers: list[_Timer] = []
        self.text_log: collections.deque[TextMessage] = collections.deque(maxlen=200)
        self.motions: collections.deque[MotionRecord] = collections.deque(maxlen=200)
        self._motion: MotionRecord | None = None
        self.scripts_received = 0
        self._q = self.cell.ik(self._pose())
        self._q_prev = self._q.copy()
        self._pose_prev = self._pose()
        self.values: dict[str, object] = {}
        self._update_values()

    # ------------------------------------------------------------------ time
    @property
    def timestamp(self) -> float:
        """Controller time: seconds since it started, in whole control cycles."""
        return self.tick_count * self.dt_s

    def textmsg(self, text: str) -> None:
        self.text_log.append(TextMessage(self.timestamp, text))

    # ------------------------------------------------------------------ the cycle
    def tick(self) -> None:
        self.tick_count += 1
        self._run_timers()
        self.robot.protective_stop = self.safety_mode == PROTECTIVE_STOP
        self.robot.emergency_stop = self.safety_mode == ROBOT_EMERGENCY_STOP
        self.robot.program_running = self.runtime_state == PLAYING
        self.robot.speed_slider = self.speed_slider
        self.robot.paused = self.runtime_state == PAUSED
        if self.program is not None and self.runtime_state == PLAYING:
            self.program.step()
        self.cell.step()
        self._update_values()

    def _run_timers(self) -> None:
        if not self.timers:
            return
        now = self.timestamp
        due = [t for t in self.timers if t.t_s <= now + 1e-12]
        self.timers = [t for t in self.timers if t.t_s > now + 1e-12]
        for t in due:
            if t.action == "start_program":
                self._start_program(t.args["program"])
            elif t.action == "digital_input":
                self.set_digital_input(t.args["index"], t.args["value"])

    def _pose(self) -> np.ndarray:
        return np.concatenate([self.robot.pos, self.robot.orientation])

    def _update_values(self) -> None:
        pose = self._pose()
        if self.robot.q is not None:
            q = self.robot.q.copy()
        elif not np.array_equal(pose, self._pose_prev):
            q = self.cell.ik(pose)
        else:
            q = self._q
        self._q_prev, self._q = self._q, q
        self._pose_prev = pose
        qd = (self._q - self._q_prev) / self.dt_s if self.tick_count else np.zeros(6)
        stopped = self.safety_mode in (PROTECTIVE_STOP, ROBOT_EMERGENCY_STOP)
        s = 0.0 if stopped else float(self.cell.s)
        v = self.values
        v["timestamp"] = self.timestamp
        v["actual_q"] = v["target_q"] = tuple(float(x) for x in q)
        v["actual_qd"] = v["target_qd"] = tuple(float(x) for x in qd)
        v["actual_TCP_pose"] = v["target_TCP_pose"] = tuple(float(x) for x in pose)
        v["speed_scaling"] = s
        v["target_speed_fraction"] = float(self.speed_slider)
        v["robot_mode"] = self.robot_mode
        v["safety_mode"] = self.safety_mode
        v["safety_status"] = self.safety_mode
        v["safety_status_bits"] = self.safety_status_bits
        v["robot_status_bits"] = self.robot_status_bits
        v["runtime_state"] = self.runtime_state
        v["actual_digital_input_bits"] = int(self.digital_inputs)
        v["actual_digital_output_bits"] = int(self.digital_outputs)
        v["actual_execution_time"] = 0.2
        v["tcp_offset"] = tuple(float(x) for x in self.settings.tcp_offset)

    @property
    def safety_status_bits(self) -> int:
        if self.safety_mode == PROTECTIVE_STOP:
            return 1 << P.SAFETY_BIT_PROTECTIVE_STOPPED
        if self.safety_mode == ROBOT_EMERGENCY_STOP:
            return (1 << P.SAFETY_BIT_ROBOT_EMERGENCY_STOPPED) | (
                1 << P.SAFETY_BIT_EMERGENCY_STOPPED)
        return 1 << P.SAFETY_BIT_NORMAL

    @property
    def robot_status_bits(self) -> int:
        bits = 0
        if self.robot_mode in (RUNNING, IDLE):
            bits |= 1 << P.ROBOT_BIT_POWER_ON
        if self.runtime_state == PLAYING:
            bits |= 1 << P.ROBOT_BIT_PROGRAM_RUNNING
        return bits

    def value(self, name: str):
        """Current value of an output variable (zeros for what the emulator does not model)."""
        v = self.values.get(name)
        if v is not None:
            return v
        if name.startswith("output_int_register_"):
            return self.out_int.get(int(name.rsplit("_", 1)[1]), 0)
        if name.startswith("output_double_register_"):
            return self.out_double.get(int(name.rsplit("_", 1)[1]), 0.0)
        if name.startswith("input_"):
            typ = P.OUTPUT_TYPES[name]
            return self.inputs.get(name, _zero(typ))
        return _zero(P.OUTPUT_TYPES[name])

    # ------------------------------------------------------------------ inputs
    def apply_inputs(self, values: dict) -> None:
        """A data package from a client: registers, speed slider, digital outputs."""
        self.inputs.update(values)
        if "speed_slider_mask" in values and int(values["speed_slider_mask"]) == 1:
            frac = float(values.get("speed_slider_fraction", self.speed_slider))
            self.speed_slider = min(1.0, max(0.0, frac))
        if "standard_digital_output_mask" in values:
            mask = int(values["standard_digital_output_mask"])
            bits = int(values.get("standard_digital_output", 0))
            self.digital_outputs = (self.digital_outputs & ~mask) | (bits & mask)
        if "configurable_digital_output_mask" in values:
            mask = int(values["configurable_digital_output_mask"])
            bits = int(values.get("configurable_digital_output", 0))
            self.digital_outputs = (self.digital_outputs & ~(mask << 8)) | ((bits & mask) << 8)

    # ------------------------------------------------------------------ program
    def can_start_program(self) -> str | None:
        """None if an uploaded program would start, else why not."""
        if self.robot_mode != RUNNING:
            return f"robot mode is {P.ROBOT_MODE.get(self.robot_mode)}, not RUNNING"
        if self.safety_mode != NORMAL:
            return f"safety mode is {P.SAFETY_MODE.get(self.safety_mode)}"
        if not self.settings.remote_control:
            return "the robot is in local control (scripts on port 30003 are ignored)"
        if self.refuse_scripts:
            return "fault injected: the controller refuses to start scripts"
        return None

    def receive_script(self, text: str) -> None:
        """A program arrived on port 30003."""
        self.scripts_received += 1
        why = self.can_start_program()
        if why is not None:
            self.textmsg(f"script ignored: {why}")
            return
        offsets = parse_control_script(text)
        if self.runtime_state in (PLAYING, PAUSED):
            self.stop_program("a new program was sent")
        if offsets is None:
            first = text.strip().splitlines()[0] if text.strip() else ""
            self.textmsg(f"script not emulated, ignored: {first[:60]!r}")
            return
        prog = ControlScript(self, *offsets)
        self.timers = [t for t in self.timers if t.action != "start_program"]
        self.timers.append(_Timer(self.timestamp + self.settings.script_start_delay_s,
                                  "start_program", {"program": prog}))

    def _start_program(self, prog: ControlScript) -> None:
        why = self.can_start_program()
        if why is not None:
            self.textmsg(f"program not started: {why}")
            return
        self.program = prog
        self.program_name = prog.name
        self.runtime_state = PLAYING
        prog.start()

    def stop_program(self, reason: str) -> None:
        """The program stops (stop button, dashboard stop, a fault, or its own end)."""
        self.timers = [t for t in self.timers if t.action != "start_program"]
        if self.runtime_state == STOPPED and self.program is None:
            return
        if self.robot.motion_status().state is MotionState.MOVING:
            self.robot_stop("aborted")
        if self.program is not None and self.program.async_motion:
            self.program.async_motion = False
            self.program.write_async_progress(-1)
        self.program = None
        self.runtime_state = STOPPED
        self.textmsg(f"program stopped: {reason}")

    def program_error(self, message: str) -> None:
        self.textmsg(f"runtime error: {message}")
        self.stop_program(message)

    def pause_program(self) -> bool:
        if self.runtime_state != PLAYING:
            return False
        self.runtime_state = PAUSED
        return True

    def resume_program(self) -> bool:
        if self.runtime_state != PAUSED or self.can_start_program() is not None:
            return False
        self.runtime_state = PLAYING
        return True

    # ------------------------------------------------------------------ motion
    def start_motion(self, cmd: int, values: list[float], speed: float, accel: float,
                     asynchronous: bool) -> bool:
        if not all(math.isfinite(v) for v in values) or not (speed > 0 and accel > 0):
            self.program_error(f"{COMMAND_NAMES[cmd]}: invalid arguments {values} v={speed} "
                               f"a={accel}")
            return False
        try:
            if cmd in (CMD_MOVEJ, CMD_MOVEJ_IK):
                q = values if cmd == CMD_MOVEJ else list(self.kin.ik(values, self._q))
                if any(abs(v) > 2 * math.pi + 1e-9 for v in q):
                    raise IKError(f"joint target outside +/- 2 pi: {q}")
                self.robot.move_j(q, speed, accel)
            else:
                pose = values if cmd == CMD_MOVEL else list(self.kin.fk_pose(values))
                self.kin.ik(pose_to_matrix(pose), self._q)  # a real controller checks reach
                self.robot.move_l(pose, speed, accel)
        except IKError as e:
            self.program_error(f"{COMMAND_NAMES[cmd]}: inverse kinematics failed ({e})")
            return False
        self.finish_motion_record()
        self._motion = MotionRecord(COMMAND_NAMES[cmd], [float(v) for v in values],
                                    float(speed), asynchronous, self.timestamp)
        self.motions.append(self._motion)
        if self.robot.motion_status().state is not MotionState.MOVING:
            self.finish_motion_record()
        return True

    def robot_stop(self, outcome: str) -> None:
        self.robot.stop()
        self.finish_motion_record(outcome)

    def finish_motion_record(self, outcome: str | None = None) -> None:
        m = self._motion
        if m is None:
            return
        m.end_timestamp = self.timestamp
        state = self.robot.motion_status().state
        m.outcome = outcome or ("done" if state is MotionState.DONE else state.value)
        self._motion = None

    # ------------------------------------------------------------------ safety and faults
    def protective_stop(self, reason: str = "fault injected") -> None:
        if self.safety_mode == ROBOT_EMERGENCY_STOP:
            return
        self.safety_mode = PROTECTIVE_STOP
        self.pstop_since_s = self.timestamp
        self.textmsg(f"protective stop: {reason}")
        self.stop_program("protective stop")

    def unlock_protective_stop(self, enforce_delay: bool = True) -> str:
        """Returns the dashboard's answer."""
        if self.safety_mode != PROTECTIVE_STOP:
            return "Protective stop releasing"
        waited = self.timestamp - (self.pstop_since_s or 0.0)
        if enforce_delay and waited < self.settings.pstop_unlock_delay_s:
            d = self.settings.pstop_unlock_delay_s
            return (f"Cannot unlock protective stop until {d:g}s after occurrence. "
                    "Always inspect cause of protective stop before unlocking")
        self.safety_mode = NORMAL
        self.pstop_since_s = None
        self.textmsg("protective stop released")
        return "Protective stop releasing"

    def emergency_stop(self) -> None:
        self.safety_mode = ROBOT_EMERGENCY_STOP
        self.robot_mode = POWER_OFF
        self.textmsg("emergency stop")
        self.stop_program("emergency stop")

    def release_emergency_stop(self) -> None:
        if self.safety_mode == ROBOT_EMERGENCY_STOP:
            self.safety_mode = NORMAL
            self.textmsg("emergency stop released; the arm is powered off")

    def power_on(self) -> str:
        if self.safety_mode != NORMAL:
            return "Failed to execute: power on"
        if self.robot_mode == POWER_OFF:
            self.robot_mode = IDLE
        return "Powering on"

    def brake_release(self) -> str:
        if self.safety_mode != NORMAL or self.robot_mode not in (IDLE, RUNNING):
            return "Failed to execute: brake release"
        self.robot_mode = RUNNING
        return "Brake releasing"

    def power_off(self) -> str:
        self.stop_program("power off")
        self.robot_mode = POWER_OFF
        return "Powering off"

    # ------------------------------------------------------------------ the cell
    def set_human(self, position_m: Sequence[float] | None = None, walk: bool | None = None,
                  hidden: bool | None = None) -> None:
        cell = self.cell
        if walk:
            if not hasattr(cell.human, "rng"):
                from sim_backends.human import SimHuman
                cell.human = SimHuman(cell.cfg.human, cell.human_rng, cell.t_s)
        elif position_m is not None:
            if not isinstance(cell.human, FedHuman):
                cell.human = FedHuman(cell.human.pos)
            cell.human.set_position(position_m)
        if hidden is not None:
            cell.human.hidden = bool(hidden)

    def set_digital_input(self, index: int, value: bool) -> None:
        if not 0 <= index < 64:
            raise ValueError(f"digital input index must be in [0, 64), got {index}")
        if value:
            self.digital_inputs |= 1 << index
        else:
            self.digital_inputs &= ~(1 << index)

    def pulse_digital_input(self, index: int, duration_s: float) -> None:
        self.set_digital_input(index, True)
        self.timers.append(_Timer(self.timestamp + duration_s, "digital_input",
                                  {"index": index, "value": False}))

    # ------------------------------------------------------------------ reports
    def status(self) -> dict:
        ms = self.robot.motion_status()
        return {
            "timestamp": self.timestamp,
            "tick": self.tick_count,
            "robot_mode": self.robot_mode,
            "robot_mode_name": P.ROBOT_MODE.get(self.robot_mode),
            "safety_mode": self.safety_mode,
            "safety_mode_name": P.SAFETY_MODE.get(self.safety_mode),
            "runtime_state": self.runtime_state,
            "runtime_state_name": P.RUNTIME_STATE.get(self.runtime_state),
            "program": self.program.name if self.program else None,
            "remote_control": self.settings.remote_control,
            "refuse_scripts": self.refuse_scripts,
            "speed_scaling": float(self.values["speed_scaling"]),
            "s": float(self.cell.s),
            "speed_slider": self.speed_slider,
            "tcp_pose": list(self.values["actual_TCP_pose"]),
            "q": list(self.values["actual_q"]),
            "human_position_m": [float(v) for v in self.cell.human.pos],
            "human_mode": "fed" if isinstance(self.cell.human, FedHuman) else "walk",
            "distance_m": float(self.cell.true_distance_m()),
            "digital_inputs": self.digital_inputs,
            "digital_outputs": self.digital_outputs,
            "motion_state": ms.state.value,
            "motion_progress": ms.progress,
            "scripts_received": self.scripts_received,
            "output_int_registers": {str(k): v for k, v in sorted(self.out_int.items())},
            "text_log": [{"timestamp": m.timestamp, "text": m.text}
                         for m in list(self.text_log)[-20:]],
        }

    def motion_log(self) -> list[dict]:
        return [dataclasses.asdict(m) for m in self.motions]


def _zero(typ: str):
    fmt, n = P.TYPE_FORMATS[typ]
    z = False if typ == "BOOL" else (0.0 if "d" in fmt else 0)
    return z if n == 1 else (z,) * n
