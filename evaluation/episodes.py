"""Episode runner: the explorer drives the agent in a simulated house while the online mapper
maps it; returns an :class:`EpisodeResult` with metrics, pose errors, coverage and timings.

One episode (:func:`run_episode`):

1. generate house ``house_seed`` and an :class:`~semreg.sim.Env` with the noise preset;
2. reset; the map frame is anchored at the true start pose (the seed's evaluation convention:
   the robot knows where it starts, not where it goes);
3. repeat ``steps`` times: the mapper steps on the observation (classify, map, localise,
   fuse); the explorer picks the next action from the observation and the mapping pose
   (plan); the simulator executes and renders it (render). The episode ends early when the
   explorer has nothing left to explore;
4. metrics of the final map against the house's ground truth (:func:`evaluate_region_map`),
   ATE / RPE of the mapping pose against the true poses, explored area.

Everything is seeded: same arguments → same result (timings aside).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from localization.presets import SIM_NOISE_SENSOR
from localization.trajectory import pose_error_metrics
from semreg._io import atomic_write_json
from semreg.errors import ConfigError, PipelineError
from semreg.geometry import GridFrame
from semreg.online.components import RegionClassifierLike
from semreg.online.config import DEFAULT_EGO_KIND, OnlineConfig
from semreg.online.mapper import MAPPER_STAGES, OnlineRegionMapper, RegionMap

log = logging.getLogger(__name__)

#: Stages timed per step (seconds): the mapper's four plus the simulator and the explorer.
STAGES: tuple[str, ...] = ("render", *MAPPER_STAGES, "plan")
#: Metric names in every result (see :func:`evaluate_region_map`).
MAP_METRICS: tuple[str, ...] = ("maskAcc", "ovrAcc", "IoU", "ECE", "NLL", "ovrAcc_labelled")

ProgressFn = Callable[[int, int], None]
StepHook = Callable[[Mapping[str, Any], Any], None]


class EpisodeSpec(BaseModel):
    """Everything that defines an episode (saved with its result).

    ``house_seed`` and ``ambiguity`` (None = the simulator's default) pick the house;
    ``image_size`` (pixels, square), ``hfov_deg`` and ``noise`` (a simulator preset name:
    ``none``, ``actuation_only``, ``seed_noisy``) the sensor; ``steps`` the episode length;
    ``seed`` the simulator/explorer randomness; ``online`` the mapper's config (its camera
    section is overwritten from the sensor); ``explorer`` keyword overrides for
    ``ExplorerConfig`` sections.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    house_seed: int = Field(ge=0)
    steps: int = Field(default=500, ge=1)
    noise: str = "none"
    image_size: int = Field(default=128, ge=16)
    hfov_deg: float = Field(default=90.0, gt=0, lt=180)
    camera_height: float = Field(default=1.25, gt=0)
    ambiguity: float | None = Field(default=None, ge=0.0, le=1.0)
    seed: int = Field(default=0, ge=0)
    online: OnlineConfig = OnlineConfig()
    explorer: dict[str, Any] = Field(default_factory=dict)


