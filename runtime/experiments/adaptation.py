"""`hrc-cell adapt`: the cell changes mid-shift; does the cell that keeps learning recover?

    hrc-cell adapt --scenario NAME --change KIND --change-at-min M --minutes T [--seed S]
                   [--model DIR | --data-minutes 240] [--reference-min 240] [--informed K]
                   --out DIR

A seeded shift of ``T`` cell minutes on the simulated cell (virtual time) in which the cell
changes at minute ``M`` (:data:`CHANGES`, derived from the scenario, so any scenario works):

- ``thresholds``: the safety function's distances inflated x1.5 (the staircase's thresholds,
  or an SSM function's stop and full-speed distances);
- ``areas``: the operator's work areas moved: mirrored across the robot's x-z plane
  (y -> -y), so every operation happens elsewhere than the model learned;
- ``box``: one box moved: the first box turned about the pick point (so its place action
  keeps its length) by 0.25 m towards the operator's area nearest to it; the robot places
  there from then on (the integrator re-taught it);
- ``habits``: the operator works differently: operations half as long, always in the same
  order (each area followed by the next), and walking paths twice as spread.

The shift runs three times on the same operator (the same seed: the simulated operator's
motion does not depend on the robot), each through the cell controller as `hrc-cell run`
runs it:

- **frozen**: greedy with the model it started with;
- **adapting**: the same, with a model registry and continuous learning
  (runtime/learning/learner.py): the model check's drift alarm starts a retraining in a
  separate process, a better candidate is swapped in at a task boundary. The simulated cell
  runs in virtual time, far faster than training: while a retraining is asked for or runs,
  the cell waits for it, so that each retraining's cost passes as cell time and the cell goes
  on with the old model until the candidate would have arrived, as a real cell would
  (:class:`RetrainClock`). The cost is, by default (``retrain_time = "cpu"``), the
  retraining process's CPU time, not its wall time: the process is single-threaded (one
  torch thread), so on a cell computer with a core to spare, what a real cell's retraining
  takes in wall time is its CPU time, and the CPU time does not grow when the machine
  measured on is shared (the wall time did, and moved one shift's figures by +-2-5 points
  between runs). ``"wall"``: the measured wall time (a cell computer as loaded as this
  machine); a number: that many cell seconds per retraining, whatever it took, which makes a
  run reproducible whatever the load (bench/adaptation.py's default, 10 s: CPU time still
  moves by some percent with the load, a candidate arriving a task later changes the rest of
  the shift, and one shift's figures moved by up to 10 points between two runs);
- **oracle**: the one-step oracle (each box tried on a fork of the world, the change
  included: it adapts at once); the reference the other two are measured against;
- with ``--reference-min``, **reference** ("retrained offline"): greedy swapped at the change
  to a model trained on that many minutes of random-policy data of the changed cell, what a
  full retraining gets: the floor of what the adapting cell can reach. The frozen, oracle and
  reference runs do not depend on the learning settings and are reused from ``OUT`` when the
  same shift (scenario, change, seed, times, model) was run there before;
- with ``--informed K``, **informed**: the one-step oracle that knows the cell but not the
  future: each box tried on ``K`` forks whose operator draws a new future from its true model
  and current state (the change included), the mean place time taken. The oracle above sees
  the operator's coming motion; no scheduler can, so its penalty is not all the model's: the
  informed oracle's own penalty against it is what not seeing the future costs, and the
  others' against the informed oracle (``*_vs_informed_pct``) what not knowing the cell
  costs, the part retraining can remove. K = 8: 3.5-4 min per 150 cell minutes, four runs at
  once on 2 cores (the oracle: ~1 min).

Report (``OUT/adapt-KIND.json`` and ``.png``): the execution time per task, rolling over
``rolling_min`` cell minutes, of each run over time, with the change, the drift alarms and
each swap marked; ``recovery_min``: cell minutes after the change until the adapting cell's
rolling ratio to the oracle, once it has left it, is back within 5 % of its own pre-change
ratio and stays there for a rolling window (0: it never left it; None: not back within the
hour after the change; ``recovery_vs_reference_min`` the same against the reference's ratio
where that is higher); ``frozen_penalty_pct`` / ``adapted_penalty_pct``: the execution time per
task over the hour after the change against the oracle's, in percent;
``frozen_excess_pct`` / ``adapted_excess_pct``: that penalty less the run's own before the
change (greedy is ~10 % slower than the one-step oracle on the unchanged cell already): what
the change costs.
``KIND = none`` runs the adapting cell only, on the unchanged cell: its drift alarms and swaps
are false ones.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from runtime.config import CellConfig
from runtime.learning.settings import LearningSettings

CHANGES = ("thresholds", "areas", "box", "habits")
ARMS = ("frozen", "adapting", "oracle")
RECOVERY_BAND = 0.05  # back within 5 % of the pre-change ratio to the oracle
PENALTY_MIN = 60.0  # the penalty is measured over the hour after the change
THRESHOLD_FACTOR = 1.5
BOX_MOVE_M = 0.25


# --------------------------------------------------------------------------- the changes


def changed_config(cfg: CellConfig, kind: str) -> CellConfig:
    """The cell after the change ``kind`` (module doc)."""
    if kind == "thresholds":
        return cfg.with_safety(inflation=cfg.safety.inflation * THRESHOLD_FACTOR)
    h = cfg.human
    if kind == "areas":
        areas = tuple(replace(a, position_m=(a.position_m[0], -a.position_m[1],
                                             a.position_m[2])) for a in h.areas)
        return replace(cfg, human=replace(h, areas=areas))
    if kind == "box":
        # turned about the pick point, so that its place action keeps its nominal length
        # (the method ranks boxes by the predicted mean s over a window, which assumes
        # actions of about the same duration), by the angle that moves it BOX_MOVE_M,
        # towards the operator's area nearest to it
        boxes = list(cfg.robot.boxes)
        b = boxes[0]
        p = np.array(b.position_m, dtype=float)
        pick = np.array(cfg.robot.pick_position_m, dtype=float)
        mu = np.array([a.position_m for a in h.areas], dtype=float)
        near = mu[int(np.argmin(np.linalg.norm(mu[:, :2] - p[:2], axis=1)))]
        v = p[:2] - pick[:2]
        ang = BOX_MOVE_M / max(float(np.linalg.norm(v)), 1e-6)
        best = None
        for sgn in (1.0, -1.0):
            c, s_ = np.cos(sgn * ang), np.sin(sgn * ang)
            q = pick[:2] + np.array([c * v[0] - s_ * v[1], s_ * v[0] + c * v[1]])
            d = float(np.linalg.norm(q - near[:2]))
            if best is None or d < best[0]:
                best = (d, q)
        p[:2] = best[1]
        boxes[0] = replace(b, position_m=tuple(round(float(x), 4) for x in p))
        return replace(cfg, robot=replace(cfg.robot, boxes=tuple(boxes)))
    if kind == "habits":
        n = len(h.areas)
        cycle = np.roll(np.eye(n), 1, axis=1)  # each area followed by the next one
        areas = tuple(replace(a, dwell_s=(0.5 * a.dwell_s[0], 0.5 * a.dwell_s[1]))
                      for a in h.areas)
        return replace(cfg, human=replace(h, areas=areas, transitions=cycle,
                                          path_midpoint_sigma_m=2.0 * h.path_midpoint_sigma_m))
    raise ValueError(f"unknown change {kind!r}; choose from {', '.join(CHANGES)}")


def apply_change(session, new: CellConfig) -> None:
    """Change the running simulated cell (and, for a moved box, the controller's layout, as
    the integrator re-teaching the box would) to ``new``."""
    from runtime.tasks import CellGeometry
    from sim_backends.safety import make_safety

    sim, ctl = session.backend.sim, session.controller
    sim.safety = make_safety(new.safety)
    sim.human.cfg = new.human
    sim.human.mu = np.array([a.position_m for a in new.human.areas], dtype=float)
    with ctl._lock:
        ctl.cfg = new
        ctl.geo = CellGeometry(new.robot)


# --------------------------------------------------------------------------- one run

RETRAIN_TIME = ("cpu", "wall")  # or a number of cell seconds per retraining


class RetrainClock:
    """How a retraining's time passes as the virtual cell's time (module doc): a job started
    at cell time ``t0`` costs ``cost_s(job)`` cell seconds; the cell is held (on its tick) at
    most at ``t0 + cost`` while the job runs or waits to be handled, and the learner settles a
    finished job only once the cell has reached ``t0 + cost`` (:meth:`hold`), so that its
    candidate arrives neither earlier nor later in cell time than the cost says, however fast
    the simulation runs. A retraining asked for but not yet started holds the cell where it
    is. ``mode``: "cpu" (the process's CPU time, its children's included), "wall" (its wall
    time) or a number of cell seconds per job."""

    def __init__(self, mode: str | float = "cpu", poll_s: float = 0.002) -> None:
        if isinstance(mode, str) and mode not in RETRAIN_TIME:
            try:
                mode = float(mode)
            except ValueError:
                raise ValueError(f"retrain time {mode!r}: expected cpu, wall or a number of "
                                 "cell seconds") from None
        if not isinstance(mode, str) and not mode >= 0:
            raise ValueError(f"retrain time {mode!r}: expected at least 0 cell seconds")
        self.mode = mode
        self.poll_s = poll_s
        self.held_ticks = 0  # ticks on which the cell waited (counts, for tests)

    def cost_s(self, job) -> float:
        if self.mode == "cpu":
            return float(job.cpu_s())
        if self.mode == "wall":
            return float(job.wall_s if job.wall_s is not None
                         else time.monotonic() - job.started_wall)
        return float(self.mode)

    def due_s(self, job, info: dict) -> float:
        """The cell time the job's candidate may arrive at, as far as its cost is known."""
        return float(info["started_t_s"]) + self.cost_s(job)

    def hold(self, job, info: dict) -> bool:
        """The learner's hook: keep a finished job until the cell has reached its due time."""
        return self._now() < self.due_s(job, info)

    def attach(self, learner, now) -> RetrainClock:
        self.learner, self._now = learner, now
        learner.hold = self.hold
        return self

    def pace(self) -> None:
        """On the cell's tick: wait while the cell is past what the retraining has cost."""
        lr = self.learner
        held = False
        while lr.busy:
            job, info = lr.job, lr.job_info
            if job is not None and info is not None and self._now() <= self.due_s(job, info):
                break  # the job has cost at least this much cell time already
            # a job not yet started or not yet settled, or the cell ahead of its cost
            held = True
            time.sleep(self.poll_s)
        self.held_ticks += held


