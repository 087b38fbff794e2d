"""Synthetic-episode localisation experiment: ATE of dead reckoning, KISS-ICP, filter and
pose graph (clean and with injected false loop closures) in simulated houses.

Per episode: a procedurally generated house (``semreg.sim.generate_house``), an
:class:`~semreg.sim.Env` with a noise preset, and a simple depth-aware exploring policy
(:func:`explore_action`: forward while the centre of the view is clear, otherwise turn a
random 30–90° away; occasional random short turns). The observations are recorded once;
odometry is run once per registration backend (KISS-ICP and planar, reported as
``icp_kiss`` / ``icp_planar``; the backend the graph does not use runs as a comparator with
its own setting, :func:`comparator_config`) and the configured backend's run is replayed
(:meth:`localization.Localizer.step_odometry`) into the filter and pose-graph estimators so
they see identical odometry. For the outlier rows, false loop
closures are injected through :meth:`localization.Localizer.add_loop_closure` at random steps
(half between poses within 2 m in the current estimate, half between random poses; the
measurement a plausible-looking random relative pose within 1 m / 0.8 rad that is wrong by at
least 0.3 m or 0.15 rad), so that they form the given fraction of all closures.

Where a preset's odometer calibration is on (``seed_noisy``), one run of its odometry in a
separate house (:data:`CALIBRATION_HOUSE`) comes first, and its calibration's offsets and
prior σ start every episode's calibration (:func:`with_stored_calibration`; the KISS-ICP
comparator keeps
the library's calibration, :data:`KISS_COMPARATOR_CALIBRATION`).

ATE is the translation RMSE against ground truth without alignment (every estimator starts at
the true start pose); the SE(2)-aligned ATE is reported too.

With an output folder every finished episode is written at once (``episodes/``), so a run
that stops is resumed (``resume=True`` / ``--resume``) without re-running what it has. The
numbers are reproducible on one machine; across machines they also depend on the BLAS
kernel (:func:`numeric_environment`, recorded in the settings): the planar odometry's small
solves round differently with and without FMA, and ``seed_noisy`` episodes whose decisions
sit at a threshold then diverge.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import hashlib
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from localization import CameraModel, Localizer, LocalizerConfig
from localization.errors import LocalizationConfigError, LocalizationError
from localization.factories import OdometryBackend, make_loop_params, make_odometry
from localization.geometry import se2_between, se2_integrate, wrap_angle
from localization.odometry import OdometryStep
from localization.presets import SIM_NOISE_SENSOR
from localization.trajectory import ate

FloatArray = NDArray[np.float64]

#: ``icp_kiss`` / ``icp_planar``: odometry alone with each registration backend; the filter
#: and the pose graph use the configured one (``config.icp.backend``), which is "(b)".
METHODS = ("dead_reckoning", "icp_kiss", "icp_planar", "filter", "pose_graph")
BACKENDS = ("kiss", "planar")


def explore_action(
    depth: NDArray[np.float32], collided: bool, rng: np.random.Generator, state: dict[str, Any]
) -> str:
    """Next action of the exploring policy (see the module docstring); ``state`` carries the
    pending turn between calls."""
    if state.get("turns", 0) > 0:
        state["turns"] -= 1
        return str(state["dir"])
    d = depth[..., 0] if depth.ndim == 3 else depth
    h, w = d.shape
    centre = d[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
    valid = centre[centre > 0]
    blocked = valid.size < centre.size // 4 or float(np.percentile(valid, 10)) < 0.7
    if blocked or collided:
        state["dir"] = str(rng.choice(["left", "right"]))
        state["turns"] = int(rng.integers(2, 9))
        return str(state["dir"])
    if rng.random() < 0.05:
        state["dir"] = str(rng.choice(["left", "right"]))
        state["turns"] = int(rng.integers(0, 3))
        return str(state["dir"])
    return "forward"


@dataclass(frozen=True)
class Recording:
    """One simulated episode: depth (T, H, W) float32, reported odometry (T, 3), true poses
    (T, 3), collisions, the camera."""

    depth: NDArray[np.float32]
    odometry: FloatArray
    poses: FloatArray
    collisions: int
    camera: CameraModel


def record_episode(preset: str, house_seed: int, steps: int, size: int) -> Recording:
    """Simulate ``steps`` actions of the exploring policy in house ``house_seed``."""
    from semreg.sim import Env, EnvConfig, generate_house

    house = generate_house(seed=house_seed)
    env = Env(house, EnvConfig(width=size, height=size, noise=preset), seed=house_seed)
    rng = np.random.default_rng(house_seed + 12345)
    obs = env.reset()
    depth = np.empty((steps + 1, size, size), np.float32)
    odo = np.zeros((steps + 1, 3))
    poses = np.zeros((steps + 1, 3))
    state: dict[str, Any] = {}
    collisions = 0
    for k in range(steps + 1):
        depth[k] = obs["depth"][..., 0]
        odo[k] = obs["odometry"]
        poses[k] = obs["pose"]
        collisions += bool(obs["collided"])
        if k < steps:
            obs = env.step(explore_action(obs["depth"], bool(obs["collided"]), rng, state))
    cfg = env.config
    cam = CameraModel.from_hfov(size, size, cfg.hfov_deg, cfg.camera_height)
    return Recording(depth, odo, poses, collisions, cam)


@dataclass(frozen=True)
class EpisodeAte:
    """ATE (m) per method for one episode, unaligned and SE(2)-aligned, plus diagnostics."""

    preset: str
    episode: int
    house_seed: int
    steps: int
    backend: str
    ate: dict[str, float]
    ate_aligned: dict[str, float]
    loop_closures: int
    injected: dict[str, int]
    false_kept: dict[str, int]
    icp_fallbacks: int
    collisions: int
    seconds: float


def _false_closure(
    rng: np.random.Generator, est: FloatArray, truth: FloatArray, k: int, min_gap: int
) -> tuple[int, FloatArray]:
    last = k - min_gap
    near = np.flatnonzero(np.linalg.norm(est[: last + 1, :2] - est[k, :2], axis=1) < 2.0)
    j = (
        int(rng.choice(near))
        if (len(near) and rng.random() < 0.5)
        else int(rng.integers(0, last + 1))
    )
    true_rel = se2_between(truth[j], truth[k])
    for _ in range(100):
        r = 1.0 * math.sqrt(rng.random())
        a = rng.uniform(-math.pi, math.pi)
        z = np.array([r * math.cos(a), r * math.sin(a), rng.uniform(-0.8, 0.8)])
        err = se2_between(true_rel, z)
        if math.hypot(err[0], err[1]) > 0.3 or abs(float(wrap_angle(err[2]))) > 0.15:
            return j, z
    return j, true_rel + np.array([1.0, 0.0, 0.0])


def _run_odometry(
    config: LocalizerConfig, rec: Recording
) -> tuple[OdometryBackend, list[OdometryStep]]:
    """``config``'s odometry over the recording (the first frame without a motion) → the
    odometry (its state at the end) and its steps."""
    odo = make_odometry(config, rec.camera)
    n = len(rec.poses)
    return odo, [odo.step(rec.depth[k], rec.odometry[k] if k else np.zeros(3)) for k in range(n)]


def run_episode(
    rec: Recording,
    config: LocalizerConfig,
    outlier_fractions: Sequence[float],
    rng: np.random.Generator,
    graph_only: bool = False,
    comparator: LocalizerConfig | None = None,
) -> tuple[dict[str, FloatArray], dict[str, int], dict[str, int], int, int]:
    """All estimators on one recording → (trajectories, injected, false kept, closures,
    ICP fallbacks). ``graph_only``: only dead reckoning, the configured backend's odometry
    and the pose graph (clean and with outliers) — the same numbers for those, and the
    same random draws, at about a third of the cost (for re-running a graph change).
    ``comparator``: the setting of the other backend's odometry (default: ``config`` with
    that backend; the experiment passes :func:`comparator_config`)."""
    gt = rec.poses
    n = len(gt)
    trajs: dict[str, FloatArray] = {"dead_reckoning": se2_integrate(gt[0], rec.odometry[1:])}
    runs: dict[str, list[OdometryStep]] = {}
    for backend in (config.icp.backend,) if graph_only else BACKENDS:
        if backend == config.icp.backend:
            cfg_b = config
        elif comparator is not None and comparator.icp.backend == backend:
            cfg_b = comparator
        else:
            cfg_b = config.updated(icp={"backend": backend})
        runs[backend] = _run_odometry(cfg_b, rec)[1]
        trajs[f"icp_{backend}"] = se2_integrate(
            gt[0], np.array([s.delta for s in runs[backend][1:]])
        )
    steps = runs[config.icp.backend]
    fallbacks = sum(s.fallback is not None for s in steps[1:])
    for mode in ("pose_graph",) if graph_only else ("filter", "pose_graph"):
        loc = Localizer(config.updated(mode=mode), rec.camera, gt[0])
        for k in range(n):
            loc.step_odometry(steps[k], rec.odometry[k] if k else np.zeros(3))
        if mode == "pose_graph":
            assert loc.graph is not None
            loc.verify_loop_closures()  # final batch GNC check of the pending closures
            n_true = sum(1 for c in loc.graph.loop_closures if c.active)
        trajs[mode] = loc.trajectory()
    injected: dict[str, int] = {}
    kept: dict[str, int] = {}
    lc_cov = make_loop_params(config).covariance()
    min_gap = config.loop.min_gap
    for f in outlier_fractions:
        if f <= 0:
            continue
        name = f"pose_graph_out{round(100 * f)}"
        n_false = max(1, round(f / (1.0 - f) * max(n_true, 1)))
        at = set(
            rng.choice(
                np.arange(min_gap, n), size=min(n_false, n - min_gap), replace=False
            ).tolist()
        )
        loc = Localizer(config.updated(mode="pose_graph"), rec.camera, gt[0])
        false_ids: list[int] = []
        for k in range(n):
            loc.step_odometry(steps[k], rec.odometry[k] if k else np.zeros(3))
            if k in at:
                assert loc.graph is not None
                j, z = _false_closure(rng, loc.graph.estimate(), gt, k, min_gap)
                dec, _ = loc.add_loop_closure(j, k, z, lc_cov)
                if dec.closure_id is not None:  # accepted, or parked (may be re-admitted)
                    false_ids.append(dec.closure_id)
        assert loc.graph is not None
        loc.verify_loop_closures()
        trajs[name] = loc.trajectory()
        injected[name] = len(at)
        kept[name] = sum(1 for c in false_ids if loc.graph.loop_closures[c].active)
    return trajs, injected, kept, n_true, fallbacks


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


@dataclass
class LocalizationAteResult:
    """All episodes plus the settings that produced them."""

    settings: dict[str, Any]
    episodes: list[EpisodeAte] = field(default_factory=list)

    def methods(self) -> list[str]:
        """Method names in table order."""
        seen: list[str] = []
        for e in self.episodes:
            for m in e.ate:
                if m not in seen:
                    seen.append(m)
        return seen

    def summary(self) -> list[dict[str, Any]]:
        """Per preset: mean/median ATE per method and the issue's target checks."""
        rows = []
        for preset in dict.fromkeys(e.preset for e in self.episodes):
            eps = [e for e in self.episodes if e.preset == preset]
            row: dict[str, Any] = {"preset": preset, "episodes": len(eps)}
            for m in self.methods():
                vals = np.array([e.ate[m] for e in eps if m in e.ate])
                al = np.array([e.ate_aligned[m] for e in eps if m in e.ate_aligned])
                row[f"{m}_mean"] = float(vals.mean())
                row[f"{m}_median"] = float(np.median(vals))
                row[f"{m}_aligned_mean"] = float(al.mean())
            c = np.array([e.ate["pose_graph"] for e in eps])
            b = np.array([e.ate[f"icp_{e.backend}"] for e in eps])
            row["backend"] = eps[0].backend
            a = np.array([e.ate["dead_reckoning"] for e in eps])
            row["graph_over_dr"] = float(c.mean() / a.mean())
            row["episodes_graph_worse_than_icp_10pct"] = int(np.sum(c > 1.1 * b))
            for m in self.methods():
                if m.startswith("pose_graph_out"):
                    o = np.array([e.ate[m] for e in eps])
                    row[f"{m}_over_clean"] = float(o.mean() / c.mean())
                    row[f"{m}_max_episode_ratio"] = float(np.max(o / np.maximum(c, 1e-9)))
            rows.append(row)
        return rows

    def to_markdown(self) -> str:
        """The results table (Markdown)."""
        ms = self.methods()
        lines = [
            "| preset | episodes | " + " | ".join(ms) + " |",
            "| --- | --- | " + " | ".join("---" for _ in ms) + " |",
        ]
        for row in self.summary():
            cells = [f"{row[f'{m}_mean']:.3f} ({row[f'{m}_median']:.3f})" for m in ms]
            lines.append(f"| {row['preset']} | {row['episodes']} | " + " | ".join(cells) + " |")
        lines.append("")
        lines.append("SE(2)-aligned ATE, mean:")
        lines.append("")
        lines.append("| preset | " + " | ".join(ms) + " |")
        lines.append("| --- | " + " | ".join("---" for _ in ms) + " |")
        for row in self.summary():
            cells = [f"{row[f'{m}_aligned_mean']:.3f}" for m in ms]
            lines.append(f"| {row['preset']} | " + " | ".join(cells) + " |")
        lines.append("")
        lines.append(
            "| preset | (b) = odometry backend | (c)/(a) | episodes (c) > 1.1·(b) "
            "| outliers / clean (mean; worst episode) |"
        )
        lines.append("| --- | --- | --- | --- | --- |")
        for row in self.summary():
            outs = "; ".join(
                f"{m.removeprefix('pose_graph_out')} %: {row[f'{m}_over_clean']:.2f} "
                f"({row[f'{m}_max_episode_ratio']:.2f})"
                for m in ms
                if m.startswith("pose_graph_out")
            )
            lines.append(
                f"| {row['preset']} | icp_{row['backend']} | {row['graph_over_dr']:.3f} | "
                f"{row['episodes_graph_worse_than_icp_10pct']} / {row['episodes']} | {outs} |"
            )
        return "\n".join(lines) + "\n"

    def to_json(self) -> dict[str, Any]:
        """JSON-serialisable dict (``format_version`` 1)."""
        return {
            "format_version": 1,
            "settings": self.settings,
            "summary": self.summary(),
            "episodes": [asdict(e) for e in self.episodes],
        }