@dataclass
class EpisodeResult:
    """Outcome of one episode.

    ``metrics``: maskAcc, ovrAcc, IoU (fractions in [0, 1]), ECE, NLL (nats) of the final map;
    ``ate`` / ``rpe``: pose errors (m) of the mapping pose against ground truth (``ate`` after
    no alignment: the frames share the start pose; ``ate_aligned`` with SE(2) alignment;
    ``rpe`` per step, translation m); ``explored_area_m2`` of the map; ``coverage`` the
    explored fraction of the navigable ground truth; ``timings`` total seconds per stage;
    ``steps_run`` observations integrated; ``events`` localisation fallbacks/corrections;
    ``trajectories`` (N, 3) world poses by name; ``mapper`` the live mapper and
    ``region_map`` the evaluated map (full G x G; not serialised); ``extra`` JSON-ready extras.
    """

    spec: EpisodeSpec
    metrics: dict[str, float]
    pose_errors: dict[str, float]
    explored_area_m2: float
    coverage: float
    timings: dict[str, float]
    steps_run: int
    events: list[dict[str, Any]]
    trajectories: dict[str, NDArray[np.float64]]
    wall_time_s: float
    mapper: OnlineRegionMapper | None = field(default=None, repr=False, compare=False)
    region_map: RegionMap | None = field(default=None, repr=False, compare=False)
    house: Any = field(default=None, repr=False, compare=False)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def steps_per_second(self) -> float:
        """Steps per second of the stages measured (render + mapper + plan)."""
        total = sum(self.timings.values())
        return self.steps_run / total if total > 0 else math.inf

    def timing_shares(self) -> dict[str, float]:
        """Fraction of the measured time spent in each stage."""
        total = sum(self.timings.values())
        return {k: (v / total if total > 0 else 0.0) for k, v in self.timings.items()}

    def summary(self) -> dict[str, Any]:
        """A flat JSON-ready dict: spec essentials, metrics, pose errors, coverage, timings."""
        o = self.spec.online
        return {
            "house_seed": self.spec.house_seed,
            "noise": self.spec.noise,
            "localization": o.localization.mode.value,
            "fusion": o.map.fusion.value,
            "ego": o.ego.kind.value,
            "steps": self.steps_run,
            **{k: float(v) for k, v in self.metrics.items()},
            **{k: float(v) for k, v in self.pose_errors.items()},
            "explored_area_m2": self.explored_area_m2,
            "coverage": self.coverage,
            "fallbacks": sum(1 for e in self.events if e["kind"] == "fallback"),
            "corrections": sum(1 for e in self.events if e["kind"] == "correction"),
            "steps_per_s": self.steps_per_second,
            "ms_per_step": {k: 1e3 * v / max(self.steps_run, 1) for k, v in self.timings.items()},
        }

    def to_json(self) -> dict[str, Any]:
        """Everything but the live mapper, JSON-ready."""
        return {
            "spec": self.spec.model_dump(mode="json"),
            "metrics": self.metrics,
            "pose_errors": self.pose_errors,
            "explored_area_m2": self.explored_area_m2,
            "coverage": self.coverage,
            "timings": self.timings,
            "steps_run": self.steps_run,
            "events": self.events,
            "trajectories": {k: v.tolist() for k, v in self.trajectories.items()},
            "wall_time_s": self.wall_time_s,
            "extra": self.extra,
        }

    def save(self, out_dir: str | Path, name: str = "episode") -> dict[str, Path]:
        """Write ``<name>.json`` (result + spec) and, with a live mapper, ``<name>.semreg``
        (the map run file) into ``out_dir``; returns the paths."""
        d = Path(out_dir)
        d.mkdir(parents=True, exist_ok=True)
        paths = {"result": d / f"{name}.json"}
        atomic_write_json(paths["result"], self.to_json())
        if self.mapper is not None:
            paths["map"] = self.mapper.save(d / f"{name}.semreg")
        return paths


def make_spec(
    house_seed: int,
    steps: int = 500,
    fusion: str = "dirichlet",
    noise: str = "none",
    localization: str = "pose_graph",
    image_size: int = 128,
    seed: int = 0,
    ego: str = DEFAULT_EGO_KIND.value,
    ambiguity: float | None = None,
    online: OnlineConfig | None = None,
    explorer: dict[str, Any] | None = None,
    sensor: str | None = None,
) -> EpisodeSpec:
    """Validated :class:`EpisodeSpec` from plain arguments (ConfigError on bad values);
    ``sensor`` sets the localiser's sensor profile (see :func:`run_episode`)."""
    base = online if online is not None else OnlineConfig()
    loc: dict[str, Any] = {"mode": localization}
    if sensor == "auto" and noise not in SIM_NOISE_SENSOR:
        raise ConfigError(f"no sensor profile for noise {noise!r}; name one with sensor=")
    if sensor is not None:
        loc["sensor"] = SIM_NOISE_SENSOR[noise] if sensor == "auto" else sensor
    try:
        cfg = base.updated(
            map={"fusion": fusion},
            localization=loc,
            ego={"kind": ego},
            camera={"width": image_size, "height": image_size},
        )
        return EpisodeSpec(
            house_seed=house_seed,
            steps=steps,
            noise=noise,
            image_size=image_size,
            seed=seed,
            ambiguity=ambiguity,
            online=cfg,
            explorer=dict(explorer or {}),
        )
    except ValidationError as exc:
        raise ConfigError(f"invalid episode: {exc}") from exc


