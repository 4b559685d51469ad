"""Retraining in the background: one job = one separate process that trains a candidate model
on the cell's recent data and validates it against the running model.

    python -m runtime.learning.retrain JOB_DIR        (started by runtime/learning/learner.py
                                                       or `hrc-cell models retrain`)

``JOB_DIR/job.json`` says what to train (:class:`JobSpec`). The process, never the cell's
controller, does all the work: it reads the datasets (a snapshot of what is on disk; the
recorder goes on appending, and a cut last row is dropped as the reader always does), selects
the data, trains through the same pipeline as `hrc-cell train` (:func:`train_from_dataset`
with the scenario's learning settings, and the running model's inputs, target and horizon),
scores the candidate and the running model on the
held-out data, and writes the candidate, whole, into ``REGISTRY/.incoming/ID`` before renaming
it into ``REGISTRY/models/ID`` (one rename: a model is there entirely or not at all). It
reports its progress in ``JOB_DIR/progress.json`` (stage, epoch) and its result in
``JOB_DIR/result.json``; it never writes a dataset, the registry's log or the running model,
so a process that crashes or is killed leaves all three as they were. The process runs at a
lower CPU priority (nice 10) with one torch thread.

The data selected (runtime/learning/selection.py) and the validation and its verdict
(runtime/learning/validation.py) are described in their modules.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
import traceback
from pathlib import Path

from runtime.dataset import load_dataset
from runtime.learning.jobspec import (  # noqa: F401 - JobSpec and its names re-exported
    JOB,
    OLDER_GOALS,
    REASONS,
    TRAIN_INIT,
    JobSpec,
    _write_json,
)
from runtime.learning.registry import Registry, RegistryError, now_iso
from runtime.learning.selection import (
    RetrainError,
    Selection,
    recent_goal_table,
    same_cell,
    select_data,
)
from runtime.learning.validation import holdout_predictions, preferred, validate

PROGRESS = "progress.json"
RESULT = "result.json"
LOGFILE = "retrain.log"


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _figures(validation: dict) -> dict:
    """The figures of the candidate not taken, kept beside the one taken."""
    return {k: validation[k] for k in ("candidate_mse", "ratio", "candidate_ranking_mse",
                                       "ranking_ratio", "improvement_z", "verdict")}


# --------------------------------------------------------------------------- the process


class _FileProgress:
    """A progress bar (tqdm's interface) that writes ``progress.json`` at most twice a
    second."""

    def __init__(self, path: Path, total: int, desc: str, unit: str, stage: str) -> None:
        self.path, self.total, self.desc, self.unit, self.stage = path, total, desc, unit, stage
        self.n = 0
        self.postfix: dict = {}
        self._last = 0.0
        self._write(force=True)

    def _write(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < 0.5:
            return
        self._last = now
        _write_json(self.path, {"stage": self.stage, "desc": self.desc, "unit": self.unit,
                                "done": self.n, "total": self.total,
                                "fraction": round(self.n / self.total, 4) if self.total else 0.0,
                                **self.postfix, "updated": now_iso()})

    def update(self, k: int = 1) -> None:
        self.n += k
        self._write()

    def set_postfix(self, **kw) -> None:
        self.postfix = {k: str(v) for k, v in kw.items()}

    def close(self) -> None:
        self._write(force=True)


def _stage(job_dir: Path, stage: str, **extra) -> None:
    _write_json(job_dir / PROGRESS, {"stage": stage, "done": 0, "total": 0, "fraction": 0.0,
                                     **extra, "updated": now_iso()})


def run_job(job_dir: str | Path) -> dict:
    """Do the job of ``job_dir`` (in this process: the child's main); returns the result."""
    from runtime.config import load_scenario
    from runtime.learning.model import WEIGHTS, SlowdownModel
    from runtime.learning.train import train_from_dataset
    from runtime.progress import set_progress_factory

    t0 = time.perf_counter()
    job_dir = Path(job_dir)
    spec = JobSpec.read(job_dir)
    _stage(job_dir, "loading")
    reg = Registry(spec.registry)
    cfg = load_scenario(spec.scenario)
    reg.check_cell({"cell": cfg.name, "ops": [a.button for a in cfg.human.areas],
                    "actions": [b.name for b in cfg.robot.boxes]}, f"scenario {spec.scenario}")
    parent_dir = reg.model_dir(spec.parent)
    parent = SlowdownModel.load(parent_dir, cfg)
    live = load_dataset(spec.live)
    older = [load_dataset(p) for p in spec.older]
    for ds in (live, *older):  # data of another cell is refused
        reg.check_cell(ds.meta, str(Path(ds.path) / "meta.json"))
    own = spec.older_goals == "own"

    def select(share: float) -> Selection:
        return select_data(live, older, recent_min=spec.recent_min,
                           holdout_min=spec.holdout_min, older_share=share,
                           block_min=spec.block_min, horizon_s=parent.horizon_s,
                           seed=spec.seed, min_recent_min=spec.min_recent_min,
                           own_goals=parent.goal_table if own else None)

    sel = select(spec.older_share)
    goals, seen = (sel.goals, sel.seen) if own else recent_goal_table(sel.recent, parent)
    check = None
    if spec.older_share_same_cell is not None:
        check = same_cell(sel.older_pool, sel.recent, parent.goal_table, goals, seen,
                          safety_tol=spec.same_safety_tol, areas_m=spec.same_areas_m,
                          areas_matter=not own)
        check["older_share"] = spec.older_share_same_cell if check["same"] else spec.older_share
        if check["same"] and spec.older_share_same_cell != spec.older_share:
            sel = select(spec.older_share_same_cell)
        sel.lineage["same_cell"] = check
    inc = reg.incoming_dir(spec.id)
    init, res, train_wall_s = None, None, 0.0
    if spec.train:
        _stage(job_dir, "training", samples=len(sel.train))
        set_progress_factory(lambda total, desc, unit: _FileProgress(
            job_dir / PROGRESS, total, desc, unit, "training"))
        t_train = time.perf_counter()
        # trained as the running model was (its inputs, target and horizon; the scenario's
        # other learning settings), so that the two are scored in the same units on the same
        # samples
        init = "scratch"
        if spec.train_init == "parent" and int(parent.meta.get("ensemble", 1)) == 1:
            init = "parent"
        res = train_from_dataset(sel.train, cfg, inc, horizon_s=parent.horizon_s,
                                 seed=spec.seed, progress=True, goal_table=goals,
                                 feature_set=getattr(parent, "feature_set", "paper"),
                                 target=getattr(parent, "target", "mean_s"),
                                 init_from=parent if init == "parent" else None)
        train_wall_s = time.perf_counter() - t_train
        set_progress_factory(None)
    else:  # the untrained candidate only (after the areas moved, runtime/learning/learner.py)
        inc.mkdir(parents=True, exist_ok=True)
    _stage(job_dir, "validating")
    pick = cfg.robot.pick_position_m
    pp, y, blocks = holdout_predictions(parent, sel.holdout, pick)
    regoaled = dataclasses.replace(parent, goal_table=goals)
    if res is None:
        validation = validate(regoaled, pp, y, blocks, sel, spec, pick)
        network = "the running model's, with the recent goal table"
    else:
        validation = validate(res.model, pp, y, blocks, sel, spec, pick)
        network = "trained"
    if res is not None and spec.parent_network:
        # the running network with the recent goals: the same inputs but g_h, no training
        other = validate(regoaled, pp, y, blocks, sel, spec, pick)
        if preferred(other, validation):
            other["trained_network"] = _figures(validation)
            validation, network = other, "the running model's, with the recent goal table"
        else:
            validation["parent_network"] = _figures(other)
    if network != "trained":  # the candidate is the parent's network: its weights, as they are
        for f in (WEIGHTS, "heatmap.png"):
            (inc / f).unlink(missing_ok=True)
        shutil.copyfile(parent_dir / WEIGHTS, inc / WEIGHTS)
        meta = {k: v for k, v in parent.meta.items() if k != "lineage"}
    else:
        meta = dict(res.model.meta)
    meta["goal_table"] = goals.to_json()
    meta["lineage"] = {
        "id": spec.id, "parent": spec.parent, "reason": spec.reason, "by": spec.by,
        "created": now_iso(), "trigger_t_s": spec.trigger_t_s,
        "data": {k: v for k, v in sel.lineage.items() if k != "holdout"},
        "goal_table": {"from": "the recent data", "ops_seen": seen,
                       "ops_from_parent": [o for o in goals.names if o not in seen]},
        "validation": validation, "train_wall_s": round(train_wall_s, 2),
        "network": network, "trained_from": init,
        # the weights the trained network started from (fine-tuned: the parent's file)
        "init_weights_sha256": _sha256(parent_dir / WEIGHTS) if init == "parent" else None,
    }
    _write_json(inc / "model.json", meta)
    dst = reg.root / "models" / spec.id
    inc.replace(dst)  # the commit point: the candidate is there whole, or not at all
    result = {"ok": True, "id": spec.id, "verdict": validation["verdict"],
              "validation": validation, "train_wall_s": round(train_wall_s, 2),
              "wall_s": round(time.perf_counter() - t0, 2),
              "test_mse": None if res is None else res.test_mse,
              "samples": len(sel.train), "network": network}
    _write_json(job_dir / RESULT, result)
    _stage(job_dir, "done", verdict=validation["verdict"])
    return result


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m runtime.learning.retrain JOB_DIR", file=sys.stderr)
        return 2
    try:
        os.nice(10)  # the cell's controller comes first
    except OSError:
        pass
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    try:
        run_job(argv[0])
    except (RetrainError, RegistryError, ValueError, OSError) as e:
        print(str(e), file=sys.stderr)
        return 2
    except Exception:
        traceback.print_exc()
        return 1
    return 0


# --------------------------------------------------------------------------- the parent side


class RetrainProcess:
    """A running job, seen from the process that started it: never waits on it."""

    def __init__(self, job_dir: Path) -> None:
        self.job_dir = Path(job_dir)
        self.started_wall = time.monotonic()
        self._log = open(self.job_dir / LOGFILE, "ab")  # noqa: SIM115 (closed in finished)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "runtime.learning.retrain", str(self.job_dir)],
            stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)
        self.returncode: int | None = None
        self.wall_s: float | None = None
        self._cpu_s = 0.0  # the last CPU time seen (final once the process has ended)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        """The exit status once the process has ended, else None (non-blocking). The process
        is reaped here with ``os.wait4``, so that its CPU time to the end is known."""
        if self.returncode is None:
            rc = None
            try:
                pid, status, usage = os.wait4(self.proc.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere (Popen.wait): the status it has
                pid, usage = 0, None
                rc = self.proc.poll()
            if pid == self.proc.pid:
                rc = os.waitstatus_to_exitcode(status)
                self.proc.returncode = rc  # Popen's own view, so that it never waits again
                self._cpu_s = max(self._cpu_s, usage.ru_utime + usage.ru_stime)
            if rc is not None:
                self.returncode = rc
                self.wall_s = time.monotonic() - self.started_wall
                self._log.close()
        return self.returncode

    def cpu_s(self) -> float:
        """The CPU time (user and system) the process and the children it waited for have
        used so far; final once :meth:`poll` has seen it end. Unlike its wall time, it
        hardly depends on what else the machine runs (the adaptation benchmark's cell time,
        runtime/experiments/adaptation.py). Read from ``/proc`` while it runs (Linux; 0
        elsewhere until it ends)."""
        if self.returncode is None:
            try:
                f = (Path("/proc") / str(self.proc.pid) / "stat").read_text()
                v = f[f.rindex(")") + 2:].split()  # after the command name, from field 3
                ticks = sum(int(x) for x in v[11:15])  # utime stime cutime cstime
                self._cpu_s = max(self._cpu_s, ticks / os.sysconf("SC_CLK_TCK"))
            except (OSError, ValueError, IndexError):
                pass
        return self._cpu_s

    def progress(self) -> dict:
        try:
            return json.loads((self.job_dir / PROGRESS).read_text())
        except (OSError, json.JSONDecodeError):
            return {"stage": "starting"}

    def result(self) -> dict | None:
        try:
            return json.loads((self.job_dir / RESULT).read_text())
        except (OSError, json.JSONDecodeError):
            return None

    def log_tail(self, n: int = 400) -> str:
        try:
            text = (self.job_dir / LOGFILE).read_text(errors="replace")
        except OSError:
            return ""
        lines = [v for v in text.replace("\r", "\n").splitlines() if v.strip()]
        return "\n".join(lines[-5:])[-n:]

    def kill(self) -> None:
        if self.poll() is None:
            self.proc.kill()
            deadline = time.monotonic() + 10.0
            while self.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
        if self.poll() is None:
            self.proc.wait(timeout=1)
            self.poll()

    def wait(self, timeout_s: float | None = None) -> int:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.proc.args, timeout_s)
            time.sleep(0.01)
        return int(self.returncode)



def describe_exit(rc: int) -> str:
    if rc < 0:
        import signal

        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return {1: "crashed", 2: "refused"}.get(rc, f"exit status {rc}")


if __name__ == "__main__":
    sys.exit(main())
