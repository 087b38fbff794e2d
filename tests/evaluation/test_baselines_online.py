"""Baselines: the object oracle's nearest-object rule, and every baseline through the runner."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray

from evaluation.baselines import (
    Baseline,
    ObjectSightings,
    characteristic_region,
    object_oracle_map,
    run_baseline,
)
from semreg.errors import ConfigError
from semreg.geometry import GridFrame
from semreg.labels import LABEL_TO_ID, NUM_CLASSES


@dataclass
class Obj:
    id: int
    category: str
    box: tuple[float, float, float, float, float, float]


class MeanColourClassifier:
    def __init__(self, seed: int = 0) -> None:
        self.w = np.random.default_rng(seed).normal(size=(3, NUM_CLASSES)) * 8.0

    def predict_proba(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        z = (np.asarray(rgb, np.float64).reshape(-1, 3).mean(0) / 255.0) @ self.w
        e = np.exp(z - z.max())
        return (e / e.sum()).astype(np.float32)


def test_object_oracle_takes_the_nearest_characteristic_object() -> None:
    frame = GridFrame.centered(41, 0.05)  # 2 m x 2 m around the origin
    explored = np.ones(frame.shape, bool)
    explored[:, :3] = False
    objects = [
        Obj(1, "bed", (-0.9, -0.1, 0.0, -0.7, 0.1, 0.5)),  # left → bedroom
        Obj(2, "toilet", (0.7, -0.1, 0.0, 0.9, 0.1, 0.4)),  # right → bathroom
        Obj(3, "chair", (0.0, -0.1, 0.0, 0.1, 0.1, 0.9)),  # not characteristic
        Obj(4, "stove", (0.0, 0.8, 0.0, 0.1, 0.9, 0.9)),  # never seen
    ]
    r = object_oracle_map(explored, frame, objects, seen_ids={1, 2, 3})
    xy = frame.cell_to_world(np.argwhere(explored))
    labels = r.argmax[explored]
    expect = np.where(
        np.hypot(xy[:, 0] + 0.8, xy[:, 1]) <= np.hypot(xy[:, 0] - 0.8, xy[:, 1]),
        LABEL_TO_ID["bedroom"],
        LABEL_TO_ID["bathroom"],
    )
    assert np.array_equal(labels, expect)
    assert np.all(r.argmax[~explored] == -1)
    np.testing.assert_allclose(r.probabilities[:, explored].sum(0), 1.0)
    assert LABEL_TO_ID["kitchen"] not in set(labels.tolist())  # the unseen stove is ignored
    assert characteristic_region("Dining Table") == LABEL_TO_ID["dining room"]
    assert characteristic_region("chair") is None


def test_object_sightings_need_a_depth_return() -> None:
    hook = ObjectSightings()
    ids = np.array([[1, 2], [-1, 3]])
    depth = np.array([[1.0, 0.0], [2.0, 1.5]], np.float32)[..., None]
    hook({"object_id": ids, "depth": depth}, None)
    assert hook.seen == {1, 3}


@pytest.mark.parametrize("name", [b.value for b in Baseline])
def test_every_baseline_runs_through_the_runner(name: str) -> None:
    res = run_baseline(name, 1_000_003, steps=20, image_size=48, classifier=MeanColourClassifier())
    assert res.extra["baseline"] == name
    for k in ("maskAcc", "ovrAcc", "IoU", "ECE"):
        assert -1e-9 <= res.metrics[k] <= 1.0 + 1e-9
    assert res.region_map is not None and res.region_map.explored.any()
    if name == "object_oracle":
        assert "mapper_metrics" in res.extra and res.extra["objects_seen"] >= 0
    if name == "scene_classifier":
        assert res.spec.online.ego.kind.value == "scene_label"


def test_unknown_baseline_raises() -> None:
    with pytest.raises(ConfigError, match="expected one of"):
        Baseline.resolve("oracle_of_delphi")
