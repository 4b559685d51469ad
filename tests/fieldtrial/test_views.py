"""/cell/trial: the field trial's state as the session file and Foxglove carry it, valid
against its JSON schema; once per change in a recording, with every snapshot live."""

from __future__ import annotations

import json

import jsonschema

from drivers.streams.schemas import TRIAL
from drivers.streams.views import ViewChannels, view_specs
from runtime.fieldtrial.live import FieldTrial
from runtime.fieldtrial.settings import TrialSettings


def snapshot(t_s: float, trial: dict | None) -> dict:
    return {"t_s": t_s, "state": "placing", "boxes": [], "field_trial": trial}


def test_the_trial_channel_after_each_task_and_valid_against_its_schema():
    ft = FieldTrial(("greedy", "reactive"), TrialSettings(max_tasks=6, min_blocks=2), seed=1)
    assert "/cell/trial" in view_specs()
    assert json.loads(view_specs()["/cell/trial"].schema_data) == TRIAL
    rec = ViewChannels({"boxes": [], "areas": []}, every=False)
    msgs = []
    for k, t in enumerate([15.0, 20.0, 16.0, 21.0, 14.0, 22.0]):
        for rep in range(3):  # three snapshots per task: one message per change
            out = rec.messages((snapshot(10.0 * k + rep, ft.status()), []), lambda t: 0)
            msgs += [json.loads(d) for topic, d, _ in out if topic == "/cell/trial"]
        ft._count(ft.schedule.arm(k), t)
    assert [m["tasks"] for m in msgs] == [0, 1, 2, 3, 4, 5]
    for m in msgs:
        jsonschema.validate(m, TRIAL)
    last = rec.messages((snapshot(99.0, ft.status()), []), lambda t: 0)
    (m,) = [json.loads(d) for topic, d, _ in last if topic == "/cell/trial"]
    jsonschema.validate(m, TRIAL)
    assert m["verdict"] == "undecided" and m["winner_policy"] == "reactive" and not m["running"]
    assert m["diff_s"] < 0 and m["lo_s"] < m["diff_s"] < m["hi_s"]
    # live: every snapshot carries it (a client that connects late sees the state at once)
    live = ViewChannels({"boxes": [], "areas": []}, every=True)
    n = sum(topic == "/cell/trial" for i in range(3)
            for topic, _, _ in live.messages((snapshot(i, ft.status()), []), lambda t: 0))
    assert n == 3
    # no trial: no channel message
    assert not [1 for topic, _, _ in rec.messages((snapshot(200.0, None), []), lambda t: 0)
                if topic == "/cell/trial"]
