"""The numba backend (fused kernels) against the numpy reference implementation."""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
import pytest
from maps_testutil import lattice_pose, random_ego, state_digest

from semreg.errors import MapError
from semreg.maps import GlobalRegionMap, fused
from semreg.maps.fused import Backend, numba_available, supports

needs_numba = pytest.mark.skipif(not numba_available(), reason="numba not installed")

CASES: list[tuple[str, dict[str, Any]]] = [
    ("moving_average", {}),
    ("moving_average", {"mode": "count"}),
    ("moving_average", {"momentum": 0.5, "explored_threshold": 0.2}),
    ("bayesian", {}),
    ("bayesian", {"temperature": 2.0, "max_log_ratio": 4.0, "prob_floor": 1e-3}),
    ("dirichlet", {}),
    ("dirichlet", {"evidence_weight": 0.5, "alpha0": 0.1}),
]


def random_poses(rng: np.random.Generator, n: int, lattice: GlobalRegionMap | None = None) -> list:
    """Random poses in a 4 m box at any heading; some on the lattice at multiples of 90°."""
    poses = []
    for k in range(n):
        if lattice is not None and k % 3 == 0:
            row, col = (int(v) for v in rng.integers(130, 170, 2))
            poses.append(lattice_pose(lattice, row, col, float(rng.integers(-2, 3)) * math.pi / 2))
        else:
            poses.append(
                np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi)])
            )
    return poses