def _run_one(
    preset: str,
    seed: int,
    ep: int,
    steps: int,
    image_size: int,
    config: LocalizerConfig,
    outlier_fractions: Sequence[float],
    graph_only: bool,
    comparator: LocalizerConfig | None = None,
) -> EpisodeAte:
    """Record and run episode ``ep`` of ``seed`` (house ``seed * 1000 + ep``)."""
    t0 = time.perf_counter()
    house_seed = seed * 1000 + ep
    rec = record_episode(preset, house_seed, steps, image_size)
    rng = np.random.default_rng([seed, ep, 99])
    trajs, injected, kept, n_lc, fb = run_episode(
        rec, config, outlier_fractions, rng, graph_only, comparator
    )
    return EpisodeAte(
        preset=preset,
        episode=ep,
        house_seed=house_seed,
        steps=steps,
        backend=config.icp.backend,
        ate={m: ate(t, rec.poses).rmse for m, t in trajs.items()},
        ate_aligned={m: ate(t, rec.poses, align=True).rmse for m, t in trajs.items()},
        loop_closures=n_lc,
        injected=injected,
        false_kept=kept,
        icp_fallbacks=fb,
        collisions=rec.collisions,
        seconds=time.perf_counter() - t0,
    )


def run_localization_ate(
    n_episodes: int = 20,
    steps: int = 500,
    presets: Sequence[str] = ("seed_noisy", "actuation_only"),
    outlier_fractions: Sequence[float] = (0.0, 0.1, 0.3),
    seed: int = 0,
    image_size: int = 128,
    config: LocalizerConfig | None = None,
    progress: Any = None,
    configs: dict[str, LocalizerConfig] | None = None,
    graph_only: bool = False,
    out_dir: Path | None = None,
    resume: bool = False,
    warm_start: bool = True,
) -> LocalizationAteResult:
    """Run the experiment (see the module docstring). House/episode seeds are
    ``seed * 1000 + episode``; ``progress(preset, episode, EpisodeAte)`` is called after each
    episode when given (also for one taken from an earlier run). ``configs`` (per preset)
    overrides ``config`` and the defaults; ``graph_only`` runs only the graph and its odometry
    (:func:`run_episode`). ``out_dir``: each finished episode is written to
    ``out_dir/episodes/`` at once; ``resume`` takes the episodes found there (same settings
    and numeric environment, else :class:`~semreg.errors.ConfigError`) instead of running
    them again. ``warm_start``: each preset's odometer calibration (where it is on, has
    neither ``initial_offsets`` nor ``initial_sigma`` and the backend is planar) starts from
    :func:`with_stored_calibration`, run once before the episodes (after the output folder's
    own checks); the KISS-ICP comparator keeps :data:`KISS_COMPARATOR_CALIBRATION`."""
    from semreg._io import atomic_write_json
    from semreg.errors import ConfigError

    if n_episodes < 1 or steps < 10 or image_size < 16:
        raise ConfigError("need n_episodes >= 1, steps >= 10, image_size >= 16")
    if any(not 0.0 <= f < 1.0 for f in outlier_fractions):
        raise ConfigError(f"outlier fractions must be in [0, 1), got {outlier_fractions}")
    cfgs = {p: (configs or {}).get(p) or config or default_experiment_config(p) for p in presets}
    # a refused folder is refused before the calibration run
    found = _load_episodes(out_dir, resume) if out_dir is not None else {}
    stored: list[str] = []  # the presets whose calibration starts from the calibration run
    if warm_start:
        warm = {p: with_stored_calibration(c, p, steps, image_size) for p, c in cfgs.items()}
        stored = [p for p in presets if warm[p] is not cfgs[p]]
        cfgs = warm
    comps = {p: comparator_config(cfgs[p], p) for p in presets}
    settings: dict[str, Any] = {
        "n_episodes": n_episodes,
        "steps": steps,
        "presets": list(presets),
        "outlier_fractions": list(outlier_fractions),
        "seed": seed,
        "image_size": image_size,
        "graph_only": graph_only,
        "config": {p: c.model_dump(mode="json") for p, c in cfgs.items()},
        "numerics": numeric_environment(),
    }
    if stored:  # only where a calibration run gave the offsets and σ: other runs' files stay valid
        settings["calibration_house"] = {p: CALIBRATION_HOUSE for p in stored}
    if not graph_only:  # a graph-only run does not run the comparator: its files stay valid
        settings["comparator"] = {p: c.model_dump(mode="json") for p, c in comps.items()}
    result = LocalizationAteResult(settings=settings)
    fingerprint = _fingerprint(result.settings)
    done = _resumable(found, fingerprint)
    for preset in presets:
        for ep in range(n_episodes):
            e = done.get((preset, ep))
            if e is None:
                e = _run_one(
                    preset,
                    seed,
                    ep,
                    steps,
                    image_size,
                    cfgs[preset],
                    outlier_fractions,
                    graph_only,
                    comps[preset],
                )
                if out_dir is not None:
                    atomic_write_json(
                        _episode_path(out_dir, preset, ep),
                        {
                            "format_version": EPISODE_FORMAT_VERSION,
                            "fingerprint": fingerprint,
                            "episode": asdict(e),
                        },
                    )
            result.episodes.append(e)
            if progress is not None:
                progress(preset, ep, e)
    return result


