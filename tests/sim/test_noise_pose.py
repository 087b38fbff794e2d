"""The seed's biased odometer (NoisyPoseSensor) and Gaussian pose noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from semreg.errors import NoiseError
from semreg.geometry import se2_compose
from semreg.sim.actions import Action
from semreg.sim.noise import GaussianPoseNoise, NoisyPoseSensor


def _trunc_moments(mean: float, var: float, width: float) -> tuple[float, float]:
    s = math.sqrt(var)
    d = stats.truncnorm(-width, width, loc=mean, scale=s)
    return float(d.mean()), float(d.std())


def test_forward_bias_accumulates_over_steps() -> None:
    sensor = NoisyPoseSensor()
    rng = np.random.default_rng(0)
    n = 400
    step = Action.FORWARD.commanded_delta()
    pose = np.zeros(3)
    for _ in range(n):
        pose = se2_compose(pose, sensor.report(step, Action.FORWARD, rng))
    mu, sd = _trunc_moments(0.025, 1e-6, 2.0)
    expected = n * (0.25 + mu)
    assert abs(pose[0] - expected) < 5 * sd * math.sqrt(n)
    # A straight motion stays straight: sign(0) = 0 adds no rotation or lateral noise.
    assert pose[1] == 0.0 and pose[2] == 0.0
    # The drift is real: ten per cent of the distance travelled.
    assert pose[0] - n * 0.25 > 0.09 * n * 0.25


@pytest.mark.parametrize("action", [Action.LEFT, Action.RIGHT])
def test_rotation_bias_is_signed_by_the_turn(action: Action) -> None:
    sensor = NoisyPoseSensor()
    rng = np.random.default_rng(1)
    n = 300
    true = action.commanded_delta()
    total = sum(sensor.report(true, action, rng)[2] for _ in range(n))
    mu, sd = _trunc_moments(0.0157, 1e-6, 2.0)
    sign = 1.0 if action is Action.LEFT else -1.0
    expected = n * (true[2] + sign * mu)
    assert abs(total - expected) < 5 * sd * math.sqrt(n)


def test_noise_within_two_sigma_and_direction_kept() -> None:
    sensor = NoisyPoseSensor()
    rng = np.random.default_rng(2)
    true = np.array([0.2, -0.1, -0.05])
    rho, phi = math.hypot(true[0], true[1]), math.atan2(true[1], true[0])
    for _ in range(2000):
        r = sensor.report(true, "forward", rng)
        rr = math.hypot(r[0], r[1])
        assert abs(math.atan2(r[1], r[0]) - phi) < 1e-12
        assert abs((rr - rho) - 0.025) <= 2 * 1e-3 + 1e-12
        # rotation noise signed by the (negative) executed rotation
        assert abs((true[2] - r[2]) - 0.0157) <= 2 * 1e-3 + 1e-12


def test_zero_motion_reported_exactly_and_multiplier_zero() -> None:
    rng = np.random.default_rng(3)
    np.testing.assert_array_equal(NoisyPoseSensor().report(np.zeros(3), "left", rng), 0.0)
    quiet = NoisyPoseSensor(noise_multiplier=0.0)
    true = np.array([0.23, 0.01, 0.02])
    np.testing.assert_allclose(quiet.report(true, "forward", rng), true, atol=1e-15)


def test_pose_sensor_deterministic() -> None:
    s = NoisyPoseSensor()
    d = np.array([0.25, 0.01, 0.003])
    a = s.report(d, "forward", np.random.default_rng(9))
    b = s.report(d, "forward", np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"forward_variance": -1e-6},
        {"rotation_variance": float("inf")},
        {"forward_mean": float("nan")},
        {"truncation_sigmas": -2.0},
        {"noise_multiplier": -0.5},
    ],
)
def test_pose_sensor_bad_parameters(kwargs: dict[str, float]) -> None:
    with pytest.raises(NoiseError):
        NoisyPoseSensor(**kwargs)


@pytest.mark.parametrize("sensor", [NoisyPoseSensor(), GaussianPoseNoise()])
def test_report_bad_inputs(sensor: NoisyPoseSensor | GaussianPoseNoise) -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(NoiseError):
        sensor.report(np.zeros(2), "forward", rng)
    with pytest.raises(NoiseError):
        sensor.report(np.array([0.1, np.nan, 0.0]), "forward", rng)
    with pytest.raises(NoiseError):
        sensor.report(np.zeros(3), "fly", rng)
    with pytest.raises(NoiseError):
        sensor.report(np.zeros(3), "forward", 7)  # type: ignore[arg-type]


def test_gaussian_pose_noise_statistics() -> None:
    g = GaussianPoseNoise(0.02, 0.005, 0.01)
    rng = np.random.default_rng(4)
    n = 20_000
    true = np.array([0.25, 0.0, 0.1])
    reports = np.stack([g.report(true, "forward", rng) for _ in range(n)])
    err = reports - true
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=5 * 0.02 / math.sqrt(n))
    np.testing.assert_allclose(err.std(axis=0), g.sigmas, rtol=5 / math.sqrt(2 * n))
    motions = np.stack([g.sample(Action.LEFT, rng) for _ in range(n)])
    np.testing.assert_allclose(
        motions.mean(axis=0), Action.LEFT.commanded_delta(), atol=5 * 0.02 / math.sqrt(n)
    )


def test_gaussian_pose_noise_bad_sigma() -> None:
    with pytest.raises(NoiseError):
        GaussianPoseNoise(sigma_x=-0.1)
    with pytest.raises(NoiseError):
        GaussianPoseNoise(sigma_theta=float("nan"))
