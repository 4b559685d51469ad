"""The trial after a swap (runtime/learning/trial.py): a model promoted on trial that fits the
cell clearly worse than the one it replaced is rolled back to it; one as good stays."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.config import ConfigError
from runtime.dataset import read_events
from runtime.experiments.adaptation import changed_config
from runtime.learning.trial import decide, judge

pytestmark = pytest.mark.timeout(1200)  # a bound on hanging (training the models), not a speed


def test_the_verdict_needs_a_clear_and_large_enough_difference():
    rng = np.random.default_rng(0)
    parent = rng.exponential(1.0, 30)
    worse = decide(parent * 2.0 + 0.5, parent, margin=0.1, min_z=2.0)
    assert worse.verdict == "failed" and worse.ratio > 2.0 and worse.z > 2.0
    same = decide(parent.copy(), parent, margin=0.1, min_z=2.0)
    assert same.verdict == "passed" and same.ratio == 1.0 and same.z == 0.0
    better = decide(parent * 0.5, parent, margin=0.1, min_z=2.0)
    assert better.verdict == "passed" and better.z < 0
    # 5 % worse, however consistently: under the margin
    assert decide(parent * 1.05, parent, margin=0.1, min_z=2.0).verdict == "passed"
    # twice as bad on average but all of it from one place motion: within the noise
    one = parent.copy()
    one[0] += 30.0 * float(np.mean(parent))
    noisy = decide(one, parent, margin=0.1, min_z=2.0)
    assert noisy.ratio > 1.5 and noisy.z < 2.0 and noisy.verdict == "passed"


def test_a_far_worse_model_fails_early_and_none_passes_early():
    rng = np.random.default_rng(1)
    parent = rng.exponential(1.0, 30)
    far = np.column_stack((parent * 4.0 + 1.0, parent)).tolist()  # 5x worse on every motion
    kw = {"places": 30, "margin": 0.1, "min_z": 2.0, "early_places": 10, "early_min_z": 3.0}
    # the first verdict: a failure, before the 30th pair, never before the 10th
    first = next(n for n in range(1, 31) if judge(far[:n], **kw) is not None)
    early = judge(far[:first], **kw)
    assert 10 <= first < 30 and early.verdict == "failed" and early.z >= 3.0
    assert early.places == first
    assert judge(far[:29], **{**kw, "early_places": 0}) is None  # off: all 30 first
    # as good, or better: no verdict until the 30th pair, then passed
    same = np.column_stack((parent * rng.uniform(0.9, 1.1, 30), parent)).tolist()
    assert all(judge(same[:n], **kw) is None for n in range(1, 30))
    assert judge(same, **kw).verdict == "passed"
    # worse by 2-3 standard errors: not enough to fail early, enough at the end
    mild = np.column_stack((parent + np.random.default_rng(5).normal(0.35, 0.6, 30),
                            parent)).tolist()
    assert all(judge(mild[:n], **kw) is None for n in range(1, 30))
    full = judge(mild, **kw)
    assert full.verdict == "failed" and 2.0 <= full.z


@pytest.fixture(scope="module")
def mirrored_model(cell_model, tmp_path_factory):
    """A model of the cell with the operator's areas mirrored (30 min of random-policy data):
    for the unchanged cell, a model that fits it badly."""
    from runtime.collect import collect
    from runtime.learning.train import train_from_dataset

    _, _, cfg = cell_model
    new = changed_config(cfg, "areas")
    d = tmp_path_factory.mktemp("mirrored-model")
    collect(new, 30.0, d / "data", seed=4, progress=False)
    train_from_dataset(d / "data", new, d / "model")
    return d / "model"


def _run_promoted_on_trial(reg, learning_session, lh, model_dir, cfg, places):
    """m0001 runs; after 10 tasks ``model_dir`` is added and promoted on trial (as `hrc-cell
    models promote --trial` does); the shift goes on until the trial is over and 3 tasks
    after the model it ended on is running again. Returns (events, the model_trial events,
    the models the controller ran, the learner)."""
    st = lh.learning_station(reg, trial_places=places, retrain_on_drift=False)
    s = learning_session(reg, station=st, max_tasks=places + 60)
    ctl, ln = s.controller, s.learner
    mark: dict = {}
    models_seen: list[str] = []

    def on_tick() -> None:
        if "promoted" not in mark and ctl.tasks_done >= 10:
            mid = reg.add(model_dir, cfg=cfg)
            reg.promote(mid, by="test", trial=True)
            mark["promoted"] = mid
            # the learner (its own thread) sees it in the registry and stages it
            lh.wait_for(lambda: ctl.snapshot(history=False)["staged_policy"], "the promotion")
        path = str(ctl.model.path)
        if not models_seen or models_seen[-1] != path:
            models_seen.append(path)
        tr = ctl.trial
        if tr is not None and tr.done and "decided" not in mark:
            mark["decided"] = ctl.tasks_done
            # the learner acts on the verdict on its own thread: wait for it (a rollback is
            # staged, or the model stays) before the world goes on
            lh.wait_for(lambda: any(h.get("trial") for h in ln.history), "the verdict")
            lh.wait_for(lambda: reg.current() in (ln.running_id, ln.staged_id), "the learner")
        if "decided" in mark and "stop" not in mark and ln.running_id == reg.current():
            mark["stop"] = ctl.tasks_done + 3
        if "stop" in mark and ctl.tasks_done >= mark["stop"]:
            ctl.command("stop", "test")

    s.run(on_tick=on_tick)
    s.close()
    ev = read_events(s.out)
    return ev, [e for e in ev if e["kind"] == "model_trial"], models_seen, ln


def test_a_model_that_fits_worse_than_its_parent_is_rolled_back_after_its_trial(
        registry, learning_session, cell_model, mirrored_model, lh):
    reg = registry
    ev, trials, models_seen, ln = _run_promoted_on_trial(reg, learning_session, lh,
                                                         mirrored_model, cell_model[2], 20)
    assert [e["verdict"] for e in trials] == ["started", "failed"], trials
    done = trials[-1]
    # far worse: failed early, at the 10th of the 20 place motions (3 standard errors)
    assert done["places"] == 10 and done["ratio"] > 1.1 and done["z"] >= 3.0
    assert done["model"].startswith("m0002")
    # the registry went back to the parent, by the trial, with the figures recorded
    log = reg.log()
    tr = [e for e in log if e["event"] == "trial"]
    assert len(tr) == 1 and tr[0]["model"] == "m0002" and tr[0]["verdict"] == "failed"
    back = [e for e in log if e["event"] == "rollback"]
    assert len(back) == 1 and back[0]["by"] == "trial" and back[0]["model"] == "m0001"
    assert "its parent's" in back[0]["why"]
    assert reg.current() == "m0001" and ln.running_id == "m0001"
    # the cell ran m0001, the model on trial, then m0001 again, switching at task boundaries
    d1, d2 = str(reg.model_dir("m0001")), str(reg.model_dir("m0002"))
    assert models_seen == [d1, d2, d1]
    for i, e in enumerate(ev):
        if e["kind"] == "policy_switched":
            nxt = next(x for x in ev[i + 1:] if x["kind"] in ("task_start", "task_end"))
            assert nxt["kind"] == "task_start"
    # the operator sees why (the web page's last decision), with the trial's figures
    assert ln.counts["trials_failed"] == 1
    assert ln.last["verdict"] in ("trial_failed", "staged") and "its parent's" in ln.last["why"]


def test_a_model_as_good_as_its_parent_stays_after_its_trial(
        registry, learning_session, cell_model, lh):
    reg = registry
    _, trials, models_seen, ln = _run_promoted_on_trial(reg, learning_session, lh,
                                                        cell_model[0], cell_model[2], 20)
    assert [e["verdict"] for e in trials] == ["started", "passed"], trials
    assert trials[-1]["places"] == 20 and trials[-1]["ratio"] == pytest.approx(1.0)
    assert reg.current() == "m0002" and ln.running_id == "m0002"
    assert not [e for e in reg.log() if e["event"] == "rollback"]
    assert [e["verdict"] for e in reg.log() if e["event"] == "trial"] == ["passed"]
    assert models_seen == [str(reg.model_dir("m0001")), str(reg.model_dir("m0002"))]


def test_trial_settings_are_validated(tmp_path):
    from runtime.controller.settings import load_station

    p = tmp_path / "station.toml"
    p.write_text("[learning]\ntrial_places = 1\n")
    with pytest.raises(ConfigError) as e:
        load_station(p)
    assert "trial_places" in str(e.value) and str(p) in str(e.value)
    p.write_text("[learning]\ntrial_places = 0\ntrial_min_z = 3.0\n")
    st = load_station(p).learning
    assert st.trial() is None and st.trial_min_z == 3.0
    p.write_text("[learning]\ntrial_margin = -0.1\n")
    with pytest.raises(ConfigError, match="trial_margin"):
        load_station(p)
    p.write_text("[learning]\ntrial_early_places = 1\n")
    with pytest.raises(ConfigError, match="trial_early_places") as e:
        load_station(p)
    assert str(p) in str(e.value)
    p.write_text("[learning]\ntrial_places = 6\ntrial_early_places = 0\n")
    assert load_station(p).learning.trial() == {"places": 6, "margin": 0.1, "min_z": 2.0,
                                                "early_places": 0, "early_min_z": 3.0}
    p.write_text("[learning]\ntrial_places = 6\n")  # early_places 10 > 6: the whole trial
    assert load_station(p).learning.trial()["early_places"] == 6
