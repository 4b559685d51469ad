"""The sweep engine (runtime/sweep.py) on the local worker processes and on an in-process Ray
(one per module: Ray takes seconds to start), loopback only: the same results as the direct
calls, a task lost with its worker run again, a permanent error naming the cell and the step,
a node that cannot see the shared directory or an input named with the path."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from runtime import sweep
from runtime.sweep import SweepError, Task, run_tasks

POLICIES = ("random", "round-robin", "reactive", "greedy-paper", "greedy", "oracle")


# ------------------------------------------------------------------ task functions (top level)


def _double(x: int) -> int:
    return 2 * x


def _write(path: str, text: str) -> str:
    Path(path).write_text(text)
    return text


def _read_plus(path: str, extra: str) -> str:
    return Path(path).read_text() + extra


def _crash_once(marker: str) -> str:
    """Dies with its worker on the first attempt (the marker file says it ran), then works."""
    m = Path(marker)
    if not m.exists():
        m.write_text("first attempt\n")
        os._exit(1)
    return "second attempt"


def _always_crash() -> None:
    os._exit(1)


def _bad_field() -> None:
    raise ValueError("cell.toml: field robot.boxes: empty")


def _random_draw() -> float:
    import numpy as np

    return float(np.random.random())


# ------------------------------------------------------------------ the in-process Ray


def _children(pid: int) -> list[int]:
    kids: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            f = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(f[1]), []).append(int(stat.parent.name))
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


@pytest.fixture(scope="module")
def ray_local(tmp_path_factory):
    token = tmp_path_factory.mktemp("ray") / "token"
    token.write_text("0123456789abcdef" * 4 + "\n")
    token.chmod(0o600)
    os.environ.setdefault("RAY_AUTH_TOKEN_PATH", str(token))
    ray = sweep._ray_init("ray-local", 2)
    # this module's task functions go to Ray's workers by value (a test module is not
    # importable there)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


def test_the_in_process_ray_listens_and_runs_on_loopback_only(ray_local):
    nodes = ray_local.nodes()
    assert nodes and all(n["NodeManagerAddress"] == "127.0.0.1" for n in nodes)
    addrs = sweep.listen_addresses(_children(os.getpid()))
    assert addrs, "the Ray processes listen somewhere"
    assert all(ip.startswith("127.") or ip == "::1" for ip, _ in addrs), addrs


# ------------------------------------------------------------------ the engine


@pytest.mark.parametrize("cluster", ["local", "ray-local"])
def test_dependencies_results_in_order_and_where_each_ran(cluster, tmp_path, ray_local):
    a = str(tmp_path / "a.txt")
    tasks = [Task("cell-b/read", _read_plus, (a, "+b"), after=("cell-a/write",),
                  inputs=(a,)),
             Task("cell-a/write", _write, (a, "a")),
             *[Task(f"cell-c/double/{i}", _double, (i,)) for i in range(5)]]
    res = run_tasks(tasks, cluster=cluster, workers=2, shared_dir=tmp_path, progress=False)
    assert list(res) == [t.key for t in tasks]
    assert res["cell-b/read"] == "a+b"
    assert [res[f"cell-c/double/{i}"] for i in range(5)] == [0, 2, 4, 6, 8]
    assert set(res.runs) == set(res) and all(r.attempts == 1 for r in res.runs.values())
    node = "node " if cluster == "ray-local" else "pid "
    assert all(r.node.startswith(node) and r.host for r in res.runs.values())
    assert f"{len(tasks)} tasks on {cluster}" in res.summary()
    assert not (tmp_path / sweep.MARKER_DIR).exists()  # the driver's marker is cleaned up


def test_seeds_are_per_task_not_per_worker(ray_local):
    tasks = [Task(f"c/draw/{i}", _random_draw) for i in range(6)]
    one = run_tasks(tasks, workers=1, progress=False)
    assert run_tasks(tasks, workers=2, progress=False) == one
    assert run_tasks(tasks, cluster="ray-local", progress=False) == one
    assert len(set(one.values())) == 6


def test_bad_sweeps_are_refused_before_any_work():
    with pytest.raises(ValueError, match="runs after 'c/none', which is not in the sweep"):
        run_tasks([Task("c/a", _double, (1,), after=("c/none",))], progress=False)
    with pytest.raises(ValueError, match="cycle"):
        run_tasks([Task("c/a", _double, (1,), after=("c/b",)),
                   Task("c/b", _double, (1,), after=("c/a",))], progress=False)
    with pytest.raises(ValueError, match="two tasks have the key 'c/a'"):
        run_tasks([Task("c/a", _double, (1,)), Task("c/a", _double, (2,))], progress=False)
    with pytest.raises(ValueError, match="--cluster: 'bogus' is none of local"):
        run_tasks([Task("c/a", _double, (1,))], cluster="bogus", progress=False)


def test_a_bad_cluster_is_refused_before_the_suite_or_spread_does_anything(tmp_path):
    from runtime.config import load_scenario
    from runtime.experiments.spread import spread
    from runtime.experiments.suite import run_suite

    with pytest.raises(ValueError, match="--cluster: 'ray:/x' is none of"):
        run_suite(tmp_path / "suite", ["paper-real"], cluster="ray:/x", log=lambda m: None)
    with pytest.raises(ValueError, match="--cluster: 'nowhere' is none of"):
        spread(load_scenario("paper-real"), tmp_path / "spread", [1], 1.0, ["greedy"], 1, 0,
               cluster="nowhere", log=lambda m: None)
    assert not (tmp_path / "suite").exists() and not (tmp_path / "spread").exists()


@pytest.mark.parametrize("cluster", ["local", "ray-local"])
def test_a_task_lost_with_its_worker_is_run_again(cluster, tmp_path, ray_local):
    marker = tmp_path / "crashed-once"
    tasks = [Task("paper-real/train/model", _crash_once, (str(marker),)),
             Task("paper-real/collect", _double, (3,))]
    res = run_tasks(tasks, cluster=cluster, workers=2, shared_dir=tmp_path, progress=False)
    assert res["paper-real/train/model"] == "second attempt"
    assert marker.read_text() == "first attempt\n"
    assert res.runs["paper-real/train/model"].attempts == 2
    assert res.retried == ["paper-real/train/model"]


@pytest.mark.parametrize("cluster", ["local", "ray-local"])
def test_a_permanent_failure_names_the_cell_and_the_step(cluster, tmp_path, ray_local):
    with pytest.raises(SweepError) as e:
        run_tasks([Task("crossing/v2/evaluate/greedy/runs-1000-1004", _bad_field),
                   Task("crossing/collect", _double, (1,))],
                  cluster=cluster, workers=2, progress=False)
    msg = str(e.value)
    assert "cell 'crossing', step 'v2/evaluate/greedy/runs-1000-1004'" in msg
    assert "ValueError: cell.toml: field robot.boxes: empty" in msg
    assert e.value.cell == "crossing" and "_bad_field" in e.value.trace
    # a worker lost every time: given up after max_retries, named the same way
    with pytest.raises(SweepError, match="cell 'cyclic-line', step 'train/model-paper'"):
        run_tasks([Task("cyclic-line/train/model-paper", _always_crash),
                   Task("cyclic-line/collect", _double, (1,))],
                  cluster=cluster, workers=2, max_retries=1, progress=False)


@pytest.mark.parametrize("cluster", ["local", "ray-local"])
def test_a_missing_input_is_named_with_its_path_and_node(cluster, tmp_path, ray_local):
    missing = tmp_path / "paper-real" / "data" / "samples.csv"
    with pytest.raises(SweepError) as e:
        run_tasks([Task("paper-real/train/model", _double, (1,), inputs=(str(missing),)),
                   Task("paper-real/other", _double, (1,))],
                  cluster=cluster, workers=2, shared_dir=tmp_path, progress=False)
    msg = str(e.value)
    assert f"input {missing} does not exist on" in msg and "step 'train/model'" in msg
    assert ("(node " if cluster == "ray-local" else "(pid ") in msg


def test_a_node_that_cannot_see_the_shared_directory_fails_at_once(tmp_path):
    # the driver's marker is where the node looks for it; a node without the mount has no
    # such file
    with pytest.raises(sweep.TaskFailed) as e:
        sweep._execute(_double, "paper-real/collect", (1,), {}, (),
                       str(tmp_path / ".sweep" / "run-x"), str(tmp_path))
    assert f"cannot see the shared directory {tmp_path}" in str(e.value)
    assert str(tmp_path / ".sweep" / "run-x" / "driver") in str(e.value)


# ------------------------------------------------------------------ the suite, three ways


def _direct_suite(out: Path, name: str, **kw) -> dict:
    """The suite's numbers by direct calls, one after the other in this process (the data set
    and models under ``out`` reused when there)."""
    from dataclasses import replace

    from runtime.config import load_scenario
    from runtime.experiments.evaluation import _jobs, _run_one, evaluation_stats
    from runtime.experiments.suite import ALIASES, MODEL_FOR, summarize
    from runtime.jobs import CELL_MODEL, PAPER_MODEL, ensure_dataset, ensure_models

    cfg = load_scenario(name)
    cfg = replace(cfg, learning=replace(cfg.learning, max_epochs=kw["max_epochs"]))
    data = ensure_dataset(cfg, out / name / "data", kw["minutes"], 0)
    dirs = ensure_models(cfg, data, out / name, [CELL_MODEL, PAPER_MODEL], workers=1)
    models = {"main": str(dirs["model"]), "paper": str(dirs["model-paper"])}
    jobs = _jobs(cfg.with_variant(1), list(POLICIES), models, kw["runs"], 1000, kw["tasks"],
                 0.05, MODEL_FOR, ALIASES)
    return summarize(evaluation_stats(list(POLICIES), [[_run_one(j) for j in jobs]]))


def test_the_suite_gives_the_same_json_locally_on_ray_and_by_direct_calls(tmp_path, ray_local):
    from runtime.dataset import load_dataset
    from runtime.experiments.suite import run_suite

    kw = {"minutes": 2.0, "runs": 2, "tasks": 2, "max_epochs": 2}
    docs = {}
    for cluster in ("local", "ray-local"):
        docs[cluster] = run_suite(tmp_path / cluster, ["paper-real"], variants=(1,),
                                  policies=POLICIES, cluster=cluster, workers=2,
                                  log=lambda m: None, **kw)
        tj = json.loads((tmp_path / cluster / "suite-tasks.json").read_text())
        # a collection, two trainings, one batch of 2 runs per policy
        assert len(tj["tasks"]) == 3 + len(POLICIES)
        assert tj["cluster"] == cluster
    fp = {c: load_dataset(tmp_path / c / "paper-real" / "data").fingerprint() for c in docs}
    assert fp["local"] == fp["ray-local"]
    for d in docs.values():
        d.pop("elapsed_s")
    assert json.dumps(docs["local"], sort_keys=True) == json.dumps(docs["ray-local"],
                                                                   sort_keys=True)
    # the evaluation by direct calls, on the data set and models made locally
    direct = _direct_suite(tmp_path / "local", "paper-real", **kw)
    assert json.dumps(direct, sort_keys=True) == json.dumps(
        docs["local"]["scenarios"]["paper-real"]["v1"], sort_keys=True)


def test_data_sets_and_models_on_ray_are_those_made_here(tmp_path, ray_local):
    from dataclasses import replace

    from runtime.config import load_scenario
    from runtime.dataset import load_dataset
    from runtime.jobs import CELL_MODEL, PAPER_MODEL, ensure_dataset, ensure_models

    cfg = load_scenario("cyclic-line")
    cfg = replace(cfg, learning=replace(cfg.learning, max_epochs=2))
    got = {}
    for cluster in ("local", "ray-local"):
        base = tmp_path / cluster
        data = ensure_dataset(cfg, base / "data", 1.0, 5, cluster=cluster)
        dirs = ensure_models(cfg, data, base, [CELL_MODEL, PAPER_MODEL], cluster=cluster)
        assert set(dirs) == {"model", "model-paper"}
        got[cluster] = (load_dataset(data).fingerprint(),
                        [json.loads((dirs[n] / "model.json").read_text())["test_mse"]
                         for n in ("model", "model-paper")])
    assert got["local"] == got["ray-local"]


def test_spread_on_ray_gives_the_same_json_as_locally(tmp_path, ray_local):
    from runtime.config import load_scenario
    from runtime.experiments.spread import spread

    docs = {}
    for cluster in ("local", "ray-local"):
        d = spread(load_scenario("paper-real-calm"), tmp_path / cluster, [3], minutes=2.0,
                   policies=["greedy"], runs=2, seed=1000, tasks=2, log=lambda m: None,
                   cluster=cluster)
        d.pop("elapsed_s")
        for t in d["trainings"]:
            t.pop("data"), t.pop("model")
            for r in t["policies"].values():
                r.pop("wall_s")
        for k in ("random", "oracle"):
            d[k].pop("wall_s")
        docs[cluster] = json.dumps(d, sort_keys=True)
    assert docs["local"] == docs["ray-local"]
