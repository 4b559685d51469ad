"""Typed cell configuration, loaded from TOML and validated.

Every error names the file and the dotted key (``ConfigError: cell.toml: robot.boxes[2].capacity:
expected an integer >= 1, got 'three'``). The packaged scenarios live in ``runtime/scenarios``;
``load_scenario("paper-real")`` loads one by name, ``load_config(path)`` any file.

The ``[safety]`` table describes the *simulated world's* safety function. Only the simulator
reads it: the scheduler and the learner never see it (the method is agnostic to it).
"""

from __future__ import annotations

import hashlib
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from drivers.tomlfile import read_toml as _read_toml

SCENARIO_PACKAGE = "runtime.scenarios"
FEATURE_SET_NAMES = ("paper", "motion", "ops")  # runtime.learning.features.FEATURE_SETS
TARGET_NAMES = ("mean_s", "place_s")  # runtime.learning.features.TARGETS
AUTO = "auto"  # learning.features / learning.target chosen from the data (learning/choice.py)


class ConfigError(ValueError):
    """A configuration problem; the message names the file and the key."""

    def __init__(self, source: str, key: str, message: str) -> None:
        self.source, self.key = source, key
        super().__init__(f"{source}: {key}: {message}")


# --------------------------------------------------------------------------- typed config


@dataclass(frozen=True)
class BoxConfig:
    name: str
    position_m: tuple[float, float, float]
    capacity: int


@dataclass(frozen=True)
class RobotConfig:
    model: str
    speed_mps: float  # nominal TCP speed of transit and approach moves
    accel_mps2: float
    approach_height_m: float  # height of the approach point above pick and boxes
    grip_dwell_s: float  # time to grip at the pick point (not scaled by s)
    release_dwell_s: float  # time to release into a box (not scaled by s)
    pick_position_m: tuple[float, float, float]
    tool_orientation_rad: tuple[float, float, float]  # rx, ry, rz of the TCP (axis-angle)
    boxes: tuple[BoxConfig, ...]
    home_position_m: tuple[float, float, float]
    pick_feed_s: float = 0.0  # wait for the next item to arrive at the pick point


@dataclass(frozen=True)
class AreaConfig:
    name: str
    position_m: tuple[float, float, float]  # nominal goal position (human centroid)
    dwell_s: tuple[float, float]  # uniform range of the operation's duration at the goal
    shared: bool  # inside the robot's workspace (documentation; the simulator does not use it)
    button: str  # name of the button the operator presses when starting this operation


@dataclass(frozen=True)
class HumanConfig:
    areas: tuple[AreaConfig, ...]
    transitions: np.ndarray  # (J, J) row-stochastic: next operation given the current one
    walk_speed_mps: float
    goal_sigma_m: float  # std of the actual goal around the nominal one (horizontal plane)
    path_midpoint_sigma_m: float  # std of the path midpoint (horizontal plane)
    jitter_m: float  # std of the small motion while working at a goal
    start_area: int = 0
    # The robot's table is in the way: a walk whose straight line would pass closer than
    # keep_out_m to the robot base (horizontal plane) goes through detour_m instead of the
    # straight line's midpoint (None: no table, straight walks)
    keep_out_m: float = 0.0
    detour_m: tuple[float, float] | None = None


@dataclass(frozen=True)
class SafetyConfig:
    """The simulated cell's safety function (never seen by the scheduler or the learner)."""

    kind: str  # "staircase" or "ssm"
    levels: tuple[float, ...] = ()  # staircase: s for each distance band, increasing
    thresholds_m: tuple[float, ...] = ()  # staircase: band edges, increasing, len = levels-1
    inflation: float = 1.0  # multiplies every threshold (the paper's greedy-inacc-2 uses 1.2)
    distance: str = "3d"  # "3d" or "planar" (x-y only)
    # speed-and-separation style: s = clip((d - v_h*t_react - d_stop) / (d_full - d_stop), 0, 1)
    d_stop_m: float = 0.5
    d_full_m: float = 1.8
    reaction_time_s: float = 0.3
    # time (s) to resume full speed after the human leaves (ramp-up); 0 = instantaneous
    ramp_up_s: float = 0.0


TRAIN_SPLITS = ("random", "blocked")  # runtime/learning/train.py: split_order