def run_episode(
    house_seed: int,
    steps: int = 500,
    fusion: str = "dirichlet",
    noise: str = "none",
    localization: str = "pose_graph",
    image_size: int = 128,
    seed: int = 0,
    *,
    ego: str = DEFAULT_EGO_KIND.value,
    ambiguity: float | None = None,
    classifier: RegionClassifierLike | None = None,
    online: OnlineConfig | None = None,
    explorer: dict[str, Any] | None = None,
    progress: ProgressFn | None = None,
    on_step: StepHook | None = None,
    sensor: str | None = None,
) -> EpisodeResult:
    """Run one exploration episode with the online mapper; see the module docstring.

    ``fusion`` / ``localization`` / ``ego`` name the strategies, ``noise`` the simulator
    preset, ``image_size`` the square image side in pixels; ``sensor`` the localiser's
    sensor profile (``localization.presets``; ``"auto"`` = the one matching ``noise``:
    ``none`` → ``exact``, ``seed_noisy`` → ``biased_odometer``, ``actuation_only`` →
    ``commanded_motion``; None = the online config's own); ``classifier`` replaces the
    shipped embedded one (``predict_proba(rgb) -> (C,)``); ``progress(done, total)`` is called
    after every step; ``on_step(obs, state)`` sees every observation and mapper state.
    """
    spec = make_spec(
        house_seed,
        steps=steps,
        fusion=fusion,
        noise=noise,
        localization=localization,
        image_size=image_size,
        seed=seed,
        ego=ego,
        ambiguity=ambiguity,
        online=online,
        explorer=explorer,
        sensor=sensor,
    )
    return run_spec(spec, classifier=classifier, progress=progress, on_step=on_step)


def sensor_localization_options(online: OnlineConfig, noise: str) -> dict[str, Any]:
    """``online``'s localisation options with what the simulator's depth sensor under
    ``noise`` is: ``cloud.depth_block`` (:func:`semreg.sim.noise.depth_block`; 2 under
    Redwood depth noise, whose pixels are read in 2 x 2 blocks) unless the options set it."""
    from semreg.sim.noise import depth_block

    options = {k: dict(v) for k, v in online.localization.options.items()}
    block = depth_block(noise)
    if block > 1:
        options["cloud"] = {"depth_block": block, **options.get("cloud", {})}
    return options


def run_spec(
    spec: EpisodeSpec,
    classifier: RegionClassifierLike | None = None,
    progress: ProgressFn | None = None,
    on_step: StepHook | None = None,
) -> EpisodeResult:
    """Run the episode described by ``spec`` (see :func:`run_episode`)."""
    from semreg.explore import Explorer, ExplorerConfig
    from semreg.sim.env import Env, EnvConfig

    wall0 = time.perf_counter()
    house = make_house(spec.house_seed, spec.ambiguity)
    env = Env(
        house,
        EnvConfig(
            width=spec.image_size,
            height=spec.image_size,
            hfov_deg=spec.hfov_deg,
            camera_height=spec.camera_height,
            noise=spec.noise,
        ),
        seed=spec.seed,
    )
    online = spec.online.updated(
        camera={"hfov_deg": spec.hfov_deg, "camera_height": spec.camera_height},
        localization={"options": sensor_localization_options(spec.online, spec.noise)},
    )
    spec = spec.model_copy(update={"online": online})
    timings = dict.fromkeys(STAGES, 0.0)

    t0 = time.perf_counter()
    obs = env.reset()
    timings["render"] += time.perf_counter() - t0
    start = np.asarray(obs["pose"], dtype=np.float64)
    mapper = OnlineRegionMapper.from_config(online, classifier=classifier, initial_pose=start)
    ex_cfg = ExplorerConfig.model_validate({**spec.explorer, "max_steps": max(spec.steps + 1, 2)})
    explorer = Explorer(ex_cfg, env.intrinsics, spec.camera_height, seed=spec.seed)
    explorer.reset(start)
    steps_run = 0
    for t in range(spec.steps):
        state = mapper.step(obs)
        steps_run += 1
        if on_step is not None:
            on_step(obs, state)
        if progress is not None:
            progress(t + 1, spec.steps)
        if t == spec.steps - 1:
            break
        t1 = time.perf_counter()
        action = explorer.act(obs, state.pose)
        t2 = time.perf_counter()
        timings["plan"] += t2 - t1
        if explorer.done:
            log.info("explorer finished after %d steps", steps_run)
            break
        obs = env.step(action)
        timings["render"] += time.perf_counter() - t2
    for k in MAPPER_STAGES:
        timings[k] = mapper.timings.get(k, 0.0)

    # The map grows from the start pose with no size; the evaluation samples it on the
    # house's frame plus a margin (ground truth the robot never had).
    rmap = mapper.region_map(frame=evaluation_frame(house.frame, online.map.resolution))
    metrics = evaluate_region_map(rmap, house)
    trajectories = mapper.trajectories.as_arrays()
    pose_errors = pose_error_metrics(trajectories)
    explored_area = float(rmap.explored.sum()) * rmap.frame.resolution**2
    return EpisodeResult(
        spec=spec,
        metrics=metrics,
        pose_errors=pose_errors,
        explored_area_m2=explored_area,
        coverage=coverage_of(rmap, house),
        timings=timings,
        steps_run=steps_run,
        events=[e.to_json() for e in mapper.events],
        trajectories=trajectories,
        wall_time_s=time.perf_counter() - wall0,
        mapper=mapper,
        region_map=rmap,
        house=house,
        extra={"explorer": explorer.stats.as_dict()},
    )


