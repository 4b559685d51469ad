"""Data sets and models for the commands that collect, train and evaluate (`demo`, `suite`,
`spread`): one place that collects a data set unless it is already there, and trains models
unless they are, in worker processes, checking that a model found on disk was trained the way
it is asked for.

A model is asked for as a :class:`ModelSpec`: a name (its directory under the output
directory) and the training options that differ from the scenario's ``[learning]`` table
(``features``, ``target``, ``horizon_s``). A model directory that exists is reused only when
its ``model.json`` says it was trained on this data set (fingerprint) with these options;
otherwise the error names the field and says to delete the directory.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from runtime.config import CellConfig


@dataclass(frozen=True)
class ModelSpec:
    name: str  # directory name
    options: dict = field(default_factory=dict)  # train_from_dataset keyword arguments

    def resolved(self, cfg: CellConfig) -> dict:
        """The options with the scenario's defaults filled in (what model.json must say)."""
        lc = cfg.learning
        o = dict(self.options)
        o.setdefault("features", lc.features)
        o.setdefault("target", lc.target)
        o.setdefault("horizon_s", lc.horizon_s)
        return o


#: the paper's model: its 12 inputs and its target, the mean s over the scenario's horizon
PAPER_MODEL = ModelSpec("model-paper", {"features": "paper", "target": "mean_s"})
#: the model the scenario's [learning] table asks for (on paper-real: motion, place_s)
CELL_MODEL = ModelSpec("model")


def ensure_dataset(cfg: CellConfig, directory: Path, minutes: float, seed: int,
                   log: Callable[[str], None] | None = None, cluster: str = "local") -> Path:
    """Collect ``minutes`` of random-policy data into ``directory`` unless its samples are
    already there. ``cluster``: "local" (here, in this process) or a Ray cluster
    (runtime/sweep.py; ``directory`` must then be where every node sees it)."""
    from runtime.collect import collect

    if cluster != "local" and not (directory / "samples.csv").exists():
        from runtime.sweep import Task, run_tasks

        directory.parent.mkdir(parents=True, exist_ok=True)
        run_tasks([Task(f"{cfg.name}/collect", ensure_dataset,
                        (cfg, directory, minutes, seed))], cluster=cluster, label="collect",
                  shared_dir=directory.parent, progress=False, log=log)
    if not (directory / "samples.csv").exists():
        if log:
            log(f"{cfg.name}: collecting {minutes:g} min of data (random policy) into "
                f"{directory}")
        collect(cfg, minutes, directory, seed=seed, progress=log is not None)
    return directory


def _train_job(job: tuple) -> tuple[str, float]:
    cfg, data, out, options = job
    from runtime.learning.choice import train_choice
    from runtime.learning.train import train_from_dataset

    o = dict(options)
    if "choice" in o:  # the model chosen from the data (runtime/learning/choice.py)
        res = train_choice(data, cfg, o["choice"], out, max_epochs=o.get("max_epochs"))
    else:
        res = train_from_dataset(data, cfg, out, horizon_s=o.pop("horizon_s"),
                                 feature_set=o.pop("features"), target=o.pop("target"), **o)
    return str(out), float(res.test_mse)


def check_reusable(model_dir: Path, cfg: CellConfig, fingerprint: str, options: dict) -> None:
    """A model on disk must have been trained on this data set with these options."""
    from runtime.learning.choice import is_auto
    from runtime.learning.model import META, ModelError, SlowdownModel

    m = SlowdownModel.load(model_dir, cfg)
    if m.meta["data"]["fingerprint"] != fingerprint:
        raise ModelError(model_dir / META, "data.fingerprint",
                         f"trained on other data; delete {model_dir} to retrain")
    have = {"features": m.feature_set, "target": m.target, "horizon_s": m.horizon_s}
    if is_auto(cfg, options.get("features"), options.get("target")):
        if "choice" not in m.meta:  # chosen from the data: what it chose is in the choice
            raise ModelError(model_dir / META, "choice", "missing: this model was not chosen "
                             f"from the data, as asked for; delete {model_dir} to retrain")
        return
    for k, want in options.items():
        if k in have and have[k] != want:
            raise ModelError(model_dir / META, k, f"{have[k]!r}, where {want!r} is asked for; "
                             f"delete {model_dir} to retrain")


def model_task(cfg: CellConfig, data: Path, out: Path, spec: ModelSpec) -> str:
    """A unit of work of the sweeps (runtime/sweep.py): one model trained unless it is already
    there (then checked, :func:`check_reusable`); its directory."""
    return str(ensure_models(cfg, data, out, [spec], workers=1)[spec.name])


def ensure_models(cfg: CellConfig, data: Path, out: Path, specs: list[ModelSpec],
                  workers: int = 2, log: Callable[[str], None] | None = None,
                  cluster: str = "local") -> dict[str, Path]:
    """Train the models of ``specs`` on ``data`` under ``out`` (those not already there, in up
    to ``workers`` processes, one thread each); returns name -> directory. ``cluster``:
    "local" (this PC's processes) or a Ray cluster (runtime/sweep.py: one task per model;
    ``data`` and ``out`` must be where every node sees them)."""
    if cluster != "local":
        from runtime.sweep import Task, run_tasks

        res = run_tasks([Task(f"{cfg.name}/train/{s.name}", model_task, (cfg, data, out, s),
                              inputs=(str(data / "samples.csv"),)) for s in specs],
                        cluster=cluster, workers=workers, label="train", shared_dir=out,
                        progress=False, log=log)
        return {s.name: Path(res[f"{cfg.name}/train/{s.name}"]) for s in specs}
    from runtime.dataset import load_dataset
    from runtime.learning.choice import candidates_for, choose, is_auto
    from runtime.learning.model import META

    ds = load_dataset(data)
    fp = ds.fingerprint()
    dirs, jobs = {}, []
    for spec in specs:
        d = out / spec.name
        dirs[spec.name] = d
        opts = spec.resolved(cfg)
        if (d / META).exists():
            check_reusable(d, cfg, fp, opts)
        elif is_auto(cfg, opts["features"], opts["target"]):
            # the candidates train here, up to `workers` at a time; the winner on all the data
            # then trains beside the other models
            ch = choose(ds, cfg, candidates_for(cfg, opts["features"], opts["target"]),
                        workers=workers, max_epochs=opts.get("max_epochs"), log=log)
            jobs.append((cfg, data, d, {"choice": ch, **opts}))
        else:
            jobs.append((cfg, data, d, opts))
    if jobs and log:
        log(f"{cfg.name}: training {', '.join(Path(j[2]).name for j in jobs)} "
            f"({len(jobs)} model(s), {min(workers, len(jobs))} at a time)")
    if workers > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            done = pool.map(_train_job, jobs, chunksize=1)
    else:
        done = [_train_job(j) for j in jobs]
    if log:
        for path, mse in done:
            log(f"{cfg.name}: trained {path} (test MSE {mse:.4g})")
    return dirs
