"""The sweeps on a Ray cluster against this PC's worker processes (runtime/sweep.py): the suite
on a small setting (two cells, a short collection, few epochs, a few runs) run locally (two
worker processes), on an in-process Ray, and on a Ray cluster of two nodes started here on
loopback (a head and a worker with ``ray start``, one CPU each), joined as a driver and through
Ray Client; then again on the cluster with the worker node killed halfway through the sweep.

    nice -n 10 .venv/bin/python bench/cluster.py [--smoke] [--out DIR]

Loopback only: Ray resolves 127.0.0.1 given as a node's address to the machine's outward
address ("so that other machines can reach it"); the nodes are started through this file
(``--ray-node``: Ray's own ``ray start`` with that one resolution left as given), so that the
head, the worker and the driver all take 127.0.0.1, and Ray's servers listen on 127.0.0.1 only
(checked: ``loopback_only``, from /proc). Token authentication stays on (a token of this run in
its temporary directory), the dashboard is off, usage statistics are off. The nodes are stopped
at the end whatever happens, by their sessions' processes (this bench's own; ``ray stop``
would end every Ray process of the machine, other users' too).

The policies are those whose results do not depend on time (monte-carlo-ops plans within a
wall-clock budget per decision, so its numbers move from one run to the next wherever it runs).
The last stdout line:

{"local_s", "ray_local_s", "cluster_s", "identical": true, "tasks", "retried_after_node_loss",
 "identical_after_node_loss": true, "cluster_after_node_loss_s", "cluster_start_s",
 "loopback_only": true, ...}

``identical``: the suite's JSON (less its elapsed time) is the same byte for byte locally, on
the in-process Ray and on the cluster (``identical_through_client``: through Ray Client,
``--cluster ray://HOST:PORT``). Targets (issue 28): identical results, the two-node
cluster within 1.25x of the local time (both use the same two cores), the sweep completes with
identical results after the node loss.
"""

from __future__ import annotations

import sys

if len(sys.argv) > 1 and sys.argv[1] == "--ray-node":
    # `ray start ...` keeping a loopback address as given (module doc)
    import ray._private.services as _services

    _resolve = _services.resolve_ip_for_localhost
    _services.resolve_ip_for_localhost = lambda h: h if h.startswith("127.") else _resolve(h)
    from ray.scripts.scripts import main as _ray_main

    sys.argv = ["ray", *sys.argv[2:]]
    sys.exit(_ray_main())

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import secrets  # noqa: E402
import shutil  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# the driver: Ray's single-machine mode, so that it too keeps 127.0.0.1 (set before Ray loads)
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
os.environ["RAY_USAGE_STATS_ENABLED"] = "0"

POLICIES = ("random", "round-robin", "reactive", "greedy-paper", "greedy", "oracle")
SMOKE_KEYS = ("local_s", "cluster_s", "identical", "tasks", "retried_after_node_loss",
              "identical_after_node_loss", "loopback_only", "cluster_stopped")
