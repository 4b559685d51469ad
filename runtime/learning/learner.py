"""The cell that keeps learning: the controller's side of retraining, validation and swap.

A :class:`ContinuousLearner` is attached to a running :class:`CellController` (the session does
it when a registry is given, `hrc-cell run --registry DIR`). It runs on its own thread and
never in the controller's tick: the tick only hands it the events it records (a listener that
appends to a queue), and everything else happens here or in the retraining process:

- **when**: a ``model_drift`` event (runtime/learning/monitor.py: the model no longer fits;
  ``retrain_on_drift``), every ``schedule_min`` cell minutes (off by default), or the operator
  (the HMI's *Retrain* button, :meth:`request`; `hrc-cell models retrain`, which records a
  request in the registry's log that this learner takes). After a drift swap it retrains again
  ``followups`` times, ``followup_min`` apart, on the data since the change as they grow.
  One retraining at a time; a trigger while one runs waits for it (several are one). A drift
  alarm that comes before the data since its onset hold a retraining's held-out and minimum
  recent minutes (the operations check alarms ~1 min after a change of the operator's
  habits) starts it at the first task end once they do. After the areas check's alarm (the
  operator's areas moved, runtime/learning/areacheck.py; ``regoal_first``) the first job
  trains nothing: its candidate is the running network with the goal table of the data since
  the change, validated on the last ``regoal_min`` of them, so that it can run ~2.5 minutes
  after the change (a retraining's data take 4.5); then the first retraining as after any
  alarm, once its data are there, and its follow-ups.
- **what**: a job (runtime/learning/retrain.py) in a separate process, on the live dataset
  (the one the session records) and the older datasets the running model was trained on; the
  candidate is validated there on held-out recent data against the running model.
- **then**: a *better* candidate is promoted in the registry and staged with the controller's
  :meth:`~runtime.controller.core.CellController.stage_policy`, so it is swapped in at the next
  task boundary, through the same path as a switch from the web page (a stream recording
  holds the switch and a replay loads the model again from its registry directory). A
  *worse* one stays in the registry as rejected, with its figures. A process that crashes, is
  killed or refuses (another cell's data, too little data) changes nothing but is reported
  (``retrain_failed`` in the registry's log, the HMI's last decision).
- **trial**: a promoted candidate is staged with a trial (``trial_places``; runtime/learning/
  trial.py): for that many place motions after the swap the model it replaced predicts beside
  it on the cell's own decisions; when the new one fitted them clearly worse, the learner rolls
  the registry back to the parent (``rollback`` by "trial" in the registry's log, ``trial``
  records both verdicts), which the cell swaps in at its next task boundary.
- **rollback**: a model promoted or rolled back in the registry by someone else (`hrc-cell
  models promote|rollback`, the HMI's *Roll back* button) is staged the same way: the
  registry says which model the cell runs, the cell follows at its next task boundary.

:meth:`status` is what the HMI shows: the running model, the candidate in training and its
progress, the last decision and why.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from runtime.learning.registry import Registry, RegistryError
from runtime.learning.retrain import JobSpec, RetrainProcess, describe_exit
from runtime.learning.selection import describe_same_cell
from runtime.learning.settings import LearningSettings

#: a drift retraining waits until the data since the change hold its held-out and its
#: minimum recent minutes, and this much more
DATA_MARGIN_MIN = 0.5


class ContinuousLearner:
    """See the module. ``loader(spec)`` builds (policy, model) from ``{"policy": name,
    "model": dir}`` (the session's ``load_staged``); ``scenario`` is what the retraining process
    loads (a packaged name or a TOML path)."""

    def __init__(self, registry: Registry, settings: LearningSettings, *, live: str | Path,
                 scenario: str, loader: Callable[[dict], tuple], seed: int = 0,
                 poll_s: float = 0.2) -> None:
        self.registry = registry
        self.settings = settings
        self.live = Path(live)
        self.scenario = scenario
        self.loader = loader
        self.seed = seed
        self.poll_s = poll_s
        cur = registry.current()
        if cur is None:
            raise RegistryError(f"{registry.root}: no current model: promote one first "
                                "(`hrc-cell models promote ID`)")
        self.running_id: str = cur
        self.staged_id: str | None = None
        self.ctl: Any = None
        self.job: RetrainProcess | None = None
        self.job_info: dict | None = None
        self._triggers: deque[dict] = deque()
        self._switches: deque[dict] = deque()
        self._trials: deque[dict] = deque()  # model_trial verdicts, handled off the tick
        self._followups: list[tuple[float, float, int]] = []  # (due t_s, onset t_s, k)
        # a drift alarm that came before a retraining's minimum of data since its onset:
        # (due t_s, onset t_s), started at the first task end after due
        self._deferred: tuple[float, float, bool] | None = None  # (due, onset, untrained)
        self._onset: float | None = None  # where the data of the change being learned begin
        self._adapting_until = -1.0  # cell time until which a drift alarm is that change
        self._next_schedule_s: float | None = None
        self._log_size = registry.log_size()
        self._log_seen = len(registry.log())
        self._labels: dict[str, str] = {}
        self.history: list[dict] = []  # every job: trigger, result, figures (for reports)
        self.last: dict | None = None
        self.counts = {"retrains": 0, "promoted": 0, "rejected": 0, "failed": 0, "swaps": 0,
                       "trials_failed": 0}
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._status: dict = {}
        self._parent_of: tuple[str | None, str | None] = (None, None)
        #: ``hold(job, job_info)``: a finished job is settled only once this returns False
        #: (None: at once). The adaptation experiment holds each job until the cell's virtual
        #: time has caught up with the job's cost (runtime/experiments/adaptation.py)
        self.hold: Callable[[RetrainProcess, dict], bool] | None = None
        self._update_status()

    # ------------------------------------------------------------------ wiring
    def attach(self, ctl) -> ContinuousLearner:
        self.ctl = ctl
        ctl.event_listeners.append(self._on_event)
        ctl.learning = self
        if self.settings.schedule_min > 0:
            self._next_schedule_s = ctl.now_s + 60.0 * self.settings.schedule_min
        return self

    def start(self) -> ContinuousLearner:
        self._thread = threading.Thread(target=self._run, name="learner", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.poll()
            except Exception as e:  # never take the cell down: report and go on
                why = f"learner error: {type(e).__name__}: {e}"
                if self.job is not None:  # no process is left behind
                    with contextlib.suppress(Exception):
                        self.job.kill()
                if self.last is None or self.last["why"] != why:  # once, not every round
                    self._decided("failed", self.job_info.get("id") if self.job_info else None,
                                  why)
                self.job, self.job_info = None, None
                with self._lock:
                    self._triggers.clear()

    def close(self) -> None:
        """Stop the thread; a retraining still running is killed (and reported)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.hold = None
        if self.job is not None:
            self.job.kill()
            self.poll()

    # ------------------------------------------------------------------ on the tick
    def _on_event(self, rec: dict) -> None:
        """Given every event the controller records, on the tick: only takes note (and sees
        the cell's clock, so that time-based triggers come on time in virtual time too)."""
        kind = rec["kind"]
        t = rec["t_s"]
        if kind == "model_drift" and self.settings.retrain_on_drift:
            fit = self.ctl.fit
            onset = fit.onset_t_s() if fit is not None else None
            onset = t if onset is None else onset
            with self._lock:
                if self._onset is not None and t <= self._adapting_until:
                    onset = self._onset  # the same change, still being learned
                self._onset = onset
            st = self.settings
            # the areas moved: first the running network with the recent goals, untrained
            quick = st.regoal_first and rec.get("drift_by") == "areas"
            due = onset + 60.0 * ((2 * st.regoal_min) if quick else
                                  (st.holdout_min + st.min_recent_min)) + 60.0 * DATA_MARGIN_MIN
            if t < due:  # the operations check alarms ~1 min after a change: wait for data
                with self._lock:
                    self._deferred = (due, onset, quick)
            else:
                self._trigger("drift", t, onset=onset, by="model_drift", untrained=quick)
        elif kind == "policy_switched":
            self._switches.append(rec)
        elif kind == "model_trial" and rec.get("verdict") in ("passed", "failed"):
            self._trials.append(rec)
        elif kind == "task_end" and not self._triggers and self.job is None:
            with self._lock:
                waited = self._deferred if self._deferred and t >= self._deferred[0] else None
                if waited is not None:
                    self._deferred = None
                due = self._followups[0] if self._followups and t >= self._followups[0][0] \
                    else None
                if due is not None and waited is None:
                    self._followups.pop(0)
            if waited is not None:
                self._trigger("drift", t, onset=waited[1], by="model_drift (after waiting for "
                              "data since the change)", untrained=waited[2])
            elif due is not None:
                self._trigger("drift", t, onset=due[1], by=f"follow-up {due[2]}",
                              followup=due[2])
            elif self._next_schedule_s is not None and t >= self._next_schedule_s:
                self._next_schedule_s = t + 60.0 * self.settings.schedule_min
                self._trigger("schedule", t, by="schedule")

    def _trigger(self, reason: str, t_s: float, onset: float | None = None,
                 by: str = "cell", followup: int = 0, untrained: bool = False) -> None:
        with self._lock:
            if reason == "drift" and not followup:
                self._followups = []  # a new change: its own follow-ups after its swap
            self._triggers.clear()  # several triggers are one retraining (the newest data)
            self._triggers.append({"reason": reason, "t_s": t_s, "onset_t_s": onset, "by": by,
                                   "followup": followup, "untrained": untrained})

    def request(self, by: str = "operator") -> str:
        """The operator asks for a retraining (the HMI's button)."""
        self._trigger("operator", self._now(), by=by)
        return "retraining requested" + (" (after the one running)" if self.job else "")

    def rollback(self, by: str = "operator") -> str:
        """Back to the model before the current one, at the next task boundary."""
        rec = self.registry.rollback(by=by, why="operator")
        return f"rolling back to {rec['model']} at the next task boundary"

    @property
    def busy(self) -> bool:
        """A retraining is asked for, running, or its result not yet handled."""
        return bool(self._triggers) or self.job is not None

    def _now(self) -> float:
        return float(self.ctl.now_s) if self.ctl is not None else 0.0

    # ------------------------------------------------------------------ the learner's work
    def poll(self) -> None:
        """One round (the learner thread calls it every ``poll_s``; tests may call it)."""
        while self._switches:
            self._deployed(self._switches.popleft())
        while self._trials:
            self._trial_done(self._trials.popleft())
        self._watch_registry()
        if self.job is not None:
            self._watch_job()
        if self.job is None:
            with self._lock:
                trig = self._triggers[0] if self._triggers else None
            if trig is not None:
                try:
                    self._start(trig)
                finally:  # taken off only once the job is there: busy stays true meanwhile
                    with self._lock:
                        if self._triggers and self._triggers[0] is trig:
                            self._triggers.popleft()
        self._update_status()

    def _start(self, trig: dict) -> None:
        st = self.settings
        fields = st.job_fields()
        if trig["reason"] == "drift" and trig["onset_t_s"] is not None:
            # the recent data: since the change point in the alarm's window (the
            # monitor's onset_t_s); the older data are of the cell before the change
            fields = st.job_fields((trig["t_s"] - trig["onset_t_s"]) / 60.0)
            fields["older_share"] = st.drift_older_share
            # or, when the recent data show the cell as it was (the same safety response and
            # areas: the operator's habits or a box changed), the share for that case
            fields["older_share_same_cell"] = st.drift_older_share_same_cell
            fields["same_safety_tol"] = st.same_safety_tol
            fields["same_areas_m"] = st.same_areas_m
            if trig.get("untrained"):  # the running network with the recent goals alone
                w = (trig["t_s"] - trig["onset_t_s"]) / 60.0
                fields.update(train=False, holdout_min=st.regoal_min,
                              min_recent_min=st.regoal_min,
                              recent_min=max(st.regoal_min, w - st.regoal_min))
        older = ([str(p) for p in st.older_data] if st.older_data
                 else older_sources(self.registry, self.running_id, self.live))
        self.job, spec = start_job(self.registry, scenario=self.scenario,
                                   parent=self.running_id, reason=trig["reason"],
                                   live=self.live, older=older,
                                   seed=self.seed + len(self.history), t_s=trig["t_s"],
                                   by=trig["by"], **fields)
        self.job_info = {"id": spec.id, "reason": trig["reason"], "by": trig["by"],
                         "trigger_t_s": trig["t_s"], "started_t_s": self._now(),
                         "onset_t_s": trig["onset_t_s"], "followup": trig["followup"],
                         "untrained": bool(trig.get("untrained")),
                         "parent": self.running_id, "recent_min": spec.recent_min}
        self.counts["retrains"] += 1

    def _watch_job(self) -> None:
        job, info = self.job, self.job_info
        if job.poll() is None or (self.hold is not None and self.hold(job, info)):
            return
        out = settle_job(self.registry, job, info, t_s=self._now(),
                         trial=self.settings.trial() is not None)
        self.counts[out["verdict"]] += 1
        if out["verdict"] == "promoted":
            self._stage(info["id"], f"{info['id']} ({info['reason']})",
                        trial=self.settings.trial())
        self._decided(out["verdict"], info["id"], out["why"],
                      {**info, **out["done"], "done_t_s": self._now()})
        self._after_drift_job(info)
        self.job, self.job_info = None, None

    def _after_drift_job(self, info: dict) -> None:
        """After the first retraining for a drift alarm (whatever its verdict): the
        follow-ups, on the data since the change as they grow."""
        if info["reason"] != "drift" or info["followup"] != 0:
            return
        st = self.settings
        now = self._now()
        if info.get("untrained"):  # then the first retraining, once its data are there
            onset = info["onset_t_s"]
            due = onset + 60.0 * (st.holdout_min + st.min_recent_min + DATA_MARGIN_MIN)
            with self._lock:
                self._adapting_until = max(self._adapting_until, due + 60.0 * st.followup_min
                                           * (st.followups + 1))
            if now >= due:
                self._trigger("drift", now, onset=onset, by="after the untrained candidate")
            else:
                with self._lock:
                    self._deferred = (due, onset, False)
            return
        with self._lock:
            self._followups = [(now + 60.0 * st.followup_min * k, info["onset_t_s"], k)
                               for k in range(1, st.followups + 1)]
            self._adapting_until = now + 60.0 * st.followup_min * (st.followups + 1)

    def _stage(self, mid: str, label: str, trial: dict | None = None) -> None:
        """Build the policy with the model (here, off the tick) and stage it for the next task
        boundary (with a swap trial, runtime/learning/trial.py)."""
        ctl = self.ctl
        name = getattr(ctl.policy, "name", "greedy")
        policy, model = self.loader({"policy": name,
                                     "model": str(self.registry.model_dir(mid))})
        self._labels[label] = mid
        self.staged_id = mid
        ctl.stage_policy(policy, model, "execute", label, trial=trial)

    def _trial_done(self, rec: dict) -> None:
        """A swap trial's verdict: recorded; a failed one rolls back to the parent, when the
        model tried is still the registry's current one (nothing promoted since)."""
        mid = self._labels.get(rec.get("model", ""))
        if mid is None:
            return
        fig = {k: rec[k] for k in ("places", "new_mse", "parent_mse", "ratio", "z") if k in rec}
        self.registry.record("trial", model=mid, verdict=rec["verdict"], t_s=rec["t_s"], **fig)
        for h in reversed(self.history):
            if h.get("model") == mid:
                h["trial"] = {"verdict": rec["verdict"], "t_s": rec["t_s"], **fig}
                break
        if rec["verdict"] != "failed":
            return
        self.counts["trials_failed"] += 1
        why = f"trial: {rec.get('why', '')}"
        try:  # the current model checked and rolled back under the registry's lock: one step
            back = self.registry.rollback(by="trial", why=why, expect_current=mid)
        except RegistryError:  # promoted over or rolled back since, or nothing before it
            self._decided("trial_failed", mid, why + " (not the current model any more: kept)")
            return
        self._decided("trial_failed", mid, f"{why}; back to {back['model']} at the next task "
                      "boundary")

    def _deployed(self, rec: dict) -> None:
        mid = self._labels.get(rec.get("label", ""))
        if mid is None:
            return
        self.running_id = mid
        if self.staged_id == mid:
            self.staged_id = None
        self.counts["swaps"] += 1
        self.registry.record("deployed", model=mid, t_s=rec["t_s"])
        for h in reversed(self.history):
            if h.get("model") == mid and "deployed_t_s" not in h:
                h["deployed_t_s"] = rec["t_s"]
                break
        else:
            self.history.append({"model": mid, "verdict": "deployed", "deployed_t_s": rec["t_s"],
                                 "t_s": rec["t_s"]})

    def _watch_registry(self) -> None:
        """Promotions and rollbacks made by someone else, and the operator's requests."""
        size = self.registry.log_size()
        if size == self._log_size:
            return
        self._log_size = size
        log = self.registry.log()
        new, self._log_seen = log[self._log_seen:], len(log)
        for e in new:
            if e["event"] == "retrain_requested":
                self._trigger("operator", self._now(), by=e.get("by", "operator"))
        cur = self.registry.current()
        if cur is not None and cur not in (self.running_id, self.staged_id):
            last = next((e for e in reversed(new) if e["event"] in ("promoted", "rollback")),
                        {})
            why = f"{last['event']} by {last.get('by', '?')}" if last else "registry"
            trial = None  # promoted on trial (`hrc-cell models promote --trial`)
            if last.get("event") == "promoted" and last.get("trial"):
                trial = self.settings.trial() or LearningSettings().trial()
            self._stage(cur, f"{cur} ({why})", trial=trial)
            said = f" ({last['why']})" if last.get("why") else ""  # the trial's figures
            self._decided("staged", cur, f"{why}{said}: swapped in at the next task boundary")
        elif cur is not None and cur == self.running_id and self.staged_id is not None:
            # rolled back before the staged one was swapped in: stay on the running one
            self._stage(cur, f"{cur} (rollback)")

    def _decided(self, verdict: str, mid: str | None, why: str, done: dict | None = None) -> None:
        rec = {**(done or {}), "model": mid, "verdict": verdict, "why": why,
               "t_s": round(self._now(), 3)}
        self.history.append(rec)
        self.last = {"model": mid, "verdict": verdict, "why": why, "t_s": rec["t_s"]}
        self._update_status()

    # ------------------------------------------------------------------ status
    def _update_status(self) -> None:
        job = None
        if self.job is not None and self.job_info is not None:
            p = self.job.progress()
            job = {"id": self.job_info["id"], "reason": self.job_info["reason"],
                   "by": self.job_info["by"], "stage": p.get("stage", "starting"),
                   "fraction": p.get("fraction", 0.0), "done": p.get("done", 0),
                   "total": p.get("total", 0), "unit": p.get("unit", ""),
                   "started_t_s": round(self.job_info["started_t_s"], 1),
                   "wall_s": round(time.monotonic() - self.job.started_wall, 1)}
        if self._parent_of[0] != self.running_id:
            parent = None
            with contextlib.suppress(RegistryError, OSError):
                parent = self.registry.model_meta(self.running_id).get("lineage", {}).get(
                    "parent")
            self._parent_of = (self.running_id, parent)
        self._status = {
            "registry": str(self.registry.root), "running": self.running_id,
            "running_parent": self._parent_of[1], "staged": self.staged_id, "job": job,
            "pending": self._triggers[0]["reason"] if self._triggers else None,
            "last": self.last, **self.counts,
        }

    def status(self) -> dict:
        """The HMI's view (a copy; never waits on the learner)."""
        return dict(self._status)


# --------------------------------------------------------------------------- jobs


def older_sources(registry: Registry, model_id: str, live: Path) -> list[str]:
    """The datasets ``model_id`` was trained on (its lineage's sources, or the directory
    ``hrc-cell train`` read), other than ``live`` and still on disk."""
    meta = registry.model_meta(model_id)
    paths = [s.get("path") for s in meta.get("lineage", {}).get("data", {}).get(
        "sources", [])] + [meta.get("data", {}).get("path")]
    out: list[str] = []
    for p in paths:
        if p and Path(p).resolve() != Path(live).resolve() and p not in out \
                and (Path(p) / "samples.csv").exists():
            out.append(p)
    return out


def start_job(registry: Registry, *, scenario: str, parent: str, reason: str,
              live: str | Path, older: list[str], seed: int, t_s: float | None, by: str,
              **fields) -> tuple[RetrainProcess, JobSpec]:
    """Reserve a model id, write the job and start its process (returns at once)."""
    mid = registry.allocate_id()
    spec = JobSpec(id=mid, registry=str(registry.root), scenario=scenario, parent=parent,
                   reason=reason, live=str(live), older=list(older), seed=seed,
                   trigger_t_s=None if t_s is None else round(t_s, 3), by=by, **fields)
    job_dir = registry.job_dir(mid)
    spec.write(job_dir)
    registry.record("retrain_started", job=mid, parent=parent, reason=reason, by=by,
                    t_s=spec.trigger_t_s, recent_min=round(spec.recent_min, 2))
    return RetrainProcess(job_dir), spec


def settle_job(registry: Registry, job: RetrainProcess, info: dict,
               t_s: float | None = None, trial: bool = False) -> dict:
    """After the process ended: a whole candidate enters the registry, promoted when better
    (``verdict`` "promoted") or kept as rejected with its figures ("rejected"); a process that
    crashed, was killed or refused leaves nothing but a ``retrain_failed`` record
    ("failed"). Returns {"verdict", "why", "done": {...figures}}."""
    rc = job.poll()
    mid = info["id"]
    done: dict = {"wall_s": round(job.wall_s or 0.0, 2), "cpu_s": round(job.cpu_s(), 2),
                  "exit": rc}
    t = None if t_s is None else round(t_s, 3)
    dst = registry.root / "models" / mid
    if not (dst / "model.json").exists():  # nothing of it enters the registry
        registry.discard_incoming(mid)
        why = f"{describe_exit(rc)}: {job.log_tail() or 'no output'}"
        registry.record("retrain_failed", job=mid, error=why, exit=rc, t_s=t)
        return {"verdict": "failed", "why": why, "done": done}
    lineage = json.loads((dst / "model.json").read_text())["lineage"]
    val = lineage["validation"]
    figures = (f"held-out MSE {val['candidate_mse']:.4g} vs {val['parent_mse']:.4g} of "
               f"{info['parent']} ({val['ratio']:.2f}x)")
    if "ranking_ratio" in val:  # models validated before the ranking error have only the MSE
        figures += f", ranking error {val['ranking_ratio']:.2f}x"
    if "improvement_z" in val:
        figures += (f", improvement {val['improvement_z']:.2g} standard errors over "
                    f"{val['places']} places (needs >= {val['min_z']:g})")
    figures += f"; swap needs <= {1 - val['margin']:g}x on {val['minutes']:g} min held out"
    if lineage.get("network", "trained") != "trained":
        alt = val.get("trained_network", {})
        figures += (f"; network: {lineage['network']}"
                    + (f" (the trained one: {alt['ratio']:.2f}x, ranking error "
                       f"{alt['ranking_ratio']:.2f}x)" if alt else ""))
    if lineage.get("data", {}).get("same_cell"):
        figures += "; " + describe_same_cell(lineage["data"]["same_cell"])
    done["validation"] = val
    with registry.locked():  # added and promoted (or rejected) in one step
        try:
            registry.commit(mid, verdict=val["verdict"], by=info.get("by", "cell"),
                            wall_s=done["wall_s"], t_s=t)
        except RegistryError as e:  # a candidate for another cell: refused
            registry.record("retrain_failed", job=mid, error=f"refused: {e}", exit=rc, t_s=t)
            return {"verdict": "failed", "why": f"refused: {e}", "done": done}
        if val["verdict"] == "better":
            registry.promote(mid, by="cell", why=f"{info['reason']}: {figures}", trial=trial)
            return {"verdict": "promoted", "why": figures, "done": done}
        registry.reject(mid, why=figures)
        return {"verdict": "rejected", "why": figures, "done": done}