@dataclass(frozen=True)
class LearningConfig:
    horizon_s: float = 14.0  # greedy: window of the predicted mean s
    mc_horizon_s: float = 18.0  # Monte Carlo plans during the pick (the paper's w = 18 s)
    hidden_layers: int = 5
    hidden_width: int = 64
    max_epochs: int = 200
    batch_size: int = 2048  # with lr 3e-3: same or lower test MSE in half the time of 512/1e-3
    learning_rate: float = 3e-3
    patience: int = 15
    seed: int = 0
    ensemble: int = 1  # networks trained from different seeds; the model predicts their mean
    split: str = "random"  # train/test split: "random" by sample (the paper's) or "blocked"
    # a grid search over the number of hidden layers (the paper's one hyper-parameter): one
    # network per count, the lowest validation MSE kept; empty: hidden_layers as given
    layer_grid: tuple[int, ...] = ()
    # > 0: the network kept is an exponential moving average of the weights over the
    # optimizer's steps with this decay (also what early stopping scores); 0: the last weights.
    # Lowers the test MSE; did not schedule better on paper-real (README): off by default
    ema_decay: float = 0.0
    # the network's inputs: "paper" (x_r, x_h, g_r, g_h.mu) or "motion" (those, the operator's
    # velocity and the time already spent in the current operation; runtime.learning.features)
    # or "ops" (the motion set and the operations model's forecast: where the operator's goal
    # will be, the time left in the operation)
    # "auto" (the default): chosen per cell from its own data with the target, the horizon,
    # the layers and the ensembling (runtime/learning/choice.py), among the candidates that
    # have the target asked for when that one is not "auto" too
    features: str = "auto"
    # what it predicts: "mean_s" (the paper's mean s over horizon_s) or "place_s" (the time to
    # the end of the running place action; runtime.learning.features), or "auto"
    target: str = "auto"


@dataclass(frozen=True)
class SchedulerConfig:
    policy: str = "greedy"
    mc_budget_s: float = 4.0
    mc_discount: float = 0.9
    mc_max_depth: int = 4
    stale_human_s: float = 0.5  # older human estimates are not used for a decision