@dataclass
class ArmResult:
    name: str
    tasks: list[tuple[float, float]]  # (end t_s, exec_time_s)
    drift_t_s: list[float] = field(default_factory=list)
    swaps_t_s: list[float] = field(default_factory=list)
    retrains: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    explored: int = 0
    drift_by: list[str] = field(default_factory=list)  # which check alarmed, per alarm

    def save(self, path: Path, key: dict) -> None:
        path.write_text(json.dumps({"key": key, "result": self.__dict__}) + "\n")

    @classmethod
    def load(cls, path: Path, key: dict) -> ArmResult | None:
        """A run saved with the same ``key`` (scenario, change, seed, shift, model), or None."""
        try:
            doc = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        if doc.get("key") != key:
            return None
        r = doc["result"]
        r["tasks"] = [tuple(t) for t in r["tasks"]]
        return cls(**r)

    def to_json(self) -> dict:
        ex = [e for _, e in self.tasks]
        return {"tasks": len(self.tasks),
                "exec_time_s_mean": round(float(np.mean(ex)), 3) if ex else None,
                "drift_alarms_min": [round(t / 60, 2) for t in self.drift_t_s],
                "drift_alarms_by": list(self.drift_by),
                "swaps_min": [round(t / 60, 2) for t in self.swaps_t_s],
                "retrains": self.retrains, "explored_decisions": self.explored,
                "wall_s": round(self.wall_s, 1)}


