"""``/cell/decision`` and ``/cell/model_check``: each scheduling decision with every box's
predicted mean s (greedy) or value (Monte Carlo), and each check of a prediction against the s
that followed; from the controller's events (plain dicts) and its status snapshot. Nothing
here imports ``runtime``."""

from __future__ import annotations

DECISION_TOPIC = "/cell/decision"
MODEL_CHECK_TOPIC = "/cell/model_check"
_DECISION_KEYS = ("t_s", "task", "box", "box_name", "policy", "scores", "human_fresh", "h_op",
                  "context_t_s")


def decision_message(event: dict, snapshot: dict) -> dict:
    """A ``decision`` event as the channel's message; the box names and the kind of the
    scores (``mean_s`` or ``value``) from the snapshot taken after the tick."""
    out = {k: event.get(k) for k in _DECISION_KEYS}
    out["prediction_kind"] = snapshot.get("prediction_kind", "mean_s")
    out["box_names"] = [b["name"] for b in snapshot.get("boxes") or []]
    out["info"] = {k: v for k, v in event.items() if k not in _DECISION_KEYS
                   and k not in ("kind", "policy_wall_s")}
    return out


def model_check_message(event: dict) -> dict:
    return {k: event.get(k) for k in ("t_s", "decision_t_s", "box", "predicted", "realized",
                                      "recent_mse", "ratio")}