#: The house of the calibration run that gives the stored calibration
#: (:func:`with_stored_calibration`): outside the experiment's houses (``seed * 1000 +
#: episode``, 0–9019 for seeds 0–9) and the online pipeline's (900001–900020).
CALIBRATION_HOUSE = 99_999


def default_experiment_config(preset: str = "seed_noisy") -> LocalizerConfig:
    """The Localizer setting of noise ``preset``: the library's sensor profile
    (:data:`localization.presets.SIM_NOISE_SENSOR`: ``seed_noisy`` →
    ``biased_odometer``, ``actuation_only`` → ``commanded_motion``, ``none`` → ``exact``;
    docstrings of :mod:`localization.presets` say why each choice). The experiment also
    starts a ``biased_odometer`` run from a stored calibration
    (:func:`with_stored_calibration`); that belongs to the robot, not to the config.
    :class:`LocalizationConfigError` for a preset without a profile."""
    sensor = SIM_NOISE_SENSOR.get(preset)
    if sensor is None:
        raise LocalizationConfigError(
            f"no localization profile for noise preset {preset!r}; "
            f"expected one of {sorted(SIM_NOISE_SENSOR)}"
        )
    return LocalizerConfig.preset(sensor)


#: The KISS-ICP comparator's reported-motion prior per preset, where it is not the graph
#: setting's: under ``seed_noisy`` the library's default σ, with which every full table's
#: KISS-ICP column was measured. :data:`SEED_NOISY_PRIOR_SETTING` is chosen for the planar
#: MAP step; on KISS-ICP it widens the correction gate (the registration's χ² against the
#: prior), which then passes registrations that lost track (house 1019: KISS-ICP 0.274 →
#: 5.343 m; over the 200 ``seed_noisy`` episodes 0.263 → 0.376 m mean).
KISS_COMPARATOR_NOISE: dict[str, dict[str, float]] = {
    "seed_noisy": {"prior_theta": 0.01, "prior_theta_per_rad": 0.1},
}