@dataclass(frozen=True)
class CellConfig:
    name: str
    source: str  # where it was loaded from (for messages)
    dt_s: float
    variant: int  # 1: a full box is replaced at once; 2: boxes replaced only when all are full
    tasks_per_run: int
    box_replace_s: float  # variant 2: time for the operator to replace all boxes
    robot: RobotConfig
    human: HumanConfig
    safety: SafetyConfig
    learning: LearningConfig = field(default_factory=LearningConfig)
    scheduler: SchedulerConfig = field(default_factory=SchedulerConfig)
    description: str = ""

    @property
    def n_actions(self) -> int:
        return len(self.robot.boxes)

    def action_goals(self) -> np.ndarray:
        """(A, 3) goal position g_r of each placing action."""
        return np.array([b.position_m for b in self.robot.boxes], dtype=float)

    def nominal_goal_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(J,3) nominal human goal means and (J,) sigmas from the scenario. The runtime uses
        the table learned from data (stored with the model); this one is for the simulator."""
        mu = np.array([a.position_m for a in self.human.areas], dtype=float)
        sigma = np.full(len(self.human.areas), self.human.goal_sigma_m)
        return mu, sigma

    def with_variant(self, variant: int) -> CellConfig:
        if variant not in (1, 2):
            raise ConfigError(self.source, "cell.variant", f"expected 1 or 2, got {variant!r}")
        return replace(self, variant=variant)

    def with_safety(self, **changes: Any) -> CellConfig:
        return replace(self, safety=replace(self.safety, **changes))


# --------------------------------------------------------------------------- validation


class _Reader:
    """Reads typed values out of a parsed TOML table, raising ConfigError with the full key."""

    def __init__(self, source: str, table: dict, prefix: str = "") -> None:
        self.source, self.table, self.prefix = source, table, prefix

    def key(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def fail(self, name: str, message: str) -> ConfigError:
        return ConfigError(self.source, self.key(name), message)

    def has(self, name: str) -> bool:
        return name in self.table

    def _get(self, name: str, default: Any) -> Any:
        if name in self.table:
            return self.table[name]
        if default is _REQUIRED:
            raise self.fail(name, "missing required key")
        return default

    def sub(self, name: str, required: bool = True) -> _Reader:
        value = self.table.get(name)
        if value is None:
            if required:
                raise self.fail(name, "missing required table")
            value = {}
        if not isinstance(value, dict):
            raise self.fail(name, f"expected a table, got {type(value).__name__}")
        return _Reader(self.source, value, f"{self.key(name)}.")

    def subs(self, name: str) -> list[_Reader]:
        value = self._get(name, _REQUIRED)
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            raise self.fail(name, "expected an array of tables ([[...]])")
        if not value:
            raise self.fail(name, "must not be empty")
        return [_Reader(self.source, v, f"{self.key(name)}[{i}].") for i, v in enumerate(value)]

    def str(self, name: str, default: Any = None, choices: tuple[str, ...] = ()) -> str:
        v = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(v, str):
            raise self.fail(name, f"expected a string, got {v!r}")
        if choices and v not in choices:
            raise self.fail(name, f"expected one of {', '.join(choices)}; got {v!r}")
        return v

    def float(self, name: str, default: Any = None, *, min: float | None = None,
              max: float | None = None, strict_min: bool = False,
              strict_max: bool = False) -> float:
        v = self._get(name, _REQUIRED if default is None else default)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.fail(name, f"expected a number, got {v!r}")
        v = float(v)
        if not np.isfinite(v):
            raise self.fail(name, f"expected a finite number, got {v!r}")
        if min is not None and (v <= min if strict_min else v < min):
            raise self.fail(name, f"expected a number {'>' if strict_min else '>='} {min}, got {v}")
        if max is not None and (v >= max if strict_max else v > max):
            raise self.fail(name, f"expected a number {'<' if strict_max else '<='} {max}, got {v}")
        return v

    def int(self, name: str, default: Any = None, *, min: int | None = None,
            max: int | None = None, choices: tuple[int, ...] = ()) -> int:
        v = self._get(name, _REQUIRED if default is None else default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(name, f"expected an integer, got {v!r}")
        if min is not None and v < min:
            raise self.fail(name, f"expected an integer >= {min}, got {v}")
        if max is not None and v > max:
            raise self.fail(name, f"expected an integer <= {max}, got {v}")
        if choices and v not in choices:
            raise self.fail(name, f"expected one of {choices}, got {v}")
        return v

    def ints(self, name: str, default: Any = None, *, min: int | None = None,
             distinct: bool = False) -> tuple[int, ...]:
        v = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(v, list | tuple) or any(
            isinstance(x, bool) or not isinstance(x, int) for x in v
        ):
            raise self.fail(name, f"expected an array of integers, got {v!r}")
        if min is not None and any(x < min for x in v):
            raise self.fail(name, f"expected integers >= {min}, got {list(v)}")
        if distinct and len(set(v)) != len(v):
            raise self.fail(name, f"expected distinct values, got {list(v)}")
        return tuple(v)

    def bool(self, name: str, default: Any = None) -> bool:
        v = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(v, bool):
            raise self.fail(name, f"expected true or false, got {v!r}")
        return v

    def floats(self, name: str, length: int | None = None, default: Any = None,
               increasing: bool = False) -> tuple[float, ...]:
        v = self._get(name, _REQUIRED if default is None else default)
        if not isinstance(v, list | tuple) or any(
            isinstance(x, bool) or not isinstance(x, int | float) for x in v
        ):
            raise self.fail(name, f"expected an array of numbers, got {v!r}")
        if length is not None and len(v) != length:
            raise self.fail(name, f"expected {length} numbers, got {len(v)}")
        out = tuple(float(x) for x in v)
        if not all(np.isfinite(out)):
            raise self.fail(name, "expected finite numbers")
        if increasing and any(b <= a for a, b in zip(out, out[1:], strict=False)):
            raise self.fail(name, f"expected strictly increasing values, got {list(out)}")
        return out

    def unknown_keys(self, allowed: set[str]) -> None:
        extra = sorted(set(self.table) - allowed)
        if extra:
            raise self.fail(extra[0], f"unknown key (allowed: {', '.join(sorted(allowed))})")


_REQUIRED = object()


def _xyz(r: _Reader, name: str) -> tuple[float, float, float]:
    v = r.floats(name, length=3)
    return (v[0], v[1], v[2])


def _parse_robot(r: _Reader) -> RobotConfig:
    r.unknown_keys({"model", "speed_mps", "accel_mps2", "approach_height_m", "grip_dwell_s",
                    "release_dwell_s", "pick", "tool_orientation_rad", "boxes", "home_position_m",
                    "pick_feed_s"})
    boxes = []
    names = set()
    for b in r.subs("boxes"):
        b.unknown_keys({"name", "position_m", "capacity"})
        box = BoxConfig(name=b.str("name"), position_m=_xyz(b, "position_m"),
                        capacity=b.int("capacity", min=1))
        if box.name in names:
            raise b.fail("name", f"duplicate box name {box.name!r}")
        names.add(box.name)
        boxes.append(box)
    pick = r.sub("pick")
    pick.unknown_keys({"position_m"})
    return RobotConfig(
        model=r.str("model", choices=("UR5e", "UR3e", "UR10e", "generic")),
        speed_mps=r.float("speed_mps", min=0.0, max=1.0, strict_min=True),
        accel_mps2=r.float("accel_mps2", min=0.0, strict_min=True),
        approach_height_m=r.float("approach_height_m", min=0.0),
        grip_dwell_s=r.float("grip_dwell_s", min=0.0),
        release_dwell_s=r.float("release_dwell_s", min=0.0),
        pick_position_m=_xyz(pick, "position_m"),
        tool_orientation_rad=tuple(r.floats("tool_orientation_rad", length=3)),  # type: ignore
        boxes=tuple(boxes),
        home_position_m=_xyz(r, "home_position_m"),
        pick_feed_s=r.float("pick_feed_s", default=0.0, min=0.0),
    )


def _parse_human(r: _Reader) -> HumanConfig:
    r.unknown_keys({"areas", "transitions", "walk_speed_mps", "goal_sigma_m",
                    "path_midpoint_sigma_m", "jitter_m", "start_area", "keep_out_m",
                    "detour_m"})
    areas = []
    for a in r.subs("areas"):
        a.unknown_keys({"name", "position_m", "dwell_s", "shared", "button"})
        dwell = a.floats("dwell_s", length=2)
        if not (0 <= dwell[0] <= dwell[1]):
            raise a.fail("dwell_s", f"expected [min, max] with 0 <= min <= max, got {list(dwell)}")
        name = a.str("name")
        areas.append(AreaConfig(name=name, position_m=_xyz(a, "position_m"), dwell_s=dwell,
                                shared=a.bool("shared"),
                                button=a.str("button", default=f"op:{name}")))
    n = len(areas)
    tr = r.table.get("transitions", "uniform-other")
    if isinstance(tr, str):
        if tr == "uniform-other":
            if n < 2:
                raise r.fail("transitions", "'uniform-other' needs at least two areas")
            mat = (np.ones((n, n)) - np.eye(n)) / (n - 1)
        elif tr == "uniform":
            mat = np.full((n, n), 1.0 / n)
        else:
            raise r.fail("transitions", f"expected 'uniform', 'uniform-other' or a {n}x{n} matrix")
    else:
        try:
            mat = np.array(tr, dtype=float)
        except (TypeError, ValueError) as e:
            raise r.fail("transitions", f"expected a {n}x{n} matrix of numbers") from e
        if mat.shape != (n, n):
            raise r.fail("transitions", f"expected a {n}x{n} matrix, got shape {mat.shape}")
        if (mat < 0).any() or not np.allclose(mat.sum(axis=1), 1.0, atol=1e-6):
            raise r.fail("transitions", "each row must be non-negative and sum to 1")
    return HumanConfig(
        areas=tuple(areas),
        transitions=mat,
        walk_speed_mps=r.float("walk_speed_mps", min=0.0, strict_min=True),
        goal_sigma_m=r.float("goal_sigma_m", min=0.0),
        path_midpoint_sigma_m=r.float("path_midpoint_sigma_m", min=0.0),
        jitter_m=r.float("jitter_m", default=0.0, min=0.0),
        start_area=_check_index(r, "start_area", r.int("start_area", default=0, min=0), n),
        keep_out_m=r.float("keep_out_m", default=0.0, min=0.0),
        detour_m=tuple(r.floats("detour_m", length=2)) if "detour_m" in r.table else None,
    )


def _check_index(r: _Reader, name: str, value: int, n: int) -> int:
    if value >= n:
        raise r.fail(name, f"expected an index below {n}, got {value}")
    return value


def _parse_safety(r: _Reader) -> SafetyConfig:
    r.unknown_keys({"kind", "levels", "thresholds_m", "inflation", "distance", "d_stop_m",
                    "d_full_m", "reaction_time_s", "ramp_up_s"})
    kind = r.str("kind", choices=("staircase", "ssm"))
    common = dict(
        inflation=r.float("inflation", default=1.0, min=0.0, strict_min=True),
        distance=r.str("distance", default="3d", choices=("3d", "planar")),
        ramp_up_s=r.float("ramp_up_s", default=0.0, min=0.0),
    )
    if kind == "staircase":
        levels = r.floats("levels", increasing=True)
        if len(levels) < 2 or not all(0.0 <= v <= 1.0 for v in levels):
            raise r.fail("levels", "expected at least two increasing values in [0, 1]")
        th = r.floats("thresholds_m", increasing=True)
        if len(th) != len(levels) - 1:
            raise r.fail("thresholds_m",
                         f"expected {len(levels) - 1} thresholds for {len(levels)} levels, "
                         f"got {len(th)}")
        if th[0] <= 0:
            raise r.fail("thresholds_m", "thresholds must be positive")
        return SafetyConfig(kind=kind, levels=levels, thresholds_m=th, **common)
    d_stop = r.float("d_stop_m", min=0.0)
    d_full = r.float("d_full_m", min=0.0)
    if d_full <= d_stop:
        raise r.fail("d_full_m", f"must be greater than d_stop_m ({d_stop})")
    return SafetyConfig(kind=kind, d_stop_m=d_stop, d_full_m=d_full,
                        reaction_time_s=r.float("reaction_time_s", default=0.3, min=0.0), **common)


def _parse_learning(r: _Reader) -> LearningConfig:
    r.unknown_keys({"horizon_s", "mc_horizon_s", "hidden_layers", "hidden_width", "max_epochs",
                    "batch_size", "learning_rate", "patience", "seed", "ensemble", "split",
                    "layer_grid", "ema_decay", "features", "target"})
    d = LearningConfig()
    return LearningConfig(
        horizon_s=r.float("horizon_s", default=d.horizon_s, min=0.0, strict_min=True),
        mc_horizon_s=r.float("mc_horizon_s", default=d.mc_horizon_s, min=0.0, strict_min=True),
        hidden_layers=r.int("hidden_layers", default=d.hidden_layers, min=1),
        hidden_width=r.int("hidden_width", default=d.hidden_width, min=1),
        max_epochs=r.int("max_epochs", default=d.max_epochs, min=1),
        batch_size=r.int("batch_size", default=d.batch_size, min=1),
        learning_rate=r.float("learning_rate", default=d.learning_rate, min=0.0, strict_min=True),
        patience=r.int("patience", default=d.patience, min=1),
        seed=r.int("seed", default=d.seed, min=0),
        ensemble=r.int("ensemble", default=d.ensemble, min=1),
        split=r.str("split", default=d.split, choices=TRAIN_SPLITS),
        layer_grid=r.ints("layer_grid", default=list(d.layer_grid), min=1, distinct=True),
        ema_decay=r.float("ema_decay", default=d.ema_decay, min=0.0, max=1.0, strict_max=True),
        features=r.str("features", default=d.features, choices=FEATURE_SET_NAMES + (AUTO,)),
        target=r.str("target", default=d.target, choices=TARGET_NAMES + (AUTO,)),
    )


# policies a cell can run (the oracle needs the simulated future: evaluation only)
CELL_POLICIES = ("random", "round-robin", "reactive", "nearest-reactive", "greedy",
                 "greedy-anchored", "monte-carlo",
                 "monte-carlo-fresh", "monte-carlo-ops")


def _parse_scheduler(r: _Reader) -> SchedulerConfig:
    r.unknown_keys({"policy", "mc_budget_s", "mc_discount", "mc_max_depth", "stale_human_s"})
    d = SchedulerConfig()
    return SchedulerConfig(
        policy=r.str("policy", default=d.policy, choices=CELL_POLICIES),
        mc_budget_s=r.float("mc_budget_s", default=d.mc_budget_s, min=0.0, strict_min=True),
        mc_discount=r.float("mc_discount", default=d.mc_discount, min=0.0, max=1.0),
        mc_max_depth=r.int("mc_max_depth", default=d.mc_max_depth, min=1),
        stale_human_s=r.float("stale_human_s", default=d.stale_human_s, min=0.0, strict_min=True),
    )


def parse_config(data: dict, source: str) -> CellConfig:
    """Validate a parsed TOML document into a :class:`CellConfig`."""
    root = _Reader(source, data)
    root.unknown_keys({"cell", "robot", "human", "safety", "learning", "scheduler"})
    cell = root.sub("cell")
    cell.unknown_keys({"name", "dt_s", "variant", "tasks_per_run", "box_replace_s",
                       "description"})
    return CellConfig(
        name=cell.str("name"),
        source=source,
        dt_s=cell.float("dt_s", default=0.1, min=0.0, max=1.0, strict_min=True),
        variant=cell.int("variant", default=1, choices=(1, 2)),
        tasks_per_run=cell.int("tasks_per_run", default=40, min=1),
        box_replace_s=cell.float("box_replace_s", default=0.0, min=0.0),
        description=cell.str("description", default=""),
        robot=_parse_robot(root.sub("robot")),
        human=_parse_human(root.sub("human")),
        safety=_parse_safety(root.sub("safety")),
        learning=_parse_learning(root.sub("learning", required=False)),
        scheduler=_parse_scheduler(root.sub("scheduler", required=False)),
    )


def read_toml(path: str | Path,
              error: Callable[[str, str, str], Exception] = ConfigError) -> dict[str, Any]:
    """:func:`drivers.tomlfile.read_toml` with the cell file's error by default."""
    return _read_toml(path, error)