def _oracle(session, futures: int = 0, seed: int = 0):
    """The one-step oracle on the session's simulated cell: each box's place action tried on
    a fork of the world, with the controller's current layout. ``futures = 0``: the fork's own
    future (random states included: the operator's coming motion is known, a clairvoyant
    reference). ``futures = K``: the informed oracle, which knows the cell (the true safety
    function, the operator's model and current state, the change included) but not the
    future: each box tried on ``K`` forks whose operator draws a new future (seeded by
    ``seed``, the decision's tick and the fork; the same ``K`` futures for every box), the
    mean place time taken. No scheduler that cannot see the future does better on average
    one step ahead: what no retraining can get below."""
    from runtime.scheduling.baselines import OraclePolicy
    from runtime.tasks import Sequencer

    sim, ctl = session.backend.sim, session.controller
    rc = session.cfg.robot

    def place_s(world, box: int) -> float:
        seq = Sequencer(world.robot, rc.speed_mps, rc.accel_mps2)
        t0 = world.t_s
        seq.start(ctl.geo.place_steps(box), t0)
        while not seq.tick(world.t_s):
            world.step()
        return world.t_s - t0

    def simulate(box: int) -> float:
        if futures <= 0:
            return place_s(sim.fork(), box)
        times = []
        for k in range(futures):
            world = sim.fork()
            rng = np.random.default_rng(np.random.SeedSequence([seed, sim.tick, k]))
            world.human_rng = world.human.rng = rng
            times.append(place_s(world, box))
        return float(np.mean(times))

    p = OraclePolicy(simulate)
    p.decide_at = "end_of_pick"
    return p


