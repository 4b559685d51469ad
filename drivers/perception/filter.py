"""Temporal filter of the 3D centroid: a constant-velocity Kalman filter, and what it costs.

State ``[p, v]`` (position and velocity, 3D, robot base frame), white-acceleration process
noise ``accel_std_mps2``, measurement noise ``meas_std_m / sqrt(confidence)``; it runs on the
frames' own timestamps, so a dropped frame is a longer prediction, not a wrong one.

**Latency cost** (defaults, 30 Hz, computed by :func:`latency_report`, checked by the tests):

- a person walking at constant speed is followed with **no steady-state lag** (the model has a
  velocity); after a start from rest at 1 m/s the error stays below 1 cm from
  :data:`DOCUMENTED_RAMP_SETTLE_S` = 0.33 s on (before that it peaks at 3.6 cm);
- the 50 % point of a sudden 0.3 m displacement comes :data:`DOCUMENTED_STEP_DELAY_S` = 31 ms
  after the raw measurement's: about one frame of added delay at 30 Hz;
- in exchange the per-frame noise of a still person is reduced to ~55 % (``noise_ratio``).
  With ``filter=None`` in the tracker there is no added delay and no smoothing.

**Track switches.** A measurement farther from the prediction than a person could move
(``max_speed_mps * dt + gate_extra_m``) restarts the filter at the measurement instead of
pulling the estimate through the space between two people (or between a person and a wrong
detection). So does a gap longer than ``reset_after_s`` without measurements. ``update``
reports whether it restarted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DOCUMENTED_STEP_DELAY_S = 0.031
DOCUMENTED_RAMP_SETTLE_S = 0.333
DOCUMENTED_NOISE_RATIO = 0.55


@dataclass(frozen=True)
class KalmanConfig:
    accel_std_mps2: float = 2.0
    meas_std_m: float = 0.02
    max_speed_mps: float = 2.5  # fast walking; faster apparent motion is another track
    gate_extra_m: float = 0.25
    reset_after_s: float = 0.5
    init_speed_std_mps: float = 1.0


class ConstantVelocityKalman:
    """3D constant-velocity Kalman filter with track restarts (see the module docstring)."""

    def __init__(self, cfg: KalmanConfig | None = None) -> None:
        self.cfg = cfg or KalmanConfig()
        self.x: np.ndarray | None = None  # (6,)
        self.P: np.ndarray | None = None  # (6, 6)
        self.t_s: float | None = None
        self.restarts = 0

    @property
    def position(self) -> np.ndarray | None:
        return None if self.x is None else self.x[:3].copy()

    @property
    def velocity(self) -> np.ndarray | None:
        return None if self.x is None else self.x[3:].copy()

    def reset(self) -> None:
        self.x = self.P = self.t_s = None

    def _start(self, t_s: float, z: np.ndarray, r: float) -> None:
        self.x = np.concatenate([z, np.zeros(3)])
        self.P = np.diag([r] * 3 + [self.cfg.init_speed_std_mps**2] * 3)
        self.t_s = t_s
        self.restarts += 1

    def _predict(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        assert self.x is not None and self.P is not None
        F = np.eye(6)
        F[:3, 3:] = dt * np.eye(3)
        q = self.cfg.accel_std_mps2**2
        Q = np.zeros((6, 6))
        Q[:3, :3] = q * dt**4 / 4 * np.eye(3)
        Q[:3, 3:] = Q[3:, :3] = q * dt**3 / 2 * np.eye(3)
        Q[3:, 3:] = q * dt**2 * np.eye(3)
        return F @ self.x, F @ self.P @ F.T + Q

    def predict(self, t_s: float) -> np.ndarray | None:
        """Position predicted at ``t_s`` (does not change the state)."""
        if self.x is None or self.t_s is None:
            return None
        x, _ = self._predict(max(0.0, t_s - self.t_s))
        return x[:3]

    def update(self, t_s: float, z: np.ndarray, confidence: float = 1.0) -> tuple[np.ndarray, bool]:
        """Fuse measurement ``z`` (3,) taken at ``t_s``; returns (filtered position, restarted)."""
        z = np.asarray(z, dtype=float)
        r = self.cfg.meas_std_m**2 / max(confidence, 0.05)
        if self.x is None or self.t_s is None:
            self._start(t_s, z, r)
            return z.copy(), True
        dt = t_s - self.t_s
        if dt < 0:
            raise ValueError(f"measurement at {t_s} s is older than the filter ({self.t_s} s)")
        if dt > self.cfg.reset_after_s:
            self._start(t_s, z, r)
            return z.copy(), True
        x, P = self._predict(dt)
        if np.linalg.norm(z - x[:3]) > self.cfg.max_speed_mps * dt + self.cfg.gate_extra_m:
            self._start(t_s, z, r)
            return z.copy(), True
        Hm = np.zeros((3, 6))
        Hm[:, :3] = np.eye(3)
        S = P[:3, :3] + r * np.eye(3)
        K = P[:, :3] @ np.linalg.inv(S)
        self.x = x + K @ (z - x[:3])
        self.P = (np.eye(6) - K @ Hm) @ P
        self.t_s = t_s
        return self.x[:3].copy(), False


def latency_report(cfg: KalmanConfig | None = None, rate_hz: float = 30.0) -> dict[str, float]:
    """What the filter costs and buys, on synthetic inputs at ``rate_hz``:

    - ``step_delay_s``: delay of the 50 % crossing of a 0.3 m step, relative to the raw signal
      (linear interpolation between frames);
    - ``ramp_settle_s``: time after a start from rest at 1 m/s until the error stays < 1 cm,
      and ``ramp_peak_error_m`` the largest error meanwhile;
    - ``noise_ratio``: std of the output / std of the input for a still person measured with
      white noise of ``meas_std_m`` (seeded).
    """
    cfg = cfg or KalmanConfig()
    dt = 1.0 / rate_hz
    n = int(3.0 * rate_hz)
    t_step = 1.0
    f = ConstantVelocityKalman(cfg)
    ts = np.arange(n) * dt
    out = np.array([f.update(t, np.array([0.3 if t >= t_step - 1e-9 else 0.0, 0, 0]))[0][0]
                    for t in ts])  # fmt: skip
    k = int(np.argmax(out >= 0.15))
    t50 = ts[k - 1] + (0.15 - out[k - 1]) / (out[k] - out[k - 1]) * dt
    # the raw signal crosses 50 % halfway between the last 0 and the first 0.3 sample
    step_delay = t50 - (t_step - dt / 2)
    f = ConstantVelocityKalman(cfg)
    settle = peak = 0.0
    for t in ts:
        truth = max(0.0, t - 1.0)
        p = f.update(t, np.array([truth, 0.0, 0.0]))[0][0]
        peak = max(peak, abs(p - truth))
        if t > 1.0 and abs(p - truth) > 0.01:
            settle = t - 1.0 + dt
    rng = np.random.default_rng(0)
    f = ConstantVelocityKalman(cfg)
    zs = rng.normal(0.0, cfg.meas_std_m, (int(20 * rate_hz), 3))
    outs = np.array([f.update(i * dt, z)[0] for i, z in enumerate(zs)])[int(2 * rate_hz):]
    ratio = float(outs.std() / zs[int(2 * rate_hz):].std())
    return {
        "step_delay_s": round(float(step_delay), 4),
        "ramp_settle_s": round(float(settle), 4),
        "ramp_peak_error_m": round(float(peak), 4),
        "noise_ratio": round(ratio, 3),
    }
