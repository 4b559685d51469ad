"""The Foxglove layout in the repo (foxglove/hrc-cell.json) is the one
scripts/make_foxglove_layout.py builds, and shows only channels and fields that the session
file and the live server have."""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

from drivers.streams.cpu import cpu_message
from drivers.streams.decision import model_check_message
from drivers.streams.state import state_message
from drivers.streams.views import view_specs

ROOT = Path(__file__).resolve().parents[2]


def test_the_layout_is_current_and_names_real_channels_and_fields():
    spec = importlib.util.spec_from_file_location("make_layout",
                                                  ROOT / "scripts" / "make_foxglove_layout.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    committed = json.loads((ROOT / "foxglove" / "hrc-cell.json").read_text())
    assert committed == mod.layout()
    text = json.dumps(committed)
    topics = set(view_specs())
    assert '"/cell/scene"' in text
    fields = {"/cell/state": set(state_message({})),
              "/cell/model_check": set(model_check_message({})),
              "/cell/cpu": set(cpu_message(0.0, {}))}
    for topic, field in re.findall(r'"(/cell/\w+)\.(\w+)"', text):
        assert topic in topics and field in fields[topic], (topic, field)
    assert {"/cell/scene", "/cell/state", "/cell/decision", "/cell/model_check",
            "/cell/cpu"} <= set(
        re.findall(r'"(/cell/\w+)', text))
