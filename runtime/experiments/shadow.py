"""Shadow replay: what another policy (or model) would have decided over a recorded session.

``hrc-cell replay SESSION --shadow --policy P [--model M]`` replays the session strictly (the
same calls, so the same states, ticks and samples), but at every recorded decision the
controller is handed the recorded box (the session goes on as it went live, never stopping),
while P runs on the very context the controller asks with, its choice and scores noted. The
report (``shadow.md``, ``shadow.json``, ``shadow.png``) gives:

- agreement: the share of decisions where P chose the recorded box;
- per decision: both boxes with their scores (the recorded ones from the session's
  ``/cell/decision`` channel; P's from its decision), and P's predicted mean s for its own
  box and for the recorded box against the mean s the cell then ran at over the model's
  horizon (the s that followed, under the recorded box);
- for a camera session, the human centroid x_h recomputed by running the perception again,
  frame by frame, on the RealSense recording beside the session file, against the recorded
  estimates of the same camera frames.

The shadow policy sees the recorded decision's time budget as the recorded one did (a Monte
Carlo P gets the recorded rollout count when the recorded policy was Monte Carlo, else its own
``--mc-budget-s``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from runtime.scheduling.base import Decision, DecisionContext


def decide_at_of(policy_name: str) -> str:
    return "start_of_pick" if policy_name == "monte-carlo" else "end_of_pick"


@dataclass
class ShadowNote:
    t_s: float
    recorded_box: int
    shadow_box: int | None
    shadow_scores: list | None
    shadow_wall_s: float
    shadow_error: str | None = None
    seq: int | None = None


class ShadowPolicy:
    """Returns the recorded decision (``ctx.recorded_decision``, set by the shadow replay)
    and runs ``policy`` on the same context, noting what it chose. ``decide_at``: when the
    recorded policy decided, so that the replay takes the same path."""

    def __init__(self, policy, decide_at: str) -> None:
        self.policy = policy
        self.name = f"shadow:{getattr(policy, 'name', type(policy).__name__)}"
        self.decide_at = decide_at
        self.notes: list[ShadowNote] = []

    def select(self, ctx: DecisionContext) -> Decision:
        rec = getattr(ctx, "recorded_decision", None)
        if rec is None:
            raise RuntimeError("a shadow policy needs the recorded decision (shadow replay)")
        t0 = time.perf_counter()
        err = None
        d = None
        try:
            d = self.policy.select(ctx)
        except Exception as e:  # P cannot decide here (no fresh x_h...): noted, not fatal
            err = f"{type(e).__name__}: {e}"
        wall = time.perf_counter() - t0
        scores = None if d is None or d.scores is None else [
            None if not np.isfinite(v) else float(v) for v in d.scores]
        self.notes.append(ShadowNote(ctx.t_s, int(rec["action"]), None if d is None
                                     else int(d.action), scores, wall, err, rec.get("seq")))
        return Decision(int(rec["action"]), None, dict(rec.get("info") or {}))


@dataclass
class ShadowReport:
    session: str
    policy: str
    model: str | None
    recorded_policy: str | None
    decisions: list[dict] = field(default_factory=list)
    agreement: float | None = None
    camera: dict | None = None
    horizon_s: float = 0.0
    session_s: float = 0.0
    wall_s: float = 0.0
    shadow_speed_x: float | None = None

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _recorded_decisions(session: Path) -> list[dict]:
    from drivers.streams import read_session

    out = []
    for m in read_session(session, lambda t: t == "/cell/decision").messages:
        try:
            out.append(json.loads(m.data))
        except ValueError:
            continue
    return out


def _realized(samples: list[tuple[float, float]], t: float, horizon_s: float) -> float | None:
    vals = [s for ts, s in samples if t < ts <= t + horizon_s + 1e-9]
    return None if not vals else float(np.mean(vals))


def shadow_replay(session: str | Path, policy: str, model_dir: str | Path | None = None, *,
                  out: str | Path, config: str | None = None, seed: int | None = None,
                  mc_budget_s: float | None = None, camera: bool = True,
                  camera_frames: int | None = None) -> ShadowReport:
    """Run the shadow replay and write the report into ``out``."""
    from drivers.streams import read_meta
    from runtime.controller.manifest import recorded_cell
    from runtime.controller.session import build_policy, load_model, open_session

    meta = read_meta(session)
    rec = meta.get("session") or {}
    cfg = recorded_cell(meta, session, config)
    model = load_model(model_dir, cfg) if model_dir else None
    seed = rec.get("seed", 0) if seed is None else seed
    p = build_policy(policy, cfg, model, seed, mc_budget_s)
    shadow = ShadowPolicy(p, decide_at_of(str(rec.get("policy"))))
    out = Path(out)
    s = open_session(cfg, backend="replay", streams=session, mode="collect", policy="random",
                     out=out / "dataset", max_tasks=rec.get("max_tasks"), seed=seed,
                     web=False, keyboard=False, autostart=True)
    ctl = s.controller
    s.backend.streams.shadow = True
    from runtime.controller.core import FallbackPolicy

    ctl.policy, ctl.model = shadow, model
    ctl.mode = rec.get("mode") or ctl.mode
    ctl.goal_table = ctl._goal_table_of(model)
    ctl._wrapped = FallbackPolicy(shadow, ctl.goal_table.mu)

    def switched(spec: dict):  # a recorded switch: the shadow goes on, deciding when it did
        sw = ShadowPolicy(p, decide_at_of(spec["policy"]))
        sw.notes = shadow.notes
        return sw, model

    ctl.policy_loader = switched
    samples: list[tuple[float, float]] = []

    def on_tick() -> None:
        if ctl.rs is not None:
            samples.append((ctl.now_s, float(ctl.rs.speed_scaling)))

    w0 = time.perf_counter()
    try:
        res = s.run(on_tick=on_tick)
    finally:
        s.close()
    wall = time.perf_counter() - w0
    horizon = float(getattr(model, "horizon_s", None) or cfg.learning.horizon_s)
    recorded = _recorded_decisions(s.backend.streams.path)
    names = [b.name for b in cfg.robot.boxes]
    rows = []
    for k, n in enumerate(shadow.notes):
        r = recorded[k] if k < len(recorded) else {}
        rscores = r.get("scores")
        sc = n.shadow_scores
        rows.append({
            "k": k, "t_s": round(n.t_s, 3), "recorded_box": names[n.recorded_box],
            "shadow_box": None if n.shadow_box is None else names[n.shadow_box],
            "agree": n.shadow_box == n.recorded_box,
            "recorded_policy": r.get("policy"),
            "recorded_scores": rscores, "recorded_kind": r.get("prediction_kind"),
            "shadow_scores": sc,
            "shadow_predicted_own": None if sc is None or n.shadow_box is None
            else sc[n.shadow_box],
            "shadow_predicted_recorded_box": None if sc is None else sc[n.recorded_box],
            "recorded_predicted": None if not rscores else rscores[n.recorded_box],
            "realized_s": _realized(samples, n.t_s, horizon),
            "shadow_error": n.shadow_error, "shadow_wall_s": round(n.shadow_wall_s, 5),
        })
    agree = [r["agree"] for r in rows if r["shadow_box"] is not None]
    rp = s.backend.streams
    report = ShadowReport(
        session=str(rp.path), policy=policy, model=None if model_dir is None else str(model_dir),
        recorded_policy=rec.get("policy"), decisions=rows,
        agreement=None if not agree else round(float(np.mean(agree)), 4), horizon_s=horizon,
        session_s=round(res.virtual_s, 3), wall_s=round(wall, 3),
        shadow_speed_x=None if wall <= 0 else round(res.virtual_s / wall, 1))
    if camera and rp.camera is not None:
        report.camera = recompute_x_h(rp, meta, out, max_frames=camera_frames)
    write_report(report, out)
    return report


def recompute_x_h(rp, meta: dict, out: Path, max_frames: int | None = None) -> dict:
    """Run the perception again, frame by frame, on the session's camera recording, and
    compare with the recorded estimates of the same frames."""
    from drivers.perception.factory import make_tracker_from_config
    from drivers.perception.tracker import TrackerConfig
    from drivers.realsense.camera import PlaybackCameraConfig

    cal = meta.get("calibration") or {}
    ext = cal.get("file")
    if not ext or not Path(ext).is_file():  # the transform as recorded in the manifest
        if not isinstance(cal.get("content"), dict):
            return {"error": "no calibration in the manifest: x_h cannot be recomputed"}
        ext = str(out / "calibration.json")
        Path(ext).write_text(json.dumps(cal["content"]))
    recorded: dict[int, np.ndarray] = {}
    for r in rp.records:
        if r["d"] == "tracker" and "r" in r and r["r"].position_m is not None \
                and r["r"].status.value == "ok":
            recorded.setdefault(int(r["r"].frame_index), np.asarray(r["r"].position_m))
    tr = make_tracker_from_config(TrackerConfig(
        camera=PlaybackCameraConfig(path=str(rp.camera), real_time=False),
        extrinsics_path=ext, threaded=False))
    errs, frames, w0 = [], 0, time.perf_counter()
    tr.connect()
    try:
        while not tr.finished and (max_frames is None or frames < max_frames):
            est = tr.step()
            if tr.finished:
                break
            frames += 1
            if est.ok and est.position_m is not None and est.frame_index in recorded:
                errs.append(float(np.linalg.norm(np.asarray(est.position_m)
                                                 - recorded[est.frame_index])))
    finally:
        tr.disconnect()
    return {"file": str(rp.camera), "frames_recomputed": frames,
            "frames_recorded": len(recorded), "frames_compared": len(errs),
            "x_h_error_mean_m": None if not errs else round(float(np.mean(errs)), 4),
            "x_h_error_max_m": None if not errs else round(float(np.max(errs)), 4),
            "perception_wall_s": round(time.perf_counter() - w0, 2)}


def _f(v: Any, nd: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def write_report(rep: ShadowReport, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "shadow.json").write_text(json.dumps(rep.to_dict(), indent=2))
    lines = [f"# Shadow replay: {rep.policy}" + (f" with {rep.model}" if rep.model else ""),
             "", f"- session: `{rep.session}` (recorded with {rep.recorded_policy})",
             f"- decisions: {len(rep.decisions)}, agreement with the recorded ones: "
             f"{_f(rep.agreement, 2)}",
             f"- horizon of the s that followed: {rep.horizon_s:g} s",
             f"- replayed {rep.session_s:.1f} s of session in {rep.wall_s:.1f} s "
             f"({_f(rep.shadow_speed_x, 1)}x real time)"]
    if rep.camera:
        c = rep.camera
        lines.append(f"- camera: x_h recomputed on {c.get('frames_recomputed')} frames of "
                     f"`{c.get('file')}`, {c.get('frames_compared')} compared with the "
                     f"recorded estimates: error mean {_f(c.get('x_h_error_mean_m'))} m, max "
                     f"{_f(c.get('x_h_error_max_m'))} m" if "error" not in c
                     else f"- camera: {c['error']}")
    lines += ["", "| # | t_s | recorded box | its score | shadow box | shadow scores | "
              "shadow predicted s (its box / recorded box) | s that followed |",
              "|---|---|---|---|---|---|---|---|"]
    for r in rep.decisions:
        sc = "-" if r["shadow_scores"] is None else " ".join(_f(v) for v in r["shadow_scores"])
        lines.append(f"| {r['k']} | {r['t_s']:.1f} | {r['recorded_box']} | "
                     f"{_f(r['recorded_predicted'])} | {r['shadow_box'] or r['shadow_error']} | "
                     f"{sc} | {_f(r['shadow_predicted_own'])} / "
                     f"{_f(r['shadow_predicted_recorded_box'])} | {_f(r['realized_s'])} |")
    (out / "shadow.md").write_text("\n".join(lines) + "\n")
    _plot(rep, out / "shadow.png")


def _plot(rep: ShadowReport, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    ks = [r["k"] for r in rep.decisions]
    a.step(ks, [r["recorded_box"] for r in rep.decisions], where="mid", label="recorded")
    a.plot(ks, [r["shadow_box"] or "-" for r in rep.decisions], "o", label=rep.policy)
    a.set_xlabel("decision")
    a.set_ylabel("box")
    a.set_title(f"agreement {_f(rep.agreement, 2)}")
    a.legend()
    pts = [(r["shadow_predicted_recorded_box"], r["realized_s"]) for r in rep.decisions
           if r["shadow_predicted_recorded_box"] is not None and r["realized_s"] is not None]
    rec = [(r["recorded_predicted"], r["realized_s"]) for r in rep.decisions
           if r["recorded_predicted"] is not None and r["realized_s"] is not None
           and r.get("recorded_kind") == "mean_s"]
    if pts:
        b.plot(*zip(*pts, strict=True), "o", label=f"{rep.policy}: predicted s")
    if rec:
        b.plot(*zip(*rec, strict=True), "x", label="recorded: predicted s")
    b.plot([0, 1], [0, 1], "k:", lw=0.8)
    b.set_xlabel("predicted mean s (recorded box)")
    b.set_ylabel(f"s that followed ({rep.horizon_s:g} s)")
    if pts or rec:
        b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
