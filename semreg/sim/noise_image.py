"""Image noise: Redwood depth noise, Gaussian depth noise, Gaussian RGB noise.

:class:`RedwoodDepthNoise` follows the Redwood / CLAMS Kinect model (Choi, Zhou, Koltun,
"Robust Reconstruction of Indoor Scenes", CVPR 2015; Teichman et al., CLAMS) as habitat-sim's
``RedwoodDepthNoiseModel`` (CPU path) implements it. Per output pixel ``(j, i)``:

1. **Pixel jitter**: read from ``(round(j + 0.25·k·n₀), round(i + 0.25·k·n₁))``, clamped to
   the image (``n`` standard normal, ``k`` the noise multiplier). Only the rounded offset
   matters, so it is drawn from its exact discrete distribution (probabilities
   ``Φ((m + ½)/σ) − Φ((m − ½)/σ)``, σ = 0.25·k) with one uniform per axis — cheaper than a
   Gaussian draw and equal in distribution.
2. **Downsampling**: the read snaps to the even pixel below (``y − y mod 2``, ``x − x mod 2``),
   i.e. half resolution in 2×2 blocks.
3. Readings ``≥ max_depth`` (and 0) give no return (0).
4. **Distortion** (optional): the depth is divided by a factor ``f`` looked up in an
   80 × 80 × 5 table. The jittered pixel is rescaled to a 640 × 480 sensor; the table row is
   ``y₆₄₀ // 6``, the column ``x₄₈₀ // 8``; the five slices are depths 1, 3, 5, 7, 9 m,
   interpolated linearly (clamped at the ends). ``f < 1e-5`` gives no return. The table is the
   user's own ``redwood-depth-dist-model.npy`` (habitat-sim's format); semreg ships none, so
   without it this step is the identity.
5. **Disparity noise and quantisation**: ``disparity = 35.130 / z + 0.027778·k·n₂``, rounded
   to 1/8 steps, ``z' = 35.130 / disparity`` (no return if the rounded disparity is ≤ 0).

Finally the output is clipped to ``[0, max_depth]`` and pixels that were 0 (no return) in the
input stay 0. (habitat-sim lets a no-return pixel pick up a neighbour's depth through the
jitter; we keep "0 = invalid" stable instead.) The depth error therefore grows roughly with z²:
the quantisation step at depth z is about ``z² / (8·35.130)``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

from semreg._io import atomic_savez
from semreg.errors import FormatError, NoiseError
from semreg.geometry import MAX_DEPTH
from semreg.sim.noise_common import check_depth, check_rgb, check_rng, check_scalar

#: Redwood constants (habitat-sim / Redwood simdepth): baseline·focal term of the disparity,
#: σ of the disparity noise, quantisation steps per disparity unit, σ of the pixel jitter.
REDWOOD_BASELINE = 35.130
REDWOOD_DISPARITY_SIGMA = 0.027778
REDWOOD_QUANT_STEPS = 8.0
REDWOOD_JITTER_SIGMA = 0.25
#: Shape of the distortion table: rows (480/6), columns (640/8), depth slices (1,3,5,7,9 m).
DISTORTION_SHAPE = (80, 80, 5)
DISTORTION_FORMAT_VERSION = 1
_DISTORTION_KIND = "semreg.redwood_distortion"


# ---------------------------------------------------------------------- distortion table I/O
def _check_distortion(model: object) -> NDArray[np.float32]:
    if not isinstance(model, np.ndarray):
        raise NoiseError(f"distortion model must be a numpy array, got {type(model).__name__}")
    if model.size != int(np.prod(DISTORTION_SHAPE)) or model.ndim < 2:
        raise NoiseError(
            f"distortion model must hold {DISTORTION_SHAPE} = 80 rows x 80 columns x 5 depth "
            f"slices (any shape (80, ...) with 32000 values), got shape {model.shape}"
        )
    if model.shape[0] != DISTORTION_SHAPE[0]:
        raise NoiseError(f"distortion model must have 80 rows, got shape {model.shape}")
    if not np.issubdtype(model.dtype, np.floating) and not np.issubdtype(model.dtype, np.integer):
        raise NoiseError(f"distortion model must be numeric, got dtype {model.dtype}")
    m = np.ascontiguousarray(model, dtype=np.float32).reshape(DISTORTION_SHAPE)
    if not np.all(np.isfinite(m)) or np.any(m < 0):
        raise NoiseError("distortion model factors must be finite and >= 0")
    return m


def load_redwood_distortion(path: str | os.PathLike[str]) -> NDArray[np.float32]:
    """Load a Redwood distortion table, returned as (80, 80, 5) float32 factors.

    Accepts habitat-sim's ``redwood-depth-dist-model.npy`` (a bare ``.npy`` array of 32000
    values, 80 rows first) or a ``.npz`` written by :func:`save_redwood_distortion` (which
    carries ``format_version``).

    Raises:
        FormatError: missing/corrupt file, or an ``.npz`` of another kind or version.
        NoiseError: the array has the wrong size or holds negative/non-finite factors.
    """
    p = Path(path)
    if not p.is_file():
        raise FormatError(f"distortion model file not found: {p}")
    try:
        loaded = np.load(p, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise FormatError(f"cannot read distortion model {p}: {exc}") from exc
    if isinstance(loaded, np.ndarray):
        arr = loaded
    else:
        with loaded:
            keys = set(loaded.files)
            if not {"format_version", "kind", "model"} <= keys:
                raise FormatError(f"{p} is not a semreg distortion model (keys {sorted(keys)})")
            kind = str(loaded["kind"])
            version = int(loaded["format_version"])
            if kind != _DISTORTION_KIND:
                raise FormatError(f"{p} holds {kind!r}, not a Redwood distortion model")
            if version != DISTORTION_FORMAT_VERSION:
                raise FormatError(
                    f"{p} has format_version {version}; this semreg reads "
                    f"{DISTORTION_FORMAT_VERSION}"
                )
            arr = np.array(loaded["model"])
    return _check_distortion(arr)


def save_redwood_distortion(path: str | os.PathLike[str], model: NDArray[np.floating]) -> None:
    """Write a distortion table (80, 80, 5) atomically as ``.npz`` with ``format_version``."""
    m = _check_distortion(model)
    atomic_savez(
        path,
        format_version=np.int64(DISTORTION_FORMAT_VERSION),
        kind=np.str_(_DISTORTION_KIND),
        model=m,
    )


# ---------------------------------------------------------------------------- depth noise
def _rounded_normal_table(noise_multiplier: float) -> tuple[int, NDArray[np.float64] | None]:
    """CDF steps of ``K = floor(σ·n + 0.5)``, ``σ = 0.25·noise_multiplier``, n ~ N(0, 1).

    Returns ``(base, thresholds)`` such that ``K = base + #{t in thresholds : u >= t}`` for
    ``u ~ U[0, 1)``: thresholds are ``Φ((k + 0.5)/σ)``, dropping those within 2⁻⁵⁴ of 0 or 1
    (passed by every / no draw of ``rng.random`` but for a 2⁻⁵³ chance). For σ > 2 px the
    table would be long; ``thresholds`` is then None and K is computed as ``floor(σ·Φ⁻¹(u) +
    0.5)`` (same distribution).
    """
    sigma = REDWOOD_JITTER_SIGMA * noise_multiplier
    if sigma < 0.04:  # P(|K| >= 1) = 2·Φ(−0.5/σ) < 1e-35: no pixel ever moves
        return 0, np.zeros(0)
    if sigma > 2.0:
        return 0, None
    kmax = int(np.ceil(40.0 * sigma + 0.5))
    ks = np.arange(-kmax, kmax)
    thr = ndtr((ks + 0.5) / sigma)
    # Steps below the resolution of rng.random (2**-53) are passed by (almost) every draw.
    eps = 2.0**-54
    always = int(np.count_nonzero(thr <= eps))
    keep = thr[(thr > eps) & (thr < 1.0 - eps)]
    return -kmax + always, keep


def _as_2d(depth: NDArray[np.float32]) -> NDArray[np.float32]:
    return depth[..., 0] if depth.ndim == 3 else depth


@dataclass(frozen=True)
class RedwoodDepthNoise:
    """Redwood depth noise (see the module docstring for the exact steps).

    Args:
        noise_multiplier: scales the pixel jitter and the disparity noise (0 keeps only the
            2×2 downsampling, distortion and quantisation).
        distortion: optional (80, 80, 5) distortion factors (:func:`load_redwood_distortion`).
        max_depth: readings at or beyond it give no return; output clipped to it (metres).

    Raises:
        NoiseError: negative multiplier, non-positive max_depth, malformed distortion table.
    """

    noise_multiplier: float = 1.0
    distortion: NDArray[np.float32] | None = field(default=None, repr=False)
    max_depth: float = MAX_DEPTH
    _jitter_table: tuple[int, NDArray[np.float64] | None] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "noise_multiplier", check_scalar(self.noise_multiplier, "noise_multiplier")
        )
        md = check_scalar(self.max_depth, "max_depth")
        if md <= 0:
            raise NoiseError(f"max_depth must be > 0, got {md}")
        object.__setattr__(self, "max_depth", md)
        if self.distortion is not None:
            object.__setattr__(self, "distortion", _check_distortion(self.distortion))
        object.__setattr__(self, "_jitter_table", _rounded_normal_table(self.noise_multiplier))

    def _jitter_offsets(self, u: NDArray[np.float64]) -> NDArray[np.int32]:
        """Integer pixel offsets ``floor(0.25·k·n + 0.5)`` from uniforms ``u`` in [0, 1)."""
        base, thresholds = self._jitter_table
        if thresholds is None:
            sigma = REDWOOD_JITTER_SIGMA * self.noise_multiplier
            z = ndtri(np.clip(u, 2.0**-60, None))
            return np.clip(np.floor(sigma * z + 0.5), -(2**30), 2**30).astype(np.int32)
        out = np.full(u.shape, base, dtype=np.int32)
        if len(thresholds) <= 8:
            for t in thresholds:
                out += u >= t
        else:
            out += np.searchsorted(thresholds, u, side="right").astype(np.int32)
        return out

    @classmethod
    def from_file(
        cls,
        path: str | os.PathLike[str],
        noise_multiplier: float = 1.0,
        max_depth: float = MAX_DEPTH,
    ) -> RedwoodDepthNoise:
        """A model with the distortion table of ``path`` (see :func:`load_redwood_distortion`)."""
        return cls(noise_multiplier, load_redwood_distortion(path), max_depth)

    def apply(self, depth: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        """Noisy copy of a depth image.

        Args:
            depth: (H, W) or (H, W, 1) float32 z-depth in metres, 0 = no return.
            rng: random generator (2·H·W uniforms and H·W standard normals are drawn).

        Returns:
            float32 array of the input's shape, metres in ``[0, max_depth]``, 0 = no return.
        """
        check_depth(depth)
        check_rng(rng)
        d_in = _as_2d(depth)
        h, w = d_in.shape
        k = np.float32(self.noise_multiplier)

        # 1-2. jitter (rounded, clamped) and snap to the 2x2 block. The rounded offset
        # floor(0.25·k·n + 0.5) is drawn from its exact discrete distribution with uniforms.
        u = rng.random((2, h, w))
        y = np.clip(np.arange(h, dtype=np.int32)[:, None] + self._jitter_offsets(u[0]), 0, h - 1)
        x = np.clip(np.arange(w, dtype=np.int32)[None, :] + self._jitter_offsets(u[1]), 0, w - 1)
        d = np.take(d_in, ((y & ~1) * w + (x & ~1)).ravel()).reshape(h, w)

        # 3. out of range or no return.
        valid = (d > 0) & (d < np.float32(self.max_depth))

        # 4. distortion lookup on the 640 x 480 sensor the model was built for.
        if self.distortion is not None:
            # table cell of every image row / column on the 640 x 480 sensor
            sx = 639.0 / (w - 1) if w > 1 else 0.0
            sy = 479.0 / (h - 1) if h > 1 else 0.0
            col = ((np.arange(w) * sx + 0.5).astype(np.int32) // 8).astype(np.int32)
            row = ((np.arange(h) * sy + 0.5).astype(np.int32) // 6).astype(np.int32)
            base = (row[y] * DISTORTION_SHAPE[1] + col[x]) * DISTORTION_SHAPE[2]
            i2 = ((d + 1) * np.float32(0.5)).astype(np.int32)
            i1 = i2 - 1
            a = (d - (i1 * 2 + 1).astype(np.float32)) * np.float32(0.5)
            table = self.distortion.ravel()
            f = (1 - a) * table[base + np.clip(i1, 0, 4)] + a * table[base + np.minimum(i2, 4)]
            valid &= f >= np.float32(1e-5)
            d = d / np.where(valid, f, np.float32(1.0))

        # 5. disparity noise and 1/8 quantisation.
        safe = np.where(valid, d, np.float32(1.0))
        noise = rng.standard_normal((h, w), dtype=np.float32)
        disp = np.float32(REDWOOD_BASELINE) / safe + noise * (
            np.float32(REDWOOD_DISPARITY_SIGMA) * k
        )
        steps = np.rint(disp * np.float32(REDWOOD_QUANT_STEPS))
        valid &= steps > np.float32(1e-5)
        out = np.float32(REDWOOD_BASELINE * REDWOOD_QUANT_STEPS) / np.where(
            valid, steps, np.float32(1.0)
        )
        out = np.where(valid & (d_in > 0), out, np.float32(0.0))
        res: NDArray[np.float32] = np.clip(out, 0.0, self.max_depth).astype(np.float32)
        return res.reshape(depth.shape)


@dataclass(frozen=True)
class GaussianDepthNoise:
    """Additive Gaussian depth noise on valid pixels: ``z' = z + N(0, (σ + σ_per_m·z)²)``.

    Readings pushed to ≤ 0 become no return (0); the output is clipped to ``max_depth``;
    pixels that were 0 stay 0.

    Args:
        sigma: constant σ, metres.
        sigma_per_m: σ growth per metre of depth (dimensionless).
        max_depth: output clip, metres.

    Raises:
        NoiseError: negative or non-finite σ, non-positive max_depth.
    """

    sigma: float = 0.01
    sigma_per_m: float = 0.0
    max_depth: float = MAX_DEPTH

    def __post_init__(self) -> None:
        object.__setattr__(self, "sigma", check_scalar(self.sigma, "sigma"))
        object.__setattr__(self, "sigma_per_m", check_scalar(self.sigma_per_m, "sigma_per_m"))
        md = check_scalar(self.max_depth, "max_depth")
        if md <= 0:
            raise NoiseError(f"max_depth must be > 0, got {md}")
        object.__setattr__(self, "max_depth", md)

    def apply(self, depth: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        """Noisy copy of ``depth`` ((H, W) or (H, W, 1) float32 metres, 0 = no return)."""
        check_depth(depth)
        check_rng(rng)
        std = np.float32(self.sigma) + np.float32(self.sigma_per_m) * depth
        out = depth + std * rng.standard_normal(depth.shape, dtype=np.float32)
        out = np.where((depth > 0) & (out > 0), out, np.float32(0.0))
        np.clip(out, 0.0, self.max_depth, out=out)
        return out.astype(np.float32, copy=False)


# ------------------------------------------------------------------------------ RGB noise
@dataclass(frozen=True)
class GaussianRGBNoise:
    """habitat-sim's ``GaussianNoiseModel`` for colour images.

    ``rgb' = uint8(clip(rgb/255 + intensity_constant·(mean + sigma·n), 0, 1)·255)`` with
    ``n`` standard normal per pixel and channel (the uint8 cast truncates, as habitat's does).
    Defaults are habitat's (0.2, 0, 1: noise σ ≈ 51 grey levels).

    Args:
        intensity_constant: scale of the noise in units of full intensity.
        mean: mean of the noise before scaling.
        sigma: σ of the noise before scaling.

    Raises:
        NoiseError: negative/non-finite intensity_constant or sigma, non-finite mean.
    """

    intensity_constant: float = 0.2
    mean: float = 0.0
    sigma: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "intensity_constant",
            check_scalar(self.intensity_constant, "intensity_constant"),
        )
        object.__setattr__(self, "mean", check_scalar(self.mean, "mean", minimum=-np.inf))
        object.__setattr__(self, "sigma", check_scalar(self.sigma, "sigma"))

    def apply(self, rgb: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
        """Noisy copy of ``rgb`` ((H, W, 3) uint8)."""
        check_rgb(rgb)
        check_rng(rng)
        n = rng.standard_normal(rgb.shape, dtype=np.float32)
        scale = np.float32(self.intensity_constant * 255.0)
        offset = np.float32(self.intensity_constant * self.mean * 255.0)
        out = rgb.astype(np.float32) + (n * (scale * np.float32(self.sigma)) + offset)
        np.clip(out, 0.0, 255.0, out=out)
        return out.astype(np.uint8)