CELLS = ["paper-real", "cyclic-line"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackCluster:
    """A head and worker nodes on 127.0.0.1, each `ray start --block` in a session of its own
    (stopped by that session's processes)."""

    def __init__(self, tmp: Path, log) -> None:
        self.tmp, self.log = tmp, log
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.token = tmp / "token"
        self.token.write_text(secrets.token_hex(32) + "\n")
        self.token.chmod(0o600)
        self.env = {k: v for k, v in os.environ.items()
                    if k not in ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "RAY_ADDRESS")}
        self.env.update(RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_TOKEN_PATH=str(self.token))
        os.environ["RAY_AUTH_TOKEN_PATH"] = str(self.token)
        self.nodes: list[tuple[subprocess.Popen, Path]] = []

    def _start(self, name: str, args: list[str], env: dict | None = None) -> subprocess.Popen:
        logf = self.tmp / f"{name}.log"
        p = subprocess.Popen([sys.executable, __file__, "--ray-node", "start", "--block",
                              "--num-cpus", "1", "--disable-usage-stats",
                              "--temp-dir", str(self.tmp / "ray"), *args],
                             env={**self.env, **(env or {})}, stdout=open(logf, "w"),
                             stderr=subprocess.STDOUT, start_new_session=True)
        self.nodes.append((p, logf))
        deadline = time.monotonic() + 300
        while "Ray runtime started" not in logf.read_text():
            if p.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{name} did not start; see {logf}:\n"
                                   + logf.read_text()[-2000:])
            time.sleep(0.2)
        return p

    def start_head(self) -> None:
        # the head in Ray's single-machine mode too: the Ray Client server's processes it
        # starts keep 127.0.0.1 (a worker node refuses that mode, hence the --ray-node patch)
        self.client_port = _free_port()
        self._start("head", ["--head", "--node-ip-address", "127.0.0.1",
                             "--port", str(self.port), "--include-dashboard", "false",
                             "--dashboard-host", "127.0.0.1",
                             "--ray-client-server-port", str(self.client_port)],
                    env={"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"})

    def start_worker(self, i: int) -> subprocess.Popen:
        return self._start(f"worker{i}", ["--address", self.address])

    def kill(self, p: subprocess.Popen) -> None:
        """The node lost: SIGKILL to every process of its session (`ray start`, the raylet,
        its workers: Ray puts each worker in a process group of its own, in the session)."""
        self._signal(self._session(p.pid), signal.SIGKILL)

    @staticmethod
    def _session(sid: int) -> list[int]:
        out = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                f = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if f[0] != "Z" and int(f[3]) == sid:  # field 6: the session
                out.append(int(stat.parent.name))
        return out

    @staticmethod
    def _signal(pids: list[int], sig: int) -> None:
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass

    def running(self, p: subprocess.Popen) -> list[str]:
        """The tasks a node's workers run now (their process titles, ray::KEY)."""
        out = []
        for pid in self._session(p.pid):
            try:
                title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode()
            except OSError:
                continue
            # (the node's agents are ray::DashboardAgent, ray::RuntimeEnvAgent; a sweep's
            # tasks are named by their keys, cell/step)
            if title.startswith("ray::") and "/" in title:
                out.append(title[5:])
        return out

    def pids(self) -> list[int]:
        """The live processes of the nodes this cluster started."""
        return [pid for p, _ in self.nodes for pid in self._session(p.pid)]

    def stop(self) -> None:
        self._signal(self.pids(), signal.SIGTERM)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and self.pids():
            time.sleep(0.2)
        self._signal(self.pids(), signal.SIGKILL)
        for p, _ in self.nodes:
            p.wait(timeout=30)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and self.pids():
            time.sleep(0.2)


