"""``/cell/trial``: the field trial's state (`hrc-cell run --trial A,B`,
runtime/fieldtrial/live.py): the tasks done per arm, the running estimate of mean(A) - mean(B)
with its always-valid interval, and the verdict. In a session file, one message each time the
state changes (after every task of the trial); live (Foxglove), with every snapshot. From the
status snapshot's ``field_trial``; nothing here imports ``runtime``."""

from __future__ import annotations

TOPIC = "/cell/trial"
FIELDS = ("trial_id", "tasks", "tasks_a", "tasks_b", "blocks", "mean_a_s", "mean_b_s", "diff_s",
          "lo_s", "hi_s", "margin_s", "alpha", "max_tasks", "verdict", "winner",
          "winner_policy", "next_arm", "excluded", "running", "text")


def trial_message(t_s: float | None, trial: dict) -> dict:
    """The message for the trial's status ``trial`` at cell time ``t_s``."""
    arms = trial.get("arms") or {}
    return {"t_s": t_s, "arm_a": arms.get("A"), "arm_b": arms.get("B"),
            **{k: trial.get(k) for k in FIELDS}}


def trial_key(trial: dict) -> tuple:
    """What changes when the trial moves on (a message is written then)."""
    return (trial.get("trial_id"), trial.get("tasks"), trial.get("excluded"),
            trial.get("winner"))
