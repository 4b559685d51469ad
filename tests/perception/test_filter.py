"""The constant-velocity Kalman filter: documented latency, no lag when walking, restarts."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.perception.filter import (
    DOCUMENTED_NOISE_RATIO,
    DOCUMENTED_RAMP_SETTLE_S,
    DOCUMENTED_STEP_DELAY_S,
    ConstantVelocityKalman,
    KalmanConfig,
    latency_report,
)


def test_documented_latency_is_what_the_filter_does() -> None:
    rep = latency_report()
    assert rep["step_delay_s"] == pytest.approx(DOCUMENTED_STEP_DELAY_S, abs=0.002)
    assert rep["ramp_settle_s"] == pytest.approx(DOCUMENTED_RAMP_SETTLE_S, abs=0.034)
    assert rep["noise_ratio"] == pytest.approx(DOCUMENTED_NOISE_RATIO, abs=0.03)
    # more smoothing costs more delay
    slow = latency_report(KalmanConfig(accel_std_mps2=0.5))
    assert slow["step_delay_s"] > rep["step_delay_s"] and slow["noise_ratio"] < rep["noise_ratio"]


def test_constant_walk_has_no_steady_state_lag_and_survives_a_dropped_frame() -> None:
    f = ConstantVelocityKalman()
    v = np.array([0.8, -0.4, 0.0])
    for k in range(60):
        if k == 40:
            continue  # a dropped frame: a longer prediction, not a wrong one
        t = k / 30
        p, restarted = f.update(t, np.array([0.2, 1.0, 0.25]) + v * t)
        assert restarted == (k == 0)
    assert np.linalg.norm(p - (np.array([0.2, 1.0, 0.25]) + v * t)) < 1e-3
    assert np.allclose(f.velocity, v, atol=1e-2)


def test_jump_to_another_person_restarts_instead_of_averaging() -> None:
    f = ConstantVelocityKalman()
    for k in range(10):
        f.update(k / 30, np.array([0.2, 1.0, 0.25]))
    p, restarted = f.update(10 / 30, np.array([0.2, -1.0, 0.25]))  # 2 m in 33 ms
    assert restarted and np.allclose(p, [0.2, -1.0, 0.25])
    assert f.restarts == 2
    # a small step is filtered, not restarted
    p, restarted = f.update(11 / 30, np.array([0.2, -0.9, 0.25]))
    assert not restarted and -1.0 < p[1] < -0.9


def test_long_gap_restarts_and_old_measurements_are_refused() -> None:
    f = ConstantVelocityKalman(KalmanConfig(reset_after_s=0.5))
    f.update(0.0, np.zeros(3))
    _, restarted = f.update(1.0, np.array([0.1, 0.0, 0.0]))
    assert restarted
    with pytest.raises(ValueError, match="older"):
        f.update(0.5, np.zeros(3))
