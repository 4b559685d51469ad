"""One run of the cell, put together: backend, recorder, policy (and model), controller, and
optionally the web page and the status line. ``hrc-cell run`` and ``bench/soak.py`` both use
:func:`open_session`; tests use it to run what the operator runs.
"""

from __future__ import annotations

import datetime as _dt
import secrets
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from runtime.backends import Backend, make_backend
from runtime.backends import record_streams as record_streams_into
from runtime.config import CellConfig, cell_origin
from runtime.controller.core import CellController
from runtime.controller.loop import LoopResult, run_loop
from runtime.controller.settings import StationConfig
from runtime.dataset import DatasetWriter
from runtime.scheduling import MODEL_POLICIES


class SessionError(ValueError):
    """A run cannot be set up as asked (the message says which option to change)."""


def load_model(model_dir: str | Path, cfg: CellConfig):
    from runtime.learning.model import SlowdownModel

    return SlowdownModel.load(model_dir, cfg)


def build_policy(name: str, cfg: CellConfig, model: Any = None, seed: int = 0,
                 mc_budget_s: float | None = None):
    from runtime.scheduling import make_policy

    if name == "oracle":
        raise SessionError("the oracle is for evaluation only (it needs the future); "
                           "choose random, round-robin, reactive, greedy or a monte-carlo "
                           "policy")
    if name in MODEL_POLICIES and model is None:
        raise SessionError(f"policy {name!r} needs a trained model: pass --model DIR")
    return make_policy(name, cfg, model=model, seed=seed, mc_budget_s=mc_budget_s)


def default_out(cfg: CellConfig) -> Path:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / f"{cfg.name}-{stamp}"


