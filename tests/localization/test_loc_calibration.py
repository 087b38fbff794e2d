"""Online odometer calibration: offsets, the calibrated prior's σ, guards, and use in odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import Episode

from localization.calibration import CalibrationParams, OdometerCalibration
from localization.config import CalibrationConfig
from localization.errors import LocalizationConfigError, PoseError
from localization.odometry import CloudParams, KissIcpOdometry, MotionNoise, calibrated_prior


def _motions(n: int, rng: np.random.Generator) -> np.ndarray:
    """True per-step motions: forward 0.25 m or a 10° turn, with actuation-like noise."""
    out = np.zeros((n, 3))
    fwd = rng.random(n) < 0.5
    out[fwd, 0] = 0.25 + rng.normal(0, 0.01, fwd.sum())
    out[fwd, 1] = rng.normal(0, 0.005, fwd.sum())
    out[fwd, 2] = rng.normal(0, 0.005, fwd.sum())
    out[~fwd, 2] = rng.choice([-1.0, 1.0], (~fwd).sum()) * math.radians(10.0)
    out[~fwd, 2] += rng.normal(0, 0.01, (~fwd).sum())
    out[~fwd, :2] = rng.normal(0, 0.005, ((~fwd).sum(), 2))
    return out


def _seed_odometer(true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The seed's biased pose sensor: +2.5 cm on every distance, +0.0157 rad on every turn."""
    rho = np.hypot(true[:, 0], true[:, 1])
    phi = np.arctan2(true[:, 1], true[:, 0])
    rho2 = rho + (0.025 + rng.normal(0, 0.001, len(rho))) * np.sign(rho)
    th2 = true[:, 2] + (0.0157 + rng.normal(0, 0.001, len(rho))) * np.sign(true[:, 2])
    return np.stack([rho2 * np.cos(phi), rho2 * np.sin(phi), th2], axis=1)


def test_learns_the_seed_odometer_bias_and_tightens_the_prior() -> None:
    rng = np.random.default_rng(3)
    true = _motions(200, rng)
    rep = _seed_odometer(true, rng)
    verified = true + rng.normal(0, [0.004, 0.004, 0.002], true.shape)  # a scan matcher
    cal = OdometerCalibration()
    assert not cal.calibrated and cal.covariance() is None
    np.testing.assert_array_equal(cal.correct(rep[0]), rep[0])
    for u, v in zip(rep[:150], verified[:150], strict=True):
        cal.update(u, v)
    assert cal.calibrated
    o_rho, o_th = cal.offsets
    assert o_rho == pytest.approx(0.025, abs=0.002)
    assert o_th == pytest.approx(0.0157, abs=0.001)
    raw_err = np.abs(rep[150:] - true[150:]).mean(0)
    fixed = np.array([cal.correct(u) for u in rep[150:]])
    cor_err = np.abs(fixed - true[150:]).mean(0)
    assert np.all(cor_err < raw_err / 3)
    cov = cal.covariance()
    assert cov is not None and np.all(np.linalg.eigvalsh(cov) > 0)
    # the prior's σ is well below the raw odometer's error, above the floors
    assert math.sqrt(cov[0, 0]) < 0.02 and math.sqrt(cov[2, 2]) < 0.015
    assert math.sqrt(cov[0, 0]) >= CalibrationParams().floor_xy


def test_unbiased_odometer_gets_no_offset() -> None:
    rng = np.random.default_rng(5)
    true = _motions(120, rng)
    cal = OdometerCalibration()
    for t in true:
        cal.update(t, t + rng.normal(0, [0.003, 0.003, 0.002]))
    assert cal.calibrated
    assert abs(cal.offsets[0]) < 0.002 and abs(cal.offsets[1]) < 0.001