def load_config(path: str | Path) -> CellConfig:
    """Load and validate a cell configuration file."""
    return parse_config(read_toml(path), str(Path(path)))


def scenario_names() -> list[str]:
    files = resources.files(SCENARIO_PACKAGE)
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".toml"))


class UnknownScenario(ConfigError):
    """A scenario name that is neither packaged nor a file; the message is one sentence."""

    def __init__(self, name: str) -> None:
        self.source, self.key = name, "(scenario)"
        ValueError.__init__(
            self, f"{name!r} is not a packaged scenario (packaged: "
            f"{', '.join(scenario_names())}); give the path of the cell's TOML file instead")


def scenario_path(name: str) -> Path:
    p = resources.files(SCENARIO_PACKAGE) / f"{name}.toml"
    if not p.is_file():
        raise UnknownScenario(name)
    return Path(str(p))


def cell_origin(cfg: CellConfig) -> dict[str, Any] | None:
    """Where ``cfg`` was loaded from, for a dataset's meta: ``{"name", "packaged", "path",
    "sha256"}`` (``path`` absolute; ``sha256`` of the file's bytes, so that a file changed
    after the recording is noticed), or None for a configuration not read from a file.
    ``packaged`` is True for a scenario of this package. Changes made in memory (another
    variant, the simulated world's safety function) are not part of the file. A generated
    cell (source ``gen:<seed>``, :mod:`runtime.cellgen`) has that as its ``path``: it is drawn
    again from the seed."""
    if cfg.source.startswith(GENERATED_PREFIX):
        return {"name": cfg.name, "packaged": False, "path": cfg.source,
                "sha256": hashlib.sha256(_generated_text(cfg.source).encode()).hexdigest()}
    path = Path(cfg.source).resolve()
    try:
        data = path.read_bytes()
    except OSError:
        return None
    packaged = cfg.name in scenario_names() and scenario_path(cfg.name).resolve() == path
    return {"name": cfg.name, "packaged": packaged, "path": str(path),
            "sha256": hashlib.sha256(data).hexdigest()}


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


GENERATED_PREFIX = "gen:"  # runtime.cellgen: a cell drawn from a seed, "gen:<seed>"


def _generated_text(name: str) -> str:
    """A generated cell's TOML text (runtime.cellgen), drawn from the seed in its name."""
    from runtime.cellgen.draw import generated_cell_text

    try:
        return generated_cell_text(name)
    except ValueError as e:
        raise ConfigError(name, "(scenario)", str(e)) from None


def load_scenario(name_or_path: str | Path) -> CellConfig:
    """Load a packaged scenario by name (``paper-real``), a generated cell (``gen:<seed>``,
    :mod:`runtime.cellgen`) or a TOML file by path."""
    s = str(name_or_path)
    if s.startswith(GENERATED_PREFIX):
        return parse_config(tomllib.loads(_generated_text(s)), s)
    if s.endswith(".toml") or "/" in s:
        return load_config(s)
    return load_config(scenario_path(s))
