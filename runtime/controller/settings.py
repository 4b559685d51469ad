"""The station file: how this site hooks the cell up (the cell file describes the cell itself).

``cell.toml`` (``runtime.config``) holds the geometry, the human areas and the learning set-up,
and is shared by `collect`, `train` and `evaluate`. ``station.toml`` (optional,
``hrc-cell run --station``) holds what only the on-site controller needs; every key has a
default, so a station file lists only what differs::

    [controller]
    tick_s = 0.1                 # control tick; default: cell.dt_s
    robot_stale_s = 0.5          # an older robot reading means the connection is lost
    fresh_s = 0.5                # fresh readings needed before resuming after a lost connection
    reconnect_interval_s = 2.0   # between reconnect attempts
    motion_timeout_factor = 3.0  # a move faults when its progress-time exceeds
    motion_timeout_margin_s = 5.0  #   factor * nominal duration + margin (see core.py)
    motion_timeout_max_s = 1800.0  # and in any case after this long (wall or virtual) time
    debounce_s = 0.3             # presses of the same button closer than this count once
    autostart = false            # start without the operator's start button
    box_replacement = "button"   # variant 2: "button" (operator presses boxes_replaced) or
                                 #   "timer" (cell.box_replace_s); default: timer on the
                                 #   sim and emulator backends, button on the real one
    model_check = true           # with a model: check its predictions against what follows
    model_check_window = 60      #   (runtime/learning/monitor.py) and warn when the last 60
    model_check_ratio = 5.0      #   checks average 5x its test MSE
    model_check_operations = true  # and when the operator's last 20 operations no longer
                                 #   last as the model recorded (runtime/learning/opcheck.py):
    model_check_operations_window = 20  # their mean surprise (1 while the operator works as
    model_check_operations_limit = 2.5  #   recorded) above 2.5; `hrc-cell models check`
                                 #   replays recorded shifts through both checks to set them
    model_check_areas = true     # and when 3 of the operator's last 4 operations ended over
                                 #   0.5 m from where it learnt them (learning/areacheck.py)
    phase_lock = true            # real time with the perception worker: each tick starts just
                                 #   after the estimate of the newest camera frame is ready
                                 #   (runtime/controller/phase.py); false: the plain schedule
    phase_lock_wait_s = 0.015    #   a tick waits at most this long for that estimate,
    phase_lock_quantile = 0.9    #   planned at this quantile of the estimates' latency

    [hmi]
    web = true
    host = "127.0.0.1"           # anything but a loopback address requires a token
    port = 8765                  # 0 picks a free port
    token = ""
    status_line = true

    [buttons]
    keyboard = true              # keys on the terminal that runs `hrc-cell run`
    ur_di = true                 # UR digital inputs (default: on for the real backend only)
    di_active_low = false
    [buttons.keys]               # default: "1".."9" for the operations in area order, and
    "1" = "op:packing"           #   s start, p pause, r resume, a ack, f finish, q stop,
    "p" = "pause"                #   b boxes_replaced
    [buttons.di]                 # default: DI 0..J-1 for the operations in area order
    "0" = "op:packing"

    [robot]                      # emulator and real backends: drivers.ur.URRobotConfig fields
    host = "192.168.1.10"        # real: required. emulator: an emulator already running there
                                 #   (`hrc-cell emulator --host ...`); without it the emulator
                                 #   backend starts one itself (127.0.0.2, or the next free
                                 #   loopback address) and stops it at the end of the run
    tcp_offset = [0, 0, 0.12, 0, 0, 0]  # an emulator the run starts gets the same offset

    [emulator]
    control_port = 30100         # the emulator's control channel (the simulated operator)

    [recording]                  # the data set and the session file on a power cut
    at_risk_s = 1.0              # at most this much of the recording (seconds of samples) is
                                 #   lost on a power cut: both are fsynced every at_risk_s / 2
                                 #   off the tick (a process crash loses at most the row or
                                 #   the chunk being written, whatever this says)

    [learning]                   # continuous learning: runtime/learning/settings.py
    registry = "models"          #   (model registry, retraining, exploration share)

    [trial]                      # `hrc-cell run --trial A,B`: runtime/fieldtrial/settings.py
    margin_s = 1.0               #   (minimum margin, alpha, task limit, preferred arm, block)

    [perception]                 # real backend
    calibration = "camera-to-robot.json"
    serial = ""                  # RealSense serial; "" = the only one connected
    recording = ""               # replay this .db3/.bag in real time instead of the live camera
                                 #   (hardware-in-the-loop replay of a recorded session)
    recording_loop = false       # play the recording again and again (runs longer than it)
    worker = "process"           # perception in a worker process ("thread": in this one)
    depth_alignment = "patches"  # align only the depth the tracker reads ("frame": rs.align)
    convert_on_read = true       # convert only the frames the tracker takes (false: every one)
    schedule = "consumer"        # worker: one frame per tick, ready just before it ("max_rate":
                                 #   frames back to back)

Errors name the file and the dotted key, as the cell file's do.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field
from pathlib import Path

from runtime.config import CellConfig, _Reader, read_toml
from runtime.fieldtrial.settings import TrialSettings, parse_trial
from runtime.learning.settings import LearningSettings, parse_learning

COMMAND_BUTTONS = ("start", "pause", "resume", "ack", "stop", "finish", "reset", "boxes_replaced")
DEFAULT_COMMAND_KEYS = {"s": "start", "p": "pause", "r": "resume", "a": "ack", "f": "finish",
                        "q": "stop", "b": "boxes_replaced"}


@dataclass(frozen=True)
class ControllerSettings:
    tick_s: float | None = None
    robot_stale_s: float = 0.5
    fresh_s: float = 0.5
    reconnect_interval_s: float = 2.0
    motion_timeout_factor: float = 3.0
    motion_timeout_margin_s: float = 5.0
    motion_timeout_max_s: float = 1800.0
    debounce_s: float = 0.3
    autostart: bool = False
    box_replacement: str | None = None  # None: the backend's (sim: timer, hardware: button)
    # runtime/learning/monitor.py: with a model, check its predictions against what follows;
    # warn when its error over the last model_check_window tasks is model_check_ratio x its
    # test MSE
    model_check: bool = True
    model_check_window: int = 60
    model_check_ratio: float = 5.0
    model_check_operations: bool = True
    model_check_operations_window: int = 20
    model_check_operations_limit: float = 2.5
    model_check_areas: bool = True
    # runtime/controller/phase.py: the real-time tick phase-locked to the camera's frames
    phase_lock: bool = True
    phase_lock_wait_s: float = 0.015
    phase_lock_quantile: float = 0.9


@dataclass(frozen=True)
class HmiSettings:
    web: bool = True
    host: str = "127.0.0.1"
    port: int = 8765
    token: str = ""
    status_line: bool = True
    # `hrc-cell run --foxglove`: the live Foxglove WebSocket server (read-only). Off this
    # machine only with foxglove_network = true: the Foxglove protocol carries no token
    foxglove_host: str = "127.0.0.1"
    foxglove_port: int = 8766
    foxglove_network: bool = False


@dataclass(frozen=True)
class ButtonSettings:
    keyboard: bool = True
    ur_di: bool | None = None  # None: on for the real backend, off for sim and emulator
    di_active_low: bool = False
    keys: dict[str, str] = field(default_factory=dict)  # empty = defaults for the cell
    di: dict[int, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RobotLinkSettings:
    """The UR driver's settings (``drivers.ur.URRobotConfig`` fields, validated at load)."""

    host: str | None = None
    fields: dict = field(default_factory=dict)  # everything but host