@dataclass(frozen=True)
class StoredCalibration:
    """What a calibration run leaves for the next runs: the calibration's ``class_offsets``
    ``(o_ρ small, o_ρ moves, o_θ small, o_θ turns)`` (m, m, rad, rad) and its calibrated
    prior's ``sigma`` ``(σ_xy [m], σ_θ [rad])``
    (:attr:`localization.calibration.OdometerCalibration.prior_sigma`)."""

    offsets: tuple[float, float, float, float]
    sigma: tuple[float, float]

    def overrides(self) -> dict[str, list[float]]:
        """The ``calibration`` section's fields that start a run from it."""
        return {"initial_offsets": list(self.offsets), "initial_sigma": list(self.sigma)}


def stored_calibration(
    config: LocalizerConfig, preset: str, steps: int, image_size: int
) -> StoredCalibration | None:
    """The odometer calibration the robot brings to the experiment's houses: ``config``'s
    odometry run over one episode of ``preset`` in :data:`CALIBRATION_HOUSE` (``steps``
    steps, ``image_size``² depth), its calibration's ``class_offsets`` and ``prior_sigma``
    at the end. None when the calibration is off or never had enough samples.
    Deterministic (the house, the policy and the noise are seeded)."""
    if not config.calibration.enabled:
        return None
    odo, _ = _run_odometry(config, record_episode(preset, CALIBRATION_HOUSE, steps, image_size))
    cal = odo.calibration
    if cal is None or cal.prior_sigma is None:
        return None
    return StoredCalibration(cal.class_offsets, cal.prior_sigma)


