"""The field trial on the live cell (`hrc-cell run ... --trial A,B`).

:class:`FieldTrial` listens to the controller's events (``event_listeners``, as the learner
does) and switches policies the way every switch is made: ``CellController.stage_policy``,
applied at the next task boundary, which a session file records (``controller.staged``) and a
replay applies where it was recorded. Per task of the trial, all recorded through the
controller's events (the dataset's events.jsonl):

- ``trial_arm`` before the task starts (when its policy is staged): its slot, arm and policy;
- ``trial_task`` when it ends: its time, whether it counts (a task that a pause, a protective
  stop or a fault interrupted, or that ran another policy, does not: its slot goes to the next
  task), and the sequential test's state after it (sequential.py);
- ``field_trial``: ``started`` / ``resumed`` (arms, seed, settings), and the verdict, after
  which the cell goes on with the winner (on ``equivalent`` or ``undecided``: the station's
  preferred arm).

A restart resumes from the record: :func:`prior_records` reads the dataset's events.jsonl (a
run appends to its ``--out``) or, in a replay, the session file's meta (``session.trial``,
written when the session is recorded), and the counted tasks are fed through the same test
again; the schedule needs nothing stored (schedule.py). So a trial resumed after a restart
reaches the verdict an uninterrupted one reaches on the same tasks.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from runtime.fieldtrial.schedule import BlockSchedule
from runtime.fieldtrial.sequential import SequentialTest
from runtime.fieldtrial.settings import TrialSettings

log = logging.getLogger("hrc_cell.fieldtrial")

TRIAL_KINDS = ("field_trial", "trial_task", "trial_arm")


class FieldTrialError(ValueError):
    pass


def parse_arms(text: str) -> tuple[str, str]:
    """``"greedy,reactive"`` -> ("greedy", "reactive")."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2 or not all(parts):
        raise FieldTrialError(f"--trial expects two policies A,B (e.g. greedy,reactive), got "
                              f"{text!r}")
    return parts[0], parts[1]


def winner_on_tie(arms: tuple[str, str], prefer: str, source: str = "station") -> str:
    """The arm ("A"/"B") the station prefers on a tie; ``prefer``: first, second or a name."""
    if prefer == "first":
        return "A"
    if prefer == "second":
        return "B"
    if prefer in arms:
        return "A" if arms[0] == prefer else "B"
    raise FieldTrialError(f"{source}: trial.prefer: expected first, second or one of the "
                          f"trial's policies ({', '.join(arms)}), got {prefer!r}")


def prior_records(out: str | Path | None = None, meta: dict | None = None) -> list[dict]:
    """The trial's events recorded before this run: from a dataset's events.jsonl (``out``),
    or the list a session file's meta holds (``meta``: its ``session.trial.records``)."""
    if meta is not None:
        return [dict(r) for r in (meta.get("records") or [])]
    if out is None:
        return []
    path = Path(out) / "events.jsonl"
    if not path.exists():
        return []
    from runtime.jsonl import read_jsonl

    rows, _cut = read_jsonl(path)
    return [r for r in rows if isinstance(r, dict) and r.get("kind") in TRIAL_KINDS]


