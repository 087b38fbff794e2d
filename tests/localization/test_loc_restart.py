"""Restarted loop-closure registration: a guess that converges to a neighbouring minimum,
where part of the scan matches, is retried from starts around it, and the registration
that matches the most of the scan wins."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from localization import LocalizerConfig
from localization.errors import LocalizationConfigError
from localization.loop_closure import KeyframeStore, LoopClosureParams, icp_se2


def _box(cx: float, s: float = 0.3, n: int = 30) -> np.ndarray:
    t = np.linspace(-s / 2, s / 2, n)
    return np.concatenate(
        [
            np.c_[cx + t, np.full(n, -s / 2)],
            np.c_[cx + t, np.full(n, s / 2)],
            np.c_[np.full(n, cx - s / 2), t],
            np.c_[np.full(n, cx + s / 2), t],
        ]
    )


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """Target: two identical boxes 1 m apart and a wall behind them; source: the first box
    and the wall, as seen from the target's own frame (the true relative pose is 0)."""
    wall = np.c_[np.linspace(-1.5, 0.6, 120), np.full(120, 1.2)]
    target = np.concatenate([_box(0.0), _box(1.0), wall])
    source = np.concatenate([_box(0.0), wall])
    flat = np.zeros((1, 1))
    return np.c_[source, flat.repeat(len(source), 0)], np.c_[target, flat.repeat(len(target), 0)]


def _store(**kw: Any) -> KeyframeStore:
    source, target = _scene()
    params = LoopClosureParams(keyframe_voxel=0.02, min_points=50)
    store = KeyframeStore(replace(params, **kw))
    store.add(0, target, 1.0)
    store.add(1, source, 1.0)
    return store


def test_a_guess_half_a_metre_off_converges_to_the_neighbouring_box() -> None:
    source, target = _scene()
    # the premise of the restart: from 0.5 m the box locks between the two target boxes and
    # only part of the wall matches, yet the fit is tight enough to pass the rmse test
    r = icp_se2(source, target, (0.5, 0.0, 0.0))
    assert r.pose[0] > 0.2 and 0.6 <= r.fitness < 0.9 and r.rmse < 0.05, r
    assert icp_se2(source, target, (0.2, 0.0, 0.0)).fitness == 1.0


def test_a_restart_replaces_a_partial_fit_with_the_full_one() -> None:
    off = _store().verify(0, 1, (0.5, 0.0, 0.0))
    on = _store(restart_below=0.95).verify(0, 1, (0.5, 0.0, 0.0))
    assert off.accepted and on.accepted  # both pass every threshold: only the fit differs
    assert off.icp is not None and on.icp is not None
    assert abs(off.measured[0]) > 0.2 and off.icp.fitness < 0.8
    assert np.abs(on.measured).max() < 0.03 and on.icp.fitness == 1.0


def test_a_restart_keeps_the_guess_result_unless_it_fits_clearly_better() -> None:
    guess = (0.5, 0.0, 0.0)
    off = _store().verify(0, 1, guess)
    # a margin no fitness can beat: every restart is tried and none replaces the result
    strict = _store(restart_below=0.95, restart_margin=1.0).verify(0, 1, guess)
    np.testing.assert_array_equal(strict.measured, off.measured)
    # a fit at or above restart_below is never retried
    high = _store(restart_below=0.5).verify(0, 1, guess)
    np.testing.assert_array_equal(high.measured, off.measured)
    # restarts that reach no better fit than the guess's (the truth is 1.5 m away): kept
    far = (1.5, 0.0, 0.0)
    np.testing.assert_array_equal(
        _store(restart_below=0.95, restart_xy=0.05, restart_theta=0.01).verify(0, 1, far).measured,
        _store().verify(0, 1, far).measured,
    )


def test_a_restarted_fit_still_meets_the_correction_bound() -> None:
    # the restart's fit is 0.5 m from the guess, over a 0.3 m bound: turned away, not
    # replaced by the guess's own poorer fit
    v = _store(restart_below=0.95, max_correction_m=0.3).verify(0, 1, (0.5, 0.0, 0.0))
    assert not v.accepted and v.reason == "ICP moved too far from the guess"


@pytest.mark.parametrize(
    "kw",
    [
        {"restart_below": 1.5},
        {"restart_below": -0.1},
        {"restart_xy": 0.0},
        {"restart_theta": float("nan")},
        {"restart_margin": 0.0},
        {"restart_margin": 1.5},
    ],
)
def test_bad_restart_settings_raise(kw: dict[str, Any]) -> None:
    with pytest.raises(LocalizationConfigError):
        replace(LoopClosureParams(), **kw)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(loop=kw)