def with_stored_calibration(
    config: LocalizerConfig, preset: str, steps: int, image_size: int
) -> LocalizerConfig:
    """``config`` with :func:`stored_calibration` as its calibration's ``initial_offsets``
    and ``initial_sigma`` (unchanged when the calibration is off, already has either, or the
    calibration run never calibrated). An odometer's systematic error and its spread belong
    to the robot, not the house, so a calibration learnt once is where a run starts. With
    neither, the first ``min_samples`` steps of every episode take the biased report (house
    3001: 12 partial turns in place facing one wall at steps 36–48, each over-reported by
    2.5 cm, before the calibration has its 30 samples); with the offsets
    alone they take the uncalibrated σ (``SEED_NOISY_PRIOR_SETTING``: 1.7° and more per
    step, for a corrected report accurate to 0.06°), and the scan matcher's heading errors
    on a young map turn the whole run (house 8002, step 10: 1.2°;
    docs/results). Only for the planar backend: KISS-ICP was measured worse with the stored
    offsets (:data:`KISS_COMPARATOR_CALIBRATION`), and a KISS-ICP config is returned
    unchanged."""
    c = config.calibration
    given = c.initial_offsets is not None or c.initial_sigma is not None
    if not c.enabled or given or config.icp.backend != "planar":
        return config
    stored = stored_calibration(config, preset, steps, image_size)
    if stored is None:
        return config
    return config.updated(calibration=stored.overrides())


