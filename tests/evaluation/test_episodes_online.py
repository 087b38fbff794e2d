"""The episode runner end to end: every localisation mode and fusion, metrics recomputed from
the saved map, save/reload bit-exact. A tiny classifier double keeps it fast."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from evaluation.episodes import (
    STAGES,
    EpisodeResult,
    evaluate_region_map,
    make_spec,
    run_episode,
)
from semreg.errors import ConfigError
from semreg.labels import NUM_CLASSES
from semreg.online import OnlineRegionMapper

HOUSE = 1_000_003
STEPS = 25
SIZE = 48


class MeanColourClassifier:
    """Test double of the region classifier: softmax of the mean colour times a fixed matrix."""

    def __init__(self, seed: int = 0) -> None:
        self.w = np.random.default_rng(seed).normal(size=(3, NUM_CLASSES)) * 8.0

    def predict_proba(self, rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
        z = (np.asarray(rgb, np.float64).reshape(-1, 3).mean(0) / 255.0) @ self.w
        e = np.exp(z - z.max())
        return (e / e.sum()).astype(np.float32)


def _run(localization: str, fusion: str, noise: str = "none", **kw: object) -> EpisodeResult:
    return run_episode(
        HOUSE,
        steps=STEPS,
        fusion=fusion,
        noise=noise,
        localization=localization,
        image_size=SIZE,
        classifier=MeanColourClassifier(),
        **kw,  # type: ignore[arg-type]
    )


@pytest.mark.parametrize(
    ("localization", "fusion", "noise"),
    [
        ("ground_truth", "moving_average", "none"),
        ("ground_truth", "bayesian", "none"),
        ("ground_truth", "dirichlet", "none"),
        ("odometry", "bayesian", "seed_noisy"),
        ("filter", "dirichlet", "seed_noisy"),
        ("icp", "moving_average", "actuation_only"),
        ("pose_graph", "dirichlet", "seed_noisy"),
    ],
)
def test_episode_end_to_end(localization: str, fusion: str, noise: str) -> None:
    done: list[int] = []
    res = _run(localization, fusion, noise, progress=lambda d, t: done.append(d))
    assert res.steps_run == STEPS and done == list(range(1, STEPS + 1))
    for k in ("maskAcc", "ovrAcc", "IoU", "ECE"):
        assert -1e-9 <= res.metrics[k] <= 1.0 + 1e-9, (k, res.metrics[k])
    assert res.metrics["ovrAcc"] <= res.metrics["maskAcc"] + 1e-12  # unexplored counted wrong
    assert res.explored_area_m2 > 1.0 and 0.0 < res.coverage <= 1.0
    assert set(res.timings) == set(STAGES) and all(v >= 0 for v in res.timings.values())
    tr = res.trajectories
    assert tr["estimate"].shape == tr["ground_truth"].shape == (STEPS, 3)
    np.testing.assert_allclose(tr["estimate"][0], tr["ground_truth"][0])  # anchored start
    if localization == "ground_truth":
        assert res.pose_errors["ate"] == pytest.approx(0.0, abs=1e-12)
    if localization == "odometry":
        np.testing.assert_allclose(tr["estimate"], tr["dead_reckoning"], atol=1e-12)
    summary = res.summary()
    assert summary["localization"] == localization and summary["fusion"] == fusion
    assert res.spec.online.map.fusion.value == fusion


@pytest.mark.parametrize(("noise", "block"), [("seed_noisy", 2), ("actuation_only", 1)])
def test_the_localizer_knows_the_simulated_depth_sensors_blocks(noise: str, block: int) -> None:
    def run(online: object = None) -> EpisodeResult:
        return run_episode(
            HOUSE,
            steps=3,
            noise=noise,
            image_size=SIZE,
            classifier=MeanColourClassifier(),
            online=online,  # type: ignore[arg-type]
        )

    res = run()
    assert res.mapper is not None and res.mapper.localizer is not None
    assert res.mapper.localizer.config.cloud.depth_block == block
    assert res.spec.online.localization.options.get("cloud", {}).get("depth_block", 1) == block
    # a setting of the caller's own is kept
    base = make_spec(HOUSE).online
    own = base.updated(
        localization={"options": {**base.localization.options, "cloud": {"depth_block": 1}}}
    )
    res = run(own)
    assert res.mapper is not None and res.mapper.localizer.config.cloud.depth_block == 1


def test_metrics_recomputed_from_saved_map_and_reload_bit_exact(tmp_path: Path) -> None:
    res = _run("ground_truth", "dirichlet")
    paths = res.save(tmp_path, "ep")
    assert paths["result"].is_file() and paths["map"].is_file()
    loaded = OnlineRegionMapper.load(paths["map"], classifier=MeanColourClassifier())
    assert loaded.config == res.spec.online
    assert res.region_map is not None
    rmap = loaded.region_map(frame=res.region_map.frame)
    for name in ("probabilities", "argmax", "uncertainty", "explored"):
        assert np.array_equal(getattr(rmap, name), getattr(res.region_map, name)), name
    assert evaluate_region_map(rmap, res.house) == res.metrics


def test_same_seed_same_result() -> None:
    a = _run("odometry", "moving_average", "seed_noisy")
    b = _run("odometry", "moving_average", "seed_noisy")
    assert a.metrics == b.metrics
    for k in a.trajectories:
        assert np.array_equal(a.trajectories[k], b.trajectories[k])


def test_bad_episode_arguments_raise() -> None:
    with pytest.raises(ConfigError):
        make_spec(HOUSE, fusion="median")
    with pytest.raises(ConfigError):
        make_spec(HOUSE, localization="gps")
    with pytest.raises(ConfigError):
        make_spec(-1)
