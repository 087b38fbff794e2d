"""UKF baseline: angle handling across ±π and fusion of prior and ICP."""

from __future__ import annotations

import math

import numpy as np
import pytest

from localization.errors import PoseError
from localization.filter import UkfFilter
from localization.geometry import se2_between, se2_compose, wrap_angle

PRIOR = np.diag([0.05**2, 0.05**2, 0.03**2])
MEAS = np.diag([0.01**2, 0.01**2, 0.005**2])


def test_exact_relative_measurements_track_a_circle_through_pi() -> None:
    # start facing almost -x so the heading crosses ±π repeatedly
    truth = [np.array([0.0, 0.0, math.pi - 0.05])]
    step = np.array([0.2, 0.0, 0.1])
    for _ in range(120):
        truth.append(se2_compose(truth[-1], step))
    f = UkfFilter(truth[0])
    rng = np.random.default_rng(0)
    for k in range(1, len(truth)):
        u = step + np.array([0.03, -0.02, 0.02])  # biased prior
        f.predict(u, PRIOR)
        z = se2_between(truth[k - 1], truth[k]) + rng.normal(0, [0.002, 0.002, 0.001])
        f.update_relative(z, MEAS)
        assert -math.pi < f.pose[2] <= math.pi
    err = se2_between(truth[-1], f.pose)
    assert math.hypot(err[0], err[1]) < 0.3
    # fusion leaves ~ bias·σ_z²/(σ_u² + σ_z²) ≈ 5e-4 rad per step of the prior's bias
    assert abs(wrap_angle(err[2])) < 0.1
    # without updates the bias accumulates far more
    g = UkfFilter(truth[0])
    for _ in range(1, len(truth)):
        g.predict(step + np.array([0.03, -0.02, 0.02]), PRIOR)
    err_g = se2_between(truth[-1], g.pose)
    assert math.hypot(err_g[0], err_g[1]) > 3 * math.hypot(err[0], err[1])


def test_covariance_grows_on_predict_and_shrinks_on_update() -> None:
    f = UkfFilter((1.0, 2.0, 3.1))
    c0 = np.trace(f.covariance)
    f.predict((0.25, 0.0, 0.0), PRIOR)
    c1 = np.trace(f.covariance)
    f.update_relative((0.25, 0.0, 0.0), MEAS)
    c2 = np.trace(f.covariance)
    assert c0 < c1 and c2 < c1
    assert np.all(np.linalg.eigvalsh(f.covariance) > 0)


def test_bad_inputs_raise() -> None:
    f = UkfFilter()
    with pytest.raises(PoseError):
        f.predict((np.nan, 0.0, 0.0), PRIOR)
    with pytest.raises(PoseError):
        f.update_relative((0.0, 0.0, 0.0), np.zeros((3, 3)))
    np.testing.assert_allclose(f.pose, 0.0)