#: The KISS-ICP comparator's calibration: the library's online calibration only, without the
#: planar setting's pooled classes and stored calibration. With both, over the first 17
#: ``seed_noisy`` episodes, KISS-ICP's mean ATE went 0.138 -> 0.209 m (house 2: 0.114 ->
#: 0.619 m) while the planar odometry's went 0.059 -> 0.045 m; the comparator keeps the
#: calibration every earlier table measured it with (docs/results).
KISS_COMPARATOR_CALIBRATION: dict[str, Any] = {
    "initial_offsets": None,
    "initial_sigma": None,
    "pool_classes": False,
}


def comparator_config(config: LocalizerConfig, preset: str) -> LocalizerConfig:
    """The setting of the comparator odometry the graph does not use: ``config`` with the
    other backend (KISS-ICP for a planar graph, planar for a KISS-ICP one) and, for KISS-ICP,
    the preset's :data:`KISS_COMPARATOR_NOISE` over its ``noise`` section, so a prior
    tuned for the planar step does not change the comparator (issue's (b)), and
    :data:`KISS_COMPARATOR_CALIBRATION` over its ``calibration`` section."""
    other = "kiss" if config.icp.backend != "kiss" else "planar"
    cfg = config.updated(icp={"backend": other})
    if other != "kiss":
        return cfg
    cfg = cfg.updated(calibration=KISS_COMPARATOR_CALIBRATION)
    noise = KISS_COMPARATOR_NOISE.get(preset)
    return cfg.updated(noise=noise) if noise else cfg