@dataclass(frozen=True)
class PerceptionSettings:
    calibration: str = ""
    serial: str = ""
    recording: str = ""
    recording_loop: bool = False  # play the recording again and again (long runs, benchmarks)
    worker: str = "process"  # "process": perception in a worker process; "thread": in this one
    depth_alignment: str = "patches"  # "patches": align only what is read; "frame": rs.align
    convert_on_read: bool = True  # False: convert (align, copy) every frame as it arrives
    schedule: str = "consumer"  # worker: one frame per tick, just in time ("max_rate": all)
    nice: int = 0  # worker process's nice value (below 0 needs CAP_SYS_NICE); not safety


@dataclass(frozen=True)
class RecordingSettings:
    # at most this many seconds of samples at risk on a power cut: the data set's rows and the
    # session file's chunks are fsynced every at_risk_s / 2 (drivers/durable.Syncer, the
    # session writer's thread), so a write waits at most that long and one fsync more
    at_risk_s: float = 1.0

    @property
    def sync_s(self) -> float:
        """How often the recorders fsync."""
        return self.at_risk_s / 2


@dataclass(frozen=True)
class StationConfig:
    source: str = "(defaults)"
    controller: ControllerSettings = field(default_factory=ControllerSettings)
    hmi: HmiSettings = field(default_factory=HmiSettings)
    buttons: ButtonSettings = field(default_factory=ButtonSettings)
    robot: RobotLinkSettings = field(default_factory=RobotLinkSettings)
    perception: PerceptionSettings = field(default_factory=PerceptionSettings)
    emulator_control_port: int = 30100
    # continuous learning: registry, retraining, exploration (runtime/learning/settings.py)
    learning: LearningSettings = field(default_factory=LearningSettings)
    # the field trial, `hrc-cell run --trial A,B` (runtime/fieldtrial/settings.py)
    trial: TrialSettings = field(default_factory=TrialSettings)
    # how much of the recording a power cut may take ([recording])
    recording: RecordingSettings = field(default_factory=RecordingSettings)


