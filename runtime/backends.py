"""Builds the devices the cell controller runs on, from the cell and station configs.

``make_backend("sim" | "emulator" | "real", cfg, station)`` returns a :class:`Backend`: the
robot, the human tracker, the operator buttons (all behind the ``drivers.base`` interfaces),
the clock, and whether it runs in real time. The controller cannot tell them apart.

- ``sim``: :class:`sim_backends.cell.SimCell` in virtual time. The simulated operator presses
  the operation buttons; boxes (variant 2) are replaced after ``cell.box_replace_s``. The
  cell's fault-injection API is reachable as ``backend.sim``.
- ``emulator``: the real ur_rtde client (``drivers.ur.URRobot``) against the UR controller
  emulator (``sim_backends.ur_emulator``, a separate process), with the simulated operator;
  real time. The backend starts the emulator itself when it connects and stops it when it
  closes, unless the station names a running one with ``[robot] host``
  (:mod:`runtime.emulator_link`).
- ``real``: the UR5e over RTDE and the RealSense human tracker with the camera-to-robot
  calibration file (``[perception] calibration``; ``recording`` replays a recorded session
  instead of the live camera); operator buttons on the UR digital inputs (``[buttons] ur_di``,
  on by default), the keyboard and the web page; real time.
- ``replay``: a session (:mod:`drivers.streams`, recorded by :func:`record_streams` on any
  of the three): the clock, robot, tracker and buttons answer every call as they did when it
  was recorded; the loop runs as recorded (real time or not) on the recorded clock; no live
  buttons. A camera session's RealSense recording must be beside its session file.

Hardware drivers are imported only when their backend is built.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from drivers.base import ButtonSource, Clock, HumanTracker, Robot, WallClock
from drivers.buttons import CombinedButtons, KeyboardButtons, URDigitalInputButtons, WebButtons
from runtime.config import CellConfig, ConfigError
from runtime.controller.settings import StationConfig, di_map, key_map, valid_buttons

BACKENDS = ("sim", "emulator", "real", "replay")


class BackendError(RuntimeError):
    """A backend cannot be built (names what is missing)."""


@dataclass
class Backend:
    name: str
    robot: Robot
    tracker: HumanTracker
    buttons: ButtonSource  # a CombinedButtons, or its stream tap / replay
    clock: Clock
    realtime: bool
    box_replacement: str = "button"  # variant 2: how the controller learns boxes were replaced
    initial_op: int | None = None  # operation known at start (the simulated operator's)
    sim: object | None = None  # the SimCell (fault injection) when there is one
    streams: object | None = None  # drivers.streams.StreamWriter / StreamReplay, if any
    camera: str | None = None  # the RealSense recording the tracker plays or records into
    web_buttons: WebButtons | None = None
    keyboard: KeyboardButtons | None = None
    emulator: object | None = None  # runtime.emulator_link.EmulatorLink (emulator backend)
    openers: list[Callable[[], None]] = field(default_factory=list)  # before the devices
    closers: list[Callable[[], None]] = field(default_factory=list)  # after them

    def connect(self) -> None:
        for fn in self.openers:  # e.g. start the emulator process the robot connects to
            fn()
        self.robot.connect()
        self.tracker.connect()
        self.buttons.connect()

    def close(self) -> None:
        """Disconnect everything (best effort: one failure does not keep the others open)."""
        errors = []
        for dev in (self.buttons, self.tracker, self.robot):
            try:
                if dev.is_connected:
                    dev.disconnect()
            except Exception as e:
                errors.append(f"{dev.name}: {e}")
        for fn in self.closers:
            try:
                fn()
            except Exception as e:
                errors.append(str(e))
        if errors:
            print("backend close: " + "; ".join(errors), file=sys.stderr)

    def __enter__(self) -> Backend:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _extra_sources(cfg: CellConfig, station: StationConfig, clock: Clock, robot: Robot,
                   web: bool, keyboard: bool | None, keyboard_stream: TextIO | None,
                   ur_di: bool) -> tuple[list[ButtonSource], WebButtons | None,
                                         KeyboardButtons | None]:
    sources: list[ButtonSource] = []
    web_src = kb = None
    if web:
        web_src = WebButtons(valid_buttons(cfg), clock.now_s)
        sources.append(web_src)
    use_kb = station.buttons.keyboard if keyboard is None else keyboard
    if use_kb and (keyboard_stream is not None or sys.stdin.isatty()):
        kb = KeyboardButtons(key_map(station, cfg), clock.now_s, keyboard_stream)
        sources.append(kb)
    if ur_di:
        sources.append(URDigitalInputButtons(robot, di_map(station, cfg),
                                             station.controller.debounce_s,
                                             station.buttons.di_active_low))
    return sources, web_src, kb


def make_backend(name: str, cfg: CellConfig, station: StationConfig | None = None, *,
                 seed: int = 0, web: bool | None = None, keyboard: bool | None = None,
                 keyboard_stream: TextIO | None = None, tracker_noise_m: float = 0.0,
                 joint_model: bool = False, streams: str | Path | None = None,
                 camera_record_to: str | Path | None = None) -> Backend:
    """Build (not connect) the backend ``name``. ``web``/``keyboard`` override the station.
    ``joint_model`` (sim): report real joint angles (analytic IK on every reading, ~10x
    slower); the controller does not need them, so they are off by default. ``streams``
    (replay): the session's directory (or file). ``camera_record_to`` (real, live camera):
    also record the camera into that ``.db3`` file."""
    station = station or StationConfig()
    use_web = station.hmi.web if web is None else web
    debounce = station.controller.debounce_s
    if name == "sim":
        from sim_backends.cell import SimCell

        cell = SimCell(cfg, seed=seed, tracker_noise_m=tracker_noise_m, joint_model=joint_model)
        extra, web_src, kb = _extra_sources(cfg, station, cell.clock, cell.robot, use_web,
                                            keyboard, keyboard_stream, ur_di=False)
        buttons = CombinedButtons([cell.buttons, *extra], debounce)
        return Backend("sim", cell.robot, cell.tracker, buttons, cell.clock, realtime=False,
                       box_replacement="timer", initial_op=cfg.human.start_area, sim=cell,
                       web_buttons=web_src, keyboard=kb)
    if name == "emulator":
        return _make_emulator(cfg, station, seed, use_web, keyboard, keyboard_stream, debounce)
    if name == "real":
        return _make_real(cfg, station, use_web, keyboard, keyboard_stream, debounce,
                          camera_record_to)
    if name == "replay":
        if streams is None:
            raise BackendError("the replay backend needs a session (--streams DIR)")
        return _make_replay(cfg, streams)
    raise BackendError(f"unknown backend {name!r}; choose from {', '.join(BACKENDS)}")


def _ur_robot(cfg: CellConfig, station: StationConfig, default_host: str | None):
    from drivers.ur import URRobotConfig, named_poses_from_robot_config
    from drivers.ur.driver import URRobot

    host = station.robot.host or default_host
    if host is None:
        raise ConfigError(station.source, "robot.host",
                          "the real backend needs the UR controller's address")
    fields = dict(station.robot.fields)
    fields.setdefault("model", cfg.robot.model)
    poses = named_poses_from_robot_config(cfg.robot)
    poses.update(fields.pop("named_poses", {}) or {})
    table = {"host": host, **fields, "named_poses": poses}
    return URRobot(URRobotConfig.from_mapping(table, station.source, prefix="robot."))


def _make_emulator(cfg, station, seed, use_web, keyboard, keyboard_stream, debounce) -> Backend:
    from runtime.emulator_link import emulator_link
    from sim_backends.ur_emulator.human import EmulatedHuman

    link = emulator_link(cfg, station)  # [robot] host's, or one started at connect
    clock = WallClock()  # URRobot and EmulatedHuman stamp readings with time.monotonic()
    robot = _ur_robot(cfg, station, link.host)
    human = EmulatedHuman(cfg, robot.host, seed=seed, control_port=station.emulator_control_port)
    extra, web_src, kb = _extra_sources(cfg, station, clock, robot, use_web, keyboard,
                                        keyboard_stream, ur_di=bool(station.buttons.ur_di))
    buttons = CombinedButtons([human.buttons, *extra], debounce)
    return Backend("emulator", robot, human.tracker, buttons, clock, realtime=True,
                   box_replacement="timer", initial_op=cfg.human.start_area, sim=human,
                   web_buttons=web_src, keyboard=kb, emulator=link, openers=[link.open],
                   closers=[link.close])


def _make_real(cfg, station, use_web, keyboard, keyboard_stream, debounce,
               camera_record_to=None) -> Backend:
    if not station.perception.calibration:
        raise ConfigError(station.source, "perception.calibration",
                          "the real backend needs the camera-to-robot calibration file")
    from drivers.perception.factory import make_tracker_from_config
    from drivers.perception.tracker import TrackerConfig
    from drivers.realsense.camera import PlaybackCameraConfig, RealSenseCameraConfig

    clock = WallClock()
    robot = _ur_robot(cfg, station, None)
    pc = station.perception
    how = {"depth_alignment": pc.depth_alignment, "convert_on_read": pc.convert_on_read}
    camera = (PlaybackCameraConfig(path=pc.recording, real_time=True, loop=pc.recording_loop,
                                   **how) if pc.recording
              else RealSenseCameraConfig(serial=pc.serial, record_to="" if camera_record_to
                                         is None else str(camera_record_to), **how))
    tracker = make_tracker_from_config(TrackerConfig(
        camera=camera, extrinsics_path=pc.calibration, time_base="host", threaded=True,
        worker=pc.worker, schedule=pc.schedule, nice=pc.nice))
    extra, web_src, kb = _extra_sources(cfg, station, clock, robot, use_web, keyboard,
                                        keyboard_stream, ur_di=station.buttons.ur_di is not False)
    buttons = CombinedButtons(extra, debounce)
    return Backend("real", robot, tracker, buttons, clock, realtime=True,
                   box_replacement="button", web_buttons=web_src, keyboard=kb,
                   camera=pc.recording or (None if camera_record_to is None
                                           else str(camera_record_to)))


def record_streams(be: Backend, directory: str | Path, scenario: str,
                   session: dict | None = None, manifest: dict | None = None,
                   sync_s: float | None = None) -> Backend:
    """Wrap ``be``'s clock, robot, tracker and buttons so that every call is also written to
    the session file ``directory/session.mcap`` (a new file; closed with the backend).
    ``session``: how the run was set up (mode, policy, model, seed, tasks), the replay's
    defaults; ``manifest``: the descriptive part of the manifest
    (``runtime.controller.manifest.session_manifest``). A camera recording the tracker plays
    is copied beside the session file (one it records into is written there)."""
    import shutil

    from drivers.streams import StreamWriter, robot_meta, tap

    d = Path(directory)
    man = dict(manifest or {})
    if be.camera:
        src = Path(be.camera)
        dst = src if src.parent.resolve() == d.resolve() else d / f"camera{src.suffix}"
        if dst != src:
            d.mkdir(parents=True, exist_ok=True)
            if dst.exists():
                raise FileExistsError(f"{dst}: a camera recording is already there")
            shutil.copyfile(src, dst)
        man["camera"] = {"file": dst.name, "bytes": dst.stat().st_size if dst.exists()
                         else None, "source": str(src)}
    meta = {**man, "scenario": scenario, "backend": be.name, "realtime": bool(be.realtime),
            "box_replacement": be.box_replacement, "initial_op": be.initial_op,
            **robot_meta(be.robot), "session": dict(session or {})}
    w = StreamWriter(d, meta, sync_s=sync_s)  # fsynced every sync_s ([recording])
    be.clock, be.robot, be.tracker, be.buttons = tap(be.clock, be.robot, be.tracker,
                                                     be.buttons, w)
    be.streams = w
    be.closers.append(w.close)
    return be


def _make_replay(cfg: CellConfig, streams: str | Path) -> Backend:
    from drivers.streams import StreamError, StreamReplay

    rp = StreamReplay(streams)
    rec = rp.meta.get("scenario")
    if rec != cfg.name:
        raise StreamError(rp.path, 0, "manifest.scenario",
                          f"recorded on {rec!r}, replayed on {cfg.name!r}")
    clock, robot, tracker, buttons = rp.devices()
    # as recorded: a real-time loop asks the clock before each tick, a virtual-time one not
    return Backend("replay", robot, tracker, buttons, clock,
                   realtime=bool(rp.meta.get("realtime", False)),
                   box_replacement=rp.meta.get("box_replacement", "button"),
                   initial_op=rp.meta.get("initial_op"), streams=rp)