def earlier_settings(config: LocalizerConfig) -> LocalizerConfig:
    """``config`` as the graph ran before the pairwise-consistency check, the information
    test and the wider closure covariance were added (for the before/after table)."""
    d = config.model_dump()
    d["graph"] = {**d["graph"], "pcm_chi2": None, "min_drift_ratio": 0.0}
    d["loop"] = {**d["loop"], "sigma_xy": 0.04, "sigma_theta": 0.025}
    return LocalizerConfig(**d)


def with_overrides(config: LocalizerConfig, overrides: Sequence[str]) -> LocalizerConfig:
    """``config`` with ``SECTION.KEY=VALUE`` overrides (VALUE parsed as JSON, e.g.
    ``planar.anchors=3``, ``loop.sigma_xy=0.03``); raises :class:`ValueError` for a malformed
    item and :class:`~localization.errors.LocalizationConfigError` for an unknown key or bad
    value."""
    d = config.model_dump()
    for item in overrides:
        key, sep, raw = item.partition("=")
        section, dot, name = key.partition(".")
        if not (sep and dot and section and name):
            raise ValueError(f"override {item!r} is not SECTION.KEY=VALUE")
        if not isinstance(d.get(section), dict):
            raise LocalizationConfigError(f"override {item!r}: no config section {section!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ValueError(f"override {item!r}: VALUE is not JSON ({exc})") from exc
        d[section] = {**d[section], name: value}
    return LocalizerConfig(**d)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m evaluation.experiments.localization_ate [--episodes N] ...``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--presets", nargs="+", default=["seed_noisy", "actuation_only"])
    ap.add_argument("--outliers", nargs="+", type=float, default=[0.0, 0.1, 0.3])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", type=int, default=128, help="depth image side (pixels)")
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for results.json / table.md and the finished episodes (episodes/)",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="take the episodes already in --out (same settings) instead of running them",
    )
    ap.add_argument(
        "--before",
        action="store_true",
        help="the earlier settings: no pairwise-consistency check, no information test, "
        "closure sigma 0.04 m / 0.025 rad",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=JSON",
        help="override one LocalizerConfig field of every preset's setting, e.g. "
        "planar.anchors=3 (repeatable)",
    )
    ap.add_argument(
        "--graph-only",
        action="store_true",
        help="only dead reckoning, the graph's own odometry and the pose graph (same numbers "
        "and draws for those; skips KISS-ICP and the filter)",
    )
    ap.add_argument(
        "--no-warm-start",
        action="store_true",
        help="start every episode's odometer calibration from nothing instead of the "
        "calibration run's offsets and prior σ (house CALIBRATION_HOUSE)",
    )
    args = ap.parse_args(argv)

    def progress(preset: str, ep: int, e: EpisodeAte) -> None:
        cells = " ".join(f"{m}={v:.3f}" for m, v in e.ate.items())
        print(
            f"[{preset} {ep}] {cells} lc={e.loop_closures} fb={e.icp_fallbacks} {e.seconds:.1f}s",
            flush=True,
        )

    from semreg.errors import SemregError

    # bad input (overrides, settings, an output folder without --resume, another run's files)
    # is reported in one line with exit code 2; the run's checks raise it before any episode
    cfgs = None
    try:
        if args.before or args.set:
            cfgs = {}
            for p in args.presets:
                c = default_experiment_config(p)
                cfgs[p] = with_overrides(earlier_settings(c) if args.before else c, args.set)
    except ValueError as exc:  # with_overrides: malformed item or a bad key / value
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        res = run_localization_ate(
            args.episodes,
            args.steps,
            args.presets,
            args.outliers,
            args.seed,
            args.size,
            progress=progress,
            configs=cfgs,
            graph_only=args.graph_only,
            out_dir=args.out,
            resume=args.resume,
            warm_start=not args.no_warm_start,
        )
    except (SemregError, LocalizationError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    table = res.to_markdown()
    print(table)
    if args.out is not None:
        from semreg._io import atomic_write_bytes, atomic_write_json

        atomic_write_json(args.out / "results.json", res.to_json())
        atomic_write_bytes(args.out / "table.md", table.encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
