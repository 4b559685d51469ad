"""`hrc-cell run`: the operator's entry point.

    hrc-cell run --config cell.toml [--station station.toml] [--backend sim|emulator|real]
                 [--mode collect|execute] [--policy NAME] [--model DIR] [--out DATASET_DIR]
                 [--record-streams DIR]
    hrc-cell run --config cell.toml --backend replay --streams DIR [--mode ...] [--policy ...]

Runs the cell controller until the operator stops it (or ``--tasks``/``--hours`` is reached),
recording the 10 Hz dataset and every event into ``--out`` (appended to if it exists). A status
line is shown in the terminal and the web page is served on localhost (the address is
printed). Keys on the terminal: 1..9 operations, s start, p pause, r resume, a ack, f finish,
q stop, b boxes replaced (the station file can change them). Ctrl-C stops the robot and ends
the run; everything recorded until then is on disk.

On the ``sim`` backend the run is in virtual time, as fast as the CPU allows, unless
``--pace`` asks for a multiple of real time (``--pace 1`` to watch it on the web page); it
starts by itself and stops after the cell's ``tasks_per_run`` unless told otherwise.

On the ``emulator`` backend the run starts the UR controller emulator itself (a separate
process on a free loopback address, 127.0.0.2 if free) and stops it at the end, unless the
station file names a running one with ``[robot] host`` (started with ``hrc-cell emulator
--host ADDRESS --scenario CELL``); ``--autostart`` starts the cell without the start button.

``--record-streams DIR`` also records the session into DIR/session.mcap (MCAP: every call the
controller makes on its devices, and the channels /cell/scene, /cell/state, /cell/decision,
/cell/model_check that Foxglove shows with foxglove/hrc-cell.json); ``--backend replay
--streams DIR`` runs the controller on that recording instead of devices, as fast as it can
and without live buttons. By default it runs the recorded mode, policy, model, seed, variant
and task count, and so reproduces the session (the same dataset); with another ``--policy`` or
``--model`` it runs until that one first commands otherwise, and says where (exit 1); to watch
another policy decide over the whole session, see ``hrc-cell replay --shadow``. A recording
cut short (a crash, a kill) replays up to its last complete chunk. ``--foxglove`` serves the
same channels live on a local WebSocket (Foxglove protocol, read-only;
``[hmi] foxglove_host/foxglove_port``, 127.0.0.1:8766 by default).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from runtime.backends import BACKENDS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the cell: state machine, recorder, scheduler, HMI",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True,
                   help="cell file (TOML) or the name of a packaged scenario")
    p.add_argument("--station", help="station file (TOML): HMI, buttons, robot host, "
                   "calibration file, timeouts (see runtime/controller/settings.py)")
    p.add_argument("--backend", choices=BACKENDS, default="sim")
    p.add_argument("--record-streams", metavar="DIR", help="also record the session into "
                   "DIR/session.mcap (a new file), for `--backend replay` and Foxglove")
    p.add_argument("--streams", metavar="DIR", help="replay backend: the session (its "
                   "directory or its .mcap file)")
    p.add_argument("--foxglove", action="store_true", help="serve /cell/scene, /cell/state, "
                   "/cell/decision, /cell/model_check live to Foxglove (WebSocket, "
                   "[hmi] foxglove_host:foxglove_port, default 127.0.0.1:8766)")
    p.add_argument("--foxglove-port", type=int, help="the Foxglove server's port (0: any free "
                   "one; default the station's)")
    p.add_argument("--mode", choices=("collect", "execute"),
                   help="collect (default): random policy, or the station's [learning] "
                   "collect_policy / --policy (a heuristic: with explore_epsilon, each "
                   "decision's probability recorded), for training data; execute: "
                   "--policy with --model (replay: default the recorded run's)")
    p.add_argument("--policy", help="execute mode: random, round-robin, reactive, greedy, "
                   "monte-carlo, monte-carlo-fresh, monte-carlo-ops (default: the cell's "
                   "[scheduler] policy)")
    p.add_argument("--model", help="model directory (needed by greedy and the monte-carlo "
                   "policies)")
    p.add_argument("--registry", help="a model registry (`hrc-cell models`): run its current "
                   "model and keep learning (retrain on drift, validated swap at a task "
                   "boundary; station [learning], runtime/learning/learner.py)")
    p.add_argument("--trial", metavar="A,B", help="a field trial of two policies (e.g. "
                   "greedy,reactive): interleaved by task, a sequential test after every task, "
                   "then the winner runs (station [trial]; runtime/fieldtrial/); resumed from "
                   "--out's record after a restart")
    p.add_argument("--out", help="dataset directory to record into "
                   "(default: runs/<cell>-<UTC time>)")
    p.add_argument("--tasks", type=int, help="stop after this many tasks "
                   "(sim default: the cell's tasks_per_run; hardware: until stopped)")
    p.add_argument("--hours", type=float, help="stop after this many hours of cell time")
    p.add_argument("--variant", type=int, choices=(1, 2), help="override the cell's variant")
    p.add_argument("--seed", type=int, help="seed of the simulator and the policy (default 0; "
                   "replay: the recorded run's)")
    p.add_argument("--pace", type=float, default=0.0,
                   help="sim: run at this multiple of real time (0: as fast as possible)")
    p.add_argument("--mc-budget-s", type=float, help="Monte Carlo planning budget per decision")
    p.add_argument("--autostart", action=argparse.BooleanOptionalAction, default=None,
                   help="start without the operator's start button (default: on for sim)")
    p.add_argument("--no-web", action="store_true", help="do not serve the web page")
    p.add_argument("--port", type=int, help="web page port (default: the station's, 8765)")
    p.add_argument("--no-status", action="store_true", help="no status line")
    p.add_argument("--summary-json", help="write a JSON summary of the run to this file")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("streams", help="what a session holds (for --backend replay); "
                       "--convert: a JSON-lines recording into a session file")
    p.add_argument("directory", help="the session's directory (or its .mcap file)")
    p.add_argument("--convert", action="store_true", help="convert DIR/streams.jsonl "
                   "(version 2, before MCAP) into DIR/session.mcap, then summarize it")
    p.set_defaults(func=cmd_streams)


def cmd_streams(args) -> int:
    from drivers.streams import StreamError, StreamReplay

    try:
        if args.convert:
            from drivers.streams.legacy import convert

            path, n = convert(args.directory)
            print(f"converted {n} calls into {path}", file=sys.stderr)
        summary = StreamReplay(args.directory, check_files=False).summary()
    except (StreamError, FileExistsError) as e:
        print(f"hrc-cell streams: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


def cmd_run(args) -> int:
    from dataclasses import replace

    from drivers.base import DeviceError
    from drivers.streams import StreamDivergence, StreamError, read_meta
    from runtime.backends import BackendError
    from runtime.config import ConfigError, load_scenario
    from runtime.controller.session import SessionError, open_session
    from runtime.controller.settings import load_station
    from runtime.hmi.status import StatusLine

    try:
        cfg = load_scenario(args.config)
        if args.variant:
            cfg = cfg.with_variant(args.variant)
        station = load_station(args.station, cfg)
        if args.port is not None:
            station = replace(station, hmi=replace(station.hmi, port=args.port))
        replay = args.backend == "replay"
        if args.no_web or replay:  # a replay's button presses are the recorded ones
            station = replace(station, hmi=replace(station.hmi, web=False))
        if args.streams and not replay:
            raise BackendError("--streams is for --backend replay (to record: "
                               "--record-streams DIR)")
        sim = args.backend in ("sim", "replay")
        rec = read_meta(args.streams).get("session", {}) if replay and args.streams else {}
        if rec and args.variant is None and rec.get("variant") in (1, 2):
            cfg = cfg.with_variant(rec["variant"])
        if rec and args.mode is None and args.policy is None and args.model is None:
            args.mode, args.policy, args.model = rec.get("mode"), rec.get("policy"), rec.get(
                "model")  # the recorded run, unless another policy or model is asked for
        args.mode = args.mode or ("execute" if args.trial else "collect")
        args.seed = args.seed if args.seed is not None else rec.get("seed", 0)
        max_tasks = args.tasks if args.tasks is not None else (
            rec["max_tasks"] if "max_tasks" in rec else
            cfg.tasks_per_run if sim and args.hours is None else None)
        autostart = args.autostart if args.autostart is not None else (True if sim else None)
        session = open_session(cfg, station, backend=args.backend, mode=args.mode,
                               policy=args.policy, model_dir=args.model, out=args.out,
                               max_tasks=max_tasks, seed=args.seed, autostart=autostart,
                               mc_budget_s=args.mc_budget_s, keyboard=False if replay else None,
                               record_streams=args.record_streams, streams=args.streams,
                               registry=None if replay else args.registry,
                               scenario=args.config, trial=None if replay else args.trial)
    except (ConfigError, SessionError, ValueError, OSError, DeviceError, BackendError,
            StreamError) as e:
        print(f"hrc-cell run: {e}", file=sys.stderr)
        return 2
    ctl = session.controller
    status = None if args.no_status or not station.hmi.status_line else StatusLine(sys.stderr)
    stop_requested = []

    def on_signal(signum, frame) -> None:
        stop_requested.append(signum)
        ctl.command("stop", "signal")
        if len(stop_requested) > 2:  # the third Ctrl-C: leave now
            raise KeyboardInterrupt

    if station.hmi.web:
        try:
            hmi = session.start_web()
        except OSError as e:
            session.close()
            print(f"hrc-cell run: the web page cannot listen on {station.hmi.host}:"
                  f"{station.hmi.port}: {e.strerror} (use --port, or --no-web)", file=sys.stderr)
            return 2
        print(f"web page: {hmi.url}", file=sys.stderr)
    if args.foxglove:
        try:
            fox = session.start_foxglove(args.foxglove_port)
        except (OSError, RuntimeError, ValueError) as e:
            session.close()
            print(f"hrc-cell run: the Foxglove server cannot start: {e}", file=sys.stderr)
            return 2
        print(f"foxglove: {fox.url}", file=sys.stderr)
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"recording into {session.out} ({args.backend}, {args.mode}, "
              f"policy {ctl.policy.name})", file=sys.stderr)
        if getattr(ctl, "field_trial", None) is not None:
            print(f"field trial: {ctl.field_trial.describe()}", file=sys.stderr)
        if session.learner is not None:
            print(f"model {session.learner.running_id} of {session.learner.registry.root}: "
                  "retraining on drift", file=sys.stderr)
        if not sim and not station.controller.autostart and not args.autostart:
            print("press start (web page or 's') to begin", file=sys.stderr)
        on_tick = None
        if status is not None:
            def on_tick() -> None:
                if ctl.ticks % 5 == 0 or ctl.finished:
                    status.update(ctl.snapshot(history=False))
        try:
            res = session.run(pace=args.pace,
                              max_time_s=None if args.hours is None else args.hours * 3600.0,
                              on_tick=on_tick)
        except StreamDivergence as e:
            print(f"hrc-cell run: replay diverged: {e}", file=sys.stderr)
            return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if status is not None:
            status.update(ctl.snapshot(history=False), force=True)
            status.close()
        session.close()
    streams = session.backend.streams
    if replay and streams is not None and streams.remaining == 0 and not ctl.finished:
        print(f"replay: the recording ends here ({streams.path})", file=sys.stderr)
    summary = {
        "state": res.final_state, "tasks": ctl.tasks_done, "samples": ctl.samples,
        "cell_time_s": round(res.virtual_s, 1), "wall_s": round(res.wall_s, 2),
        "mean_exec_time_s": (round(ctl.exec_time_sum_s / ctl.tasks_done, 3)
                             if ctl.tasks_done else None),
        "mean_scaling": (round(ctl.scaling_sum / ctl.tasks_done, 4)
                         if ctl.tasks_done else None),
        "fault": ctl.fault_reason, "dataset": str(session.out),
        "timing": ctl.timing.summary(ctl),
        **({"streams": str(streams.path)} if streams is not None else {}),
        **({"learning": session.learner.status()} if session.learner is not None else {}),
        **({"field_trial": ctl.field_trial.status()}
           if getattr(ctl, "field_trial", None) is not None else {}),
        # which process of the cell waited for a core (runtime/controller/cpuwatch.py)
        **({"cpu": session.cpu.summary()} if session.cpu is not None else {}),
    }
    if args.summary_json:
        with open(args.summary_json, "w") as f:
            json.dump(summary, f, indent=2)
    print(json.dumps(summary))
    return 0 if ctl.fault_reason is None else 1


def main_replay(session: str, out: str, config: str | None = None) -> int:
    """`hrc-cell replay SESSION` (strict): `hrc-cell run --backend replay` on the session's
    own cell (a packaged scenario, or the cell file the manifest holds, written into ``out``),
    without the web page and the status line."""
    from drivers.streams import read_meta
    from runtime.config import scenario_names

    meta = read_meta(session)
    if config is None:
        config = meta.get("scenario")
        toml = (meta.get("cell") or {}).get("toml")
        if config not in scenario_names() and toml:
            Path(out).mkdir(parents=True, exist_ok=True)
            config = str(Path(out) / "cell.toml")
            Path(config).write_text(toml)
    return main_args(["--config", str(config), "--backend", "replay", "--streams", session,
                      "--out", out, "--no-web", "--no-status"])


def main_args(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="hrc-cell")
    register(p.add_subparsers())
    args = p.parse_args(["run", *argv])
    return args.func(args)
