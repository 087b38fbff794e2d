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
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.experiments.loc_ate.episode import (
    BACKENDS,
    METHODS,
    EpisodeAte,
    Recording,
    _run_odometry,
    explore_action,
    record_episode,
    run_episode,
)
from evaluation.experiments.loc_ate.result import LocalizationAteResult
from evaluation.experiments.loc_ate.settings import (
    KISS_COMPARATOR_CALIBRATION,
    KISS_COMPARATOR_NOISE,
    comparator_config,
    default_experiment_config,
    earlier_settings,
    with_overrides,
)
from evaluation.experiments.loc_ate.store import (
    EPISODE_FORMAT_VERSION,
    _episode_path,
    _fingerprint,
    _load_episodes,
    _resumable,
    numeric_environment,
)
from localization import LocalizerConfig
from localization.errors import LocalizationError
from localization.factories import make_odometry
from localization.trajectory import ate

__all__ = [
    "BACKENDS",
    "CALIBRATION_HOUSE",
    "EPISODE_FORMAT_VERSION",
    "KISS_COMPARATOR_CALIBRATION",
    "KISS_COMPARATOR_NOISE",
    "METHODS",
    "EpisodeAte",
    "LocalizationAteResult",
    "Recording",
    "StoredCalibration",
    "comparator_config",
    "default_experiment_config",
    "earlier_settings",
    "explore_action",
    "main",
    "make_odometry",
    "numeric_environment",
    "record_episode",
    "run_episode",
    "run_localization_ate",
    "stored_calibration",
    "with_overrides",
    "with_stored_calibration",
]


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
