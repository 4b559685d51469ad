"""One engine for every sweep (`hrc-cell suite`, `spread`, the evaluation's runs, the adaptation
benchmark's shifts): units of work run on this PC's worker processes or on a Ray cluster.

A unit of work is a :class:`Task`: a key naming the cell and the step (``"paper-real/train/
model"``: the cell, then the step), a top-level picklable function, its plain-data arguments
(paths included) and the keys of the tasks it runs after. Results are plain data returned to
the driver, or files the function writes under a directory the user names.
:func:`run_tasks` runs them:

- ``cluster="local"`` (the default): worker processes of this PC (``workers``, default the
  cores), forked from the driver; ``workers=1`` runs every task in the driver itself, in order.
  Measured against an in-process Ray on the 2-core PC (bench/cluster.py, a small suite of 18
  tasks): Ray took 1.5-2.1x the processes' time (its start and its workers' imports); Ray in
  this process is ``cluster="ray-local"`` (loopback only: its node address is 127.0.0.1).
- ``cluster="auto"``: join a running Ray cluster (``RAY_ADDRESS``, or the one started on this
  machine with ``ray start``); ``cluster="ray://HOST:PORT"``: through Ray Client;
  ``"HOST:PORT"``: a cluster's GCS address. Every node needs hrc-cell installed
  (``pip install hrc-cell[cluster]``) and Ray of the same version. Ray is imported only here,
  lazily: the cell PC's runtime never needs it.

Seeds are per task (each task's arguments carry its seeds, and Python's, NumPy's and torch's
global generators are seeded from the task's key before it runs), never per worker, so a sweep
gives the same results wherever its tasks run; the driver gathers them in the tasks' order.

A task whose worker or node is lost (a crash, a node killed) is run again, up to
``max_retries`` times (Ray's ``max_retries``; on local worker processes the pool is restarted);
an error the task raises is permanent and stops the sweep with a :class:`SweepError` naming the
cell, the step and the node.

The shared directory: data sets and models are written where every node can read them (the
commands' ``--shared-dir``, default their output directory: on a cluster, a directory mounted
at the same path on every node). The driver writes a marker into it; each task first checks
that it sees the marker and its input files, and fails with a message naming the path and the
node when it does not (a node that cannot see the directory fails its tasks at once instead of
training on nothing).

Progress: a bar over the tasks done, wherever they ran; the result's
:meth:`Results.summary` says where each task ran (host, node) and how long it took.
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
import socket
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CLUSTERS = ("local", "ray-local", "auto", "ray://HOST:PORT", "HOST:PORT")
MARKER_DIR = ".sweep"


@dataclass(frozen=True)
class Task:
    """One unit of work (module doc). ``inputs``: files or directories that must exist where
    it runs (checked first); ``cpus``: the CPUs it takes on a Ray node."""

    key: str
    fn: Callable
    args: tuple = ()
    kwargs: dict = field(default_factory=dict)
    after: tuple[str, ...] = ()
    inputs: tuple[str, ...] = ()
    cpus: float = 1.0

    @property
    def cell(self) -> str:
        return self.key.split("/", 1)[0]

    @property
    def step(self) -> str:
        parts = self.key.split("/", 1)
        return parts[1] if len(parts) > 1 else parts[0]


@dataclass
class TaskRun:
    """Where and how a task ran: host name, node (Ray node id, or the local worker's pid),
    wall time of its last attempt, attempts (more than one: it was run again after a lost
    worker or node)."""

    key: str
    host: str
    node: str
    wall_s: float
    attempts: int = 1

    def to_json(self) -> dict:
        return {"key": self.key, "host": self.host, "node": self.node,
                "wall_s": round(self.wall_s, 3), "attempts": self.attempts}


class SweepError(RuntimeError):
    """A task failed for good: names the sweep, the cell, the step and where it ran."""

    def __init__(self, label: str, task: Task, where: str, cause: str) -> None:
        self.key, self.cell, self.step, self.where, self.cause = (task.key, task.cell,
                                                                   task.step, where, cause)
        super().__init__(f"{label}: cell {task.cell!r}, step {task.step!r} failed on {where}: "
                         f"{cause}")


class TaskFailed(Exception):
    """Raised in the worker: a task's own error, with where it ran and its traceback (plain
    strings, so that it crosses processes and nodes)."""

    def __init__(self, key: str, where: str, message: str, trace: str) -> None:
        super().__init__(key, where, message, trace)
        self.key, self.where, self.message, self.trace = key, where, message, trace

    def __str__(self) -> str:
        return self.message


class Results(dict):
    """``key -> result`` in the tasks' order, with ``runs``: ``key -> TaskRun``."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.runs: dict[str, TaskRun] = {}
        self.cluster = "local"
        self.elapsed_s = 0.0

    @property
    def retried(self) -> list[str]:
        """Keys of the tasks that ran more than once."""
        return [k for k, r in self.runs.items() if r.attempts > 1]

    def by_node(self) -> dict[str, dict]:
        out: dict[str, dict] = {}
        for r in self.runs.values():
            n = out.setdefault(f"{r.host} {r.node}", {"tasks": 0, "task_s": 0.0})
            n["tasks"] += 1
            n["task_s"] = round(n["task_s"] + r.wall_s, 3)
        return out

    def summary(self, per_task: bool = True) -> str:
        lines = [f"{len(self.runs)} tasks on {self.cluster} in {self.elapsed_s:.1f} s"
                 + (f", {len(self.retried)} run again after a lost worker or node"
                    if self.retried else "")]
        for node, n in self.by_node().items():
            lines.append(f"  {node}: {n['tasks']} tasks, {n['task_s']:.1f} s")
        if per_task:
            w = max((len(k) for k in self.runs), default=4)
            for r in self.runs.values():
                lines.append(f"  {r.key:<{w}}  {r.host} {r.node}  {r.wall_s:8.2f} s"
                             + (f"  ({r.attempts} attempts)" if r.attempts > 1 else ""))
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {"cluster": self.cluster, "elapsed_s": round(self.elapsed_s, 2),
                "retried": self.retried, "nodes": self.by_node(),
                "tasks": [r.to_json() for r in self.runs.values()]}


