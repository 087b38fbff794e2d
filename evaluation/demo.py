"""The demo behind ``make demo``: online region mapping in a house the models never saw.

:func:`run_demo` runs one exploration episode in a validation-range house, clean and with the
``seed_noisy`` preset, each with ``odometry`` and ``pose_graph`` localisation (same house,
same seed), and writes into ``out_dir``:

* ``region_<run>.png`` — predicted vs ground-truth region map with a legend;
* ``uncertainty_<run>.png`` — the fused map's normalised entropy;
* ``trajectory_<run>.png`` — ground truth, dead reckoning and the mapping (corrected) pose;
* ``trajectory_<run>_<name>.tum`` — the same trajectories as TUM files (``t x y z qx qy qz
  qw``, one line per step, t = step index in seconds; evo reads them: ``evo_ape tum
  trajectory_<run>_ground_truth.tum trajectory_<run>_estimate.tum``);
* ``<run>.semreg`` — the run file (map, config, trajectories), ``<run>.json`` its result;
* ``metrics.md`` / ``metrics.json`` — the metrics and per-stage timing tables;
* ``config.json`` — the episode specs and online configs used;
* ``run.json`` — the manifest that marks the folder as holding a demo run.

A folder that already holds a run (or anything else) is refused unless ``overwrite=True``;
overwriting replaces only the files a previous run listed in its manifest.

The demo is an evaluation-layer module: it runs the simulator's episodes through
:mod:`evaluation.episodes` and draws with :mod:`semreg.viz.report`; the library
(:mod:`semreg`, :mod:`localization`) never imports :mod:`evaluation`, and ``semreg demo`` /
``semreg map`` (:mod:`semreg.online.cli`, the command layer) call it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from semreg._io import atomic_write_json
from semreg.online.config import DEFAULT_EGO_KIND
from semreg.online.run_dir import MANIFEST, prepare_out_dir, torch_threads

log = logging.getLogger(__name__)

#: A house seed in the validation range: the shipped classifier's dataset
#: (outputs/dataset_cls_v3) trains on houses 2000–2239 and validates on 1000–1059; house 1007 is
#: 13 m x 15 m with 12 rooms.
DEMO_HOUSE_SEED = 1007
#: (noise preset, localisation mode) of the demo's four runs.
DEMO_RUNS: tuple[tuple[str, str], ...] = (
    ("none", "odometry"),
    ("none", "pose_graph"),
    ("seed_noisy", "odometry"),
    ("seed_noisy", "pose_graph"),
)

ProgressFn = Callable[[str, int, int], None]


@dataclass
class DemoResult:
    """What :func:`run_demo` wrote: summary ``rows`` (one per run), the Markdown
    ``table``, the output ``files`` and the wall time."""

    rows: list[dict[str, Any]]
    table: str
    files: list[Path]
    wall_time_s: float
    results: list[Any] = field(default_factory=list, repr=False)


def write_episode_outputs(result: Any, out_dir: Path, tag: str) -> list[Path]:
    """Figures, the run file and the result JSON of one episode; returns the paths."""
    from evaluation.episodes import gt_on_frame
    from semreg.viz import report

    rmap = result.region_map
    gt, _ = gt_on_frame(result.house, rmap.frame)
    s = result.summary()
    title = (
        f"house {s['house_seed']} · noise {s['noise']} · {s['localization']} · {s['fusion']}\n"
        f"maskAcc {100 * s['maskAcc']:.1f}% · ATE {s.get('ate', float('nan')):.2f} m"
    )
    files = [
        report.save_region_comparison(rmap, gt, out_dir / f"region_{tag}.png", title),
        report.save_uncertainty(rmap, out_dir / f"uncertainty_{tag}.png", gt, title),
        report.save_trajectories(
            result.trajectories, out_dir / f"trajectory_{tag}.png", rmap, gt, title
        ),
    ]
    files.extend(write_trajectories_tum(result.trajectories, out_dir, f"trajectory_{tag}"))
    files.extend(result.save(out_dir, name=tag).values())
    return files


def write_trajectories_tum(trajectories: dict[str, Any], out_dir: Path, stem: str) -> list[Path]:
    """Each (N, 3) world trajectory (``estimate``, ``dead_reckoning``, ``ground_truth``) as
    ``<stem>_<name>.tum`` in ``out_dir`` (:func:`localization.trajectory.write_tum`,
    atomic; timestamps = step index, s); returns the paths."""
    from localization.trajectory import write_tum

    paths = []
    for name, poses in trajectories.items():
        if len(poses) == 0:
            continue
        path = out_dir / f"{stem}_{name}.tum"
        write_tum(path, poses)
        paths.append(path)
    return paths


def run_demo(
    out_dir: str | Path = "outputs/demo",
    steps: int = 500,
    image_size: int = 128,
    house_seed: int = DEMO_HOUSE_SEED,
    fusion: str = "dirichlet",
    seed: int = 0,
    runs: Sequence[tuple[str, str]] = DEMO_RUNS,
    overwrite: bool = False,
    classifier: Any = None,
    progress: ProgressFn | None = None,
    threads: int | None = 1,
    rerun: bool = False,
) -> DemoResult:
    """Run the demo episodes and write their outputs (see the module docstring).

    ``steps`` per episode and ``image_size`` (square, pixels) set the cost: the defaults
    (500 steps, 128²) keep the four runs within a few minutes on 2 CPU cores.
    ``progress(run_name, done, total)`` is called after every step; ``threads`` torch
    threads during the run (:func:`torch_threads`). Returns a :class:`DemoResult`; the
    Markdown table is also in ``metrics.md``. ``rerun`` also logs every step of each run to
    ``<run>.rrd`` (the ``rerun`` extra; :mod:`semreg.viz.rerun_log`).
    """
    with torch_threads(threads):
        return _run_demo(
            out_dir,
            steps,
            image_size,
            house_seed,
            fusion,
            seed,
            runs,
            overwrite,
            classifier,
            progress,
            rerun,
        )


def _run_demo(
    out_dir: str | Path,
    steps: int,
    image_size: int,
    house_seed: int,
    fusion: str,
    seed: int,
    runs: Sequence[tuple[str, str]],
    overwrite: bool,
    classifier: Any,
    progress: ProgressFn | None,
    rerun: bool = False,
) -> DemoResult:
    from evaluation.episodes import run_episode
    from semreg.online.components import load_classifier
    from semreg.online.config import OnlineConfig
    from semreg.viz import report

    t0 = time.perf_counter()
    d = prepare_out_dir(out_dir, overwrite)
    if classifier is None:
        classifier = load_classifier(OnlineConfig())
    files: list[Path] = []
    rows: list[dict[str, Any]] = []
    results: list[Any] = []
    specs: list[dict[str, Any]] = []
    for noise, loc in runs:
        tag = f"{noise}_{loc}"
        cb = None
        if progress is not None:
            cb = _bind(progress, tag)
        logger = _rerun_logger(d / f"{tag}.rrd" if rerun else None, f"semreg demo {tag}")
        res = run_episode(
            house_seed,
            steps=steps,
            fusion=fusion,
            noise=noise,
            localization=loc,
            image_size=image_size,
            seed=seed,
            classifier=classifier,
            progress=cb,
            on_step=None if logger is None else logger.log_step,
            sensor=matching_sensor(noise),
        )
        files.extend(write_episode_outputs(res, d, tag))
        if logger is not None:
            files.append(d / f"{tag}.rrd")
            logger.close(res.mapper)
        rows.append({"run": tag, **res.summary()})
        specs.append({"run": tag, **res.spec.model_dump(mode="json")})
        results.append(res)
        res.mapper = None  # free the global map before the next run
    table = report.write_tables(rows, d, "metrics")
    files.extend([d / "metrics.md", d / "metrics.json"])
    atomic_write_json(d / "config.json", {"runs": specs})
    files.append(d / "config.json")
    wall = time.perf_counter() - t0
    atomic_write_json(
        d / MANIFEST,
        {
            "kind": "semreg.demo",
            "format_version": 1,
            "house_seed": house_seed,
            "steps": steps,
            "image_size": image_size,
            "wall_time_s": wall,
            "files": sorted({p.name for p in files}),
        },
    )
    files.append(d / MANIFEST)
    return DemoResult(rows=rows, table=table, files=files, wall_time_s=wall, results=results)


def run_map(
    out_dir: str | Path,
    house_seed: int,
    steps: int = 500,
    fusion: str = "dirichlet",
    noise: str = "none",
    localization: str = "pose_graph",
    image_size: int = 128,
    seed: int = 0,
    ego: str = DEFAULT_EGO_KIND.value,
    overwrite: bool = False,
    classifier: Any = None,
    progress: Callable[[int, int], None] | None = None,
    threads: int | None = 1,
    rerun: str | Path | None = None,
) -> DemoResult:
    """One mapping episode (what ``semreg map`` runs): writes the same files as one demo
    run (tag ``map``) plus ``metrics.md/json``, ``config.json`` and the manifest;
    ``rerun`` (a ``.rrd`` path or ``"spawn"``) logs every step to rerun."""
    from evaluation.episodes import run_episode
    from semreg.viz import report

    t0 = time.perf_counter()
    if rerun is not None:
        from semreg.viz.rerun_log import check_rerun_target

        check_rerun_target(rerun)
    _check_names(fusion=fusion, noise=noise, localization=localization, ego=ego)
    d = prepare_out_dir(out_dir, overwrite)
    logger = _rerun_logger(rerun, f"semreg map {house_seed}")
    with torch_threads(threads):
        res = run_episode(
            house_seed,
            steps=steps,
            fusion=fusion,
            noise=noise,
            localization=localization,
            image_size=image_size,
            seed=seed,
            ego=ego,
            classifier=classifier,
            progress=progress,
            on_step=None if logger is None else logger.log_step,
            sensor=matching_sensor(noise),
        )
    if logger is not None:
        logger.close(res.mapper)
    files = write_episode_outputs(res, d, "map")
    if logger is not None and logger.path is not None and logger.path.parent == d:
        files.append(logger.path)
    rows = [{"run": "map", **res.summary()}]
    table = report.write_tables(rows, d, "metrics")
    atomic_write_json(d / "config.json", res.spec.model_dump(mode="json"))
    files.extend([d / "metrics.md", d / "metrics.json", d / "config.json"])
    wall = time.perf_counter() - t0
    atomic_write_json(
        d / MANIFEST,
        {
            "kind": "semreg.map",
            "format_version": 1,
            "wall_time_s": wall,
            "files": sorted({p.name for p in files}),
        },
    )
    files.append(d / MANIFEST)
    return DemoResult(rows=rows, table=table, files=files, wall_time_s=wall, results=[res])


def matching_sensor(noise: str) -> str | None:
    """``"auto"`` (the localiser's sensor profile that matches the simulator's ``noise``
    preset, :data:`localization.presets.SIM_NOISE_SENSOR`: ``actuation_only`` runs with
    commanded-motion odometry) when the preset has one, else None (the config's own)."""
    from localization.presets import SIM_NOISE_SENSOR

    return "auto" if noise in SIM_NOISE_SENSOR else None


def _check_names(fusion: str, noise: str, localization: str, ego: str) -> None:
    """Resolve every named choice before anything is written: a typed error
    (:class:`~semreg.errors.ConfigError` / ``NoiseError``) for an unknown name."""
    from semreg.online.config import EgoMapperKind, FusionKind, LocalizationMode
    from semreg.sim.noise import NoiseConfig

    FusionKind.resolve(fusion)
    LocalizationMode.resolve(localization)
    EgoMapperKind.resolve(ego)
    NoiseConfig.resolve(noise)


def _rerun_logger(target: str | Path | None, name: str) -> Any:
    """A :class:`semreg.viz.rerun_log.RerunLogger` for ``target`` (None: no logging)."""
    if target is None:
        return None
    from semreg.viz.rerun_log import RerunLogger

    return RerunLogger(target, name=name)


def _bind(progress: ProgressFn, tag: str) -> Callable[[int, int], None]:
    def cb(done: int, total: int) -> None:
        progress(tag, done, total)

    return cb
