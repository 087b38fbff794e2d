"""Statistics and invariants of the LoCoBot actuation noise and the truncated-normal sampler.

Expected moments are computed independently from the habitat tables with scipy's truncnorm.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from semreg.errors import NoiseError
from semreg.sim.actions import Action
from semreg.sim.noise import (
    LOCOBOT_NOISE_TABLES,
    Controller,
    LoCoBotActuationNoise,
    Robot,
    truncated_normal,
)

N = 20_000


def _expected(
    mean: float, var: float, lower_abs: float | None
) -> tuple[float, float, float, float]:
    """(mean, std, lo, hi) of N(mean, var) truncated at ±3σ and optionally at lower_abs."""
    s = math.sqrt(var)
    lo, hi = mean - 3 * s, mean + 3 * s
    if lower_abs is not None:
        lo = max(lo, lower_abs)
    if s == 0:
        return mean, 0.0, mean, mean
    d = stats.truncnorm((lo - mean) / s, (hi - mean) / s, loc=mean, scale=s)
    return float(d.mean()), float(d.std()), lo, hi


def _component_expectations(
    controller: Controller, action: Action, k: float
) -> list[tuple[float, float, float, float]]:
    """Per delta component (dx, dy, dθ): expected mean, std and the bounds of the sample."""
    tables = LOCOBOT_NOISE_TABLES[Robot.LOCOBOT][controller]
    t = tables.linear if action is Action.FORWARD else tables.rotational
    step, turn = 0.25, math.radians(10.0)
    fwd = action is Action.FORWARD
    m_par = _expected(t.translation_mean[0], t.translation_var[0], -0.95 * step if fwd else None)
    m_perp = _expected(t.translation_mean[1], t.translation_var[1], None)
    m_rot = _expected(t.rotation_mean, t.rotation_var, None if fwd else -0.95 * turn)
    cmd_x = step if fwd else 0.0
    cmd_t = {Action.FORWARD: 0.0, Action.LEFT: turn, Action.RIGHT: -turn}[action]
    s_r = -1.0 if action is Action.RIGHT else 1.0
    dx = (cmd_x + k * m_par[0], k * m_par[1], cmd_x + k * m_par[2], cmd_x + k * m_par[3])
    # habitat's perpendicular axis points right: dy = -n_perp.
    dy = (-k * m_perp[0], k * m_perp[1], -k * m_perp[3], -k * m_perp[2])
    r_lo, r_hi = sorted((cmd_t + s_r * k * m_rot[2], cmd_t + s_r * k * m_rot[3]))
    dt = (cmd_t + s_r * k * m_rot[0], k * m_rot[1], r_lo, r_hi)
    return [dx, dy, dt]


@pytest.mark.parametrize("controller", list(Controller))
@pytest.mark.parametrize("action", list(Action))
def test_sample_moments_and_truncation_match_tables(controller: Controller, action: Action) -> None:
    model = LoCoBotActuationNoise("locobot", controller, 1.0)
    rng = np.random.default_rng(1234)
    samples = model.sample_batch(action, N, rng)
    assert samples.shape == (N, 3)
    for c, (mean, std, lo, hi) in enumerate(_component_expectations(controller, action, 1.0)):
        x = samples[:, c]
        tol_mean = 5.0 * std / math.sqrt(N) + 1e-12
        assert abs(x.mean() - mean) < tol_mean, (c, x.mean(), mean)
        assert abs(x.std() - std) < 5.0 * std / math.sqrt(2 * N) + 1e-12, (c, x.std(), std)
        assert x.min() >= lo - 1e-12 and x.max() <= hi + 1e-12, (c, x.min(), x.max(), lo, hi)


def test_ilqr_turn_truncation_is_active() -> None:
    """With ILQR, −0.95·10° is tighter than −3σ: no turn ever goes the wrong way."""
    model = LoCoBotActuationNoise(controller="ilqr")
    turn = math.radians(10.0)
    left = model.sample_batch(Action.LEFT, N, np.random.default_rng(3))[:, 2]
    right = model.sample_batch(Action.RIGHT, N, np.random.default_rng(3))[:, 2]
    t = LOCOBOT_NOISE_TABLES[Robot.LOCOBOT][Controller.ILQR].rotational
    assert t.rotation_mean - 3 * math.sqrt(t.rotation_var) < -0.95 * turn
    assert left.min() >= turn - 0.95 * turn - 1e-12
    assert right.max() <= -turn + 0.95 * turn + 1e-12
    assert left.min() < 0.2 * turn  # the bound is actually reached closely


def test_left_and_right_turns_mirror_rotation_only() -> None:
    model = LoCoBotActuationNoise(controller="proportional")
    left = model.sample_batch("left", 500, np.random.default_rng(7))
    right = model.sample_batch("right", 500, np.random.default_rng(7))
    turn = math.radians(10.0)
    np.testing.assert_allclose(left[:, 2] - turn, -(right[:, 2] + turn), atol=1e-12)
    np.testing.assert_array_equal(left[:, :2], right[:, :2])


def test_forward_drifts_as_habitat_signs_it() -> None:
    """ILQR forward: overshoots, drifts right (−y), turns left (+θ) on average."""
    s = LoCoBotActuationNoise().sample_batch(Action.FORWARD, N, np.random.default_rng(0))
    assert s[:, 0].mean() > 0.25
    assert s[:, 1].mean() < 0
    assert s[:, 2].mean() > 0


def test_multiplier_scales_noise_exactly() -> None:
    a = Action.FORWARD
    cmd = a.commanded_delta()
    one = LoCoBotActuationNoise(noise_multiplier=1.0).sample_batch(a, 100, np.random.default_rng(5))
    two = LoCoBotActuationNoise(noise_multiplier=2.5).sample_batch(a, 100, np.random.default_rng(5))
    zero = LoCoBotActuationNoise(noise_multiplier=0.0).sample_batch(
        a, 100, np.random.default_rng(5)
    )
    np.testing.assert_allclose(two - cmd, 2.5 * (one - cmd), atol=1e-12)
    np.testing.assert_array_equal(zero, np.broadcast_to(cmd, zero.shape))


def test_deterministic_and_single_sample_shape() -> None:
    m = LoCoBotActuationNoise(controller="movebase")
    a = m.sample(Action.LEFT, np.random.default_rng(42))
    b = m.sample("LEFT", np.random.default_rng(42))
    assert a.shape == (3,) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    c = m.sample(Action.LEFT, np.random.default_rng(43))
    assert not np.array_equal(a, c)


def test_zero_variance_entry_gives_its_mean() -> None:
    """Movebase turns list variance 0.0 for the parallel translation: always its mean."""
    m = LoCoBotActuationNoise(controller="movebase")
    s = m.sample_batch(Action.RIGHT, 200, np.random.default_rng(0))
    mean = LOCOBOT_NOISE_TABLES[Robot.LOCOBOT][Controller.MOVEBASE].rotational.translation_mean[0]
    np.testing.assert_allclose(s[:, 0], mean)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"controller": "pid"},
        {"robot": "turtlebot"},
        {"noise_multiplier": -1.0},
        {"noise_multiplier": float("nan")},
        {"noise_multiplier": "1"},
    ],
)
def test_bad_parameters_raise(kwargs: dict[str, object]) -> None:
    with pytest.raises(NoiseError):
        LoCoBotActuationNoise(**kwargs)  # type: ignore[arg-type]


def test_unknown_controller_message_names_choices() -> None:
    with pytest.raises(NoiseError, match=r"ilqr.*proportional.*movebase"):
        LoCoBotActuationNoise(controller="pid")


def test_bad_call_arguments_raise() -> None:
    m = LoCoBotActuationNoise()
    with pytest.raises(NoiseError):
        m.sample("jump", np.random.default_rng(0))
    with pytest.raises(NoiseError):
        m.sample(Action.FORWARD, 0)  # type: ignore[arg-type]
    with pytest.raises(NoiseError):
        m.sample_batch(Action.FORWARD, 0, np.random.default_rng(0))


def test_case_insensitive_names() -> None:
    m = LoCoBotActuationNoise("LoCoBot-Lite", "ILQR")
    assert m.robot is Robot.LOCOBOT_LITE and m.controller is Controller.ILQR


def test_truncated_normal_matches_scipy() -> None:
    rng = np.random.default_rng(11)
    mean, std, lo, hi = 0.3, 2.0, -1.0, 4.5
    x = truncated_normal(rng, mean, std, lo, hi, size=(N,))
    assert x.min() >= lo and x.max() <= hi
    d = stats.truncnorm((lo - mean) / std, (hi - mean) / std, loc=mean, scale=std)
    assert stats.kstest(x, d.cdf).pvalue > 1e-3
    assert abs(x.mean() - d.mean()) < 5 * d.std() / math.sqrt(N)