def is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def valid_buttons(cfg: CellConfig) -> list[str]:
    """Every button name the controller understands for this cell."""
    return [a.button for a in cfg.human.areas] + list(COMMAND_BUTTONS)


def default_keys(cfg: CellConfig) -> dict[str, str]:
    keys = {str(j + 1): a.button for j, a in enumerate(cfg.human.areas[:9])}
    keys.update(DEFAULT_COMMAND_KEYS)
    return keys


def default_di(cfg: CellConfig) -> dict[int, str]:
    return {j: a.button for j, a in enumerate(cfg.human.areas)}


def key_map(station: StationConfig, cfg: CellConfig) -> dict[str, str]:
    return dict(station.buttons.keys) or default_keys(cfg)


def di_map(station: StationConfig, cfg: CellConfig) -> dict[int, str]:
    return dict(station.buttons.di) or default_di(cfg)


def parse_station(data: dict, source: str, cfg: CellConfig | None = None) -> StationConfig:
    """Validate a parsed station TOML document. With ``cfg``, button names are checked against
    the cell's operations and commands."""
    root = _Reader(source, data)
    root.unknown_keys({"controller", "hmi", "buttons", "robot", "perception", "emulator",
                       "learning", "trial", "recording"})
    c = root.sub("controller", required=False)
    c.unknown_keys({"tick_s", "robot_stale_s", "fresh_s", "reconnect_interval_s",
                    "motion_timeout_factor", "motion_timeout_margin_s", "motion_timeout_max_s",
                    "debounce_s", "autostart", "box_replacement", "model_check",
                    "model_check_window", "model_check_ratio", "model_check_operations",
                    "model_check_operations_window", "model_check_operations_limit",
                    "model_check_areas", "phase_lock",
                    "phase_lock_wait_s", "phase_lock_quantile"})
    d = ControllerSettings()
    tick = None
    if c.has("tick_s"):
        tick = c.float("tick_s", min=0.0, max=1.0, strict_min=True)
    controller = ControllerSettings(
        tick_s=tick,
        robot_stale_s=c.float("robot_stale_s", default=d.robot_stale_s, min=0, strict_min=True),
        fresh_s=c.float("fresh_s", default=d.fresh_s, min=0.0),
        reconnect_interval_s=c.float("reconnect_interval_s", default=d.reconnect_interval_s,
                                     min=0.0, strict_min=True),
        motion_timeout_factor=c.float("motion_timeout_factor", default=d.motion_timeout_factor,
                                      min=1.0),
        motion_timeout_margin_s=c.float("motion_timeout_margin_s",
                                        default=d.motion_timeout_margin_s, min=0.0),
        motion_timeout_max_s=c.float("motion_timeout_max_s", default=d.motion_timeout_max_s,
                                     min=0.0, strict_min=True),
        debounce_s=c.float("debounce_s", default=d.debounce_s, min=0.0),
        autostart=c.bool("autostart", default=d.autostart),
        box_replacement=(c.str("box_replacement", choices=("button", "timer"))
                         if c.has("box_replacement") else None),
        model_check=c.bool("model_check", default=d.model_check),
        model_check_window=c.int("model_check_window", default=d.model_check_window, min=1),
        model_check_ratio=c.float("model_check_ratio", default=d.model_check_ratio, min=1.0,
                                  strict_min=True),
        model_check_operations=c.bool("model_check_operations",
                                      default=d.model_check_operations),
        model_check_operations_window=c.int("model_check_operations_window",
                                            default=d.model_check_operations_window, min=1),
        model_check_operations_limit=c.float("model_check_operations_limit",
                                             default=d.model_check_operations_limit, min=1.0,
                                             strict_min=True),
        model_check_areas=c.bool("model_check_areas", default=d.model_check_areas),
        phase_lock=c.bool("phase_lock", default=d.phase_lock),
        phase_lock_wait_s=c.float("phase_lock_wait_s", default=d.phase_lock_wait_s, min=0.0,
                                  max=0.05),
        phase_lock_quantile=c.float("phase_lock_quantile", default=d.phase_lock_quantile,
                                    min=0.0, max=1.0, strict_min=True, strict_max=True),
    )
    h = root.sub("hmi", required=False)
    h.unknown_keys({"web", "host", "port", "token", "status_line", "foxglove_host",
                    "foxglove_port", "foxglove_network"})
    dh = HmiSettings()
    hmi = HmiSettings(
        web=h.bool("web", default=dh.web),
        host=h.str("host", default=dh.host),
        port=h.int("port", default=dh.port, min=0),
        token=h.str("token", default=""),
        status_line=h.bool("status_line", default=dh.status_line),
        foxglove_host=h.str("foxglove_host", default=dh.foxglove_host),
        foxglove_port=h.int("foxglove_port", default=dh.foxglove_port, min=0),
        foxglove_network=h.bool("foxglove_network", default=dh.foxglove_network),
    )
    if hmi.foxglove_port > 65535:
        raise h.fail("foxglove_port", f"expected a port number <= 65535, got "
                     f"{hmi.foxglove_port}")
    if not is_loopback(hmi.foxglove_host) and not hmi.foxglove_network:
        raise h.fail("foxglove_host", f"the Foxglove server would be reachable from the network "
                     f"on {hmi.foxglove_host!r}, and its protocol carries no token: set "
                     "foxglove_network = true to allow it (it only shows, never commands)")
    if hmi.port > 65535:
        raise h.fail("port", f"expected a port number <= 65535, got {hmi.port}")
    if hmi.web and not is_loopback(hmi.host) and len(hmi.token) < 16:
        raise h.fail("token", f"the web page is bound to {hmi.host!r}, off this machine: set a "
                     "token of at least 16 characters (or host = \"127.0.0.1\")")
    b = root.sub("buttons", required=False)
    b.unknown_keys({"keyboard", "ur_di", "di_active_low", "keys", "di"})
    allowed = set(valid_buttons(cfg)) if cfg is not None else None

    def _names(r: _Reader, table: str) -> dict[str, str]:
        if not r.has(table):
            return {}
        sub = r.sub(table)
        out = {}
        for k in sub.table:
            v = sub.str(k)
            if allowed is not None and v not in allowed:
                raise sub.fail(k, f"unknown button {v!r}; known: {', '.join(sorted(allowed))}")
            out[k] = v
        return out

    keys = _names(b, "keys")
    for k in keys:
        if len(k) != 1:
            raise b.sub("keys").fail(k, "a key must be a single character")
    di_raw = _names(b, "di")
    di: dict[int, str] = {}
    for k, v in di_raw.items():
        if not k.isdigit() or not 0 <= int(k) <= 63:
            raise b.sub("di").fail(k, "expected a digital input bit number 0..63")
        di[int(k)] = v
    db = ButtonSettings()
    buttons = ButtonSettings(
        keyboard=b.bool("keyboard", default=db.keyboard),
        ur_di=b.bool("ur_di") if b.has("ur_di") else None,
        di_active_low=b.bool("di_active_low", default=db.di_active_low),
        keys=keys, di=di,
    )
    r = root.sub("robot", required=False)
    host = r.str("host") if r.has("host") else None
    fields_ = {k: v for k, v in r.table.items() if k != "host"}
    if fields_:  # checked now (URConfigError names this file and robot.<field>)
        from drivers.ur import URRobotConfig

        URRobotConfig.from_mapping({"host": host or "127.0.0.2", **fields_}, source,
                                   prefix="robot.")
    robot = RobotLinkSettings(host=host, fields=fields_)
    em = root.sub("emulator", required=False)
    em.unknown_keys({"control_port"})
    control_port = em.int("control_port", default=30100, min=1)
    p = root.sub("perception", required=False)
    p.unknown_keys({"calibration", "serial", "recording", "recording_loop", "worker",
                    "depth_alignment", "convert_on_read", "schedule", "nice"})
    dp = PerceptionSettings()
    perception = PerceptionSettings(
        calibration=p.str("calibration", default=""),
        serial=p.str("serial", default=""),
        recording=p.str("recording", default=""),
        recording_loop=p.bool("recording_loop", default=dp.recording_loop),
        worker=p.str("worker", default=dp.worker, choices=("process", "thread")),
        depth_alignment=p.str("depth_alignment", default=dp.depth_alignment,
                              choices=("patches", "frame")),
        convert_on_read=p.bool("convert_on_read", default=dp.convert_on_read),
        schedule=p.str("schedule", default=dp.schedule, choices=("consumer", "max_rate")),
        nice=p.int("nice", default=dp.nice, min=-20, max=19),
    )
    if perception.nice and perception.worker != "process":
        raise p.fail("nice", 'the nice value is the worker process\'s: set worker = "process"')
    learning = parse_learning(root.sub("learning", required=False))
    trial = parse_trial(root.sub("trial", required=False))
    rec = root.sub("recording", required=False)
    rec.unknown_keys({"at_risk_s"})
    recording = RecordingSettings(at_risk_s=rec.float(
        "at_risk_s", default=RecordingSettings.at_risk_s, min=0.02, max=60.0))
    return StationConfig(source, controller, hmi, buttons, robot, perception, control_port,
                         learning, trial, recording)


def load_station(path: str | Path | None, cfg: CellConfig | None = None) -> StationConfig:
    """Load a station file, or the defaults when ``path`` is None."""
    if path is None:
        return StationConfig()
    return parse_station(read_toml(path), str(Path(path)), cfg)
