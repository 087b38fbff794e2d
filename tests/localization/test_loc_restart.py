"""Restarted loop-closure registration: a guess that converges to a neighbouring minimum,
where part of the scan matches, is retried from starts around it, and the registration
that matches the most of the scan wins."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from localization import LocalizerConfig
from localization.errors import LocalizationConfigError
from localization.loop_closure import (
    IcpResult,
    KeyframeStore,
    LoopClosureParams,
    icp_se2,
    weak_direction,
)
from localization.planar import Scan2D, register_scans


def _box(cx: float, s: float = 0.3, n: int = 30) -> np.ndarray:
    return _box_normals(cx, s, n)[0]


def _box_normals(cx: float, s: float = 0.3, n: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """The four sides of a square box centred at (cx, 0): points (4n, 2), unit normals."""
    t = np.linspace(-s / 2, s / 2, n)
    points = np.concatenate(
        [
            np.c_[cx + t, np.full(n, -s / 2)],
            np.c_[cx + t, np.full(n, s / 2)],
            np.c_[np.full(n, cx - s / 2), t],
            np.c_[np.full(n, cx + s / 2), t],
        ]
    )
    normals = np.repeat(np.array([[0.0, -1.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]]), n, axis=0)
    return points, normals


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
    assert not v.accepted and v.reason == "ICP moved too far from the guess (restarted)"


@pytest.mark.parametrize(
    "kw",
    [
        {"restart_below": 1.5},
        {"restart_below": -0.1},
        {"restart_xy": 0.0},
        {"restart_theta": float("nan")},
        {"restart_margin": 0.0},
        {"restart_margin": 1.5},
        {"restart_below": float("nan")},
        {"restart_margin": float("nan")},
        {"restart_xy": float("inf")},
    ],
)
def test_bad_restart_settings_raise(kw: dict[str, Any]) -> None:
    with pytest.raises(LocalizationConfigError):
        replace(LoopClosureParams(), **kw)
    with pytest.raises(LocalizationConfigError):
        LocalizerConfig(loop=kw)


def test_a_bool_is_not_a_restart_fraction() -> None:
    with pytest.raises(LocalizationConfigError):
        replace(LoopClosureParams(), restart_below=True)


def _scan_store(**kw: Any) -> tuple[KeyframeStore, Scan2D, Scan2D]:
    """The two-box scene as planar scans (point-to-line verification, partial closures on)."""
    wall = np.c_[np.linspace(-1.5, 0.6, 120), np.full(120, 1.2)]
    wall_n = np.tile([0.0, -1.0], (120, 1))
    (b0, n0), (b1, n1) = _box_normals(0.0), _box_normals(1.0)
    tp, tn = np.concatenate([b0, b1, wall]), np.concatenate([n0, n1, wall_n])
    sp, sn = np.concatenate([b0, wall]), np.concatenate([n0, wall_n])
    target, source = Scan2D(tp, tn, np.full(len(tp), 1e4)), Scan2D(sp, sn, np.full(len(sp), 1e4))
    params = LoopClosureParams(keyframe_voxel=0.02, min_points=50, partial_ratio=0.05)
    store = KeyframeStore(replace(params, **kw))
    store.add(0, np.c_[tp, np.zeros(len(tp))], 1.0, target)
    store.add(1, np.c_[sp, np.zeros(len(sp))], 1.0, source)
    return store, source, target


def test_a_restarted_scan_registration_keeps_the_winning_fits_information() -> None:
    store, source, target = _scan_store()
    guess = (0.5, 0.0, 0.0)
    # from the guess the point-to-line fit matches the wall alone: too little, and the
    # information it has constrains one direction only
    _, info, frac, _ = register_scans(source, target, guess)
    assert frac < 0.6 and weak_direction(guess, info)[1] < 0.05
    off = store.verify(0, 1, guess)
    assert not off.accepted and off.reason.startswith("fitness")
    on = _scan_store(restart_below=0.95)[0].verify(0, 1, guess)
    assert on.accepted and on.reason == "verified (restarted)", on.reason
    assert on.icp is not None and on.icp.fitness > 0.95
    assert np.abs(on.measured).max() < 1e-3
    # paired with the guess's information the closure would be partial (widened by 5 m)
    assert on.weak is None
    np.testing.assert_array_equal(on.covariance, store.params.covariance())


def test_the_best_restart_wins_whatever_the_order_of_the_starts() -> None:
    """Among the starts that beat the guess's fit by the margin, the highest fitness wins
    (then the lowest rmse), not the first one found."""
    store = KeyframeStore(LoopClosureParams(restart_below=0.95))
    guess = np.zeros(3)
    own = IcpResult(np.array([0.5, 0.0, 0.0]), 0.70, 0.001, 0, 100)

    def stub(
        fits: dict[tuple[float, float, float], tuple[float, float]],
    ) -> Callable[[np.ndarray], tuple[IcpResult, np.ndarray | None]]:
        def register(start: np.ndarray) -> tuple[IcpResult, np.ndarray | None]:
            fit, rmse = fits.get(tuple(np.round(start, 6).tolist()), (0.0, 1.0))
            return IcpResult(start.copy(), fit, rmse, 0, 100), np.eye(3) * fit

        return register

    x, t = store.params.restart_xy, store.params.restart_theta
    # the +x start clears the margin first; the -x start matches more and wins
    res, info, restarted = store._restart(
        stub({(x, 0.0, 0.0): (0.92, 0.001), (-x, 0.0, 0.0): (1.0, 0.001)}), guess, own, None
    )
    assert restarted and res.fitness == 1.0 and res.pose[0] == pytest.approx(-x)
    assert info is not None and info[0, 0] == 1.0  # the winner's own information
    # equal fitness: the lower rmse; a better fit over max_rmse never counts
    res, _, _ = store._restart(
        stub(
            {(0.0, x, 0.0): (0.9, 0.004), (0.0, 0.0, t): (0.9, 0.002), (0.0, -x, 0.0): (1.0, 0.2)}
        ),
        guess,
        own,
        None,
    )
    assert res.pose[2] == pytest.approx(t)
    # nothing beats the guess's fit by the margin: the guess's own fit, not restarted
    res, info, restarted = store._restart(stub({(x, 0.0, 0.0): (0.75, 0.0)}), guess, own, None)
    assert res is own and info is None and not restarted


def test_a_keyframe_stored_again_is_registered_against_its_new_cloud() -> None:
    target = _scene()[1]
    store = _store()
    first = store.verify(0, 1, (0.0, 0.0, 0.0))  # builds and caches key 0's tree
    assert first.accepted and np.abs(first.measured).max() < 1e-6
    store.add(0, target + np.array([0.2, 0.0, 0.0]), 1.0)  # the same key, 0.2 m along x
    again = store.verify(0, 1, (0.0, 0.0, 0.0))
    assert again.accepted and again.icp is not None and again.icp.fitness == 1.0
    np.testing.assert_allclose(again.measured, [0.2, 0.0, 0.0], atol=0.03)