class FieldTrial:
    """``arms``: the two policies' names; ``seed``: the schedule's (the session's seed, or the
    resumed trial's); ``records``: :func:`prior_records`."""

    def __init__(self, arms: tuple[str, str], settings: TrialSettings | None = None,
                 seed: int = 0, records: list[dict] | None = None,
                 source: str = "station") -> None:
        self.arms = tuple(arms)
        self.settings = settings or TrialSettings()
        self.tie_arm = winner_on_tie(self.arms, self.settings.prefer, source)
        self.seed = int(seed)
        self.trial_id = 1
        self.resumed = False
        self.records_before: list[dict] = []
        self._resume(records or [])
        self.schedule = BlockSchedule(self.seed, self.settings.block)
        self.test = SequentialTest(self.settings.config())
        self.excluded = 0
        self.winner: str | None = None  # "A" / "B" once the trial has ended
        self._replayed = 0
        for r in self.records_before:  # the counted tasks before the restart, in order
            if r.get("kind") == "trial_task":
                if r.get("counted"):
                    self._count(r["arm"], float(r["exec_time_s"]))
                else:
                    self.excluded += 1
                self._replayed += 1
        self.ctl: Any = None
        self.policies: dict[str, Any] = {}
        self._cur: dict | None = None  # the trial's task running now
        self._staged_slot: int | None = None

    # ------------------------------------------------------------------ the record
    def header(self) -> dict:
        return {"trial_id": self.trial_id, "arms": list(self.arms), "seed": self.seed,
                "settings": self.settings.as_dict()}

    def _resume(self, records: list[dict]) -> None:
        """Take up the last trial of ``records`` when it was run with these arms and settings
        (its own seed); otherwise this is a new trial (the next id)."""
        heads = [r for r in records if r.get("kind") == "field_trial"
                 and r.get("verdict") in ("started", "resumed")]
        ids = [int(r.get("trial_id", 0)) for r in heads]
        if not heads:
            return
        last = heads[-1]
        same = (tuple(last.get("arms") or ()) == self.arms
                and last.get("settings") == self.settings.as_dict())
        if not same:
            self.trial_id = max(ids) + 1
            return
        self.trial_id = int(last["trial_id"])
        self.seed = int(last["seed"])
        self.resumed = True
        self.records_before = [r for r in records if r.get("trial_id") == self.trial_id
                               and r.get("kind") in ("trial_task", "field_trial")]

    def meta(self) -> dict:
        """What a session file's meta keeps of this trial, for its replay: the header and the
        records of the trial before this run."""
        return {**self.header(), "records": self.records_before}

    # ------------------------------------------------------------------ the test
    def _count(self, arm: str, t: float) -> None:
        if self.test.observe(arm, t) is not None:
            v = self.test.verdict
            self.winner = v if v in ("A", "B") else self.tie_arm

    @property
    def done(self) -> bool:
        return self.winner is not None

    def policy_of(self, arm: str) -> str:
        return self.arms[0] if arm == "A" else self.arms[1]

    # ------------------------------------------------------------------ on the controller
    def attach(self, ctl, policies: dict[str, Any], model: Any = None) -> FieldTrial:
        """``policies``: arm -> a built policy (both built once: a switch back never needs a
        model the other arm dropped); ``model``: the session's model, kept for both arms."""
        self.ctl = ctl
        self.policies = dict(policies)
        self.model = model
        ctl.event_listeners.append(self._on_event)
        ctl.field_trial = self
        ctl._event("field_trial", verdict="resumed" if self.resumed else "started",
                   **self.header(), tasks=self.test.tasks, excluded=self.excluded,
                   policies={a: self.policy_of(a) for a in ("A", "B")})
        if self.done:  # the record already holds the verdict: go on with the winner
            self._stage_winner(announce=False)
        else:
            self._stage_next()
        return self

    def _label(self, arm: str) -> str:
        return f"trial {self.trial_id} arm {arm} ({self.policy_of(arm)})"

    def _stage_next(self) -> None:
        slot = self.test.tasks
        arm = self.schedule.arm(slot)
        self._staged_slot = slot
        self.ctl.stage_policy(self.policies[arm], self.model, "execute", self._label(arm))
        self.ctl._event("trial_arm", trial_id=self.trial_id, slot=slot, arm=arm,
                        policy=self.policy_of(arm), next_task=self.ctl.task + 1)

    def _stage_winner(self, announce: bool = True) -> None:
        w = self.winner
        assert w is not None
        self._staged_slot = None
        if announce:
            self.ctl._event("field_trial", trial_id=self.trial_id, verdict=self.test.verdict,
                            winner=w, winner_policy=self.policy_of(w),
                            why=self.describe(), state=self.test.state())
        self.ctl.stage_policy(self.policies[w], self.model, "execute",
                              f"trial {self.trial_id} winner {w} ({self.policy_of(w)})")

    def describe(self) -> str:
        st = self.test.state()
        v = self.test.verdict
        a, b = self.arms
        ci = (f"mean({a}) - mean({b}) = {st['diff_s']:+.2f} s, interval [{st['lo_s']:+.2f}, "
              f"{st['hi_s']:+.2f}] s" if st["lo_s"] is not None else "no interval yet")
        head = {"A": f"{a} is faster by at least {st['margin_s']:g} s",
                "B": f"{b} is faster by at least {st['margin_s']:g} s",
                "equivalent": f"{a} and {b} are equivalent within {st['margin_s']:g} s",
                "undecided": f"no verdict within {st['max_tasks']} tasks"}.get(v or "", "running")
        return f"{head} ({ci}, {st['tasks']} tasks, alpha {st['alpha']:g})"

    def _on_event(self, rec: dict) -> None:
        kind = rec.get("kind")
        if self.done or self.ctl is None:
            return
        if kind == "task_start":
            if self._staged_slot is None:
                return
            arm = self.schedule.arm(self._staged_slot)
            ok = rec.get("policy") == getattr(self.policies[arm], "name", None)
            self._cur = {"task": rec.get("task"), "slot": self._staged_slot, "arm": arm,
                         "why": "" if ok else f"ran {rec.get('policy')}, not the arm's "
                         f"{self.policy_of(arm)} (another switch)"}
        elif kind == "transition" and self._cur is not None:
            if rec.get("to") in ("paused", "faulted", "stopped") and not self._cur["why"]:
                self._cur["why"] = f"interrupted: {rec.get('to')} ({rec.get('cause', '')})"
        elif kind == "task_end" and self._cur is not None and rec.get("task") == self._cur["task"]:
            cur, self._cur = self._cur, None
            t = float(rec["exec_time_s"])
            counted = not cur["why"]
            if counted:
                self._count(cur["arm"], t)
            else:
                self.excluded += 1
            self.ctl._event("trial_task", trial_id=self.trial_id, slot=cur["slot"],
                            arm=cur["arm"], policy=self.policy_of(cur["arm"]), task=cur["task"],
                            exec_time_s=t, counted=counted, why=cur["why"],
                            state=self.test.state())
            if self.done:
                self._stage_winner()
            else:
                self._stage_next()

    # ------------------------------------------------------------------ for the views
    def status(self) -> dict:
        """JSON-ready, for the status snapshot (the web page, Foxglove, the session file)."""
        st = self.test.state()
        nxt = None if self.done else self.schedule.arm(self.test.tasks)
        return {"trial_id": self.trial_id, "arms": {"A": self.arms[0], "B": self.arms[1]},
                "running": not self.done, "next_arm": nxt,
                "current_arm": None if self._cur is None else self._cur["arm"],
                "excluded": self.excluded, "winner": self.winner,
                "winner_policy": None if self.winner is None else self.policy_of(self.winner),
                "text": self.describe(), **st}


def open_trial(arms_text: str | tuple[str, str], settings: TrialSettings, seed: int, *,
               out: str | Path | None = None, streams_meta: dict | None = None,
               source: str = "station") -> FieldTrial:
    """The trial a session runs: resumed from ``streams_meta`` (a replay: the session file's
    ``session.trial``) or from the dataset ``out`` when it holds one."""
    arms = parse_arms(arms_text) if isinstance(arms_text, str) else tuple(arms_text)
    if streams_meta is not None:
        st = TrialSettings(**streams_meta["settings"])
        return FieldTrial(arms, st, int(streams_meta["seed"]),
                          [{"kind": "field_trial", "verdict": "started",
                            **{k: v for k, v in streams_meta.items() if k != "records"}},
                           *prior_records(meta=streams_meta)], source)
    return FieldTrial(arms, settings, seed, prior_records(out), source)


def dumps_state(trial: FieldTrial) -> str:
    return json.dumps(trial.status())