def add_cluster_arguments(p) -> None:
    """``--cluster`` and ``--shared-dir`` on a sweep command's argparse parser."""
    p.add_argument("--cluster", default="local", help="where the sweep's tasks run: local "
                   "(this PC's worker processes, the default), auto (the Ray cluster of "
                   "RAY_ADDRESS or of this machine), ray://HOST:PORT (Ray Client) or HOST:PORT; "
                   "Ray needs the cluster extra: pip install 'hrc-cell[cluster]'")
    p.add_argument("--shared-dir", help="where the data sets and models go, a directory every "
                   "node of the cluster sees at the same path (default: --out)")


def task_log(message: str) -> None:
    """A log function tasks can be given (picklable): a line on the worker's stderr (Ray
    forwards it to the driver's)."""
    print(message, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- worker side


def _where(on_ray: bool) -> tuple[str, str]:
    host = socket.gethostname()
    if on_ray:
        import ray

        return host, "node " + ray.get_runtime_context().get_node_id()[:12]
    return host, f"pid {os.getpid()}"


def task_seed(key: str) -> int:
    """The seed of a task's global generators, from its key (the same on every node)."""
    return int.from_bytes(hashlib.sha256(key.encode()).digest()[:4], "little")


def _seed_globals(key: str) -> None:
    s = task_seed(key)
    random.seed(s)
    import numpy as np

    np.random.seed(s)
    try:
        import torch

        torch.manual_seed(s)
    except ImportError:
        pass


def _attempt_file(run_dir: str | None, key: str) -> Path | None:
    if run_dir is None:
        return None
    return Path(run_dir) / (hashlib.sha1(key.encode()).hexdigest()[:16] + ".attempts")


def _execute(fn: Callable, key: str, args: tuple, kwargs: dict, inputs: tuple[str, ...],
             run_dir: str | None, shared: str | None, on_ray: bool = False
             ) -> tuple[Any, dict]:
    """Run one task where it landed: check the shared directory and the inputs, seed, run;
    returns (result, {"host", "node", "wall_s"})."""
    host, node = _where(on_ray)
    where = f"{host} ({node})"
    if shared is not None and not (Path(run_dir) / "driver").exists():
        raise TaskFailed(key, where, f"{where} cannot see the shared directory {shared} (the "
                         f"driver's marker {Path(run_dir) / 'driver'} is missing there): mount "
                         "it at the same path on every node, or pass --shared-dir a directory "
                         "that is", "")
    af = _attempt_file(run_dir, key)
    if af is not None and af.parent.is_dir():
        with open(af, "a") as f:
            f.write(f"{host} {node} {time.time():.3f}\n")
    for p in inputs:
        if not Path(p).exists():
            raise TaskFailed(key, where, f"input {p} does not exist on {where} (is the shared "
                             "directory mounted there, and did the step that writes it run?)",
                             "")
    _seed_globals(key)
    t0 = time.perf_counter()
    try:
        out = fn(*args, **kwargs)
    except Exception as e:  # noqa: BLE001 - sent back with where it happened
        raise TaskFailed(key, where, f"{type(e).__name__}: {e}",
                         "".join(traceback.format_exception(e))) from None
    return out, {"host": host, "node": node, "wall_s": time.perf_counter() - t0}


# --------------------------------------------------------------------------- driver side


def _check(tasks: list[Task]) -> dict[str, Task]:
    by_key: dict[str, Task] = {}
    for t in tasks:
        if t.key in by_key:
            raise ValueError(f"two tasks have the key {t.key!r}")
        by_key[t.key] = t
    for t in tasks:
        for a in t.after:
            if a not in by_key:
                raise ValueError(f"task {t.key!r} runs after {a!r}, which is not in the sweep")
    # no cycles: every task must become ready
    done: set[str] = set()
    left = list(tasks)
    while left:
        ready = [t for t in left if all(a in done for a in t.after)]
        if not ready:
            raise ValueError("the tasks' dependencies form a cycle: "
                             + ", ".join(t.key for t in left))
        done.update(t.key for t in ready)
        left = [t for t in left if t.key not in done]
    return by_key


def check_cluster(cluster: str) -> None:
    """A ``--cluster`` value must be one of :data:`CLUSTERS`."""
    import re

    if cluster in ("local", "ray-local", "auto") or re.fullmatch(
            r"(ray://)?[A-Za-z0-9.\-\[\]:]+:\d+", cluster):
        return
    raise ValueError(f"--cluster: {cluster!r} is none of local, ray-local, auto, "
                     "ray://HOST:PORT, HOST:PORT")


def _ray_init(cluster: str, workers: int | None):
    """Import Ray and connect (or start it in this process for ``ray-local``)."""
    if cluster == "ray-local" and "ray" not in sys.modules:
        # single-machine mode: Ray takes 127.0.0.1 as this node's address (otherwise it
        # resolves it to the machine's outward address) and its servers listen on loopback
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise RuntimeError(f"--cluster {cluster}: Ray is not installed; install the cluster "
                           "extra: pip install 'hrc-cell[cluster]'") from None
    if not ray.is_initialized():
        if cluster == "ray-local":
            ray.init(num_cpus=workers or os.cpu_count() or 1, include_dashboard=False,
                     log_to_driver=True, configure_logging=False)
        else:
            ray.init(address=cluster, log_to_driver=True, configure_logging=False)
    return ray


def run_tasks(tasks: Iterable[Task], cluster: str = "local", workers: int | None = None,
              label: str = "sweep", shared_dir: str | Path | None = None,
              max_retries: int = 3, progress: bool = True,
              on_done: Callable[[str, Any], None] | None = None,
              log: Callable[[str], None] | None = None) -> Results:
    """Run ``tasks`` (each after the tasks its ``after`` names) on ``cluster`` (module doc);
    returns ``key -> result`` in the tasks' order, with where each ran. ``on_done(key,
    result)`` is called in the driver as each task completes; ``log`` gets the summary."""
    check_cluster(cluster)
    tasks = list(tasks)
    by_key = _check(tasks)
    t0 = time.perf_counter()
    run_dir = shared = None
    base = Path(shared_dir) if shared_dir is not None else None
    if base is not None:
        rd = base / MARKER_DIR / f"{label.replace('/', '-')}-{uuid.uuid4().hex[:8]}"
        rd.mkdir(parents=True, exist_ok=True)
        (rd / "driver").write_text(f"{socket.gethostname()} {os.getpid()}\n")
        run_dir, shared = str(rd.resolve()), str(base.resolve())
    bar = None
    if progress and tasks:
        from runtime.progress import progress_bar

        bar = progress_bar(len(tasks), label, "task")
    infos: dict[str, dict] = {}
    results: dict[str, Any] = {}
    attempts: dict[str, int] = {}

    def finished(key: str, out: Any, info: dict) -> None:
        results[key], infos[key] = out, info
        if bar is not None:
            bar.update(1)
        if on_done is not None:
            on_done(key, out)

    try:
        if cluster == "local":
            _run_local(tasks, by_key, workers, run_dir, shared, max_retries, label, attempts,
                       finished)
        else:
            _run_ray(tasks, by_key, cluster, workers, run_dir, shared, max_retries, label,
                     finished)
    finally:
        if bar is not None:
            bar.close()
    res = Results((t.key, results[t.key]) for t in tasks)
    res.cluster = cluster
    for t in tasks:
        n = attempts.get(t.key, 1)
        af = _attempt_file(run_dir, t.key)
        if af is not None and af.exists():
            n = max(n, len(af.read_text().splitlines()))
        i = infos[t.key]
        res.runs[t.key] = TaskRun(t.key, i["host"], i["node"], i["wall_s"], n)
    res.elapsed_s = time.perf_counter() - t0
    if run_dir is not None:
        shutil.rmtree(run_dir, ignore_errors=True)
        try:
            (base / MARKER_DIR).rmdir()
        except OSError:
            pass
    if log is not None:
        log(f"{label}: " + res.summary(per_task=False))
    return res


def _failure(label: str, task: Task, err: BaseException) -> SweepError:
    cause = getattr(err, "cause", None)  # Ray wraps the task's exception (RayTaskError)
    if not isinstance(cause, TaskFailed):
        cause = err if isinstance(err, TaskFailed) and hasattr(err, "where") else None
    if isinstance(cause, TaskFailed):
        e = SweepError(label, task, cause.where, cause.message)
        e.trace = cause.trace
        return e
    text = str(err).strip().splitlines()
    return SweepError(label, task, "the cluster", f"{type(err).__name__}: "
                      f"{text[0] if text else ''}")


def _run_local(tasks, by_key, workers, run_dir, shared, max_retries, label, attempts,
               finished) -> None:
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    workers = workers or os.cpu_count() or 1
    if workers <= 1 or len(tasks) <= 1:
        for t in _order(tasks):
            try:
                out, info = _execute(t.fn, t.key, t.args, t.kwargs, t.inputs, run_dir, shared)
            except TaskFailed as e:
                raise _failure(label, t, e) from None
            finished(t.key, out, info)
        return
    try:  # imported once here rather than in every forked worker (_seed_globals seeds it)
        import torch  # noqa: F401
    except ImportError:
        pass
    done: set[str] = set()
    pending = list(tasks)
    ctx = mp.get_context("fork")
    pool = ProcessPoolExecutor(min(workers, len(tasks)), mp_context=ctx)
    running: dict = {}
    try:
        while pending or running:
            for t in [t for t in pending if all(a in done for a in t.after)]:
                pending.remove(t)
                attempts[t.key] = attempts.get(t.key, 0) + 1
                running[pool.submit(_execute, t.fn, t.key, t.args, t.kwargs, t.inputs,
                                    run_dir, shared)] = t
            ready, _ = wait(list(running), return_when=FIRST_COMPLETED)
            broken = False
            for f in ready:
                t = running.pop(f)
                try:
                    out, info = f.result()
                except BrokenProcessPool:
                    broken = True
                    if attempts[t.key] > max_retries:
                        raise SweepError(label, t, "a local worker process",
                                         f"its worker process died {attempts[t.key]} times"
                                         ) from None
                    pending.append(t)
                    continue
                except TaskFailed as e:
                    raise _failure(label, t, e) from None
                done.add(t.key)
                finished(t.key, out, info)
            if broken:  # every task of the broken pool runs again on a new one
                for f, t in running.items():
                    f.cancel()
                    pending.append(t)
                running.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = ProcessPoolExecutor(min(workers, len(tasks)), mp_context=ctx)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _order(tasks: list[Task]) -> list[Task]:
    done: set[str] = set()
    out: list[Task] = []
    left = list(tasks)
    while left:
        for t in [t for t in left if all(a in done for a in t.after)]:
            out.append(t)
            done.add(t.key)
            left.remove(t)
    return out


def _run_ray(tasks, by_key, cluster, workers, run_dir, shared, max_retries, label,
             finished) -> None:
    ray = _ray_init(cluster, workers)
    remote = ray.remote(_execute)
    done: set[str] = set()
    pending = list(tasks)
    running: dict = {}
    try:
        while pending or running:
            for t in [t for t in pending if all(a in done for a in t.after)]:
                pending.remove(t)
                ref = remote.options(num_cpus=t.cpus, max_retries=max_retries,
                                     retry_exceptions=False, name=t.key).remote(
                    t.fn, t.key, t.args, t.kwargs, t.inputs, run_dir, shared, True)
                running[ref] = t
            ready, _ = ray.wait(list(running), num_returns=1)
            for ref in ready:
                t = running.pop(ref)
                try:
                    out, info = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - named with its cell and step
                    raise _failure(label, t, e) from None
                done.add(t.key)
                finished(t.key, out, info)
    finally:
        for ref in running:
            ray.cancel(ref, force=True)


def listen_addresses(pids: Iterable[int]) -> list[tuple[str, int]]:
    """The TCP addresses processes ``pids`` listen on (Linux /proc): to check that a Ray
    cluster of this machine listens on loopback only."""
    import ipaddress

    inodes: set[str] = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                try:
                    link = os.readlink(fd)
                except OSError:
                    continue
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    out = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            hexip, hexport = f[1].split(":")
            raw = bytes.fromhex(hexip)
            if len(raw) == 4:
                ip = ipaddress.IPv4Address(raw[::-1])
            else:  # four little-endian 32-bit words
                ip = ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))
                if ip.ipv4_mapped is not None:
                    ip = ip.ipv4_mapped
            out.append((str(ip), int(hexport, 16)))
    return sorted(set(out))
