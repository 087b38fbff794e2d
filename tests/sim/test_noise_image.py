"""Redwood depth noise, distortion files, Gaussian depth and RGB noise."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semreg.errors import FormatError, NoiseError
from semreg.sim.noise import (
    DISTORTION_SHAPE,
    GaussianDepthNoise,
    GaussianRGBNoise,
    RedwoodDepthNoise,
    load_redwood_distortion,
    save_redwood_distortion,
)

BASE, STEPS = 35.130, 8.0


def _quantised(z: float) -> float:
    """Noise-free Redwood output at depth z (independent re-statement of the formula)."""
    return BASE * STEPS / round(BASE / z * STEPS)


def _two_planes(h: int = 224, w: int = 224, near: float = 1.0, far: float = 4.0) -> np.ndarray:
    d = np.full((h, w), near, np.float32)
    d[:, w // 2 :] = far
    return d


def test_error_grows_with_range_and_zeros_stay_zero() -> None:
    depth = _two_planes()
    depth[100:120, 20:40] = 0.0  # a hole of no return in the near plane
    depth[50:60, 150:170] = 0.0  # and one in the far plane
    out = RedwoodDepthNoise().apply(depth, np.random.default_rng(0))
    assert out.dtype == np.float32 and out.shape == depth.shape
    assert np.all(out[depth == 0] == 0)
    # Interiors, away from the region boundary and the holes.
    near = (out - depth)[130:220, 10:100]
    far = (out - depth)[130:220, 124:214]
    s_near, s_far = near.std(), far.std()
    assert s_far > 4.0 * s_near > 0.0  # z² scaling predicts ~16x
    # the error stays of the order of the quantisation step
    assert np.abs(far).max() < 4 * (4.0**2) / (BASE * STEPS) + 0.05


def test_values_lie_on_the_disparity_lattice() -> None:
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.3, 9.0, (64, 80)).astype(np.float32)
    out = RedwoodDepthNoise().apply(depth, rng)
    valid = out > 0
    steps = BASE * STEPS / out[valid].astype(np.float64)
    np.testing.assert_allclose(steps, np.round(steps), atol=2e-3 * steps.max())


def test_multiplier_zero_is_pure_quantisation_on_a_plane() -> None:
    z = 2.7
    out = RedwoodDepthNoise(noise_multiplier=0.0).apply(
        np.full((30, 40), z, np.float32), np.random.default_rng(0)
    )
    np.testing.assert_allclose(out, _quantised(z), rtol=1e-6)


def test_output_clipped_and_far_readings_dropped() -> None:
    depth = np.full((40, 40), 9.99, np.float32)
    depth[:, 20:] = 12.0
    out = RedwoodDepthNoise().apply(depth, np.random.default_rng(2))
    assert out.max() <= 10.0
    assert np.all(out[:, 22:] == 0.0)
    assert np.all(out[:, :18] > 9.0)


def test_accepts_h_w_1_and_is_deterministic() -> None:
    depth = _two_planes(32, 48)[..., None]
    m = RedwoodDepthNoise()
    a = m.apply(depth, np.random.default_rng(5))
    b = m.apply(depth, np.random.default_rng(5))
    assert a.shape == (32, 48, 1)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, m.apply(depth, np.random.default_rng(6)))
    assert depth.max() == 4.0  # input untouched


def _synthetic_model() -> np.ndarray:
    """Factors 1 in the left half of the table, 2 in the right half; slice-dependent rows."""
    m = np.ones(DISTORTION_SHAPE, np.float32)
    m[:, 40:, :] = 2.0
    m[:10, :, 1] = 3.0  # top rows: 3 at the 3 m slice
    return m


def test_distortion_lookup_spatial_and_depth_interpolation() -> None:
    model = RedwoodDepthNoise(noise_multiplier=0.0, distortion=_synthetic_model())
    z = 2.0
    out = model.apply(np.full((96, 128), z, np.float32), np.random.default_rng(0))
    # left half of the image reads factor 1, right half factor 2 (table columns >= 40)
    np.testing.assert_allclose(out[60:, :60], _quantised(z), rtol=1e-6)
    np.testing.assert_allclose(out[60:, 68:], _quantised(z / 2.0), rtol=1e-6)
    # top rows: halfway between the 1 m slice (1) and the 3 m slice (3) → factor 2
    np.testing.assert_allclose(out[:10, :60], _quantised(z / 2.0), rtol=1e-6)


def test_distortion_zero_factor_gives_no_return() -> None:
    m = np.zeros(DISTORTION_SHAPE, np.float32)
    out = RedwoodDepthNoise(distortion=m).apply(
        np.full((20, 20), 3.0, np.float32), np.random.default_rng(0)
    )
    assert np.all(out == 0)


def test_distortion_file_round_trip(tmp_path: Path) -> None:
    m = _synthetic_model() * np.float32(0.9)
    p = tmp_path / "dist.npz"
    save_redwood_distortion(p, m)
    np.testing.assert_array_equal(load_redwood_distortion(p), m)
    # habitat-sim's own format: a bare .npy array, 80 rows first
    raw = tmp_path / "redwood-depth-dist-model.npy"
    np.save(raw, m.reshape(80, 400))
    np.testing.assert_array_equal(load_redwood_distortion(raw), m)
    a = RedwoodDepthNoise.from_file(raw).apply(_two_planes(16, 16), np.random.default_rng(3))
    b = RedwoodDepthNoise(distortion=m).apply(_two_planes(16, 16), np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)


def test_distortion_file_errors(tmp_path: Path) -> None:
    with pytest.raises(FormatError):
        load_redwood_distortion(tmp_path / "missing.npy")
    bad_version = tmp_path / "v2.npz"
    np.savez(
        bad_version,
        format_version=np.int64(2),
        kind=np.str_("semreg.redwood_distortion"),
        model=_synthetic_model(),
    )
    with pytest.raises(FormatError, match="format_version"):
        load_redwood_distortion(bad_version)
    foreign = tmp_path / "other.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(FormatError):
        load_redwood_distortion(foreign)
    garbage = tmp_path / "garbage.npy"
    garbage.write_bytes(b"not numpy at all")
    with pytest.raises(FormatError):
        load_redwood_distortion(garbage)
    small = tmp_path / "small.npy"
    np.save(small, np.ones((80, 80, 4), np.float32))
    with pytest.raises(NoiseError):
        load_redwood_distortion(small)
    with pytest.raises(NoiseError):
        RedwoodDepthNoise(distortion=-_synthetic_model())


@pytest.mark.parametrize(
    "depth",
    [
        np.ones((8, 8), np.float64),
        np.ones((8, 8, 3), np.float32),
        np.ones(8, np.float32),
        np.full((4, 4), np.nan, np.float32),
        -np.ones((4, 4), np.float32),
    ],
)
@pytest.mark.parametrize("model", [RedwoodDepthNoise(), GaussianDepthNoise()])
def test_depth_bad_inputs(depth: np.ndarray, model: RedwoodDepthNoise | GaussianDepthNoise) -> None:
    with pytest.raises(NoiseError):
        model.apply(depth, np.random.default_rng(0))


def test_depth_bad_rng_and_parameters() -> None:
    with pytest.raises(NoiseError):
        RedwoodDepthNoise().apply(np.ones((4, 4), np.float32), 0)  # type: ignore[arg-type]
    for kwargs in ({"noise_multiplier": -1.0}, {"max_depth": 0.0}, {"max_depth": np.nan}):
        with pytest.raises(NoiseError):
            RedwoodDepthNoise(**kwargs)  # type: ignore[arg-type]
    for kwargs in ({"sigma": -0.01}, {"sigma_per_m": np.inf}):
        with pytest.raises(NoiseError):
            GaussianDepthNoise(**kwargs)


def test_gaussian_depth_statistics() -> None:
    depth = _two_planes(200, 200, 2.0, 6.0)
    depth[:10] = 0.0
    out = GaussianDepthNoise(sigma=0.01, sigma_per_m=0.005).apply(depth, np.random.default_rng(0))
    assert np.all(out[depth == 0] == 0)
    e_near = (out - depth)[10:, :100]
    e_far = (out - depth)[10:, 100:]
    n = e_near.size
    for err, z in ((e_near, 2.0), (e_far, 6.0)):
        sigma = 0.01 + 0.005 * z
        assert abs(err.mean()) < 5 * sigma / np.sqrt(n)
        assert abs(err.std() - sigma) < 5 * sigma / np.sqrt(2 * n)


def test_gaussian_rgb_statistics_and_clipping() -> None:
    rgb = np.full((128, 128, 3), 128, np.uint8)
    noise = GaussianRGBNoise(intensity_constant=0.2, mean=0.1, sigma=0.1)
    out = noise.apply(rgb, np.random.default_rng(0)).astype(np.float64)
    # uint8 cast truncates: expected mean is 128 + 0.2·0.1·255 − ~0.5
    assert abs(out.mean() - (128 + 0.2 * 0.1 * 255 - 0.5)) < 0.1
    assert abs(out.std() - 0.2 * 0.1 * 255) < 0.2
    white = np.full((16, 16, 3), 255, np.uint8)
    loud = GaussianRGBNoise(intensity_constant=1.0, mean=5.0, sigma=0.1)
    np.testing.assert_array_equal(loud.apply(white, np.random.default_rng(1)), 255)
    a = noise.apply(rgb, np.random.default_rng(4))
    np.testing.assert_array_equal(a, noise.apply(rgb, np.random.default_rng(4)))


def test_gaussian_rgb_bad_inputs() -> None:
    noise = GaussianRGBNoise()
    rng = np.random.default_rng(0)
    for bad in (np.zeros((4, 4, 3), np.float32), np.zeros((4, 4), np.uint8)):
        with pytest.raises(NoiseError):
            noise.apply(bad, rng)  # type: ignore[arg-type]
    for kwargs in ({"sigma": -1.0}, {"intensity_constant": -0.1}, {"mean": np.nan}):
        with pytest.raises(NoiseError):
            GaussianRGBNoise(**kwargs)


def test_pixel_jitter_rate_matches_rounded_gaussian() -> None:
    """Each 2-column block has its own depth; a pixel reads a neighbouring block exactly when
    its rounded horizontal jitter crosses the block edge: P = P(0.25·n < −0.5) = Φ(−2)."""
    from scipy.stats import norm

    blocks = 16
    depth = np.repeat(1.0 + 0.25 * np.arange(blocks), 2)[None, :].repeat(2000, axis=0)
    depth = depth.astype(np.float32)
    out = RedwoodDepthNoise().apply(depth, np.random.default_rng(0))
    read_block = np.rint((out - 1.0) / 0.25)
    own_block = np.arange(2 * blocks)[None, :] // 2
    moved = (read_block != own_block)[:, 1:-1]  # edge columns clamp
    p = norm.cdf(-2.0)
    n = moved.size
    assert abs(moved.mean() - p) < 5 * np.sqrt(p * (1 - p) / n)
    assert np.all(np.abs(read_block - own_block) <= 1)


@pytest.mark.parametrize("multiplier", [0.5, 1.0, 3.0, 7.9, 12.0, 40.0])
def test_jitter_offset_distribution(multiplier: float) -> None:
    from scipy.stats import norm

    model = RedwoodDepthNoise(noise_multiplier=multiplier)
    n = 200_000
    u = np.random.default_rng(1).random(n)
    k = model._jitter_offsets(u)
    sigma = 0.25 * multiplier
    values, counts = np.unique(k, return_counts=True)
    expected = norm.cdf((values + 0.5) / sigma) - norm.cdf((values - 0.5) / sigma)
    assert expected.sum() > 1.0 - 1e-4  # offsets never observed carry negligible mass
    np.testing.assert_allclose(counts / n, expected, atol=5 * np.sqrt(0.25 / n))


@settings(max_examples=40, deadline=None)
@given(
    h=st.integers(1, 40),
    w=st.integers(1, 40),
    multiplier=st.floats(0.0, 1e6),
    seed=st.integers(0, 2**32 - 1),
    with_table=st.booleans(),
)
def test_depth_models_keep_the_depth_contract(
    h: int, w: int, multiplier: float, seed: int, with_table: bool
) -> None:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.0, 12.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.2] = 0.0
    table = rng.uniform(0.5, 1.5, DISTORTION_SHAPE).astype(np.float32) if with_table else None
    for model in (
        RedwoodDepthNoise(noise_multiplier=multiplier, distortion=table),
        GaussianDepthNoise(sigma=0.1 * multiplier),
    ):
        out = model.apply(depth, rng)
        assert out.shape == depth.shape and out.dtype == np.float32
        assert np.all(np.isfinite(out)) and out.min() >= 0.0 and out.max() <= 10.0
        assert np.all(out[depth == 0] == 0)