def random_egos(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    egos = []
    for k in range(n):
        ego = random_ego(rng, explored_fraction=float(rng.uniform(0.3, 0.9)), soft_explored=k % 2)
        if k % 2:  # a partial view, with unexplored cells holding arbitrary distributions
            r0 = int(rng.integers(20, 80))
            ego[:2, :r0] = 0.0
        egos.append(ego)
    return egos


def run_both(fusion: str, params: dict, occupancy: str, seed: int, steps: int = 10) -> list:
    maps = [
        GlobalRegionMap(
            size=301, fusion=fusion, fusion_params=params, occupancy=occupancy, backend=b
        )
        for b in ("numba", "numpy")
    ]
    rng = np.random.default_rng(seed)
    egos = random_egos(rng, 4)
    poses = random_poses(rng, steps, maps[0])
    for k, pose in enumerate(poses):
        for m in maps:
            m.integrate(egos[k % 4], pose)
    return maps


@needs_numba
@pytest.mark.parametrize("occupancy", ["moving_average", "log_odds"])
@pytest.mark.parametrize(("fusion", "params"), CASES)
def test_numba_and_numpy_backends_agree(fusion: str, params: dict, occupancy: str) -> None:
    fast, ref = run_both(fusion, params, occupancy, seed=len(params) + 7 * len(fusion))
    assert fast.backend is Backend.NUMBA and ref.backend is Backend.NUMPY
    assert supports(fast.fusion, fast.occupancy_layer)
    a, b = fast.state_arrays(), ref.state_arrays()
    assert a.keys() == b.keys()
    touched = 0
    np.testing.assert_array_equal(a.pop("tiles/keys"), b.pop("tiles/keys"))
    for key in a:
        assert a[key].dtype == b[key].dtype == np.float32
        # atol: log-space arrays (Bayesian posterior, log-odds) hold exact zeros next to
        # values of -10; the two paths' float32 log differ by an ulp.
        np.testing.assert_allclose(a[key], b[key], rtol=1e-5, atol=1e-5, err_msg=key)
        touched += int(np.count_nonzero(b[key]))
    assert touched > 1000  # the comparison is not between empty maps
    np.testing.assert_allclose(fast.probabilities(), ref.probabilities(), rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(fast.explored_mask(), ref.explored_mask())
    np.testing.assert_allclose(fast.uncertainty(), ref.uncertainty(), rtol=1e-4, atol=1e-5)


@needs_numba
@pytest.mark.parametrize(("fusion", "params"), [CASES[0], CASES[1], CASES[5], CASES[6]])
def test_linear_strategies_are_bit_identical_across_backends(fusion: str, params: dict) -> None:
    """Without logarithms the kernel repeats the numpy path's float32 operations in order."""
    fast, ref = run_both(fusion, params, "moving_average", seed=3)
    assert state_digest(fast) == state_digest(ref)


@needs_numba
@pytest.mark.parametrize(("fusion", "params"), CASES)
def test_numba_rebuild_equals_incremental_bit_exactly(fusion: str, params: dict) -> None:
    rng = np.random.default_rng(5)
    egos = random_egos(rng, 3)
    poses = random_poses(rng, 6)
    corrected = [
        p + np.array([rng.normal(0, 0.1), rng.normal(0, 0.1), rng.normal(0, 0.05)]) for p in poses
    ]
    gmap = GlobalRegionMap(size=301, fusion=fusion, fusion_params=params, keep_keyframes=True)
    assert gmap.backend is Backend.NUMBA
    for k, pose in enumerate(poses):
        gmap.integrate(egos[k % 3], pose)
    gmap.rebuild({k: p for k, p in enumerate(corrected)})
    step = GlobalRegionMap(size=301, fusion=fusion, fusion_params=params, keep_keyframes=True)
    for k, pose in enumerate(corrected):
        step.integrate(egos[k % 3], pose)
    assert state_digest(gmap) == state_digest(step)


@needs_numba
def test_unsupported_strategies_take_the_numpy_path() -> None:
    """The Dirichlet spatial kernel has no fused kernel: same result on both backends."""
    params = {"length_scale": 0.15}
    fast, ref = run_both("dirichlet", params, "moving_average", seed=2, steps=4)
    assert not supports(fast.fusion, fast.occupancy_layer)
    assert state_digest(fast) == state_digest(ref)


@needs_numba
def test_numba_bad_input_leaves_state_byte_identical() -> None:
    rng = np.random.default_rng(9)
    gmap = GlobalRegionMap(size=301, fusion="bayesian")
    gmap.integrate(random_ego(rng), np.zeros(3))
    before = state_digest(gmap)
    good = random_ego(rng)
    bad_nan = good.copy()
    bad_nan[5, 50, 50] = np.nan
    bad_sum = good.copy()
    bad_sum[2:, 10, 10] *= 1.5
    bad_sum[1, 10, 10] = 1.0
    for ego, pose in [
        (bad_nan, np.zeros(3)),
        (bad_sum, np.zeros(3)),
        (good, np.array([2e4, 0.0, 0.0])),  # beyond the sanity bound
        (good, np.array([0.0, np.inf, 0.0])),
        (good.astype(np.float64), np.zeros(3)),
    ]:
        with pytest.raises(MapError):
            gmap.integrate(ego, pose)
        assert state_digest(gmap) == before


def test_backend_resolution_and_fallback(monkeypatch, caplog) -> None:
    assert Backend.resolve("NumPy") is Backend.NUMPY
    assert GlobalRegionMap(size=301, backend="numpy").backend is Backend.NUMPY
    with pytest.raises(MapError):
        Backend.resolve("cuda")
    with pytest.raises(MapError):
        GlobalRegionMap(size=301, backend="fortran")
    expected = Backend.NUMBA if numba_available() else Backend.NUMPY
    assert Backend.resolve(None) is expected
    assert GlobalRegionMap(size=301).backend is expected
    # Without numba: a log line and the numpy path, never an error.
    monkeypatch.setattr(fused, "_KERNELS", None)
    with caplog.at_level(logging.INFO, logger="semreg.maps.fused"):
        assert Backend.resolve("numba") is Backend.NUMPY
        gmap = GlobalRegionMap(size=301, fusion="dirichlet")
    assert gmap.backend is Backend.NUMPY
    assert "numba unavailable" in caplog.text
    rng = np.random.default_rng(0)
    gmap.integrate(random_ego(rng), np.zeros(3))
    assert gmap.explored_mask().any()


def test_backend_from_config() -> None:
    from semreg.errors import ConfigError
    from semreg.maps import build_map

    assert build_map({"size": 101, "backend": "numpy"}).backend is Backend.NUMPY
    with pytest.raises(ConfigError):
        build_map({"size": 101, "backend": "cuda"})


@needs_numba
def test_numba_value_screen_matches_the_validator_at_the_tolerance() -> None:
    """Without keyframes the numba path screens values in its compiled pass and calls the
    numpy validator only when flagged: acceptance must be the validator's, at the boundary."""
    from semreg.maps import PROB_SUM_TOL

    rng = np.random.default_rng(4)
    base = random_ego(rng)
    base[1, 10, 10] = 1.0
    cases = []
    for factor, ok in [(0.5, True), (0.99, True), (1.01, False), (3.0, False)]:
        ego = base.copy()
        ego[2, 10, 10] += np.float32(factor * PROB_SUM_TOL)
        cases.append((ego, ok))
    unexplored = base.copy()
    unexplored[1, 10, 10] = 0.0
    unexplored[2:, 10, 10] = 0.3  # sums to 4.2, but unexplored: allowed
    cases.append((unexplored, True))
    for ch, value in [(0, 1.0001), (1, -1e-6), (5, np.inf), (7, -0.0)]:
        ego = base.copy()
        ego[ch, 20, 20] = value
        cases.append((ego, ch == 7))
    for ego, ok in cases:
        ref = GlobalRegionMap(size=301, backend="numpy")
        fast = GlobalRegionMap(size=301, backend="numba")
        before = state_digest(fast)
        if ok:
            ref.integrate(ego, np.zeros(3))
            fast.integrate(ego, np.zeros(3))
            np.testing.assert_allclose(fast.probabilities(), ref.probabilities(), atol=1e-6)
        else:
            for gmap in (ref, fast):
                with pytest.raises(MapError):
                    gmap.integrate(ego, np.zeros(3))
            assert state_digest(fast) == before