def _suite(out: Path, cluster: str, setting: dict, on_task=None) -> tuple[dict, dict, float]:
    from runtime.experiments.suite import run_suite
    from runtime.progress import set_progress_factory

    class Bar:  # the sweep's progress bar, counting tasks for the node kill
        def __init__(self, total, desc, unit):
            self.n, self.total = 0, total

        def update(self, k=1):
            self.n += k
            if on_task is not None:
                on_task(self.n, self.total)

        def set_postfix(self, *a, **kw):
            pass

        def close(self):
            pass

    set_progress_factory(Bar)
    try:
        t0 = time.perf_counter()
        doc = run_suite(out, CELLS[:setting["cells"]], minutes=setting["minutes"],
                        runs=setting["runs"], tasks=setting["tasks"], variants=(1,),
                        max_epochs=setting["max_epochs"], policies=POLICIES, workers=2,
                        cluster=cluster, log=lambda m: print(m, file=sys.stderr, flush=True))
        wall = time.perf_counter() - t0
    finally:
        set_progress_factory(None)
    doc.pop("elapsed_s")
    return doc, json.loads((out / "suite-tasks.json").read_text()), wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--smoke", action="store_true", help="tiny: one cell, 2 min of data, "
                    "one run of two tasks per policy, no in-process Ray (the code paths, not "
                    "the figures)")
    ap.add_argument("--out", help="directory for the suites (default: a temporary one)")
    args = ap.parse_args()
    setting = ({"cells": 1, "minutes": 2.0, "runs": 1, "tasks": 2, "max_epochs": 2}
               if args.smoke else
               {"cells": 2, "minutes": 6.0, "runs": 4, "tasks": 4, "max_epochs": 6})
    t_all = time.perf_counter()

    def log(m: str) -> None:
        print(f"[{time.perf_counter() - t_all:6.0f} s] {m}", file=sys.stderr, flush=True)

    def stop(signum, frame):  # a SIGTERM still stops the nodes (the finally below)
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)
    # short: Ray's sockets go under it (AF_UNIX paths are at most 107 bytes)
    tmp = Path(tempfile.mkdtemp(prefix="hrc-ray-", dir="/tmp" if os.path.isdir("/tmp") else None))
    out = Path(args.out) if args.out else tmp / "out"
    for d in ("local", "ray-local", "cluster", "cluster-node-lost"):
        shutil.rmtree(out / d, ignore_errors=True)
    res: dict = {"smoke": args.smoke, "setting": {**setting, "policies": list(POLICIES)}}
    cluster = LoopbackCluster(tmp, log)
    try:
        log("suite on local worker processes (2)")
        local, local_tasks, res["local_s"] = _suite(out / "local", "local", setting)
        res["tasks"] = len(local_tasks["tasks"])

        import ray

        ray_local = local
        if not args.smoke:  # (the tests run the in-process Ray)
            log("suite on an in-process Ray (2 CPUs)")
            ray_local, _, res["ray_local_s"] = _suite(out / "ray-local", "ray-local", setting)
            ray.shutdown()

        log(f"starting a head and a worker node on {cluster.address}")
        t0 = time.perf_counter()
        cluster.start_head()
        worker = cluster.start_worker(1)
        res["cluster_start_s"] = round(time.perf_counter() - t0, 1)

        log(f"suite through Ray Client, ray://127.0.0.1:{cluster.client_port}")
        client = None
        try:
            client, _, res["cluster_client_s"] = _suite(
                out / "cluster-client", f"ray://127.0.0.1:{cluster.client_port}", setting)
        except Exception as e:  # noqa: BLE001 - said in the JSON; the rest goes on
            res["client_error"] = f"{type(e).__name__}: {str(e).strip().splitlines()[-1]}"
        ray.shutdown()
        os.environ["RAY_ADDRESS"] = cluster.address
        ray.init(address="auto", log_to_driver=True, configure_logging=False)
        deadline = time.monotonic() + 120
        while sum(n["Alive"] for n in ray.nodes()) < 2:
            if time.monotonic() > deadline:
                raise RuntimeError("the worker node did not join")
            time.sleep(0.5)
        nodes = ray.nodes()
        res["nodes"] = [{"address": n["NodeManagerAddress"], "cpus": n["Resources"].get("CPU")}
                        for n in nodes if n["Alive"]]

        log("suite on the two-node cluster")
        clus, clus_tasks, res["cluster_s"] = _suite(out / "cluster", "auto", setting)
        res["tasks_per_node"] = {k: v["tasks"] for k, v in clus_tasks["nodes"].items()}
        from runtime.sweep import listen_addresses

        addrs = listen_addresses(cluster.pids() + [os.getpid()])
        res["listening"] = sorted({ip for ip, _ in addrs})
        res["loopback_only"] = bool(addrs) and all(ip.startswith("127.") for ip, _ in addrs)


        log("again, the worker node killed halfway")
        state = {"killed_at": None}

        def kill_when_busy(n: int, total: int) -> None:
            # the worker node is killed while it runs a task (a Ray worker's process title is
            # ray::<task> while it runs one): the driver goes on waiting for its tasks
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                busy = cluster.running(worker)
                if busy:
                    state["running"] = busy
                    break
                time.sleep(0.05)
            cluster.kill(worker)
            log(f"killed the worker node after {n} of {total} tasks, running {busy}")

        def on_task(n: int, total: int) -> None:
            if state["killed_at"] is None and n >= total // 2:
                state["killed_at"] = n
                threading.Thread(target=kill_when_busy, args=(n, total)).start()

        lost, lost_tasks, res["cluster_after_node_loss_s"] = _suite(
            out / "cluster-node-lost", "auto", setting, on_task)
        res["node_killed_after_tasks"] = state["killed_at"]
        res["node_killed_running"] = state.get("running")
        res["retried_after_node_loss"] = len(lost_tasks["retried"])
        res["retried_tasks"] = lost_tasks["retried"]
        res["alive_nodes_after_kill"] = sum(n["Alive"] for n in ray.nodes())
        ray.shutdown()

        canon = json.dumps(local, sort_keys=True)
        res["identical"] = (canon == json.dumps(ray_local, sort_keys=True)
                            == json.dumps(clus, sort_keys=True))
        res["identical_through_client"] = (client is not None
                                           and canon == json.dumps(client, sort_keys=True))
        res["identical_after_node_loss"] = canon == json.dumps(lost, sort_keys=True)
        res["cluster_vs_local"] = round(res["cluster_s"] / res["local_s"], 3)
        if "ray_local_s" in res:
            res["ray_local_vs_local"] = round(res["ray_local_s"] / res["local_s"], 3)
        for k in ("local_s", "ray_local_s", "cluster_s", "cluster_client_s",
                  "cluster_after_node_loss_s"):
            if k in res:
                res[k] = round(res[k], 1)
        res["targets"] = {"identical": res["identical"],
                          "cluster_within_1.25x_local": res["cluster_vs_local"] <= 1.25,
                          "identical_after_node_loss": res["identical_after_node_loss"]}
    finally:
        try:
            import ray

            ray.shutdown()
        except ImportError:
            pass
        cluster.stop()
        res["cluster_stopped"] = not cluster.pids()
        if not args.out:
            shutil.rmtree(tmp, ignore_errors=True)
    res.update(cpus=os.cpu_count(), load_avg_1min=round(os.getloadavg()[0], 2),
               total_s=round(time.perf_counter() - t_all, 1))
    print(json.dumps(res))


if __name__ == "__main__":
    main()
