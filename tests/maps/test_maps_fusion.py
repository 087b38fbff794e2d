"""Invariants of the three fusion strategies (direct, on hand-made evidence)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semreg.errors import MapError
from semreg.maps import (
    BayesianFusion,
    DirichletFusion,
    Evidence,
    Fusion,
    MovingAverageFusion,
    Window,
    make_fusion,
    sparse_kernel,
)
from semreg.maps.base import BaseFusion

C = 5
SHAPE = (12, 10)
WIN = Window(2, 9, 1, 8)  # 7 x 7


def evidence(rng: np.random.Generator, sharp: float = 2.0, weight: float | None = None) -> Evidence:
    h, w = WIN.shape
    logits = rng.normal(0.0, sharp, (C, h, w))
    p = np.exp(logits - logits.max(axis=0))
    p = (p / p.sum(axis=0)).astype(np.float32)
    p /= p.sum(axis=0)
    wt = rng.uniform(0.0, 1.0, (h, w)) if weight is None else np.full((h, w), weight)
    return Evidence(
        weight=wt.astype(np.float32),
        occupancy=rng.random((h, w)).astype(np.float32),
        probs=p,
    )


def uniform_evidence(weight: float = 1.0) -> Evidence:
    h, w = WIN.shape
    return Evidence(
        weight=np.full((h, w), weight, np.float32),
        occupancy=np.zeros((h, w), np.float32),
        probs=np.full((C, h, w), 1.0 / C, np.float32),
    )


def fresh(fusion: BaseFusion) -> BaseFusion:
    fusion.reset(SHAPE)
    return fusion


ALL = [
    lambda: MovingAverageFusion(C, mode="momentum"),
    lambda: MovingAverageFusion(C, mode="count"),
    lambda: BayesianFusion(C),
    lambda: BayesianFusion(C, temperature=3.0, prob_floor=1e-3, max_log_ratio=4.0),
    lambda: DirichletFusion(C),
    lambda: DirichletFusion(C, length_scale=0.15, resolution=0.05),
]
IDS = ["ma-momentum", "ma-count", "bayes", "bayes-tempered", "dirichlet", "dirichlet-kernel"]


@pytest.mark.parametrize("factory", ALL, ids=IDS)
def test_outputs_sum_to_one_where_observed(factory) -> None:
    rng = np.random.default_rng(0)
    f = fresh(factory())
    for _ in range(4):
        f.integrate(WIN, evidence(rng))
    full = (slice(None), slice(None))
    probs = f.probabilities(full)
    seen = f.observed(full)
    assert probs.shape == (C, *SHAPE) and probs.dtype == np.float32
    assert seen.any() and not seen.all()
    np.testing.assert_allclose(probs.sum(axis=0)[seen], 1.0, atol=1e-5)
    assert np.all(probs[:, ~seen] == 0.0)
    assert np.all(probs >= 0.0)
    h = f.uncertainty(full)
    assert np.all(h[seen] <= math.log(C) + 1e-5) and np.all(h[~seen] == np.float32(math.log(C)))


@pytest.mark.parametrize("factory", ALL, ids=IDS)
def test_cells_outside_the_window_never_change(factory) -> None:
    rng = np.random.default_rng(1)
    f = fresh(factory())
    f.integrate(WIN, evidence(rng))
    outside = np.ones(SHAPE, bool)
    outside[WIN.slices] = False
    for arr in f.state().values():
        assert np.all(arr[..., outside] == 0.0)


def test_bayes_uniform_observation_is_exact_noop() -> None:
    rng = np.random.default_rng(2)
    for f in (BayesianFusion(C), BayesianFusion(C, temperature=2.0, max_log_ratio=3.0)):
        fresh(f)
        f.integrate(WIN, evidence(rng))
        before = f.state()["log_posterior"].copy()
        f.integrate(WIN, uniform_evidence(1.0))
        np.testing.assert_array_equal(f.state()["log_posterior"], before)


def test_bayes_is_order_independent() -> None:
    rng = np.random.default_rng(3)
    obs = [evidence(rng) for _ in range(5)]
    results = []
    for order in ([0, 1, 2, 3, 4], [4, 2, 0, 3, 1], [3, 4, 1, 0, 2]):
        f = fresh(BayesianFusion(C))
        for k in order:
            f.integrate(WIN, obs[k])
        results.append(f.probabilities(WIN.slices))
    np.testing.assert_allclose(results[0], results[1], atol=1e-5)
    np.testing.assert_allclose(results[0], results[2], atol=1e-5)


def test_bayes_matches_normalised_product_of_likelihoods() -> None:
    rng = np.random.default_rng(4)
    obs = [evidence(rng, weight=1.0) for _ in range(3)]
    f = fresh(BayesianFusion(C, prob_floor=1e-12))
    for ev in obs:
        f.integrate(WIN, ev)
    prod = np.prod([ev.probs.astype(np.float64) for ev in obs], axis=0)
    prod /= prod.sum(axis=0)
    np.testing.assert_allclose(f.probabilities(WIN.slices), prod, atol=1e-4)


def test_bayes_tempering_and_clamp_soften_the_posterior() -> None:
    rng = np.random.default_rng(5)
    obs = [evidence(rng, sharp=4.0, weight=1.0) for _ in range(3)]
    plain, tempered = fresh(BayesianFusion(C)), fresh(BayesianFusion(C, temperature=4.0))
    clamped = BayesianFusion(C, max_log_ratio=2.0)
    clamped.reset(SHAPE)
    for ev in obs:
        for f in (plain, tempered, clamped):
            f.integrate(WIN, ev)
    hp, ht = plain.uncertainty(WIN.slices), tempered.uncertainty(WIN.slices)
    assert np.all(ht >= hp - 1e-5) and np.mean(ht) > np.mean(hp)
    logp = clamped.log_probabilities(WIN.slices)
    assert np.all(logp.max(axis=0) - logp.min(axis=0) <= 2.0 + 1e-5)


def test_dirichlet_alpha_never_decreases_and_moments() -> None:
    rng = np.random.default_rng(6)
    for f in (DirichletFusion(C), DirichletFusion(C, length_scale=0.2, resolution=0.05)):
        fresh(f)
        prev = f.alpha((slice(None), slice(None)))
        for _ in range(5):
            f.integrate(WIN, evidence(rng))
            cur = f.alpha((slice(None), slice(None)))
            assert np.all(cur >= prev)
            prev = cur
        a = f.alpha(WIN.slices).astype(np.float64)
        total = a.sum(axis=0)
        mean = a / total
        np.testing.assert_allclose(f.probabilities(WIN.slices), mean, rtol=1e-5)
        np.testing.assert_allclose(
            f.variance(WIN.slices), mean * (1 - mean) / (total + 1), rtol=1e-4, atol=1e-9
        )
        np.testing.assert_allclose(f.confidence(WIN.slices), total - C * f.alpha0, rtol=1e-4)


def test_dirichlet_soft_counts_are_probs_times_weight() -> None:
    rng = np.random.default_rng(7)
    ev = evidence(rng)
    f = fresh(DirichletFusion(C, evidence_weight=2.0))
    f.integrate(WIN, ev)
    np.testing.assert_allclose(
        f.state()["counts"][:, WIN.r0 : WIN.r1, WIN.c0 : WIN.c1], 2.0 * ev.weight * ev.probs
    )


def test_sparse_kernel_shape_and_support() -> None:
    k = sparse_kernel(0.15, 0.05)
    assert k.shape == (7, 7)
    assert k[3, 3] == pytest.approx(1.0)
    assert np.all(k >= 0) and k[3, 0] == pytest.approx(0.0, abs=1e-7)  # d = ℓ
    np.testing.assert_allclose(k, k.T)
    assert np.all(np.diff(k[3, 3:]) <= 1e-7)  # decreasing with distance


@pytest.mark.parametrize("mode", ["momentum", "count"])
def test_moving_average_of_identical_observations_is_that_observation(mode: str) -> None:
    rng = np.random.default_rng(8)
    ev = evidence(rng, weight=0.9)
    f = fresh(MovingAverageFusion(C, mode=mode))
    for _ in range(4):
        f.integrate(WIN, ev)
    np.testing.assert_array_equal(f.probabilities(WIN.slices), ev.probs)


def test_momentum_form_weights_new_observation_by_one_minus_beta() -> None:
    rng = np.random.default_rng(9)
    a, b = evidence(rng, weight=1.0), evidence(rng, weight=1.0)
    f = fresh(MovingAverageFusion(C, momentum=0.9))
    f.integrate(WIN, a)
    f.integrate(WIN, b)
    expect = 0.9 * a.probs + 0.1 * b.probs
    np.testing.assert_allclose(f.probabilities(WIN.slices), expect, atol=1e-6)
    g = fresh(MovingAverageFusion(C, mode="count"))
    g.integrate(WIN, a)
    g.integrate(WIN, b)
    np.testing.assert_allclose(g.probabilities(WIN.slices), 0.5 * (a.probs + b.probs), atol=1e-6)


def test_fusion_resolve_and_factory() -> None:
    assert Fusion.resolve("Dirichlet") is Fusion.DIRICHLET
    assert Fusion.resolve("moving-average") is Fusion.MOVING_AVERAGE
    assert Fusion.resolve(Fusion.BAYESIAN) is Fusion.BAYESIAN
    with pytest.raises(MapError, match="unknown fusion"):
        Fusion.resolve("kalman")
    assert isinstance(make_fusion("bayesian", C), BayesianFusion)
    with pytest.raises(MapError):
        make_fusion("bayesian", C, params={"temperature": -1.0})
    with pytest.raises(MapError):
        make_fusion("dirichlet", C, params={"no_such_param": 1})
    with pytest.raises(MapError, match="classes"):
        make_fusion(BayesianFusion(3), C)


def test_direct_integrate_validates_before_changing_state() -> None:
    rng = np.random.default_rng(10)
    f = fresh(DirichletFusion(C))
    f.integrate(WIN, evidence(rng))
    before = f.state()["counts"].copy()
    good = evidence(rng)
    bad_probs = good.probs.copy()
    bad_probs[0] += 0.5
    nan_w = good.weight.copy()
    nan_w[0, 0] = np.nan
    cases = [
        (WIN, Evidence(good.weight, good.occupancy, bad_probs)),
        (WIN, Evidence(nan_w, good.occupancy, good.probs)),
        (WIN, Evidence(good.weight.astype(np.float64), good.occupancy, good.probs)),
        (Window(8, 15, 1, 8), good),
    ]
    for win, ev in cases:
        with pytest.raises(MapError):
            f.integrate(win, ev)
        np.testing.assert_array_equal(f.state()["counts"], before)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    steps=st.integers(1, 4),
    which=st.integers(0, len(ALL) - 1),
)
def test_property_fused_distributions_are_normalised(seed: int, steps: int, which: int) -> None:
    rng = np.random.default_rng(seed)
    f = fresh(ALL[which]())
    for _ in range(steps):
        f.integrate(WIN, evidence(rng, sharp=float(rng.uniform(0.1, 6.0))))
    probs = f.probabilities(WIN.slices)
    seen = f.observed(WIN.slices)
    assert np.all(np.isfinite(probs))
    np.testing.assert_allclose(probs.sum(axis=0)[seen], 1.0, atol=1e-5)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), weight=st.floats(0.0, 1.0))
def test_property_bayes_uniform_noop_and_dirichlet_monotone(seed: int, weight: float) -> None:
    rng = np.random.default_rng(seed)
    b = fresh(BayesianFusion(C))
    b.integrate(WIN, evidence(rng))
    before = b.state()["log_posterior"].copy()
    b.integrate(WIN, uniform_evidence(weight))
    np.testing.assert_array_equal(b.state()["log_posterior"], before)
    d = fresh(DirichletFusion(C, length_scale=0.1, resolution=0.05))
    d.integrate(WIN, evidence(rng))
    prev = d.state()["counts"].copy()
    d.integrate(WIN, evidence(rng, weight=weight))
    assert np.all(d.state()["counts"] >= prev)
