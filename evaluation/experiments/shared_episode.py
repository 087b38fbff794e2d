"""One trajectory, many ego mappers × fusions: the unit of work of the evaluation suite.

:func:`run_shared_episode` drives one agent through one house and feeds **every** row's ego
mapper at every step, each row fusing into one global map per fusion variant, all at the
same mapping pose; the rows therefore differ only in how they turn a view into an ego map.
The expensive parts are done once per step (render, the classifier's trunk, the localiser,
the planner); the neural mapper's forward (about 45 ms a frame) is the one per-row cost
that matters.

Rows (:data:`ROWS`):

* ``neural``: the learned mapper (:class:`semreg.mapper.NeuralMapper`);
* ``projection_soft``: the region classifier's distribution over the depth-visible cells;
* ``scene_classifier``: the image-only scene classifier (:mod:`evaluation.scene_classifier`,
  trained without text), its argmax painted over the visible frustum;
* ``object_oracle``: perfect object ids, nearest characteristic object, on the cells
  ``projection_soft`` explored (:func:`evaluation.baselines.object_oracle_map`);
* ``room_label_oracle``: the true label of the room the agent stands in, one-hot over the
  visible frustum.

Driving: ``actions=None`` (*free*) lets the explorer act on the mapping pose, as a deployed
robot would; a list of actions (*paired*) replays a recorded sequence (the clean run's of the
same house and seed), so a noisy run walks the commanded path of the clean one and its map
error is not confounded with a different explored area. Either way the run records the
actions it took.

Pose: ``localization`` ``ground_truth`` (the simulator's true pose), ``odometry`` (the
reported motion integrated), or ``filter`` / ``icp`` / ``pose_graph`` (the project's
localiser on the depth cloud, its sensor profile chosen from the noise's odometry source).
Every row's map takes each step's pose estimate as it comes; a later pose-graph correction
moves later poses only (the maps do not keep keyframes to re-fuse: ten maps' keyframes over
500 steps would need about 3 GB).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from evaluation.baselines import ObjectSightings, object_oracle_map, room_label_evidence
from evaluation.episodes import coverage_of, evaluate_region_map, evaluation_frame, make_house
from evaluation.experiments.fusion_comparison import DEFAULT_VARIANTS, reliability
from semreg.errors import ConfigError
from semreg.labels import NUM_CLASSES

__all__ = [
    "FUSIONS",
    "LOCALIZATIONS",
    "ROWS",
    "Models",
    "flipping_perturbation",
    "run_shared_episode",
]

ROWS: tuple[str, ...] = (
    "neural",
    "projection_soft",
    "scene_classifier",
    "object_oracle",
    "room_label_oracle",
)
LOCALIZATIONS: tuple[str, ...] = ("ground_truth", "odometry", "filter", "icp", "pose_graph")

#: name → (fusion, fusion_params). ``bayesian`` is plain Bayes (the seed's), ``dirichlet`` the
#: project's default counting without spatial spreading, ``dirichlet_kernel`` with Gan et al.'s
#: sparse kernel (ℓ = 0.15 m).
FUSIONS: dict[str, tuple[str, dict[str, Any]]] = {
    "moving_average": DEFAULT_VARIANTS["moving_average"],
    "bayesian": DEFAULT_VARIANTS["bayesian_plain"],
    "bayesian_tempered": DEFAULT_VARIANTS["bayesian_tempered"],
    "dirichlet": DEFAULT_VARIANTS["dirichlet"],
    "dirichlet_kernel": ("dirichlet", {"alpha0": 0.01, "length_scale": 0.15}),
}
_SENSOR_OF_ODOMETRY = {
    "true": "exact",
    "commanded": "commanded_motion",
    "sensor": "biased_odometer",
}
_RELIABILITY_BINS = 10

Perturbation = Callable[[NDArray[np.float32], np.random.Generator], NDArray[np.float32]]


@dataclass
class Models:
    """The learned parts a run needs, built once per process and shared by its runs:
    ``classifier`` (:class:`semreg.classify.RegionClassifier`), ``scene`` (its image-only
    :class:`~evaluation.scene_classifier.SceneClassifier`), ``neural`` mappers per image
    size (built on first use)."""

    classifier: Any
    scene: Any
    mapper_checkpoint: str = "embedded"
    neural: dict[int, Any] = field(default_factory=dict)

    def neural_for(self, image_size: int) -> Any:
        """The learned mapper for ``image_size``² views (90° hfov)."""
        if image_size not in self.neural:
            from semreg.geometry import Intrinsics
            from semreg.mapper.neural import NeuralMapper

            k = Intrinsics.from_hfov(image_size, image_size, 90.0)
            self.neural[image_size] = NeuralMapper.from_pretrained(
                self.mapper_checkpoint, intrinsics=k
            )
        return self.neural[image_size]


def flipping_perturbation(confidence: float = 0.9, flip: float = 0.3) -> Perturbation:
    """An over-confident classifier flipping between labels (the seed's failure case of plain
    Bayes): each frame the distribution becomes ``confidence`` on one label and the rest
    spread evenly; the label is the classifier's argmax, except with probability ``flip``
    a uniformly drawn other label."""
    if not (1.0 / NUM_CLASSES < confidence < 1.0) or not (0.0 <= flip <= 1.0):
        raise ConfigError(f"confidence must lie in (1/C, 1) and flip in [0, 1], got {confidence}")

    def perturb(p: NDArray[np.float32], rng: np.random.Generator) -> NDArray[np.float32]:
        k = int(np.argmax(p))
        if rng.random() < flip:
            k = int((k + rng.integers(1, NUM_CLASSES)) % NUM_CLASSES)
        out = np.full(NUM_CLASSES, (1.0 - confidence) / (NUM_CLASSES - 1), dtype=np.float32)
        out[k] = confidence
        return out

    return perturb


class _Pose:
    """The mapping pose of each step under one localisation mode (see the module docstring)."""

    def __init__(self, mode: str, noise: Any, online: Any, start: NDArray[np.float64]) -> None:
        from evaluation.episodes import sensor_localization_options
        from semreg.online.components import localizer_factory

        self.mode = mode
        self.pose = start.copy()
        self.fallbacks = 0
        self.factory = None
        if mode in ("filter", "icp", "pose_graph"):
            sensor = _SENSOR_OF_ODOMETRY[noise.odometry.value]
            cfg = online.updated(localization={"mode": mode, "sensor": sensor})
            cfg = cfg.updated(localization={"options": sensor_localization_options(cfg, noise)})
            self.factory = localizer_factory(cfg)
        self.localizer = None if self.factory is None else self.factory(start)
        self.first = True

    def __call__(self, obs: Mapping[str, Any]) -> NDArray[np.float64]:
        from semreg.geometry import se2_compose

        if self.mode == "ground_truth":
            self.pose = np.asarray(obs["pose"], dtype=np.float64).copy()
            return self.pose
        odom = np.asarray(obs["odometry"], dtype=np.float64)
        dead = self.pose.copy() if self.first else se2_compose(self.pose, odom)
        self.first = False
        if self.mode == "odometry":
            self.pose = dead
            return self.pose
        if self.localizer is None:
            assert self.factory is not None
            self.localizer = self.factory(dead)
        try:
            res = self.localizer.step(np.asarray(obs["depth"])[..., :1], odom)
            self.pose = np.asarray(res.pose, dtype=np.float64).reshape(3)
        except Exception:  # a failing localiser must not end the run: dead reckoning
            self.fallbacks += 1
            self.localizer = None
            self.pose = dead
        return self.pose


def run_shared_episode(
    house_seed: int,
    *,
    models: Models,
    steps: int = 500,
    image_size: int = 128,
    seed: int = 0,
    noise: Any = "none",
    localization: str = "ground_truth",
    rows: Sequence[str] = ROWS,
    fusions: Sequence[str] = ("moving_average", "bayesian", "dirichlet"),
    actions: Sequence[str] | None = None,
    perturb: Perturbation | None = None,
    keep_maps: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run one shared episode (module docstring); returns a JSON-ready dict:

    ``results``: one dict per (row, fusion) with maskAcc / ovrAcc / ovrAcc_labelled / IoU
    (fractions), ECE, NLL (nats), coverage (explored fraction of the navigable cells) and
    ``reliability`` (10 equal-width confidence bins: ``confidence``, ``accuracy``,
    ``count``); ``actions`` taken; ``steps`` integrated; ``ate`` (m, translation RMSE of the
    mapping pose against the truth, no alignment); ``fallbacks`` of the localiser; ``wall_s``.
    With ``keep_maps`` also ``maps``: per ``"<row>@<fusion>"`` the argmax label grid (int8,
    −1 unexplored), and ``gt`` (not JSON: for figures only).

    ``noise``: a simulator preset name, :class:`semreg.sim.noise.NoiseConfig` or mapping;
    ``perturb(p, rng)`` replaces each frame's classifier distribution (fusion study).
    """
    from semreg.explore import Explorer, ExplorerConfig
    from semreg.online.components import build_global_map
    from semreg.online.config import OnlineConfig
    from semreg.online.ego import ProjectionMapper, SceneLabelMapper
    from semreg.online.mapper import region_map_of
    from semreg.sim.env import Env, EnvConfig
    from semreg.sim.noise import NoiseConfig

    bad = [r for r in rows if r not in ROWS]
    if bad:
        raise ConfigError(f"unknown rows {bad}; known: {list(ROWS)}")
    badf = [f for f in fusions if f not in FUSIONS]
    if badf:
        raise ConfigError(f"unknown fusions {badf}; known: {list(FUSIONS)}")
    if localization not in LOCALIZATIONS:
        raise ConfigError(f"unknown localization {localization!r}; known: {list(LOCALIZATIONS)}")
    if steps < 1 or image_size < 32:
        raise ConfigError(f"steps must be >= 1 and image_size >= 32, got {steps}, {image_size}")
    wall0 = time.perf_counter()
    noise_cfg = NoiseConfig.resolve(noise)
    house = make_house(house_seed)
    env = Env(house, EnvConfig(width=image_size, height=image_size, noise=noise_cfg), seed=seed)
    obs = env.reset()
    k = env.intrinsics
    start = np.asarray(obs["pose"], dtype=np.float64)
    base = OnlineConfig().updated(camera={"width": image_size, "height": image_size})
    mappers: dict[str, Any] = {
        "projection_soft": ProjectionMapper(k, soft=True),
        "scene_classifier": SceneLabelMapper(k),
        "room_label_oracle": SceneLabelMapper(k),
    }
    if "neural" in rows:
        mappers["neural"] = models.neural_for(image_size)
    mapped = [r for r in rows if r != "object_oracle"]
    if "object_oracle" in rows and "projection_soft" not in mapped:
        mapped.append("projection_soft")
    maps = {}
    for r in mapped:
        for f in fusions:
            kind, params = FUSIONS[f]
            cfg = base.updated(
                map={"fusion": kind, "fusion_params": dict(params), "keep_keyframes": False}
            )
            maps[(r, f)] = build_global_map(cfg, initial_pose=start)
    sightings = ObjectSightings()
    pose_of = _Pose(localization, noise_cfg, base, start)
    explorer = None
    if actions is None:
        explorer = Explorer(
            ExplorerConfig(max_steps=max(steps + 1, 2)), k, env.config.camera_height, seed=seed
        )
        explorer.reset(start)
    rng = np.random.default_rng([seed, house_seed, 7])
    taken: list[str] = []
    est, truth = [], []
    t = 0
    for t in range(steps):
        pose = pose_of(obs)
        est.append(pose.copy())
        truth.append(np.asarray(obs["pose"], dtype=np.float64))
        depth = np.asarray(obs["depth"])[..., 0]
        pooled = models.scene.pooled(obs["rgb"])
        proba = _region_proba(models.classifier, pooled)
        if perturb is not None:
            proba = perturb(proba, rng)
        room = int(house.label_at(truth[-1][None, :2])[0])
        for r in mapped:
            if r == "room_label_oracle":
                p = room_label_evidence(room)
            elif r == "scene_classifier":
                p = models.scene.proba_from_pooled(pooled)
            else:
                p = proba
            ego = mappers[r](obs["rgb"], depth, p)
            for f in fusions:
                maps[(r, f)].integrate(ego, pose)
        sightings(obs, None)
        if progress is not None:
            progress(t + 1, steps)
        if t == steps - 1:
            break
        if explorer is not None:
            action = str(getattr(explorer.act(obs, pose), "value", "forward"))
            if explorer.done:
                break
        else:
            if t >= len(actions or ()):
                break
            action = str(actions[t])  # type: ignore[index]
        taken.append(action)
        obs = env.step(action)
    frame = evaluation_frame(house.frame, base.map.resolution)
    results = []
    out_maps: dict[str, NDArray[np.int8]] = {}
    gt = None
    for f in fusions:
        for r in rows:
            if r == "object_oracle":
                ref = region_map_of(maps[("projection_soft", f)], frame=frame)
                rmap = object_oracle_map(ref.explored, ref.frame, house.objects, sightings.seen)
            else:
                rmap = region_map_of(maps[(r, f)], frame=frame)
            m = evaluate_region_map(rmap, house)
            if gt is None:
                from evaluation.episodes import gt_on_frame

                gt, _ = gt_on_frame(house, rmap.frame)
            rel = reliability(rmap.probabilities, rmap.explored, gt, _RELIABILITY_BINS)
            results.append(
                {
                    "row": r,
                    "fusion": f,
                    **{k2: float(v) for k2, v in m.items()},
                    "coverage": coverage_of(rmap, house),
                    "reliability": {k2: [float(x) for x in v] for k2, v in rel.items()},
                }
            )
            if keep_maps:
                lab = np.where(rmap.explored, rmap.probabilities.argmax(axis=0), -1)
                out_maps[f"{r}@{f}"] = lab.astype(np.int8)
    e, g = np.stack(est), np.stack(truth)
    ate = float(math.sqrt(np.mean(np.sum((e[:, :2] - g[:, :2]) ** 2, axis=1))))
    out: dict[str, Any] = {
        "results": results,
        "actions": taken,
        "steps": t + 1,
        "ate": ate,
        "fallbacks": pose_of.fallbacks,
        "wall_s": time.perf_counter() - wall0,
    }
    if keep_maps:
        out["maps"] = out_maps
        out["gt"] = None if gt is None else gt.astype(np.int8)
    return out


def _region_proba(classifier: Any, pooled: NDArray[np.float32]) -> NDArray[np.float32]:
    """The region classifier's P(region | rgb) from already pooled trunk features (one trunk
    pass serves both classifiers): ``softmax(⟨e(f), t_k⟩ / τ)``."""
    import torch

    with torch.no_grad():
        emb = classifier.embed_pooled(torch.from_numpy(pooled[None]))
        z = emb @ classifier.text_embeddings().T / classifier.predict_tau
        return torch.softmax(z, dim=-1)[0].numpy().astype(np.float32)
