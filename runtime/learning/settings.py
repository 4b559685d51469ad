"""The station's ``[learning]`` table: continuous learning in operation (all off unless a
registry is given, exploration off unless asked for)::

    [learning]
    registry = ""                 # model registry directory (or `hrc-cell run --registry`);
                                  #   the cell runs its current model and retrains into it
    retrain_on_drift = true       # a model_drift event starts a retraining
    schedule_min = 0.0            # also retrain every this many cell minutes (0: never)
    followups = 6                 # after a retraining for drift, retrain again this many
    followup_min = 5.0            #   times, this many cell minutes apart, on the data since
                                  #   the change as they grow
    recent_min = 30.0             # the recent window (schedule, operator; after a drift alarm:
                                  #   since the change point in the alarm's window)
    holdout_share = 0.3           # of which the last 30 % are held out to validate on,
    holdout_min = 2.0             #   at least 2
    holdout_max_min = 10.0        #   and at most 10 minutes
    older_share = 0.5             # older data: at most this share of the recent samples
    drift_older_share = 0.0       #   after a drift alarm: none (they are of the cell
                                  #   before the change; README, "Continuous learning")
    drift_older_share_same_cell = 0.0  # when the data show the same safety response and
    same_safety_tol = 0.05        #   areas (s by robot-human distance within this, on
    same_areas_m = 0.5            #   average; each operation's place within this many m):
                                  #   this share (runtime/learning/selection.py same_cell; the
                                  #   check is recorded and told either way; 0.5 measured in
                                  #   the README: no clear gain, one false swap)
    older_goals = "recent"        # the human goals the older samples are trained with:
                                  #   "recent", the recent data's; "own", each older block's
                                  #   own (its operations' mean places), so that older data
                                  #   stay true after the areas moved (then the areas do not
                                  #   decide the same-cell check)
    parent_network = true         # also validate the running network with the recent goal
                                  #   table (no training) and take it when it validates
                                  #   better than the trained candidate
    regoal_first = true           # after the areas check's alarm (the areas moved), first
                                  #   the running network with the recent goal table alone,
                                  #   untrained (learner.py),
    regoal_min = 1.0              #   on this many minutes since the change and as many held
                                  #   out; then the retrainings as after any alarm
    train_init = "parent"         # the trained candidate: the running network fine-tuned on
                                  #   the selected data; "scratch": from random weights
    block_min = 5.0               #   drawn in blocks of this many minutes
    margin = 0.1                  # swap only when the candidate's held-out MSE and ranking
                                  #   error are at most (1 - margin) x the running model's
    min_z = 1.0                   #   and its improvement is this many standard errors over
                                  #   the held-out place motions (runtime/learning/validation.py)
    trial_places = 30             # after a swap, the model swapped out predicts beside the new
    trial_margin = 0.1            #   one for this many place motions (0: no trial); the new
    trial_min_z = 2.0             #   one is rolled back when its squared error is above
                                  #   (1 + trial_margin) x the parent's by trial_min_z standard
                                  #   errors of the pairs (runtime/learning/trial.py)
    trial_early_places = 10       #   and failed early, from this many pairs on, when it is
    trial_early_min_z = 3.0       #   worse by this many standard errors (0: not early)
    older_data = []               # older datasets (default: those the running model was
                                  #   trained on)
    explore_epsilon = 0.0         # exploration share (runtime/scheduling/explore.py): off
    explore_drift_epsilon = 0.0   #   after a drift alarm, for explore_drift_min cell minutes
    explore_drift_min = 30.0
    explore_max_fraction = 0.1    #   at most this share of any 50 consecutive decisions
    collect_policy = "random"     # what `run --mode collect` runs: random, round-robin,
                                  #   reactive or nearest-reactive (a heuristic that produces
                                  #   while it collects; each decision's probability recorded,
                                  #   runtime/collect.py)
    collect_explore = 0.1         #   a heuristic's exploration share while it collects (when
                                  #   explore_epsilon is 0): measured on busy paper-real,
                                  #   nearest-reactive at 0.1 costs 1.2 % of its production and
                                  #   its data train greedy to 99.5 % of the gain of random
                                  #   data; at 0.2, 4.3 % (bench/field_trial.py)

See runtime/learning/selection.py for the data selection, runtime/learning/validation.py for
the validation, runtime/learning/retrain.py for the retraining process, and
runtime/learning/learner.py for how the cell uses them.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class LearningSettings:
    registry: str = ""
    retrain_on_drift: bool = True
    schedule_min: float = 0.0
    followups: int = 6
    followup_min: float = 5.0
    recent_min: float = 30.0
    holdout_share: float = 0.3
    holdout_min: float = 2.0
    holdout_max_min: float = 10.0
    older_share: float = 0.5
    drift_older_share: float = 0.0
    drift_older_share_same_cell: float = 0.0
    same_safety_tol: float = 0.05
    same_areas_m: float = 0.5
    older_goals: str = "recent"
    parent_network: bool = True
    regoal_first: bool = True
    regoal_min: float = 1.0
    train_init: str = "parent"
    block_min: float = 5.0
    margin: float = 0.1
    min_z: float = 1.0
    min_recent_min: float = 2.0
    trial_places: int = 30
    trial_margin: float = 0.1
    trial_min_z: float = 2.0
    trial_early_places: int = 10
    trial_early_min_z: float = 3.0
    older_data: tuple[str, ...] = field(default_factory=tuple)
    explore_epsilon: float = 0.0
    explore_drift_epsilon: float = 0.0
    explore_drift_min: float = 30.0
    explore_max_fraction: float = 0.1
    collect_policy: str = "random"
    collect_explore: float = 0.1

    def exploration(self) -> list[float]:
        """[epsilon, max_fraction, drift_epsilon, drift_min] (as a session records them)."""
        return [self.explore_epsilon, self.explore_max_fraction, self.explore_drift_epsilon,
                self.explore_drift_min]

    def trial(self) -> dict | None:
        """The swap trial a promoted candidate is staged with (None: off)."""
        if self.trial_places <= 0:
            return None
        return {"places": self.trial_places, "margin": self.trial_margin,
                "min_z": self.trial_min_z,
                "early_places": min(self.trial_early_places, self.trial_places),
                "early_min_z": self.trial_early_min_z}

    def job_fields(self, window_min: float | None = None) -> dict:
        """The fields a retraining job takes from here (runtime.learning.retrain.JobSpec), for
        a recent window of ``window_min`` minutes (default ``recent_min``), held-out part
        included."""
        w = self.recent_min if window_min is None else window_min
        hold = min(self.holdout_max_min, max(self.holdout_min, self.holdout_share * w))
        return {"recent_min": max(self.min_recent_min, w - hold), "holdout_min": hold,
                "older_share": self.older_share, "block_min": self.block_min,
                "margin": self.margin, "min_z": self.min_z,
                "min_recent_min": self.min_recent_min, "older_goals": self.older_goals,
                "parent_network": self.parent_network, "train_init": self.train_init}


KEYS = {"registry", "retrain_on_drift", "schedule_min", "followups", "followup_min",
        "recent_min", "holdout_share", "holdout_min", "holdout_max_min", "older_share",
        "drift_older_share", "drift_older_share_same_cell", "same_safety_tol",
        "same_areas_m", "older_goals", "parent_network", "regoal_first", "regoal_min",
        "train_init", "block_min", "margin",
        "min_z",
        "min_recent_min", "older_data", "trial_places", "trial_margin", "trial_min_z",
        "trial_early_places", "trial_early_min_z",
        "explore_epsilon", "explore_drift_epsilon", "explore_drift_min", "explore_max_fraction",
        "collect_policy", "collect_explore"}


def parse_learning(r) -> LearningSettings:
    """From the station's ``[learning]`` table (``r``: a runtime.config._Reader)."""
    r.unknown_keys(KEYS)
    d = LearningSettings()
    older = r.table.get("older_data", [])
    if not isinstance(older, list) or not all(isinstance(v, str) for v in older):
        raise r.fail("older_data", f"expected an array of directory names, got {older!r}")
    s = LearningSettings(
        registry=r.str("registry", default=""),
        retrain_on_drift=r.bool("retrain_on_drift", default=d.retrain_on_drift),
        schedule_min=r.float("schedule_min", default=d.schedule_min, min=0.0),
        followups=r.int("followups", default=d.followups, min=0),
        followup_min=r.float("followup_min", default=d.followup_min, min=0.0, strict_min=True),
        recent_min=r.float("recent_min", default=d.recent_min, min=0.0, strict_min=True),
        holdout_share=r.float("holdout_share", default=d.holdout_share, min=0.0, max=0.9),
        holdout_min=r.float("holdout_min", default=d.holdout_min, min=1.0),
        holdout_max_min=r.float("holdout_max_min", default=d.holdout_max_min, min=1.0),
        older_share=r.float("older_share", default=d.older_share, min=0.0),
        drift_older_share=r.float("drift_older_share", default=d.drift_older_share, min=0.0),
        drift_older_share_same_cell=r.float("drift_older_share_same_cell",
                                            default=d.drift_older_share_same_cell, min=0.0),
        same_safety_tol=r.float("same_safety_tol", default=d.same_safety_tol, min=0.0),
        same_areas_m=r.float("same_areas_m", default=d.same_areas_m, min=0.0),
        older_goals=r.str("older_goals", default=d.older_goals, choices=("own", "recent")),
        parent_network=r.bool("parent_network", default=d.parent_network),
        regoal_first=r.bool("regoal_first", default=d.regoal_first),
        regoal_min=r.float("regoal_min", default=d.regoal_min, min=0.5),
        train_init=r.str("train_init", default=d.train_init, choices=("parent", "scratch")),
        block_min=r.float("block_min", default=d.block_min, min=0.0, strict_min=True),
        margin=r.float("margin", default=d.margin, min=0.0, max=1.0, strict_max=True),
        min_z=r.float("min_z", default=d.min_z, min=0.0),
        min_recent_min=r.float("min_recent_min", default=d.min_recent_min, min=0.0,
                               strict_min=True),
        trial_places=r.int("trial_places", default=d.trial_places, min=0),
        trial_margin=r.float("trial_margin", default=d.trial_margin, min=0.0),
        trial_min_z=r.float("trial_min_z", default=d.trial_min_z, min=0.0),
        trial_early_places=r.int("trial_early_places", default=d.trial_early_places, min=0),
        trial_early_min_z=r.float("trial_early_min_z", default=d.trial_early_min_z, min=0.0),
        older_data=tuple(older),
        explore_epsilon=r.float("explore_epsilon", default=d.explore_epsilon, min=0.0, max=1.0),
        explore_drift_epsilon=r.float("explore_drift_epsilon", default=d.explore_drift_epsilon,
                                      min=0.0, max=1.0),
        explore_drift_min=r.float("explore_drift_min", default=d.explore_drift_min, min=0.0),
        explore_max_fraction=r.float("explore_max_fraction", default=d.explore_max_fraction,
                                     min=0.0, max=1.0),
        collect_explore=r.float("collect_explore", default=d.collect_explore, min=0.0,
                                max=1.0),
        collect_policy=r.str("collect_policy", default=d.collect_policy,
                             choices=("random", "round-robin", "reactive", "nearest-reactive")),
    )
    if s.trial_places == 1:
        raise r.fail("trial_places", "expected 0 (no trial) or at least 2 place motions, got 1")
    if s.trial_early_places == 1:
        raise r.fail("trial_early_places", "expected 0 (never early) or at least 2 place "
                     "motions, got 1")
    return s
