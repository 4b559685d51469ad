"""Writes foxglove/hrc-cell.json, the Foxglove layout for hrc-cell sessions (an MCAP session
file, or `hrc-cell run --foxglove` live), with the Foxglove SDK's layout builder:

- a 3D panel on /cell/scene in the robot base frame (boxes with their fill, pick point, TCP,
  the operator with the safety distances, the chosen box);
- s and the speed slider over time (/cell/state), the state machine's states (/cell/state);
- the decisions with every box's score (/cell/decision) and the model check, predicted
  against realized s (/cell/model_check);
- in a real-time session, the time the cell's processes waited for a core and the PC's load
  (/cell/cpu: which process was short of CPU).

    .venv/bin/python scripts/make_foxglove_layout.py        (tests check the file is current)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "foxglove" / "hrc-cell.json"


def layout() -> dict:
    import foxglove.layouts as fl

    three_d = fl.ThreeDeePanel(title="cell", config=fl.ThreeDeeConfig(
        fixed_frame="base", follow_tf="base",
        topics={"/cell/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    s_plot = fl.PlotPanel(title="speed scaling", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/cell/state.s", label="s"),
        fl.PlotSeries(value="/cell/state.speed_slider", label="speed slider")]))
    states = fl.StateTransitionsPanel(title="state", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value="/cell/state.state", label="state"),
        fl.StateTransitionsSeries(value="/cell/state.operation", label="operation"),
        fl.StateTransitionsSeries(value="/cell/state.box", label="box")]))
    decisions = fl.RawMessagesPanel(title="decisions", config=fl.RawMessagesConfig(
        topic_path="/cell/decision"))
    check = fl.PlotPanel(title="model check", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value="/cell/model_check.predicted", label="predicted s"),
        fl.PlotSeries(value="/cell/model_check.realized", label="realized s")]))
    cpu = fl.PlotPanel(title="CPU: waited for a core (% of the time)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/cell/cpu.processes.{p}.wait_pct", label=p)
               for p in ("controller", "perception", "rtde_receiver", "rtde_control")]
        + [fl.PlotSeries(value="/cell/cpu.busy_pct", label="PC busy")]))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=s_plot), fl.SplitItem(content=states),
        fl.SplitItem(content=decisions), fl.SplitItem(content=check),
        fl.SplitItem(content=cpu)])
    root = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2,
                                                                  content=right)]))
    return json.loads(root.to_json())


def main() -> int:
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(layout(), indent=2) + "\n")
    print(OUT, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
