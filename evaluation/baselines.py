"""Baselines for online region mapping, run by the same episode runner with the same metrics.

* ``object_oracle`` — the seed's "oracle object detection": perfect object ids from the
  simulator; every explored map cell takes the region associated with the closest
  *characteristic* object the agent has seen (bed → bedroom, toilet → bathroom, stove →
  kitchen …, :data:`CHARACTERISTIC_OBJECTS`). The explored area is the one the agent mapped
  (projection mapper run alongside); explored cells with no characteristic object seen yet get
  a uniform distribution.
* ``scene_classifier`` — after Sünderhauf et al.: one label per frame from the image
  classifier (no mapper), painted over the whole visible area (free-space frustum,
  :class:`semreg.online.ego.SceneLabelMapper`) and fused.
* ``projection_argmax`` / ``projection_soft`` — the projection mapper's argmax (the seed's
  first baseline row) and soft variants (:class:`semreg.online.ego.ProjectionMapper`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from enum import Enum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from evaluation.episodes import (
    EpisodeResult,
    ProgressFn,
    evaluate_region_map,
    run_episode,
)
from semreg.errors import ConfigError
from semreg.labels import LABEL_TO_ID, NUM_CLASSES
from semreg.online.components import RegionClassifierLike
from semreg.online.mapper import RegionMap

#: Object categories (the simulator's furniture vocabulary) that give a room away, and the
#: region each implies. Deliberately ambiguous ones (sink, fridge, plant, chair, cabinet,
#: storage shelves, washer, boxes …) are left out; the sim places some characteristic ones
#: across types too (a desk in a bedroom), which is what limits this oracle.
CHARACTERISTIC_OBJECTS: dict[str, str] = {
    "bed": "bedroom",
    "wardrobe": "bedroom",
    "nightstand": "bedroom",
    "dresser": "bedroom",
    "toilet": "bathroom",
    "bathtub": "bathroom",
    "shower": "bathroom",
    "stove": "kitchen",
    "island": "kitchen",
    "counter": "kitchen",
    "dining_table": "dining room",
    "sofa": "living room",
    "tv": "living room",
    "coffee_table": "living room",
    "armchair": "living room",
    "desk": "office",
    "treadmill": "gym",
    "weights": "gym",
    "exercise_bike": "gym",
    "gym_mat": "gym",
    "car": "garage",
    "workbench": "garage",
    "shelves": "library",
    "grill": "outdoor",
    "patio_table": "outdoor",
}


class Baseline(str, Enum):
    """Names of the baselines."""

    OBJECT_ORACLE = "object_oracle"
    SCENE_CLASSIFIER = "scene_classifier"
    PROJECTION_ARGMAX = "projection_argmax"
    PROJECTION_SOFT = "projection_soft"

    @classmethod
    def resolve(cls, value: Baseline | str) -> Baseline:
        """Member named ``value`` (case-insensitive); ConfigError otherwise."""
        if isinstance(value, Baseline):
            return value
        key = str(value).strip().lower().replace("-", "_")
        for m in cls:
            if m.value == key:
                return m
        raise ConfigError(f"unknown baseline {value!r}; expected one of {[m.value for m in cls]}")


def room_label_evidence(label: int) -> NDArray[np.float32]:
    """The room-label oracle's frame distribution (C,): one-hot on the true label of the
    room the agent stands in; uniform outside every room (no evidence either way)."""
    p = np.zeros(NUM_CLASSES, dtype=np.float32)
    if 0 <= label < NUM_CLASSES:
        p[label] = 1.0
    else:
        p[:] = 1.0 / NUM_CLASSES
    return p


def characteristic_region(category: str) -> int | None:
    """Region id implied by an object category (normalised: lower case, spaces → ``_``),
    or None for non-characteristic categories."""
    key = category.strip().lower().replace(" ", "_")
    region = CHARACTERISTIC_OBJECTS.get(key)
    return None if region is None else LABEL_TO_ID[region]


class ObjectSightings:
    """Step hook collecting the object ids the agent has seen (pixels with a valid depth)."""

    def __init__(self) -> None:
        self.seen: set[int] = set()

    def __call__(self, obs: Mapping[str, Any], state: Any) -> None:
        ids = obs.get("object_id")
        if ids is None:
            return
        ids_arr = np.asarray(ids)
        depth = np.asarray(obs["depth"])
        if depth.ndim == 3:
            depth = depth[..., 0]
        valid = (ids_arr >= 0) & (depth > 0)
        self.seen.update(int(i) for i in np.unique(ids_arr[valid]))


def object_box_center(obj: Any) -> NDArray[np.float64]:
    """World (x, y) centre of a SceneObject's footprint (``box`` = (x0, y0, z0, x1, y1, z1)
    metres)."""
    arr = np.asarray(obj.box, dtype=np.float64).reshape(-1)
    if arr.size != 6 or not np.all(np.isfinite(arr)):
        raise ConfigError(f"object {getattr(obj, 'id', obj)!r} has no (x0, y0, z0, x1, y1, z1) box")
    return np.array([(arr[0] + arr[3]) / 2.0, (arr[1] + arr[4]) / 2.0])


def object_oracle_map(
    explored: NDArray[np.bool_],
    frame: Any,
    objects: Sequence[Any],
    seen_ids: set[int] | None = None,
) -> RegionMap:
    """Region map from characteristic objects: every explored cell of ``frame`` gets the
    one-hot region of the nearest characteristic object (among ``seen_ids`` when given);
    explored cells with none available get a uniform distribution, unexplored cells zeros."""
    from scipy.spatial import cKDTree

    pts: list[NDArray[np.float64]] = []
    labels: list[int] = []
    for obj in objects:
        if seen_ids is not None and int(obj.id) not in seen_ids:
            continue
        region = characteristic_region(str(obj.category))
        if region is None:
            continue
        pts.append(object_box_center(obj))
        labels.append(region)
    rows, cols = frame.shape
    probs = np.zeros((NUM_CLASSES, rows, cols), dtype=np.float32)
    rr, cc = np.nonzero(explored)
    if rr.size:
        if pts:
            tree = cKDTree(np.stack(pts))
            world = frame.cell_to_world(np.stack([rr, cc], axis=1))
            _, nearest = tree.query(world)
            lab = np.asarray(labels)[nearest]
            probs[lab, rr, cc] = 1.0
        else:
            probs[:, rr, cc] = 1.0 / NUM_CLASSES
    argmax = np.where(explored, probs.argmax(axis=0), -1).astype(np.int16)
    p = np.clip(probs, 1e-12, 1.0)
    ent = -(probs * np.log(p)).sum(axis=0) / np.log(NUM_CLASSES)
    unc = np.where(explored, ent, 1.0).astype(np.float32)
    return RegionMap(
        probabilities=probs,
        argmax=argmax,
        uncertainty=unc,
        explored=explored.copy(),
        occupancy=np.zeros((rows, cols), dtype=np.float32),
        frame=frame,
    )


def run_baseline(
    name: Baseline | str,
    house_seed: int,
    steps: int = 500,
    fusion: str = "moving_average",
    noise: str = "none",
    localization: str = "ground_truth",
    image_size: int = 128,
    seed: int = 0,
    *,
    classifier: RegionClassifierLike | None = None,
    progress: ProgressFn | None = None,
    **kwargs: Any,
) -> EpisodeResult:
    """Run baseline ``name`` for one episode with :func:`~evaluation.episodes.run_episode`'s
    arguments; the result's metrics are the baseline map's. The same ``seed`` gives the same
    trajectory for every baseline whose pose does not depend on the map (the explorer reads
    only depth and the pose), so baselines are compared on identical episodes."""
    b = Baseline.resolve(name)
    ego = {
        Baseline.OBJECT_ORACLE: "projection_soft",
        Baseline.SCENE_CLASSIFIER: "scene_label",
        Baseline.PROJECTION_ARGMAX: "projection_argmax",
        Baseline.PROJECTION_SOFT: "projection_soft",
    }[b]
    hook = ObjectSightings() if b is Baseline.OBJECT_ORACLE else None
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
        on_step=hook,
        **kwargs,
    )
    res.extra["baseline"] = b.value
    if hook is not None:
        assert res.region_map is not None
        oracle = object_oracle_map(
            res.region_map.explored, res.region_map.frame, res.house.objects, hook.seen
        )
        res.extra["mapper_metrics"] = dict(res.metrics)
        res.extra["objects_seen"] = len(hook.seen)
        res.metrics = evaluate_region_map(oracle, res.house)
        res.region_map = oracle
        res.mapper = None  # the saved map would not be the evaluated one
    return res


def compare_baselines(
    house_seeds: Sequence[int],
    names: Sequence[Baseline | str] = tuple(Baseline),
    **kwargs: Any,
) -> list[dict[str, Any]]:
    """Run every baseline on every house; one summary row (``EpisodeResult.summary()`` plus
    ``baseline``) per run."""
    rows = []
    for seed in house_seeds:
        for name in names:
            res = run_baseline(name, seed, **kwargs)
            rows.append({"baseline": Baseline.resolve(name).value, **res.summary()})
    return rows
