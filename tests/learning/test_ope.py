"""Off-policy evaluation (runtime/ope.py): exact on made-up logs with known propensities, refused
without overlap, its interval covering the truth at its stated rate over seeded repeats of a
synthetic bandit, clear errors for logs without (or with malformed) decision records, and a
sanity check against the simulator on paper-real."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from runtime.config import load_scenario
from runtime.dataset import DatasetError
from runtime.ope import LoggedDecision, OPEError, compare, estimate, load_decisions, recommend
from runtime.scheduling.base import Decision

CFG = load_scenario("paper-real")  # 4 boxes


def _dec(run: int, task: int, box: int, probs, place_s: float, z: float = 0.0,
         pick_s: float = 5.0) -> LoggedDecision:
    return LoggedDecision(
        run=run, task=task, t_s=float(run * 1000 + task), available=[0, 1, 2, 3], box=box,
        probabilities=[float(p) for p in probs], policy="logger", explore_epsilon=0.0,
        x_r=np.array([0.6, 0.0, 0.2]), x_h=np.array([z, 0.0, 0.25]), h_op=None,
        h_op_elapsed_s=None, v_h=None, fill=np.zeros(4, dtype=int),
        capacity=np.full(4, 3, dtype=int), pick_s=pick_s, place_s=place_s)


class _Lookup:
    """A deterministic target that chooses, at each logged state (by its time), a given box."""

    name = "lookup"

    def __init__(self, boxes: dict[float, int]) -> None:
        self.boxes = boxes

    def select(self, ctx) -> Decision:
        return Decision(self.boxes[ctx.t_s])


def _uniform_log(seed: int, runs: int = 3, tasks: int = 30) -> list[LoggedDecision]:
    rng = np.random.default_rng(seed)
    return [_dec(r, k, int(rng.integers(4)), [0.25] * 4, float(rng.normal(12, 3)),
                 pick_s=float(rng.normal(6, 0.5))) for r in range(runs) for k in range(tasks)]


@pytest.mark.parametrize("method", ["ips", "dr"])
def test_a_target_matching_every_logged_choice_gets_the_logged_mean(method):
    log = _uniform_log(1)
    same = {d.t_s: d.box for d in log}
    res = estimate(log, lambda run: _Lookup(same), method=method, cfg=CFG)
    place = np.mean([d.place_s for d in log])
    assert res.place_s == pytest.approx(place, abs=1e-9)
    assert res.exec_time_s == pytest.approx(np.mean([d.exec_time_s for d in log]), abs=1e-9)
    assert res.matched == len(log) and res.ess == pytest.approx(len(log))
    assert res.ci_s[0] < res.exec_time_s < res.ci_s[1]
    # the collecting policy itself (random on a random log) is on-policy: the logged mean too
    rnd = estimate(log, "random", method=method, cfg=CFG)
    assert rnd.place_s == pytest.approx(place, abs=1e-9)
    assert any("on-policy" in n for n in rnd.notes)


@pytest.mark.parametrize("method", ["ips", "dr"])
def test_a_target_that_never_matches_is_refused(method):
    log = _uniform_log(2)
    other = {d.t_s: (d.box + 1) % 4 for d in log}
    with pytest.raises(OPEError, match="zero overlap"):
        estimate(log, lambda run: _Lookup(other), method=method, cfg=CFG)
    with pytest.raises(OPEError, match="oracle"):
        estimate(log, "oracle", cfg=CFG)


def test_the_weights_are_the_known_propensities():
    # logged probabilities 0.5, 0.25, 0.8 of the chosen box; the target matches 1st and 3rd
    log = [_dec(0, 0, 0, [0.5, 0.2, 0.2, 0.1], 10.0), _dec(1, 0, 1, [0.25] * 4, 20.0),
           _dec(2, 0, 3, [0.1, 0.05, 0.05, 0.8], 14.0)]
    tgt = {log[0].t_s: 0, log[1].t_s: 2, log[2].t_s: 3}
    res = estimate(log, lambda run: _Lookup(tgt), method="ips", cfg=CFG)
    w = np.array([2.0, 0.0, 1.25])
    assert res.place_s == pytest.approx((2.0 * 10.0 + 1.25 * 14.0) / 3.25)
    assert res.ess == pytest.approx(w.sum() ** 2 / (w ** 2).sum())
    assert res.matched == 2 and res.support == 1.0
    assert res.clusters == 3 and compare(res, res) == (0.0, 0.0)


def test_the_recommendation_weighs_the_difference_by_its_standard_error():
    log = _uniform_log(5, runs=12, tasks=30)
    slow = {d.t_s: d.box for d in log}  # the logged choice: the logged mean
    best = {}
    for d in log:  # a box whose logged place times were short, where one was logged
        best[d.t_s] = d.box if d.place_s < 12.0 else (d.box + 1) % 4

    class _Named(_Lookup):
        def __init__(self, boxes, name):
            super().__init__(boxes)
            self.name = name

    res = {"reactive": estimate(log, lambda r: _Named(slow, "reactive"), method="ips", cfg=CFG),
           "greedy": estimate(log, lambda r: _Named(best, "greedy"), method="ips", cfg=CFG)}
    rec = recommend(res)
    assert rec["best_learned"] == "greedy" and rec["best_heuristic"] == "reactive"
    assert rec["best"] == "greedy" and rec["heuristic_as_good"] is False
    assert rec["margin_s"] > 2 * rec["margin_se_s"] and rec["heuristic_faster"] is False
    # the other way round: the heuristic faster by more than 2 standard errors says so
    res = {"reactive": res["greedy"], "greedy": res["reactive"]}
    for k, v in res.items():
        v.policy = k
    rec = recommend(res)
    assert rec["best"] == "reactive" and rec["heuristic_faster"] is True
    assert "faster than" in rec["text"]


def test_a_difference_within_the_logs_noise_says_how_much_longer_to_collect():
    """greedy faster on the log but by less than 2 standard errors: the heuristic is kept,
    and the factor said is the one at which the same log repeated (the same difference, the
    standard error over sqrt(k)) shows it."""
    import dataclasses

    class _Named(_Lookup):
        def __init__(self, boxes, name):
            super().__init__(boxes)
            self.name = name

    def recommend_on(log):
        slow = {d.t_s: d.box for d in log}  # reactive: the logged choice
        best = {d.t_s: d.box if d.place_s < 12.0 or d.run % 12 >= 2 else (d.box + 1) % 4
                for d in log}  # greedy: better than the log on two runs in twelve
        return recommend({
            "reactive": estimate(log, lambda r: _Named(slow, "reactive"), method="ips",
                                 cfg=CFG),
            "greedy": estimate(log, lambda r: _Named(best, "greedy"), method="ips", cfg=CFG)})

    log = _uniform_log(0, runs=12, tasks=10)  # 12 runs: the clusters are the runs
    rec = recommend_on(log)
    assert rec["best"] == "reactive" and rec["heuristic_as_good"] is True
    f = rec["more_data_factor"]
    assert f == pytest.approx((2 * rec["margin_se_s"] / rec["margin_s"]) ** 2, abs=0.06)
    assert 1.0 < f <= 10.0 and f"{f:.1f}x as long" in rec["text"]
    span = max(d.t_s for d in log) + 100.0

    def repeated(k: int) -> list:  # the same log k times: the same difference
        return [dataclasses.replace(d, run=d.run + 12 * i, t_s=d.t_s + span * i)
                for i in range(k) for d in log]

    rec_short = recommend_on(repeated(int(f)))  # shorter than the factor: not yet
    assert rec_short["best"] == "reactive"
    rec_k = recommend_on(repeated(int(np.ceil(f * 1.3))))
    assert rec_k["margin_s"] == pytest.approx(rec["margin_s"], abs=0.01)
    assert rec_k["best"] == "greedy" and rec_k["more_data_factor"] is None


def _bandit(rng, runs: int, tasks: int) -> list[LoggedDecision]:
    """Runs of an operator state z (AR(1), N(0, 1) stationary) and a run-level disturbance u
    (AR(1) too: the decisions of one run are correlated); a logging policy that prefers a box by
    z (0.7) and explores the others (0.1 each); place time m[a] + b[a] z + 2 u + noise."""
    m, b = np.array([10.0, 11.0, 12.0, 13.0]), np.array([-1.0, 1.0, 0.5, 0.0])
    out = []
    for r in range(runs):
        z, u = rng.normal(), rng.normal()
        for k in range(tasks):
            pref = 0 if z > 0 else 2
            mu = np.full(4, 0.1)
            mu[pref] = 0.7
            a = int(rng.choice(4, p=mu))
            place = m[a] + b[a] * z + 2.0 * u + rng.normal()
            out.append(_dec(r, k, a, mu, float(place), z=float(z),
                            pick_s=float(5.0 + 0.5 * rng.normal())))
            z = 0.8 * z + 0.6 * rng.normal()
            u = 0.9 * u + math.sqrt(1 - 0.81) * rng.normal()
    return out


class _Threshold:
    name = "threshold"

    def select(self, ctx) -> Decision:
        return Decision(0 if ctx.x_h[0] < 0 else 1)


# the threshold policy's true exec time: pick 5 + E[10 - z; z < 0] + E[11 + z; z >= 0]
TRUTH_EXEC_S = 5.0 + 10.5 + 2 * (1 / math.sqrt(2 * math.pi))


def test_the_interval_covers_the_truth_at_its_stated_rate():
    """300 seeded repeats of a 12-run synthetic log: the 95 % intervals of both methods (runs as
    clusters) cover the threshold policy's true exec time in 91-99 % of them (binomial sd
    1.3 %); intervals that ignore the runs' dependence (one decision per cluster) cover
    clearly less."""
    covered = {"ips": 0, "dr": 0, "naive": 0}
    n = 300
    for rep in range(n):
        log = _bandit(np.random.default_rng([17, rep]), runs=12, tasks=40)
        for method in ("ips", "dr"):
            res = estimate(log, lambda run: _Threshold(), method=method, cfg=CFG)
            covered[method] += res.ci_s[0] <= TRUTH_EXEC_S <= res.ci_s[1]
        naive = estimate(log, lambda run: _Threshold(), method="ips", cfg=CFG, block=1)
        covered["naive"] += naive.ci_s[0] <= TRUTH_EXEC_S <= naive.ci_s[1]
    rate = {k: v / n for k, v in covered.items()}
    assert 0.91 <= rate["ips"] <= 0.99, rate
    assert 0.91 <= rate["dr"] <= 0.99, rate
    assert rate["naive"] < 0.88, rate


def _write_events(tmp_path, lines: list) -> None:
    (tmp_path / "events.jsonl").write_text(
        "\n".join(x if isinstance(x, str) else json.dumps(x) for x in lines) + "\n")


def _record(task: int, **over) -> dict:
    rec = {"t_s": 1.0 + task, "run": 0, "kind": "decision", "task": task,
           "available": [0, 1, 2, 3], "box": 1, "probabilities": [0.25] * 4,
           "policy": "random", "explore_epsilon": 0.0,
           "state": {"x_r": [0.6, 0, 0.2], "x_h": None, "h_op": 1, "h_op_elapsed_s": 2.0,
                     "v_h": None, "fill": [0, 0, 0, 0], "capacity": [3, 3, 3, 3]}}
    rec.update(over)
    return rec


def _end(task: int) -> dict:
    return {"t_s": 9.0 + task, "run": 0, "kind": "task_end", "task": task, "box": 1,
            "pick_s": 5.0, "place_s": 9.0, "exec_time_s": 14.0}


def test_a_log_without_or_with_malformed_decision_records_is_refused_by_file_and_line(tmp_path):
    _write_events(tmp_path, [{"t_s": 0, "run": 0, "kind": "run_start"}])
    with pytest.raises(DatasetError, match=r"events.jsonl: \(records\): no decision records"):
        load_decisions(tmp_path)
    _write_events(tmp_path, [_record(0), _end(0), _record(1, probabilities=[0.5, 0.5, 0.5, 0]),
                             _end(1)])
    with pytest.raises(DatasetError, match=r"events.jsonl: line 3, field probabilities"):
        load_decisions(tmp_path)
    _write_events(tmp_path, [_record(0, available=[0, 1, 2], probabilities=[0.3, 0.4, 0.3])])
    with pytest.raises(DatasetError, match=r"line 1, field available: .* not the set of boxes"):
        load_decisions(tmp_path)
    _write_events(tmp_path, [_record(0), "{not json", _end(0)])
    with pytest.raises(DatasetError, match=r"line 2: invalid JSON"):
        load_decisions(tmp_path)
    # an interrupted recording: the partial last line is dropped, the rest read
    _write_events(tmp_path, [_record(0), _end(0), _record(1), '{"t_s": 12.0, "ru'])
    got = load_decisions(tmp_path)
    assert len(got) == 1 and got[0].place_s == 9.0 and got[0].x_h is None


def test_the_estimates_agree_with_the_simulator_on_paper_real(tmp_path):
    """Sanity: 60 min of random data on paper-real, each heuristic's estimate (both methods)
    within 10 % of its simulated exec time per task (4 runs), the same ranking of
    nearest-reactive against reactive, and the recommendation named from the estimates."""
    from runtime.collect import collect
    from runtime.experiments.evaluation import evaluate

    collect(CFG, 60, tmp_path / "d", seed=3, progress=False)
    log = load_decisions(tmp_path / "d")
    sim = evaluate(CFG, ["reactive", "nearest-reactive"], {}, runs=4, seed=1000, workers=1)
    sim_s = {k: v.to_json()["exec_time_s_mean"] for k, v in sim.items()}
    for method in ("ips", "dr"):
        est = {p: estimate(log, p, method=method, cfg=CFG) for p in sim_s}
        for p, v in sim_s.items():
            assert abs(est[p].exec_time_s - v) / v < 0.10, (method, p, est[p].exec_time_s, v)
        assert (est["nearest-reactive"].exec_time_s < est["reactive"].exec_time_s) == (
            sim_s["nearest-reactive"] < sim_s["reactive"])
        rec = recommend(est)
        assert rec["best"] == min(est, key=lambda k: est[k].exec_time_s)


class _MeanSModel:
    """A stand-in for a model of target mean_s (the paper's): a constant predicted mean s."""

    target = "mean_s"
    feature_set = "paper"

    def __init__(self, s: float) -> None:
        from runtime.scheduling.base import GoalTable

        self.s = s
        self.goal_table = GoalTable(("a", "b"), np.array([[-1.0, 0.5, 0.25], [0.0, 1.0, 0.25]]),
                                    np.array([0.3, 0.3]))

    def predict(self, X):
        return np.full(len(X), self.s)


def test_a_mean_s_model_is_converted_to_place_times_for_the_control_variate():
    from runtime.ope import PlaceTimeModel, _nominal_place_s
    from runtime.tasks import CellGeometry

    log = _uniform_log(4)
    for d in log:
        d.h_op = 1
    geo = CellGeometry(CFG.robot)
    q = PlaceTimeModel(log, _MeanSModel(0.5), CFG)
    nominal = [_nominal_place_s(geo, b, CFG.robot.speed_mps, CFG.robot.accel_mps2, 0.0)
               for b in range(4)]
    assert q(log[0], geo.boxes) == pytest.approx(np.array(nominal) / 0.5)
    # the place motion at full speed: a few seconds, the far boxes longer
    assert all(5.0 < v < 15.0 for v in nominal)
    # whatever the control variate, a target matching every logged choice of equal
    # propensities gets the logged mean
    same = {d.t_s: d.box for d in log}
    res = estimate(log, lambda run: _Lookup(same), model=_MeanSModel(0.5), method="dr", cfg=CFG)
    assert res.place_s == pytest.approx(np.mean([d.place_s for d in log]), abs=1e-9)
    assert res.control_variate == "mean_s"


def test_hrc_cell_collect_and_evaluate_from_the_log(tmp_path, capsys):
    """`hrc-cell collect --policy reactive --explore 0.3`, then `hrc-cell evaluate --data` with
    no scenario (the data set knows its cell): a line per policy, the recommendation, the JSON;
    a collection without decision records and a variant the log was not recorded in are
    refused, naming the file."""
    from runtime.cli import main

    d = tmp_path / "d"
    assert main(["collect", "--scenario", "paper-real", "--minutes", "20", "--out", str(d),
                 "--policy", "reactive", "--explore", "0.3", "--seed", "1"]) == 0
    capsys.readouterr()
    js = tmp_path / "ope.json"
    assert main(["evaluate", "--data", str(d), "--policies", "reactive,nearest-reactive",
                 "--method", "ips", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "reactive" in out and "nearest-reactive" in out and "best policy here" in out
    doc = json.loads(js.read_text())
    assert doc["logged_policies"] == ["reactive"] and doc["method"] == "ips"
    r = doc["policies"]["reactive"]
    assert r["exec_time_ci_s"][0] < r["exec_time_s"] < r["exec_time_ci_s"][1]
    assert 0 < doc["policies"]["nearest-reactive"]["ess"] < r["ess"] <= doc["decisions"]
    assert doc["recommendation"]["best"] in ("reactive", "nearest-reactive")
    assert main(["evaluate", "--data", str(d), "--variant", "2"]) == 2
    assert "variant" in capsys.readouterr().err
    (d / "events.jsonl").write_text('{"t_s": 0, "run": 0, "kind": "run_start"}\n')
    assert main(["evaluate", "--data", str(d)]) == 2
    err = capsys.readouterr().err
    assert "events.jsonl" in err and "no decision records" in err