def run_arm(cfg: CellConfig, arm: str, *, model_dir: Path, out: Path, minutes: float,
            seed: int, change: str | None, change_at_min: float,
            learning: LearningSettings | None = None, reference_model: Path | None = None,
            informed_futures: int = 8, retrain_time: str | float = "cpu",
            areas_check: bool = True, log=print) -> ArmResult:
    """One shift of ``minutes`` cell minutes (module doc); files under ``out``;
    ``retrain_time``: :class:`RetrainClock`; ``areas_check``: the model check's areas check
    (runtime/learning/areacheck.py, the station's ``model_check_areas``)."""
    from dataclasses import replace as dc_replace

    from runtime.backends import make_backend
    from runtime.controller.session import open_session
    from runtime.controller.settings import StationConfig
    from runtime.dataset import read_events
    from runtime.learning.registry import Registry

    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    station = StationConfig()
    station = dc_replace(station, controller=dc_replace(station.controller,
                                                        model_check_areas=areas_check))
    kw: dict = {"model_dir": model_dir}
    if arm == "adapting":
        reg = Registry.create(out / "registry", cfg)
        reg.promote(reg.add(model_dir, cfg=cfg, by="adapt"), by="adapt", why="start")
        station = dc_replace(station, learning=dc_replace(learning or LearningSettings(),
                                                          registry=str(out / "registry")))
        kw = {}
    be = make_backend("sim", cfg, station, seed=seed, web=False, keyboard=False)
    s = open_session(cfg, station, backend=be, mode="execute",
                     policy="reactive" if arm in ("oracle", "informed") else "greedy",
                     out=out / "data",
                     seed=seed, web=False, keyboard=False, autostart=True, **kw)
    ctl, learner = s.controller, s.learner
    if arm == "oracle":
        ctl.stage_policy(_oracle(s), None, "execute", "oracle")
    if arm == "informed":
        ctl.stage_policy(_oracle(s, informed_futures, seed), None, "execute", "informed")
    new = changed_config(cfg, change) if change else None
    change_s = change_at_min * 60.0
    if arm == "reference":
        from runtime.controller.session import build_policy, load_model

        ref = load_model(reference_model, cfg)
        ref_policy = build_policy("greedy", cfg, ref, seed)
    state = {"changed": False, "next_log": 0.0}
    clock = (RetrainClock(retrain_time).attach(learner, lambda: ctl.now_s)
             if learner is not None else None)
    t_wall = time.perf_counter()

    def on_tick() -> None:
        if new is not None and not state["changed"] and ctl.now_s >= change_s:
            apply_change(s, new)
            state["changed"] = True
            if arm == "reference":  # the model of the changed cell, from the next task on
                ctl.stage_policy(ref_policy, ref, "execute", "reference")
        if clock is not None:  # a retraining's cost passes as cell time
            clock.pace()
        if ctl.now_s >= state["next_log"]:
            state["next_log"] += 600.0
            job = learner.status()["job"] if learner is not None else None
            log(f"adapt: {arm} {ctl.now_s / 60:5.0f}/{minutes:g} min, {ctl.tasks_done} tasks"
                + (f", retraining {job['id']} ({job['stage']} {job['fraction'] * 100:.0f}%)"
                   if job else ""))

    try:
        s.run(max_time_s=minutes * 60.0, on_tick=on_tick)
        if learner is not None:  # a retraining still running at the end is cut off
            learner.close()
    finally:
        s.close()
    ev = read_events(out / "data")
    res = ArmResult(arm, [(e["t_s"], e["exec_time_s"]) for e in ev if e["kind"] == "task_end"])
    res.drift_t_s = [e["t_s"] for e in ev if e["kind"] == "model_drift"]
    res.drift_by = [e.get("drift_by") or "errors" for e in ev if e["kind"] == "model_drift"]
    res.swaps_t_s = [e["t_s"] for e in ev if e["kind"] == "policy_switched"
                     and e["label"] not in ("oracle", "informed", "reference")]
    res.explored = sum(1 for e in ev if e["kind"] == "decision" and e.get("explore"))
    res.wall_s = time.perf_counter() - t_wall
    if learner is not None:
        for h in learner.history:
            v = h.get("validation") or {}
            res.retrains.append({
                "model": h.get("model"), "reason": h.get("reason"), "by": h.get("by"),
                "verdict": h.get("verdict"),
                "trigger_min": _min(h.get("trigger_t_s")), "done_min": _min(h.get("done_t_s")),
                "deployed_min": _min(h.get("deployed_t_s")), "wall_s": h.get("wall_s"),
                "cpu_s": h.get("cpu_s"),
                "recent_min": (None if h.get("recent_min") is None
                               else round(h["recent_min"], 2)),
                "candidate_mse": v.get("candidate_mse"), "parent_mse": v.get("parent_mse"),
                "ratio": v.get("ratio"), "why": h.get("why"),
                "trial": h.get("trial")})  # the swap trial's verdict and figures
    return res


