"""URRobot's readings (a mixin of :class:`drivers.ur.driver.URRobot`): the reader thread
that turns each package of the receiver process (:mod:`drivers.ur.remote`) into one
:class:`RobotState`, and the getters (newest reading, recent ones, a fresh one, the flange
pose). See the driver's module docstring for freshness."""

from __future__ import annotations

import dataclasses
import enum
import threading
import time
import weakref

import numpy as np

from drivers.base import DeviceNotConnectedError, RobotState
from drivers.ur.errors import URConfigError, URStaleDataError
from drivers.ur.kinematics import matrix_to_pose
from drivers.ur.parts import ReadingsSink
from drivers.ur.remote import RemoteReceiver

# The RTDE output recipe: only what RobotState needs.
RECIPE: tuple[str, ...] = (
    "timestamp", "actual_q", "actual_TCP_pose", "speed_scaling", "target_speed_fraction",
    "robot_mode", "safety_mode", "robot_status_bits", "safety_status_bits", "runtime_state",
    "actual_digital_input_bits",
)

ROBOT_MODE_RUNNING = 7
RUNTIME_PLAYING = 2
SAFETY_BIT_PROTECTIVE = 2  # safety_status_bits, as ur_rtde's isProtectiveStopped
SAFETY_BIT_EMERGENCY = 7  # as ur_rtde's isEmergencyStopped
ROBOT_MODES = {-1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING",
               3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING",
               8: "UPDATING_FIRMWARE"}


class ConnectionState(enum.Enum):
    DISCONNECTED = "disconnected"  # not connected (never, or closed by disconnect())
    CONNECTED = "connected"  # readings arrive and are fresh
    STALE = "stale"  # connected, but the newest reading is older than stale_after_s
    LOST = "lost"  # connection lost; the watchdog is reconnecting


class _Reader(threading.Thread):
    """Publishes each package the receiver process (drivers/ur/remote.py) sends as one
    RobotState; waits on its pipe (the 500 Hz polling is in that process)."""

    def __init__(self, robot: ReadingsSink, r: RemoteReceiver) -> None:
        super().__init__(name="ur-reader", daemon=True)
        self.robot_ref = weakref.ref(robot)
        self.r = r
        self.stop_flag = threading.Event()
        self.connected = bool(r.info.get("connected", True))

    def run(self) -> None:
        r = self.r
        while not self.stop_flag.is_set():
            try:
                msg = r.next_message(0.1)
            except EOFError:  # the process ended: no more data (the watchdog sees it)
                self.connected = False
                return
            if msg is None:
                continue
            robot = self.robot_ref()
            if robot is None:
                return
            if msg[0] == "pkgs":
                for ts, vals, combined, t_obs in msg[1]:
                    robot._publish(ts, vals, combined, t_obs)
            elif msg[0] == "conn":
                self.connected = bool(msg[1])
            del robot


class _Readings:
    """The readings of :class:`drivers.ur.driver.URRobot` (mixin)."""

    # ------------------------------------------------------------------ readings
    def _publish(self, ts: float, vals: tuple, combined: float, t_obs: float) -> None:
        q, pose, s, slider, mode, smode, rbits, sbits, runtime, di = vals
        q_a = np.array(q, dtype=float)
        pose_a = np.array(pose, dtype=float)
        if q_a.shape == (6,) and np.all(np.isfinite(q_a)):
            rows = self.kin._fk_rows(q_a)
            t = self.kin._tcp_rows  # identity without a configured offset: the flange
            x_r = np.array([rows[4 * i] * t[3] + rows[4 * i + 1] * t[7]
                            + rows[4 * i + 2] * t[11] + rows[4 * i + 3] for i in range(3)])
            if self.cfg.tcp_offset is not None:
                self._tcp_error_m = float(np.linalg.norm(x_r - pose_a[:3]))
        else:
            x_r = np.full(3, np.nan)
        state = RobotState(
            t_s=t_obs, q_rad=q_a, tcp_pose=pose_a, x_r_m=x_r, speed_scaling=float(s),
            speed_slider=float(slider), speed_scaling_combined=float(combined),
            protective_stop=bool(int(sbits) >> SAFETY_BIT_PROTECTIVE & 1),
            emergency_stop=bool(int(sbits) >> SAFETY_BIT_EMERGENCY & 1),
            program_running=int(runtime) == RUNTIME_PLAYING, robot_mode=int(mode),
            safety_mode=int(smode), runtime_state=int(runtime), digital_inputs=int(di),
            controller_time_s=float(ts), connected=True)
        self._latest = state
        if self._readings is not None:
            self._readings.append(state)
        self._last_new_t = t_obs
        self._packages += 1
        self.stats["packages"] = self._packages
        self._robot_status_bits = int(rbits)
        self._safety_status_bits = int(sbits)
        self._first_reading.set()

    def read_latest(self) -> RobotState:
        """The newest reading (never blocks). ``connected`` is False while the connection is
        lost; compare ``t_s`` with ``time.monotonic()`` for its age."""
        st = self._latest
        if st is None:
            raise DeviceNotConnectedError(f"UR controller {self.host}: no reading yet; call "
                                          "connect() first")
        if self._state in (ConnectionState.LOST, ConnectionState.DISCONNECTED):
            return dataclasses.replace(st, connected=False)
        return st

    def recent_readings(self) -> list[RobotState]:
        """Every reading kept (one per distinct RTDE package, oldest first); needs
        ``keep_readings`` > 0."""
        if self._readings is None:
            raise URConfigError(self.cfg.source, "keep_readings", "is 0: no readings are kept")
        return list(self._readings)

    def read_fresh(self, max_age_s: float | None = None) -> RobotState:
        """The newest reading, or URStaleDataError if it is older than ``max_age_s``
        (default ``stale_after_s``) or the connection is lost."""
        st = self.read_latest()
        limit = self.cfg.stale_after_s if max_age_s is None else max_age_s
        age = time.monotonic() - st.t_s
        if not st.connected or age > limit:
            raise URStaleDataError(self.host, f"newest reading is {age * 1e3:.0f} ms old "
                                              f"(limit {limit * 1e3:.0f} ms; connection "
                                              f"{self._state.value})")
        return st

    def flange_pose(self, state: RobotState | None = None) -> np.ndarray:
        """Flange pose [x, y, z, rx, ry, rz] from FK of the measured joints (nominal DH)."""
        st = state or self.read_latest()
        return matrix_to_pose(self.kin.fk_flange(st.q_rad))
