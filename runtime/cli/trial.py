"""`hrc-cell trial report SESSION`: the field trial's report (markdown + PNG) from the dataset
a `hrc-cell run --trial A,B` recorded into (runtime/fieldtrial/report.py)."""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("trial", help="the field trial (`hrc-cell run --trial A,B`): its report")
    tsub = p.add_subparsers(dest="trial_command", metavar="SUBCOMMAND")
    tsub.required = True
    r = tsub.add_parser("report", help="write the trial's report (markdown + PNG)")
    r.add_argument("session", help="the dataset directory the run recorded into (--out)")
    r.add_argument("--out", help="where to write trial-N-report.md / .png (default: SESSION)")
    r.add_argument("--trial-id", type=int, help="which trial (default: the last one)")
    r.set_defaults(func=cmd_report)


def cmd_report(args) -> int:
    from runtime.fieldtrial.report import ReportError, write_report

    try:
        rep = write_report(args.session, args.out, args.trial_id)
    except (ReportError, OSError) as e:
        print(f"hrc-cell trial report: {e}", file=sys.stderr)
        return 2
    print(f"{rep.markdown}\n{rep.png}")
    print(f"verdict: {rep.verdict or 'running'} after {rep.tasks} tasks", file=sys.stderr)
    return 0