def _digest(cfg: CellConfig) -> str:
    import hashlib

    return hashlib.sha256(repr(cfg).encode()).hexdigest()[:16]


def _min(t_s: float | None) -> float | None:
    return None if t_s is None else round(t_s / 60.0, 2)


# --------------------------------------------------------------------------- figures


def rolling(tasks: list[tuple[float, float]], grid_s: np.ndarray, window_s: float) -> np.ndarray:
    """Mean exec time of the tasks that ended in (t - window, t], at each grid time."""
    end = np.array([t for t, _ in tasks])
    ex = np.array([e for _, e in tasks])
    out = np.full(len(grid_s), np.nan)
    for i, t in enumerate(grid_s):
        m = (end > t - window_s) & (end <= t)
        if m.sum() >= 3:
            out[i] = ex[m].mean()
    return out


def _mean_between(tasks, t0: float, t1: float) -> float:
    v = [e for t, e in tasks if t0 < t <= t1]
    return float(np.mean(v)) if v else math.nan


def summarize(res: dict[str, ArmResult], change_at_min: float, minutes: float,
              rolling_min: float) -> dict:
    """Recovery and penalties (module doc) from the three runs."""
    c = change_at_min * 60.0
    end = minutes * 60.0
    post_end = min(end, c + PENALTY_MIN * 60.0)
    o = res["oracle"]
    out: dict = {"rolling_min": rolling_min, "penalty_window_min": [change_at_min,
                                                                   post_end / 60.0]}
    grid = np.arange(rolling_min * 60.0, end + 1e-6, 60.0)
    series = {"t_min": (grid / 60.0).round(2).tolist()}
    roll = {}
    for name, r in res.items():
        roll[name] = rolling(r.tasks, grid, rolling_min * 60.0)
        series[name] = [None if not np.isfinite(v) else round(float(v), 3) for v in roll[name]]
    out["series"] = series
    for name in [n for n in ("frozen", "adapting", "reference", "informed") if n in res]:
        r = res[name]
        pre = _mean_between(r.tasks, 0.0, c) / _mean_between(o.tasks, 0.0, c)
        post = _mean_between(r.tasks, c, post_end) / _mean_between(o.tasks, c, post_end)
        out[name] = {"pre_ratio_to_oracle": round(pre, 4),
                     "post_hour_ratio_to_oracle": round(post, 4),
                     "exec_time_s_pre": round(_mean_between(r.tasks, 0.0, c), 3),
                     "exec_time_s_post_hour": round(_mean_between(r.tasks, c, post_end), 3)}
    out["oracle"] = {"exec_time_s_pre": round(_mean_between(o.tasks, 0.0, c), 3),
                     "exec_time_s_post_hour": round(_mean_between(o.tasks, c, post_end), 3)}
    out["frozen_penalty_pct"] = round(100 * (out["frozen"]["post_hour_ratio_to_oracle"] - 1), 2)
    out["adapted_penalty_pct"] = round(
        100 * (out["adapting"]["post_hour_ratio_to_oracle"] - 1), 2)
    if "reference" in res:
        out["reference_penalty_pct"] = round(
            100 * (out["reference"]["post_hour_ratio_to_oracle"] - 1), 2)
    if "informed" in res:
        # the informed oracle's own penalty (what not knowing the future costs) and the
        # others' against it (what not knowing the cell costs)
        inf = out["informed"]["post_hour_ratio_to_oracle"]
        out["informed_penalty_pct"] = round(100 * (inf - 1), 2)
        for name, key in (("frozen", "frozen_vs_informed_pct"),
                          ("adapting", "adapted_vs_informed_pct"),
                          ("reference", "reference_vs_informed_pct")):
            if name in out:
                out[key] = round(100 * (out[name]["post_hour_ratio_to_oracle"] / inf - 1), 2)
    # what the change costs each: the penalty over its own pre-change one
    for name, key in (("frozen", "frozen_excess_pct"), ("adapting", "adapted_excess_pct"),
                      ("reference", "reference_excess_pct"),
                      ("informed", "informed_excess_pct")):
        if name not in out:
            continue
        r = out[name]
        out[key] = round(100 * (r["post_hour_ratio_to_oracle"] - r["pre_ratio_to_oracle"]), 2)
    # recovery: the first time after the change that the adapting cell's rolling ratio to the
    # oracle, having left the band, is back in it and stays there for a rolling window
    ratio = roll["adapting"] / roll["oracle"]
    bound = out["adapting"]["pre_ratio_to_oracle"] * (1 + RECOVERY_BAND)
    out["recovery_min"] = _recovery(grid, ratio, bound, c, post_end, rolling_min)
    if "reference" in roll:  # the same against what a full retraining gets
        ref_bound = out["reference"]["post_hour_ratio_to_oracle"] * (1 + RECOVERY_BAND)
        out["recovery_vs_reference_min"] = _recovery(grid, ratio, max(bound, ref_bound), c,
                                                     post_end, rolling_min)
    out["recovery_bound_ratio"] = round(float(bound), 4)
    return out