@dataclass
class Session:
    cfg: CellConfig
    station: StationConfig
    backend: Backend
    controller: CellController
    recorder: DatasetWriter | None
    out: Path | None
    hmi: Any = None  # runtime.hmi.web.HmiServer
    foxglove: Any = None  # runtime.hmi.foxglove.FoxgloveServer
    feed: Any = None  # runtime.hmi.feed.StatusFeed: the snapshot the live views read
    seed: int = 0
    mc_budget_s: float | None = None
    learner: Any = None  # runtime.learning.learner.ContinuousLearner, with a registry
    cpu: Any = None  # runtime.controller.cpuwatch.CpuWatch, in a real-time session
    closed: bool = field(default=False)

    def run(self, *, pace: float = 0.0, max_time_s: float | None = None, should_stop=None,
            on_tick=None) -> LoopResult:
        feed = self.feed
        if feed is not None and feed.sinks:  # the session file's scene, state, decisions
            user = on_tick

            def on_tick() -> None:
                feed.after_tick()
                if user is not None:
                    user()
        return run_loop(self.controller, pace=pace, max_time_s=max_time_s,
                        should_stop=should_stop, on_tick=on_tick)

    def load_staged(self, spec: dict):
        """(policy, model) for a switch given as data, ``{"policy": name, "model": dir or
        None}``: a model policy without a directory keeps the current model. Used by
        :meth:`switch_policy` and, for a recorded switch, by the controller's replay."""
        model = load_model(spec["model"], self.cfg) if spec.get("model") else None
        if model is None and spec["policy"] in MODEL_POLICIES:
            model = self.controller.model
        return build_policy(spec["policy"], self.cfg, model, self.seed, self.mc_budget_s), model

    def switch_policy(self, name: str, model_dir: str | None = None,
                      mode: str | None = None) -> str:
        """Build a policy (and load a model) here, in the caller's thread, and stage it for the
        next task boundary. Returns a label. Used by the web page's policy form."""
        ctl = self.controller
        policy, model = self.load_staged({"policy": name, "model": model_dir})
        if mode is None:
            mode = "collect" if name == "random" else "execute"
        if mode not in ("collect", "execute"):
            raise SessionError(f"mode must be collect or execute, got {mode!r}")
        label = f"{name}" + (f" with {model_dir}" if model_dir else "")
        ctl.stage_policy(policy, model, mode, label)
        return label

    def start_web(self) -> Any:
        from runtime.hmi.web import HmiServer

        h = self.station.hmi
        if self.backend.web_buttons is None:
            raise SessionError("the backend was built without web buttons")
        actions = {}
        if self.learner is not None:  # the page's Retrain and Roll back buttons
            actions = {"retrain": lambda: self.learner.request("operator (web page)"),
                       "rollback": lambda: self.learner.rollback("operator (web page)")}
        self.hmi = HmiServer(self.controller, self.backend.web_buttons, host=h.host,
                             port=h.port, token=h.token, policy_loader=self.switch_policy,
                             snapshot=self.feed.snapshot, actions=actions)
        return self.hmi.start()

    def start_foxglove(self, port: int | None = None) -> Any:
        """Serve /cell/scene, /cell/state, /cell/decision and /cell/model_check live over the
        Foxglove WebSocket protocol (read-only), from the same snapshot as the web page."""
        from runtime.hmi.foxglove import FoxgloveServer

        h = self.station.hmi
        self.foxglove = FoxgloveServer(self.feed, host=h.foxglove_host,
                                       port=h.foxglove_port if port is None else port,
                                       allow_network=h.foxglove_network)
        return self.foxglove.start()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            if self.cpu is not None:
                self.cpu.close()
            if self.learner is not None:
                self.learner.close()
            if self.foxglove is not None:
                self.foxglove.close()
            if self.hmi is not None:
                self.hmi.close()
        finally:
            try:
                self.backend.close()
            finally:
                if self.recorder is not None:
                    self.recorder.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_session(cfg: CellConfig, station: StationConfig | None = None, *,
                 backend: str | Backend = "sim", mode: str = "collect",
                 policy: str | None = None, model_dir: str | Path | None = None,
                 out: str | Path | None = None, record: bool = True,
                 max_tasks: int | None = None, seed: int = 0, web: bool | None = None,
                 keyboard: bool | None = None, autostart: bool | None = None,
                 mc_budget_s: float | None = None, tracker_noise_m: float = 0.0,
                 keyboard_stream=None, record_streams: str | Path | None = None,
                 streams: str | Path | None = None, registry: str | Path | None = None,
                 scenario: str | None = None, trial: str | None = None) -> Session:
    """Set up a run; the backend is connected, the web page not yet started.
    ``record_streams``: also record the session into that directory's session file
    (:mod:`drivers.streams`); ``streams``: the session the ``replay`` backend plays.
    ``registry`` (or the station's ``[learning] registry``): run the registry's current model
    and keep learning into it (runtime/learning/learner.py; not in a replay, which switches
    models where the recording did); ``scenario``: what the retraining process loads
    (default: the cell file the config came from)."""
    station = station or StationConfig()
    lset = station.learning
    registry = registry or lset.registry or None
    reg = None
    if registry is not None and backend != "replay" and streams is None:
        from runtime.learning.registry import Registry

        if model_dir is not None:
            raise SessionError("--model and --registry: the registry says which model runs "
                               "(`hrc-cell models promote ID`); give one of them")
        if not record:
            raise SessionError("continuous learning needs the session recorded (its data)")
        reg = Registry(registry)
        reg.check_cell({"cell": cfg.name, "ops": [a.button for a in cfg.human.areas],
                        "actions": [b.name for b in cfg.robot.boxes]}, f"scenario {cfg.source}")
        if reg.current() is None:
            raise SessionError(f"{reg.root}: no current model: add one (`hrc-cell models add "
                               "--registry DIR MODEL_DIR`)")
        model_dir = reg.model_dir(reg.current())
    explore = lset.exploration()
    if streams is not None:  # a replay explores as the recorded session did
        from drivers.streams import read_meta

        explore = list(read_meta(streams).get("session", {}).get("explore")
                       or [0.0, 0.0, 0.0, 30.0])
    if mode == "collect":  # random, or a heuristic with the exploration share
        from runtime.collect import COLLECT_POLICIES

        policy = policy or lset.collect_policy
        if policy not in COLLECT_POLICIES:
            raise SessionError(f"collect mode records with a policy that needs no model, "
                               f"{', '.join(COLLECT_POLICIES)} (station [learning] "
                               f"collect_policy), not {policy}; use --mode execute for "
                               "another policy")
        if policy != "random" and streams is None and explore[0] == 0.0 \
                and lset.collect_explore > 0.0:
            # a heuristic explores while it collects, so that the data cover the boxes it
            # would not choose (training, off-policy evaluation); the cap twice the share
            e = lset.collect_explore
            explore = [e, max(explore[1], min(1.0, 2.0 * e)), explore[2], explore[3]]
    elif mode == "execute":
        policy = policy or cfg.scheduler.policy
    else:
        raise SessionError(f"mode must be collect or execute, got {mode!r}")
    ftrial = None  # the field trial (runtime/fieldtrial/live.py); a replay runs the recorded one
    tmeta = (read_meta(streams).get("session", {}).get("trial") if streams is not None
             else None)
    if trial is not None or tmeta:
        from runtime.fieldtrial.live import FieldTrialError, open_trial

        try:
            ftrial = open_trial(tmeta["arms"] if tmeta else trial, station.trial, seed, out=out,
                                streams_meta=tmeta, source=station.source)
        except FieldTrialError as e:
            raise SessionError(str(e)) from None
        if mode != "execute":
            raise SessionError("--trial runs the two policies in execute mode (--mode execute)")
        policy = ftrial.policy_of("A")
    model = load_model(model_dir, cfg) if model_dir else None
    pol = build_policy(policy, cfg, model, seed, mc_budget_s)
    arms = None if ftrial is None else {
        a: build_policy(ftrial.policy_of(a), cfg, model, seed, mc_budget_s) for a in "AB"}
    live_camera = (record_streams is not None and backend == "real"
                   and not station.perception.recording)
    be = backend if isinstance(backend, Backend) else make_backend(
        backend, cfg, station, seed=seed, web=web, keyboard=keyboard,
        keyboard_stream=keyboard_stream, tracker_noise_m=tracker_noise_m, streams=streams,
        camera_record_to=Path(record_streams) / "camera.db3" if live_camera else None)
    if record_streams is not None:
        from runtime.controller.manifest import session_manifest

        record_streams_into(be, record_streams, cfg.name, session={
            "mode": mode, "policy": policy, "model": None if model_dir is None
            else str(model_dir), "seed": seed, "max_tasks": max_tasks, "variant": cfg.variant,
            **({"explore": list(explore)} if max(explore[0], explore[2]) > 0 else {}),
            **({"trial": ftrial.meta()} if ftrial is not None else {})},
            manifest=session_manifest(cfg, station, model_dir=model_dir),
            sync_s=station.recording.sync_s)
    recorder = None
    out_path = None
    if record:
        out_path = Path(out) if out is not None else default_out(cfg)
        recorder = DatasetWriter(out_path, cfg.name, cfg.dt_s,
                                 [a.button for a in cfg.human.areas],
                                 [b.name for b in cfg.robot.boxes], cell=cell_origin(cfg),
                                 sync_s=station.recording.sync_s)  # [recording] at_risk_s
    try:
        be.connect()
        settings = station.controller
        if autostart is not None and autostart != settings.autostart:
            from dataclasses import replace

            settings = replace(settings, autostart=autostart)
        exploration = None
        if max(explore[0], explore[2]) > 0:
            from runtime.scheduling.explore import Exploration

            exploration = Exploration(explore[0], explore[1], seed, *explore[2:4])
        ctl = CellController(cfg, be, pol, mode=mode, model=model, recorder=recorder,
                             settings=settings, max_tasks=max_tasks, initial_op=be.initial_op,
                             box_replacement=settings.box_replacement or be.box_replacement,
                             explore=exploration)
        if exploration is not None:  # a drift alarm boosts it (at the recorded tick)
            ctl.event_listeners.append(exploration.on_event)
        if recorder is not None:
            recorder.event(ctl.now_s, "session_start", scenario=cfg.name, backend=be.name,
                           mode=mode, policy=policy, model=None if model_dir is None
                           else str(model_dir), seed=seed, variant=cfg.variant,
                           max_tasks=max_tasks,
                           streams=None if be.streams is None else str(be.streams.path))
    except BaseException:
        be.close()
        if recorder is not None:
            recorder.close()
        raise
    from runtime.hmi.feed import StatusFeed

    feed = StatusFeed(ctl)
    if be.streams is not None and not be.streams.replaying:
        feed.sinks.append(be.streams.view)
    session = Session(cfg, station, be, ctl, recorder, out_path, seed=seed,
                      mc_budget_s=mc_budget_s, feed=feed)
    ctl.policy_loader = session.load_staged
    if ftrial is not None:
        ftrial.attach(ctl, arms, model)
    if reg is not None:
        from runtime.learning.learner import ContinuousLearner

        try:
            session.learner = ContinuousLearner(
                reg, lset, live=out_path, scenario=scenario or cfg.source,
                loader=session.load_staged, seed=seed).attach(ctl).start()
        except BaseException:
            session.close()
            raise
    if be.realtime and not (be.streams is not None and be.streams.replaying):
        from runtime.controller.cpuwatch import CpuWatch, cell_processes

        # which process is short of CPU, for the status (never an event: a replay runs the same)
        session.cpu = ctl.cpu_watch = CpuWatch(cell_processes(ctl, session.learner)).start()
    return session


def new_token() -> str:
    return secrets.token_urlsafe(24)
