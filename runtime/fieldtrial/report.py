"""The field trial's report for the customer (`hrc-cell trial report SESSION`): from the
dataset's events.jsonl (what `hrc-cell run --trial A,B` recorded, across restarts), a markdown
page and a PNG: the per-task times by arm, and the estimate of mean(A) - mean(B) with its
always-valid interval over the tasks, against the margin.

The figures are recomputed from the recorded task times through the same test
(sequential.py), and checked against the verdict the cell recorded: a report never says
something the cell did not decide."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from runtime.fieldtrial.live import FieldTrial, prior_records
from runtime.fieldtrial.settings import TrialSettings


class ReportError(ValueError):
    pass


@dataclass
class TrialReport:
    markdown: Path
    png: Path
    verdict: str | None
    tasks: int


def _dataset_dir(session: str | Path) -> Path:
    p = Path(session)
    if p.is_file():
        p = p.parent
    if not (p / "events.jsonl").exists():
        raise ReportError(f"{p}: no events.jsonl (give the dataset directory `hrc-cell run "
                          "--out` recorded into)")
    return p


def load_trial(session: str | Path, trial_id: int | None = None) -> FieldTrial:
    """The trial as recorded (the last one, or ``trial_id``), rebuilt through the same test."""
    d = _dataset_dir(session)
    recs = prior_records(d)
    heads = [r for r in recs if r.get("kind") == "field_trial"
             and r.get("verdict") in ("started", "resumed")]
    if not heads:
        raise ReportError(f"{d / 'events.jsonl'}: no field trial recorded (kind field_trial)")
    if trial_id is None:
        trial_id = int(heads[-1]["trial_id"])
    head = next((h for h in reversed(heads) if int(h["trial_id"]) == trial_id), None)
    if head is None:
        raise ReportError(f"{d / 'events.jsonl'}: no trial {trial_id} (there are "
                          f"{', '.join(sorted({str(h['trial_id']) for h in heads}))})")
    try:
        st = TrialSettings(**head["settings"])
    except TypeError as e:
        raise ReportError(f"{d / 'events.jsonl'}: field_trial.settings: {e}") from None
    mine = [r for r in recs if r.get("trial_id") == trial_id]
    return FieldTrial(tuple(head["arms"]), st, int(head["seed"]), mine)


def write_report(session: str | Path, out: str | Path | None = None,
                 trial_id: int | None = None) -> TrialReport:
    d = _dataset_dir(session)
    ft = load_trial(d, trial_id)
    recorded = [r for r in ft.records_before if r.get("kind") == "field_trial"
                and r.get("verdict") in ("A", "B", "equivalent", "undecided")]
    if recorded and recorded[-1]["verdict"] != ft.test.verdict:
        raise ReportError(f"{d / 'events.jsonl'}: the recorded verdict "
                          f"{recorded[-1]['verdict']!r} is not what its tasks give "
                          f"({ft.test.verdict!r}): the record is damaged")
    out_dir = Path(out) if out is not None else d
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = f"trial-{ft.trial_id}-report"
    png = out_dir / f"{stem}.png"
    md = out_dir / f"{stem}.md"
    _plot(ft, png)
    md.write_text(_markdown(ft, d, png.name, len(recorded) > 0))
    return TrialReport(md, png, ft.test.verdict, ft.test.tasks)


def _markdown(ft: FieldTrial, d: Path, png_name: str, ended: bool) -> str:
    st = ft.test.state()
    a, b = ft.arms
    s = ft.settings
    verdict = {"A": f"**{a} is faster** than {b} by at least {s.margin_s:g} s per task",
               "B": f"**{b} is faster** than {a} by at least {s.margin_s:g} s per task",
               "equivalent": f"**{a} and {b} are equivalent** within ±{s.margin_s:g} s per task",
               "undecided": f"**no verdict** within the limit of {s.max_tasks} tasks",
               None: "**running**: no verdict yet"}[ft.test.verdict]
    after = (f"The cell went on with **{ft.policy_of(ft.winner)}**"
             + (" (the station's preferred arm on a tie)."
                if ft.test.verdict in ("equivalent", "undecided") else ".")
             if ft.winner else "")

    def num(v, unit=" s"):
        return "-" if v is None else f"{v:+.2f}{unit}"

    lines = [
        f"# Field trial {ft.trial_id}: {a} (A) against {b} (B)",
        "",
        f"Cell record: `{d}`. {verdict}. {after}",
        "",
        "| | |", "|---|---|",
        f"| tasks counted | {st['tasks']} (A {st['tasks_a']}, B {st['tasks_b']}) |",
        f"| tasks not counted (interrupted by a pause, a stop or a fault) | {ft.excluded} |",
        f"| mean exec time per task, A ({a}) | {st['mean_a_s'] or '-'} s |",
        f"| mean exec time per task, B ({b}) | {st['mean_b_s'] or '-'} s |",
        f"| estimate of mean(A) - mean(B) | {num(st['diff_s'])} |",
        f"| its {100 * (1 - s.alpha):g} % always-valid interval | [{num(st['lo_s'])}, "
        f"{num(st['hi_s'])}] |",
        f"| minimum margin | ±{s.margin_s:g} s |",
        "",
        "How it was decided: the two policies ran interleaved by task, in blocks of "
        f"{s.block} tasks holding each policy {s.block // 2} time(s) in a random order (seed "
        f"{ft.seed}), so that a change of operator or of pace during the trial hits both "
        "alike. After every block the difference of the two policies' mean times in it entered "
        "a sequential test, an always-valid confidence sequence (Waudby-Smith et al., "
        "\"Time-uniform central limit theory and asymptotic confidence sequences\", 2021), "
        "which may be looked at after every task: the chance that it ever names a wrong "
        f"winner is at most alpha = {s.alpha:g}. A policy wins when the whole interval lies "
        f"beyond the margin of {s.margin_s:g} s; the two are equivalent when it lies inside "
        f"±{s.margin_s:g} s; at {s.max_tasks} tasks without either the trial ends undecided. "
        "Tasks interrupted by a pause, a protective stop or a fault are not counted (their "
        "place in the order goes to the next task).",
        "",
        f"![per-task times and the estimate over the trial]({png_name})",
        "",
    ]
    return "\n".join(lines) + "\n"


def _plot(ft: FieldTrial, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b = ft.arms
    hist = ft.test.history
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for arm, name, col in (("A", a, "tab:blue"), ("B", b, "tab:orange")):
        xs = [k + 1 for k, (x, _) in enumerate(hist) if x == arm]
        ys = [t for x, t in hist if x == arm]
        ax1.plot(xs, ys, "o", ms=3.5, color=col, label=f"{arm}: {name}")
    ax1.set_ylabel("exec time per task [s]")
    ax1.legend(loc="upper right")
    ax1.set_title(f"Field trial {ft.trial_id}: {a} (A) against {b} (B)")
    path_pts = ft.test.path
    if path_pts:
        xs = [p[0] for p in path_pts]
        ax2.plot(xs, [p[1] for p in path_pts], color="k", label="mean(A) - mean(B)")
        lo = [p[2] for p in path_pts]
        hi = [p[3] for p in path_pts]
        ok = [i for i, v in enumerate(lo) if v == v and abs(v) < 1e9]
        ax2.fill_between([xs[i] for i in ok], [lo[i] for i in ok], [hi[i] for i in ok],
                         color="tab:gray", alpha=0.3,
                         label=f"{100 * (1 - ft.settings.alpha):g} % always-valid interval")
    m = ft.settings.margin_s
    ax2.axhspan(-m, m, color="tab:green", alpha=0.12, label=f"±{m:g} s margin")
    ax2.axhline(0, color="tab:gray", lw=0.8)
    ax2.set_xlabel("tasks of the trial")
    ax2.set_ylabel("difference [s]")
    if path_pts:
        span = max(3 * m, *(abs(p[1]) * 2 for p in path_pts))
        ax2.set_ylim(-span, span)
    ax2.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