def _recovery(grid: np.ndarray, ratio: np.ndarray, bound: float, c: float, end: float,
              rolling_min: float) -> float | None:
    """Minutes after ``c`` until ``ratio`` (on ``grid``, 1 min apart), having left ``bound``,
    is back within it for ``rolling_min`` minutes running; 0 if it never left it before
    ``end``; None if it is not back by then."""
    idx = [i for i, t in enumerate(grid) if c <= t <= end]
    ok = [bool(np.isfinite(ratio[i]) and ratio[i] <= bound) for i in idx]
    if all(ok):
        return 0.0
    first_out = ok.index(False)
    need = max(1, int(round(rolling_min)))
    run = 0
    for k in range(first_out, len(idx)):
        run = run + 1 if ok[k] else 0
        if run >= need:
            return round(float((grid[idx[k - need + 1]] - c) / 60.0), 1)
    return None


def plot_png(doc: dict, res: dict[str, ArmResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = doc["summary"]["series"]
    t = np.array(s["t_min"])
    fig, ax = plt.subplots(figsize=(9, 4), dpi=120)
    colors = {"frozen": "tab:red", "adapting": "tab:blue", "oracle": "tab:gray",
              "reference": "tab:purple", "informed": "tab:brown"}
    labels = {"reference": "retrained offline", "informed": "informed oracle (no future)"}
    for name in res:
        y = np.array([np.nan if v is None else v for v in s[name]], dtype=float)
        ax.plot(t, y, label=labels.get(name, name), color=colors.get(name), lw=1.6,
                ls="--" if name in labels else "-")
    if doc["change"] != "none":
        ax.axvline(doc["change_at_min"], color="k", ls="--", lw=1.2,
                   label=f"change: {doc['change']}")
    a = res.get("adapting")
    if a is not None:
        for i, td in enumerate(a.drift_t_s):
            ax.axvline(td / 60, color="tab:orange", ls=":", lw=1.2,
                       label="drift alarm" if i == 0 else None)
        for i, ts in enumerate(a.swaps_t_s):
            ax.axvline(ts / 60, color="tab:green", lw=1.2, label="swap" if i == 0 else None)
        for i, r in enumerate(a.retrains):
            if r["trigger_min"] is not None and r["done_min"] is not None:
                ax.axvspan(r["trigger_min"], r["done_min"], color="tab:blue", alpha=0.12,
                           label="retraining" if i == 0 else None)
    ax.set_xlabel("cell time [min]")
    ax.set_ylabel(f"exec time per task [s], rolling {doc['summary']['rolling_min']:g} min")
    ax.set_title(f"{doc['scenario']}: change '{doc['change']}' at {doc['change_at_min']:g} min "
                 f"(seed {doc['seed']})", fontsize=9)
    ax.legend(fontsize=7, loc="upper left", ncol=3)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------- the experiment


def reference_model(cfg: CellConfig, change: str, out: Path, data_minutes: float,
                    data_seed: int = 7, log=print) -> Path:
    """The model an integrator would train after the change, given time: ``data_minutes`` of
    random-policy data of the changed cell (the reference arm: what a full retraining gets)."""
    return initial_model(changed_config(cfg, change), out, data_minutes, data_seed, log=log)


def initial_model(cfg: CellConfig, out: Path, data_minutes: float, data_seed: int = 7,
                  log=print) -> Path:
    """A model trained on ``data_minutes`` of random-policy data of the unchanged cell (as
    `hrc-cell collect` and `hrc-cell train` make it), reused when already under ``out``."""
    from runtime.collect import collect
    from runtime.learning.choice import train_for_cell

    data, model = out / "data", out / "model"
    if not (data / "samples.csv").exists():
        log(f"adapt: collecting {data_minutes:g} min of data (seed {data_seed})")
        collect(cfg, data_minutes, data, seed=data_seed, progress=False)
    if not (model / "model.json").exists():
        log("adapt: training the initial model")
        train_for_cell(data, cfg, model)
    return model


def adapt(cfg: CellConfig, change: str, change_at_min: float, minutes: float, out: Path, *,
          model_dir: Path, seed: int = 1, rolling_min: float = 10.0,
          learning: LearningSettings | None = None, arms: tuple[str, ...] = ARMS,
          reference_minutes: float | None = None, informed_futures: int = 0,
          retrain_time: str | float = "cpu", areas_check: bool = True, log=print) -> dict:
    """The experiment (module doc); writes ``out/adapt-CHANGE.json`` and ``.png``. With
    ``reference_minutes``, a fourth run, **reference**: greedy swapped at the change to a model
    trained on that many minutes of random-policy data of the changed cell (collected and
    trained beforehand: what a full retraining gets, the floor the adapting cell can reach)."""
    if change != "none" and change not in CHANGES:
        raise ValueError(f"unknown change {change!r}; choose from {', '.join(CHANGES)} or none")
    if change != "none" and not 0 < change_at_min < minutes:
        raise ValueError(f"--change-at-min {change_at_min:g} must be inside the "
                         f"{minutes:g} min shift")
    if change == "none":
        arms = ("adapting",)
    out.mkdir(parents=True, exist_ok=True)
    ref_model = None
    if reference_minutes and change != "none":
        ref_model = reference_model(cfg, change, out / f"reference-{change}-{reference_minutes:g}",
                                    reference_minutes, log=log)
        arms = (*arms, "reference")
    if informed_futures > 0 and change != "none":
        arms = (*arms, "informed")
    res = {}
    for arm in arms:
        # the frozen and oracle runs do not depend on the learning settings: reused when the
        # same shift was run before in this directory
        key = {"scenario": cfg.name, "source": cfg.source, "change": change, "seed": seed,
               "changed_cell": _digest(changed_config(cfg, change) if change != "none" else cfg),
               "minutes": minutes, "change_at_min": change_at_min, "arm": arm,
               "model": str(Path(model_dir).resolve()),
               "model_fingerprint": json.loads((Path(model_dir) / "model.json").read_text())
               .get("data", {}).get("fingerprint"),
               "reference": None if arm != "reference" else json.loads(
                   (ref_model / "model.json").read_text())["data"]["fingerprint"]}
        if arm == "informed":
            key["futures"] = informed_futures
        cache = out / f"{change}-{arm}.json"
        cached = ArmResult.load(cache, key) if arm != "adapting" else None
        if cached is not None:
            res[arm] = cached
            log(f"adapt: {arm}: reusing the run in {cache}")
            continue
        res[arm] = run_arm(cfg, arm, model_dir=model_dir, out=out / f"{change}-{arm}",
                           minutes=minutes, seed=seed,
                           change=None if change == "none" else change,
                           change_at_min=change_at_min, learning=learning,
                           reference_model=ref_model, informed_futures=informed_futures,
                           retrain_time=retrain_time, areas_check=areas_check, log=log)
        res[arm].save(cache, key)
        log(f"adapt: {arm}: {res[arm].to_json()['exec_time_s_mean']} s per task, "
            f"{len(res[arm].drift_t_s)} drift alarms, {len(res[arm].swaps_t_s)} swaps, "
            f"{res[arm].wall_s:.0f} s")
    doc = {"scenario": cfg.name, "change": change, "change_at_min": change_at_min,
           "minutes": minutes, "seed": seed, "model": str(model_dir),
           "retrain_time": retrain_time, "areas_check": areas_check,
           "learning": (learning or LearningSettings()).__dict__ | {"older_data": list(
               (learning or LearningSettings()).older_data)},
           "arms": {k: v.to_json() for k, v in res.items()}}
    if change == "none":
        a = res["adapting"]
        doc["false_alarms"] = len(a.drift_t_s)
        doc["false_swaps"] = len(a.swaps_t_s)
        doc["summary"] = {"rolling_min": rolling_min, "series": {
            "t_min": [], "adapting": []}}
        grid = np.arange(rolling_min * 60.0, minutes * 60.0 + 1e-6, 60.0)
        r = rolling(a.tasks, grid, rolling_min * 60.0)
        doc["summary"]["series"] = {"t_min": (grid / 60).round(2).tolist(), "adapting": [
            None if not np.isfinite(v) else round(float(v), 3) for v in r]}
    else:
        doc["summary"] = summarize(res, change_at_min, minutes, rolling_min)
    (out / f"adapt-{change}.json").write_text(json.dumps(doc, indent=2) + "\n")
    plot_png(doc, res, out / f"adapt-{change}.png")
    return doc
