"""Recorded shifts replayed through the model check: how close did they come to its limits?

The model check's two limits (the errors' ``model_check_ratio``, 5x the test MSE over 60
checks, and the operations' ``model_check_operations_limit``, a mean surprise of 2.5 over 20
operations; runtime/learning/monitor.py, opcheck.py) were chosen on the simulated cells. A real
operator's days vary more than a simulated one's, so an integrator commissions them on the
cell: record a few shifts of the unchanged cell with its model, then

    hrc-cell models check MODEL_DIR --data DATA [DATA ...] [--station station.toml]

replays each dataset's place motions and button presses through both checks as the running
controller feeds them (the prediction at the first sample of each place motion against the
mean s of the horizon that follows, or the place's duration for a ``place_s`` model; each
operation's duration from its button to the next; on a recorded greedy shift of 40 tasks
every check but the recording's first the same as the controller's, to 0.003 s of predicted
place duration and a sample, 0.2 s, of realized one: tests/learning/test_fit_replay.py), and
reports each check's
highest windowed value, the alarms it would have raised at the configured limits, and the
*headroom*: the limit over the highest value. A headroom under 1.2 on shifts that did not
change means false alarms (and retrainings) on some days: the report says which limit to
raise. The same replay on a shift where something did change says how clearly it shows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.dataset import Dataset, DatasetError, load_dataset, read_events
from runtime.learning.features import at_box, build_features
from runtime.learning.monitor import FitCheck, ModelFitMonitor

HEADROOM_MIN = 1.2  # below this on an unchanged cell: the report advises a higher limit


@dataclass
class CheckTrace:
    """One check's windowed value after each of its inputs, and its alarms."""

    limit: float
    window: int
    t_s: list[float] = field(default_factory=list)
    dataset: list[int] = field(default_factory=list)
    value: list[float] = field(default_factory=list)
    alarms: list[dict] = field(default_factory=list)
    seen: int = 0  # inputs, a window full or not
    _on: bool = False

    def add(self, t_s: float, dataset: int, value: float | None, on: bool) -> None:
        self.seen += 1
        if value is None:
            return
        self.t_s.append(float(t_s))
        self.dataset.append(dataset)
        self.value.append(float(value))
        if on and not self._on:
            self.alarms.append({"dataset": dataset, "t_s": round(float(t_s), 3),
                                "value": round(float(value), 3)})
        self._on = on

    def summary(self) -> dict:
        v = np.asarray(self.value)
        top = float(v.max()) if v.size else None
        return {"window": self.window, "limit": self.limit, "inputs": self.seen,
                "full_windows": int(v.size),
                "max": None if top is None else round(top, 3),
                "p95": None if top is None else round(float(np.percentile(v, 95)), 3),
                "headroom_x": None if not top else round(self.limit / top, 2),
                "alarms": len(self.alarms), "alarm_at": self.alarms}


@dataclass
class FitReplay:
    datasets: list[str]
    errors: CheckTrace
    operations: CheckTrace | None
    starts_s: list[float]  # each dataset's first sample time

    def summary(self) -> dict:
        return {"datasets": self.datasets, "errors": self.errors.summary(),
                "operations": None if self.operations is None else self.operations.summary(),
                "advice": self.advice()}

    def advice(self) -> list[str]:
        out = []
        checks = [("errors", self.errors, "model_check_ratio", "x the test MSE")]
        if self.operations is not None:
            checks.append(("operations", self.operations, "model_check_operations_limit",
                           "mean surprise"))
        for name, tr, key, unit in checks:
            s = tr.summary()
            if s["max"] is None:
                out.append(f"{name}: {s['inputs']} inputs, not a full window of "
                           f"{tr.window}: nothing to judge the limit by (record longer)")
            elif s["headroom_x"] is not None and s["headroom_x"] < HEADROOM_MIN:
                out.append(f"{name}: the highest window reached {s['max']:g} {unit} against "
                           f"the limit {tr.limit:g} ({s['alarms']} alarms): if the cell did "
                           f"not change in these shifts, set [controller] {key} to at least "
                           f"{HEADROOM_MIN * s['max']:.3g}")
            else:
                out.append(f"{name}: the highest window reached {s['max']:g} {unit}, "
                           f"{s['headroom_x']:g}x below the limit {tr.limit:g}")
        return out


