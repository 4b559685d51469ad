"""The learner's triggers: a drift alarm that comes before there are data enough since the
change waits for them, without pacing the cell (it is not busy meanwhile)."""

from __future__ import annotations

from types import SimpleNamespace

from runtime.learning.learner import DATA_MARGIN_MIN, ContinuousLearner
from runtime.learning.settings import LearningSettings


def test_an_early_drift_alarm_waits_for_the_data_since_the_change(registry, tmp_path):
    st = LearningSettings(registry=str(registry.root))
    ln = ContinuousLearner(registry, st, live=tmp_path / "live", scenario="paper-real",
                           loader=lambda spec: None)
    ln.ctl = SimpleNamespace(fit=SimpleNamespace(onset_t_s=lambda: 100.0), now_s=160.0)
    due = 100.0 + 60.0 * (st.holdout_min + st.min_recent_min + DATA_MARGIN_MIN)
    ln._on_event({"kind": "model_drift", "t_s": 160.0})  # 1 min after the change
    assert not ln.busy  # nothing to train on yet; the cell is not held meanwhile
    ln._on_event({"kind": "task_end", "t_s": due - 1.0})
    assert not ln.busy
    ln._on_event({"kind": "task_end", "t_s": due + 5.0})
    assert ln.busy
    (trig,) = ln._triggers
    assert trig["reason"] == "drift" and trig["onset_t_s"] == 100.0
    assert "waiting for data" in trig["by"]
    # an alarm with data enough since its onset starts at once, as before
    ln2 = ContinuousLearner(registry, st, live=tmp_path / "live", scenario="paper-real",
                            loader=lambda spec: None)
    ln2.ctl = SimpleNamespace(fit=SimpleNamespace(onset_t_s=lambda: 100.0), now_s=due)
    ln2._on_event({"kind": "model_drift", "t_s": due})
    assert ln2.busy and ln2._triggers[0]["by"] == "model_drift"
