"""The model registry on disk and `hrc-cell models`: lineage, promote, rollback, clear errors
(an unknown id, a model for another cell), immutable model directories, an append-only log."""

from __future__ import annotations

import json
import os
import shutil

import pytest

from runtime.cli import main
from runtime.learning.registry import Registry, RegistryError

# a bound on hanging (the retraining processes and the trained model of the fixture take
# minutes on a loaded machine), not a speed check
pytestmark = pytest.mark.timeout(1200)


def test_promote_and_rollback_follow_a_stack_and_the_log_says_why(registry, cell_model):
    model, _, cfg = cell_model
    reg = registry
    assert reg.ids() == ["m0001"] and reg.current() == "m0001" and reg.previous() is None
    m2 = reg.add(model, cfg=cfg, reason="import")
    m3 = reg.add(model, cfg=cfg, reason="import")
    assert (m2, m3) == ("m0002", "m0003")
    reg.promote(m2, by="test", why="better")
    reg.promote(m3, by="test")
    assert reg.stack() == ["m0001", "m0002", "m0003"] and reg.previous() == "m0002"
    rec = reg.rollback(by="test")
    assert (rec["model"], rec["from"]) == ("m0002", "m0003") and reg.current() == "m0002"
    reg.rollback(by="test")
    assert reg.current() == "m0001"
    with pytest.raises(RegistryError, match="nothing to roll back to: m0001 is the first"):
        reg.rollback()
    with pytest.raises(RegistryError, match="m0001 is already the current model"):
        reg.promote("m0001")
    status = {e.id: e.status for e in reg.entries()}
    assert status == {"m0001": "current", "m0002": "rolled back", "m0003": "rolled back"}
    # lineage of an imported model: where it came from, the data it was trained on
    lin = reg.model_meta("m0001")["lineage"]
    assert lin["parent"] is None and lin["reason"] == "import"
    assert lin["data"]["fingerprint"] == json.loads((model / "model.json").read_text())[
        "data"]["fingerprint"]
    # immutable: the files of a model are read-only
    for p in reg.model_dir("m0002").iterdir():
        assert not os.stat(p).st_mode & 0o222, p
    # the log is append-only; a cut last line (a crash while writing) is not an error
    with open(reg.root / "log.jsonl", "a") as f:
        f.write('{"time": "x", "event": "prom')
    assert Registry(reg.root).current() == "m0001"


def test_unknown_ids_and_other_cells_are_refused_by_name(registry, cell_model, tmp_path):
    from runtime.config import load_scenario

    model, _, _ = cell_model
    with pytest.raises(RegistryError, match=r"unknown model 'm0042' \(known: m0001\)"):
        registry.promote("m0042")
    with pytest.raises(RegistryError, match="registry.json: .file.: missing: not a model "
                                            "registry"):
        Registry(tmp_path / "nowhere")
    with pytest.raises(RegistryError, match="scenario: for cell 'paper-sim'"):
        Registry.create(registry.root, load_scenario("paper-sim"))
    other = tmp_path / "other-model"
    shutil.copytree(model, other)
    meta = json.loads((other / "model.json").read_text())
    (other / "model.json").write_text(json.dumps({**meta, "ops": ["op:a", "op:b"]}))
    with pytest.raises(RegistryError, match="other-model/model.json: ops:"):
        registry.add(other)
    assert registry.ids() == ["m0001"]


def test_the_models_command(registry, cell_model, tmp_path, capsys):
    model, _, _ = cell_model
    root = str(tmp_path / "cli-reg")
    assert main(["models", "add", "--registry", root, str(model)]) == 0
    out = capsys.readouterr().out
    assert "added" in out and "as m0001 (current)" in out
    assert main(["models", "add", "--registry", root, str(model)]) == 0
    capsys.readouterr()
    assert main(["models", "list", "--registry", root]) == 0
    out = capsys.readouterr().out
    assert "m0001   current" in out and "m0002   candidate" in out
    assert main(["models", "promote", "--registry", root, "m0002", "--trial"]) == 0
    out = capsys.readouterr().out
    assert "m0002 is the current model" in out and "on trial" in out
    assert [e.get("trial") for e in Registry(root).log() if e["event"] == "promoted"][-1] is True
    assert main(["models", "show", "--registry", root, "m0002"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["status"] == "current" and shown["lineage"]["reason"] == "import"
    assert [h["event"] for h in shown["history"]] == ["added", "promoted"]
    assert main(["models", "rollback", "--registry", root]) == 0
    assert "from m0002 to m0001" in capsys.readouterr().out
    assert main(["models", "list", "--registry", root, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["id"], r["status"]) for r in rows] == [("m0001", "current"),
                                                       ("m0002", "rolled back")]
    # clear one-line errors, exit status 2
    assert main(["models", "promote", "--registry", root, "m0009"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hrc-cell models promote: ") and "unknown model 'm0009'" in err
    assert main(["models", "list", "--registry", str(tmp_path / "none")]) == 2
    assert "not a model registry" in capsys.readouterr().err
    assert main(["models", "rollback", "--registry", root]) == 2
    assert "nothing to roll back to" in capsys.readouterr().err
    # the operator asks the running cell for a retraining: recorded for it to take
    assert main(["models", "retrain", "--registry", root]) == 0
    assert Registry(root).log()[-1]["event"] == "retrain_requested"