def place_starts(model, ds: Dataset, pick_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, predicted, realized) at the first sample of each place motion (g_r at a box,
    after the pick point or another box) that has a human estimate, a known operation and a
    full horizon: what the controller checks when the place starts, with that sample's
    inputs (the realized place duration to a sample, 0.1 s)."""
    w = build_features(ds, model.goal_table, model.horizon_s,
                       getattr(model, "feature_set", "paper"), getattr(model, "target", "mean_s"),
                       pick_m, getattr(model, "operations", None))
    new = at_box(ds.g_r, pick_m)
    new[1:] &= ((np.abs(np.diff(ds.g_r, axis=0)).sum(axis=1) > 1e-9)
                | (np.diff(ds.run) != 0))
    keep = new[w.index]
    rows = np.asarray(w.index)[keep]
    if rows.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    pred = np.asarray(model.predict(w.X[keep]), dtype=float)
    return ds.t_s[rows].astype(float), pred, np.asarray(w.y[keep], dtype=float)


def _presses(events: list[dict]) -> list[tuple[float, int, int]]:
    """(t_s, run, op) of the operation buttons, in time order."""
    out = []
    for e in events:
        if e.get("kind") == "button" and isinstance(e.get("op"), int):
            out.append((float(e["t_s"]), int(e.get("run", 0)), int(e["op"])))
    return sorted(out)


def replay_fit(model, data_dirs: list[str | Path], cfg, *, window: int = 60,
               ratio: float = 5.0, operations: bool = True, operations_window: int = 20,
               operations_limit: float = 2.5) -> FitReplay:
    """Replay the datasets (in the order given: one shift after the other) through a
    :class:`ModelFitMonitor` of ``model`` with these limits."""
    mon = ModelFitMonitor(model, window=window, ratio=ratio, operations=operations,
                          operations_window=operations_window, operations_limit=operations_limit)
    errors = CheckTrace(limit=ratio, window=window)
    ops = (CheckTrace(limit=operations_limit, window=operations_window)
           if mon.operations is not None else None)
    names, starts = [], []
    for i, d in enumerate(data_dirs):
        ds = load_dataset(d)
        if ds.meta.get("ops") != model.meta.get("ops"):
            raise DatasetError(Path(d) / "meta.json", "ops",
                               f"the dataset's operations {ds.meta.get('ops')} are not the "
                               f"model's {model.meta.get('ops')}: recorded on another cell")
        names.append(str(d))
        starts.append(float(ds.t_s[0]) if len(ds) else 0.0)
        t, pred, real = place_starts(model, ds, cfg.robot.pick_position_m)
        inputs = [(float(a), 0, (float(p), float(r))) for a, p, r in zip(t, pred, real,
                                                                          strict=True)]
        inputs += [(tp, 1, (run, op)) for tp, run, op in _presses(read_events(d))]
        inputs.sort(key=lambda x: (x[0], x[1]))
        mon.new_run()
        run = None
        for t_s, kind, v in inputs:
            if kind == 0:
                mon.add_check(FitCheck(t_s, -1, v[0], v[1]))
                errors.add(t_s, i, mon.status()["ratio"]
                           if len(mon.recent) >= mon.min_checks else None, mon.errors_drifted)
            else:
                if run is not None and v[0] != run:
                    mon.new_run()
                run = v[0]
                surprise = mon.operation(t_s, v[1])
                if ops is not None and surprise is not None:
                    full = len(mon.operations.recent) >= operations_window
                    ops.add(t_s, i, mon.operations.mean if full else None,
                            mon.operations.changed)
    return FitReplay(names, errors, ops, starts)


def plot_png(rep: FitReplay, path: Path) -> None:
    """Both checks' windowed values against shift time, the limits dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = [("errors: windowed MSE / test MSE", rep.errors)]
    if rep.operations is not None:
        traces.append(("operations: mean surprise", rep.operations))
    fig, axes = plt.subplots(len(traces), 1, figsize=(9, 2.6 * len(traces)), squeeze=False)
    for ax, (title, tr) in zip(axes[:, 0], traces, strict=True):
        d = np.asarray(tr.dataset, dtype=int)
        t = np.asarray(tr.t_s)
        for i in sorted(set(d.tolist())):
            m = d == i
            ax.plot((t[m] - rep.starts_s[i]) / 60.0, np.asarray(tr.value)[m], lw=1,
                    label=Path(rep.datasets[i]).name)
        ax.axhline(tr.limit, ls="--", color="k", lw=1)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("minutes into the dataset")
        if not tr.value:
            ax.text(0.5, 0.5, f"not a full window of {tr.window}", ha="center",
                    transform=ax.transAxes)
        elif len(rep.datasets) <= 8:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
