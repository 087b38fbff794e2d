"""The experiment's output folder: one atomic file per finished episode, the fingerprint of
the settings (and of the numeric environment) that lets a stopped run resume."""

from __future__ import annotations

import ctypes
import glob
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.experiments.loc_ate.episode import EpisodeAte

#: Format of the per-episode files under ``out_dir/episodes``.
EPISODE_FORMAT_VERSION = 1


def _openblas_core(package_dir: str) -> str | None:
    """The kernel name the OpenBLAS shipped in ``<package>.libs`` picked, or None."""
    for lib in sorted(glob.glob(os.path.join(package_dir + ".libs", "*openblas*.so*"))):
        try:
            dll = ctypes.CDLL(lib)
        except OSError:
            continue
        for name in (
            "scipy_openblas_get_corename64_",
            "scipy_openblas_get_corename",
            "openblas_get_corename64_",
            "openblas_get_corename",
        ):
            fn = getattr(dll, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return str(fn().decode())
    return None


def numeric_environment() -> dict[str, Any]:
    """What the floating-point results depend on besides the code and the seed: numpy and
    scipy versions, numpy's AVX-512 extensions and the BLAS kernel each one's OpenBLAS picked
    for this CPU (None when it cannot be asked). The planar odometry's small linear solves go
    through BLAS, and kernels with and without FMA / AVX-512 round differently: house 1004
    (``seed_noisy``) gives 0.046 m planar odometry with OpenBLAS's SkylakeX kernel and 0.070
    m with its Haswell one (``OPENBLAS_CORETYPE``), the same code and recording."""
    import scipy

    simd: list[str] = []
    try:
        from numpy._core._multiarray_umath import __cpu_features__

        simd = sorted(k for k, v in __cpu_features__.items() if v and k.startswith("AVX512"))
    except ImportError:  # private numpy module; its absence only loses the record
        pass
    return {
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "blas_core": _openblas_core(os.path.dirname(np.__file__)),
        "scipy_blas_core": _openblas_core(os.path.dirname(scipy.__file__)),
        "avx512": simd,
    }


def _fingerprint(settings: dict[str, Any]) -> str:
    """Hash of everything an episode's numbers depend on (all settings but the episode
    count, which only says how many are run)."""
    keep = {k: v for k, v in settings.items() if k != "n_episodes"}
    return hashlib.sha256(json.dumps(keep, sort_keys=True).encode()).hexdigest()


def _episode_path(out_dir: Path, preset: str, episode: int) -> Path:
    return out_dir / "episodes" / f"{preset}_{episode:03d}.json"


def _load_episodes(
    out_dir: Path, resume: bool
) -> dict[tuple[str, int], tuple[str, Path, EpisodeAte]]:
    """Episodes already in ``out_dir`` with their settings' fingerprint and file (empty when
    none). Raises :class:`~semreg.errors.ConfigError` when some exist but ``resume`` is off,
    :class:`~semreg.errors.FormatError` for an unreadable file — before any episode runs;
    :func:`_resumable` checks the fingerprints once the settings are complete."""
    from semreg.errors import ConfigError, FormatError

    files = sorted((out_dir / "episodes").glob("*.json"))
    if not files:
        return {}
    if not resume:
        raise ConfigError(
            f"{out_dir} already holds {len(files)} episode(s); pass resume=True/--resume "
            "or another output folder"
        )
    found: dict[tuple[str, int], tuple[str, Path, EpisodeAte]] = {}
    for f in files:
        try:
            d = json.loads(f.read_text())
            version, fp, e = d["format_version"], d["fingerprint"], EpisodeAte(**d["episode"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise FormatError(f"{f} is not an episode file of this experiment ({exc})") from exc
        if version != EPISODE_FORMAT_VERSION:
            raise FormatError(f"{f} has format_version {version!r}")
        found[(e.preset, e.episode)] = (fp, f, e)
    return found


def _resumable(
    found: dict[tuple[str, int], tuple[str, Path, EpisodeAte]], fingerprint: str
) -> dict[tuple[str, int], EpisodeAte]:
    """The episodes of :func:`_load_episodes`; :class:`~semreg.errors.ConfigError` when one
    was run with other settings."""
    from semreg.errors import ConfigError

    for fp, f, _ in found.values():
        if fp != fingerprint:
            raise ConfigError(f"{f} was run with other settings (or BLAS kernel); cannot resume")
    return {key: e for key, (_, _, e) in found.items()}