# ------------------------------------------------------------------------------ helpers
def make_house(house_seed: int, ambiguity: float | None = None) -> Any:
    """The simulator's house ``house_seed`` (``ambiguity`` None = the default knob)."""
    from semreg.sim.house import HouseConfig, generate_house

    cfg = HouseConfig() if ambiguity is None else HouseConfig(ambiguity=ambiguity)
    return generate_house(house_seed, cfg)


def evaluation_frame(house_frame: Any, resolution: float, margin_m: float = 6.0) -> GridFrame:
    """The square grid the episode's region map is read on: a house's GridFrame plus
    ``margin_m`` on every side, its cells on the ``resolution`` lattice (the map's too)."""
    section = map_section_for(house_frame, resolution, margin_m)
    return GridFrame.centered(section["size"], float(resolution), section["center"])


def map_section_for(house_frame: Any, resolution: float, margin_m: float = 6.0) -> dict[str, Any]:
    """Size/centre of a square grid covering a house's GridFrame plus ``margin_m`` on every
    side; the centre sits on the ``resolution`` lattice so map and ground truth share cells
    (:func:`evaluation_frame`; a map no longer needs it)."""
    res = float(resolution)
    rows, cols = house_frame.shape
    cx = house_frame.x0 + (cols - 1) * house_frame.resolution / 2.0
    cy = house_frame.y0 - (rows - 1) * house_frame.resolution / 2.0
    extent = max(rows, cols) * house_frame.resolution + 2.0 * margin_m
    size = math.ceil(extent / res) | 1
    center = (round(cx / res) * res, round(cy / res) * res)
    return {"size": size, "center": center}


def gt_on_frame(house: Any, frame: Any) -> tuple[NDArray[np.int16], NDArray[np.bool_]]:
    """The house's region grid (−1 without region) and navigable mask brought onto
    ``frame`` (nearest cell centre; outside the house −1 / False)."""
    from evaluation.metrics import regrid_labels

    region = regrid_labels(house.region_grid, house.frame, frame, fill=-1)
    nav = regrid_labels(house.navigable_grid.astype(np.int64), house.frame, frame, fill=0)
    return region.astype(np.int16), nav > 0


def evaluate_region_map(rmap: RegionMap, house: Any) -> dict[str, float]:
    """Metrics of a region map against a house's ground truth (:func:`evaluation.metrics.
    evaluate` on the map's frame): maskAcc (accuracy over GT-labelled cells the map explored),
    ovrAcc (over the house's whole navigable area, unexplored counted wrong: the seed's
    definition), ``ovrAcc_labelled`` (over every GT-labelled cell instead), IoU (mean over GT
    classes present), ECE and NLL (nats) of the fused distribution on explored GT cells, and
    ``gt_coverage`` (explored fraction of the GT-labelled cells)."""
    from evaluation.metrics import evaluate

    gt, nav = gt_on_frame(house, rmap.frame)
    m = evaluate(rmap.probabilities, rmap.explored, gt, navigable=nav)
    return {
        "maskAcc": float(m.mask_acc),
        "ovrAcc": float(m.ovr_acc),
        "ovrAcc_labelled": float(m.ovr_acc_labelled),
        "IoU": float(m.miou),
        "ECE": float(m.ece),
        "NLL": float(m.nll),
        "gt_coverage": float(m.coverage),
    }


def coverage_of(rmap: RegionMap, house: Any) -> float:
    """Fraction of the house's navigable cells the map has explored."""
    _, nav = gt_on_frame(house, rmap.frame)
    n = int(nav.sum())
    return float((rmap.explored & nav).sum()) / n if n else 0.0


def result_from_json(path: str | Path) -> dict[str, Any]:
    """Read a saved episode ``.json`` (plain dict)."""
    p = Path(path)
    if not p.is_file():
        raise PipelineError(f"episode result {p} does not exist")
    return json.loads(p.read_text())
