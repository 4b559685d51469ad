"""`hrc-cell replay SESSION`: replay a recorded session.

    hrc-cell replay SESSION [--out DIR]
    hrc-cell replay SESSION --shadow --policy P [--model M] [--out DIR] [--mc-budget-s S]

Without ``--shadow``: the strict replay with the recorded policy, model, seed and task count
(what ``hrc-cell run --backend replay --streams SESSION`` does): the same samples and
decisions, or exit 1 where it diverges; its dataset goes into ``--out`` (default
runs/CELL-replay-<UTC time>, beside what `hrc-cell run` records: never into the session, which
may be on read-only storage). With ``--shadow``: P runs beside the recording at every recorded
decision and never stops it (``runtime.experiments.shadow``); the report goes into ``--out``
(default runs/CELL-shadow-P-<UTC time>): ``shadow.md``, ``shadow.json``, ``shadow.png``. For a
camera session the perception runs again on the RealSense recording beside the session file
(``--no-camera`` skips it). SESSION is the session's directory or its .mcap file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="replay a session: strict, or --shadow with another "
                       "policy/model (a report of what it would have done)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("session", help="the session's directory or its .mcap file")
    p.add_argument("--shadow", action="store_true", help="run --policy beside the recording "
                   "at every decision; never stops; writes a report")
    p.add_argument("--policy", help="shadow: the policy to compare (random, round-robin, "
                   "reactive, greedy, monte-carlo, monte-carlo-fresh, monte-carlo-ops)")
    p.add_argument("--model", help="shadow: its model directory")
    p.add_argument("--config", help="the cell (default: the session's scenario)")
    p.add_argument("--out", help="strict: the replay's dataset directory; shadow: the report's "
                   "(default runs/CELL-replay-<UTC time> or runs/CELL-shadow-POLICY-<UTC "
                   "time>)")
    p.add_argument("--mc-budget-s", type=float, help="shadow Monte Carlo: its time budget "
                   "per decision when the recording has no rollout count")
    p.add_argument("--no-camera", action="store_true", help="shadow: do not run the "
                   "perception again on the camera recording")
    p.set_defaults(func=cmd_replay)


def default_out(session: str, what: str) -> Path:
    """runs/CELL-WHAT-<UTC time>, as `hrc-cell run` names its datasets (CELL: the session's
    cell)."""
    import datetime as _dt

    from drivers.streams import read_meta

    meta = read_meta(session)
    cell = meta.get("cell") if isinstance(meta.get("cell"), dict) else {}
    name = cell.get("name") or meta.get("scenario") or "session"
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / f"{Path(str(name)).stem}-{what}-{stamp}"


def cmd_replay(args) -> int:
    from drivers.streams import StreamDivergence, StreamError
    from runtime.config import ConfigError
    from runtime.controller.session import SessionError

    try:
        if args.shadow:
            if not args.policy:
                raise SessionError("--shadow needs --policy (and --model for a learned one)")
            from runtime.experiments.shadow import shadow_replay

            out = args.out or default_out(args.session, f"shadow-{args.policy}")
            rep = shadow_replay(args.session, args.policy, args.model, out=out,
                                config=args.config, mc_budget_s=args.mc_budget_s,
                                camera=not args.no_camera)
            print(f"shadow report: {Path(out) / 'shadow.md'}", file=sys.stderr)
            print(json.dumps({"decisions": len(rep.decisions), "agreement": rep.agreement,
                              "camera": rep.camera, "shadow_speed_x": rep.shadow_speed_x,
                              "report": str(Path(out) / "shadow.json")}))
            return 0
        if args.policy or args.model:
            raise SessionError("--policy/--model are for --shadow (a strict replay runs the "
                               "recorded ones; `hrc-cell run --backend replay --policy P` "
                               "stops where P first decides otherwise)")
        from runtime.cli.run import main_replay

        out = args.out or default_out(args.session, "replay")
        print(f"replay dataset: {out}", file=sys.stderr)
        return main_replay(args.session, str(out), args.config)
    except StreamDivergence as e:
        print(f"hrc-cell replay: replay diverged: {e}", file=sys.stderr)
        return 1
    except (StreamError, ConfigError, SessionError, ValueError, OSError) as e:
        print(f"hrc-cell replay: {e}", file=sys.stderr)
        return 2