def test_implausible_offsets_are_not_applied_and_bad_input_raises() -> None:
    cal = OdometerCalibration(CalibrationParams(min_samples=10, window=20))
    for _ in range(20):
        cal.update((0.45, 0.0, 0.3), (0.25, 0.0, 0.1))  # 0.2 m / 0.2 rad per step
    assert not cal.calibrated and cal.offsets == (0.0, 0.0)
    np.testing.assert_array_equal(cal.correct((0.45, 0.0, 0.3)), [0.45, 0.0, 0.3])
    with pytest.raises(PoseError):
        cal.update((np.nan, 0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(PoseError):
        cal.correct((0.1, 0.2))
    for bad in ({"window": 1}, {"min_samples": 0}, {"floor_xy": 0.0}, {"refit_every": 0}):
        with pytest.raises(LocalizationConfigError):
            CalibrationParams(**bad)


def test_an_offset_never_flips_a_motion() -> None:
    cal = OdometerCalibration(CalibrationParams(min_samples=5, window=10))
    for _ in range(10):  # small motions (turns in place) over-reported by 3 cm / 0.03 rad
        cal.update((0.03, 0.0, 0.03), (0.0, 0.0, 0.0))
    assert cal.calibrated
    assert cal.class_offsets[0] == pytest.approx(0.03) and cal.class_offsets[2] == pytest.approx(
        0.03
    )
    c = cal.correct((0.01, 0.0, -0.005))  # shorter than the offsets
    np.testing.assert_allclose(c, [0.0, 0.0, 0.0], atol=1e-12)
    # the large-motion classes have no samples: no offset there
    np.testing.assert_allclose(cal.correct((0.25, 0.0, 0.2)), [0.25, 0.0, 0.2])


def test_kiss_odometry_calibrates_on_a_biased_loop(box_episode: Episode) -> None:
    ep = box_episode
    odo = KissIcpOdometry(ep.camera, CloudParams(stride=2), calibration=CalibrationParams())
    for k, d in enumerate(ep.depths):
        r = odo.step(d, ep.odometry[k - 1] if k else np.zeros(3))
    assert odo.calibration is not None and odo.calibration.calibrated
    # biased_odometry: +2.5 cm per forward step, +0.0157 rad per turn
    assert odo.calibration.offsets[0] == pytest.approx(0.025, abs=0.006)
    assert odo.calibration.offsets[1] == pytest.approx(0.0157, abs=0.004)
    assert r.prior is not None and r.prior_covariance is not None


def test_fallback_steps_still_widen_the_next_gate_with_calibration_on() -> None:
    # a step without a usable scan must add its covariance to the catch-up allowance of the
    # next registration, whether or not the calibration runs
    from localization.geometry import CameraModel
    from localization.planar import PlanarScanOdometry
    from localization.synthetic import BoxWorld

    cam = CameraModel.from_hfov(64)
    world = BoxWorld()
    for odo in (
        PlanarScanOdometry(cam, calibration=CalibrationParams()),
        KissIcpOdometry(cam, CloudParams(stride=1), calibration=CalibrationParams()),
    ):
        odo.step(world.render_depth((0.0, 0.0, 0.0), cam), np.zeros(3))
        blank = np.zeros((64, 64), np.float32)
        blank[30:32, 30:32] = 2.0
        odo.step(blank, (0.25, 0.0, 0.0))  # few points: prior fallback
        assert np.trace(odo._pending_cov) > 0


def test_stored_offsets_correct_from_the_first_step_until_the_online_estimate() -> None:
    rng = np.random.default_rng(11)
    true = _motions(80, rng)
    rep = _seed_odometer(true, rng)
    stored = (0.015, 0.015, 0.008, 0.008)  # an older, poorer calibration
    cal = OdometerCalibration(CalibrationParams(initial_offsets=stored))
    fresh = OdometerCalibration()
    assert not cal.calibrated and cal.covariance() is None
    assert cal.class_offsets == stored
    # before any sample: the stored offsets apply, the fresh calibration passes the report
    np.testing.assert_array_equal(fresh.correct(rep[0]), rep[0])
    early = np.array([cal.correct(u) for u in rep[:20]])
    assert np.abs(early - true[:20]).mean() < np.abs(rep[:20] - true[:20]).mean() * 0.7
    # the prior's covariance stays the uncalibrated one of the report until calibrated
    noise = MotionNoise()
    u, cov = calibrated_prior(cal, noise, rep[0])
    np.testing.assert_array_equal(u, cal.correct(rep[0]))
    np.testing.assert_array_equal(cov, noise.prior_covariance(rep[0]))
    verified = true + rng.normal(0, [0.004, 0.004, 0.002], true.shape)
    for u, v in zip(rep[:60], verified[:60], strict=True):
        cal.update(u, v)
    assert cal.calibrated  # the online estimate took over, with its own covariance
    assert cal.covariance() is not None
    assert cal.offsets[0] == pytest.approx(0.025, abs=0.002)  # not the stored 0.015
    assert cal.offsets[1] == pytest.approx(0.0157, abs=0.001)
    np.testing.assert_array_equal(calibrated_prior(cal, noise, rep[0])[1], cal.covariance())


def test_stored_offsets_fill_a_class_without_samples_and_bad_ones_raise() -> None:
    stored = (0.02, 0.03, 0.01, 0.015)
    cal = OdometerCalibration(CalibrationParams(min_samples=5, window=10, initial_offsets=stored))
    for _ in range(10):  # only turns in place: the large-motion classes get no samples
        cal.update((0.03, 0.0, 0.03), (0.0, 0.0, 0.0))
    assert cal.calibrated
    assert cal.class_offsets == pytest.approx((0.03, 0.03, 0.03, 0.015))
    # implausible online offsets: back to the stored ones, uncalibrated
    bad_run = OdometerCalibration(
        CalibrationParams(min_samples=5, window=10, initial_offsets=stored)
    )
    for _ in range(10):
        bad_run.update((0.45, 0.0, 0.3), (0.25, 0.0, 0.1))  # 0.2 m / 0.2 rad per step
    assert not bad_run.calibrated and bad_run.class_offsets == stored
    bads: tuple[object, ...] = (
        (0.2, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, math.nan),
        (0.0, 0.0, 0.0),
        "abcd",
        "0000",
        0.5,
        (None, 0.0, 0.0, 0.0),
    )
    for bad in bads:
        with pytest.raises(LocalizationConfigError):
            CalibrationParams(initial_offsets=bad)  # type: ignore[arg-type]
    # through the config, at construction (not at the first Localizer)
    with pytest.raises(LocalizationConfigError):
        CalibrationConfig(initial_offsets=(0.2, 0.0, 0.0, 0.0))
    # all zeros correct nothing: stored as None, the report passes bit for bit
    assert CalibrationParams(initial_offsets=(0.0, 0.0, 0.0, 0.0)).initial_offsets is None
    zero = OdometerCalibration(CalibrationParams(initial_offsets=(0.0, 0.0, 0.0, 0.0)))
    np.testing.assert_array_equal(zero.correct((0.2, 0.01, 0.3)), [0.2, 0.01, 0.3])


def test_pooled_classes_correct_small_motions_with_the_large_class_offset() -> None:
    rng = np.random.default_rng(7)
    n = 30  # arcs only (forward and turning): the small classes get no samples
    true = np.stack(
        [
            0.25 + rng.normal(0, 0.01, n),
            rng.normal(0, 0.005, n),
            rng.choice([-1.0, 1.0], n) * 0.17 + rng.normal(0, 0.01, n),
        ],
        axis=1,
    )
    rep = _seed_odometer(true, rng)
    verified = true + rng.normal(0, [0.004, 0.004, 0.002], true.shape)
    pooled = OdometerCalibration(CalibrationParams(min_samples=10, pool_classes=True))
    plain = OdometerCalibration(CalibrationParams(min_samples=10))
    for u, v in zip(rep, verified, strict=True):
        pooled.update(u, v)
        plain.update(u, v)
    assert pooled.calibrated and plain.calibrated
    o = pooled.class_offsets
    # a turn in place's displacement takes the moves' distance offset, a move's yaw the turns'
    assert o[0] == o[1] and o[0] == pytest.approx(0.025, abs=0.003)
    assert o[2] == o[3] and o[2] == pytest.approx(0.0157, abs=0.002)
    assert plain.class_offsets[0] == 0.0 and plain.class_offsets[2] == 0.0
    assert plain.class_offsets[1] == o[1] and plain.class_offsets[3] == o[3]
    small_turn = np.array([0.04, 0.0, 0.03])  # a small displacement with a small yaw
    np.testing.assert_allclose(pooled.correct(small_turn), [0.04 - o[0], 0.0, 0.03 - o[2]])
    np.testing.assert_allclose(plain.correct(small_turn), small_turn, atol=1e-12)


def test_pooling_fills_either_class_and_falls_back_to_the_stored_offset() -> None:
    p = CalibrationParams(min_samples=6, window=12, pool_classes=True)
    # only turns in place: the moves' distance and the straight moves' yaw take theirs
    cal = OdometerCalibration(p)
    for _ in range(6):
        cal.update((0.03, 0.0, 0.2), (0.01, 0.0, 0.18))  # 2 cm, 0.02 rad over-reported
    assert cal.calibrated
    assert cal.class_offsets == pytest.approx((0.02, 0.02, 0.02, 0.02))
    # only straight moves with no yaw at all: the heading classes have no samples, and a
    # stored offset fills them (without one, 0)
    stored = (0.01, 0.01, 0.005, 0.006)
    for initial, want in ((None, (0.0, 0.0)), (stored, (0.005, 0.006))):
        c = OdometerCalibration(
            CalibrationParams(min_samples=6, window=12, pool_classes=True, initial_offsets=initial)
        )
        for _ in range(6):
            c.update((0.27, 0.0, 0.0), (0.25, 0.0, 0.0))
        assert c.calibrated
        assert c.class_offsets[:2] == pytest.approx((0.02, 0.02))
        assert c.class_offsets[2:] == pytest.approx(want)


def test_a_stored_sigma_is_the_prior_covariance_until_the_online_estimate() -> None:
    rng = np.random.default_rng(13)
    true = _motions(80, rng)
    rep = _seed_odometer(true, rng)
    verified = true + rng.normal(0, [0.004, 0.004, 0.002], true.shape)
    learnt = OdometerCalibration()
    assert learnt.prior_sigma is None  # nothing to store before it is calibrated
    for u, v in zip(rep, verified, strict=True):
        learnt.update(u, v)
    sigma = learnt.prior_sigma
    assert sigma is not None
    cov = learnt.covariance()
    assert cov is not None
    np.testing.assert_allclose(np.diag(cov), [sigma[0] ** 2, sigma[0] ** 2, sigma[1] ** 2])
    # a later run starts from both: the stored σ is the prior's until it has min_samples
    later = OdometerCalibration(
        CalibrationParams(initial_offsets=learnt.class_offsets, initial_sigma=sigma)
    )
    noise = MotionNoise()
    u, c0 = calibrated_prior(later, noise, rep[0])
    np.testing.assert_array_equal(u, later.correct(rep[0]))
    np.testing.assert_allclose(c0, cov)
    assert not np.allclose(c0, noise.prior_covariance(rep[0]))  # not the report's σ
    # with the offsets alone the report's σ stays (no stored σ: the uncalibrated prior's)
    offsets_only = OdometerCalibration(CalibrationParams(initial_offsets=learnt.class_offsets))
    assert offsets_only.initial_covariance() is None
    np.testing.assert_array_equal(
        calibrated_prior(offsets_only, noise, rep[0])[1], noise.prior_covariance(rep[0])
    )
    # the online estimate replaces it: a much poorer scan history gives a wider σ
    noisy = true + rng.normal(0, [0.03, 0.03, 0.02], true.shape)
    for u, v in zip(rep[:60], noisy[:60], strict=True):
        later.update(u, v)
    assert later.calibrated
    online = later.covariance()
    assert online is not None
    np.testing.assert_array_equal(calibrated_prior(later, noise, rep[0])[1], online)
    assert online[0, 0] > c0[0, 0]
    # the floors apply to a stored σ as to the online one
    tiny = OdometerCalibration(CalibrationParams(initial_sigma=(1e-5, 1e-6)))
    p = tiny.params
    c_tiny = tiny.initial_covariance()
    assert c_tiny is not None
    np.testing.assert_allclose(np.diag(c_tiny), [p.floor_xy**2, p.floor_xy**2, p.floor_theta**2])
    # without stored offsets the report passes unchanged, under the stored σ
    np.testing.assert_array_equal(tiny.correct(rep[0]), rep[0])


def test_bad_stored_sigmas_raise_typed_errors() -> None:
    bads: tuple[object, ...] = (
        (0.0, 0.003),
        (-0.01, 0.003),
        (0.005, math.inf),
        (0.005, math.nan),
        (0.005,),
        (0.005, 0.003, 0.003),
        "ab",
        0.005,
        (None, 0.003),
    )
    for bad in (*bads, (1e200, 0.003)):  # the last: its square overflows
        with pytest.raises(LocalizationConfigError):
            CalibrationParams(initial_sigma=bad)  # type: ignore[arg-type]
    for bad in ((0.005, -1.0), "ab"):  # through the config, at construction
        with pytest.raises(LocalizationConfigError):
            CalibrationConfig(initial_sigma=bad)
    assert CalibrationParams(initial_sigma=[0.005, 0.003]).initial_sigma == (0.005, 0.003)  # type: ignore[arg-type]


def test_implausible_online_offsets_drop_the_stored_sigma() -> None:
    stored = (0.02, 0.03, 0.01, 0.015)
    p = CalibrationParams(
        min_samples=5, window=10, initial_offsets=stored, initial_sigma=(0.005, 0.003)
    )
    cal = OdometerCalibration(p)
    noise = MotionNoise()
    u = np.array([0.45, 0.0, 0.3])
    np.testing.assert_allclose(
        calibrated_prior(cal, noise, u)[1], np.diag([0.005**2, 0.005**2, 0.003**2])
    )
    for _ in range(10):
        cal.update(u, (0.25, 0.0, 0.1))  # 0.2 m / 0.2 rad per step: beyond max_offset_*
    # the offsets fall back to the stored ones, but the stored σ no longer holds the prior
    assert not cal.calibrated and cal.class_offsets == stored
    assert cal.initial_covariance() is None
    np.testing.assert_array_equal(calibrated_prior(cal, noise, u)[1], noise.prior_covariance(u))
