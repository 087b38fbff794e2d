"""The rerun recording of a run: written, read back with the expected entity paths; the
optional extras' absence is a typed error."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from semreg.errors import MissingExtraError, PipelineError
from semreg.labels import LABEL_COLORS, NUM_CLASSES
from semreg.viz.rerun_log import ENTITY_PATHS, ego_map_image


def _ego(label: int) -> np.ndarray:
    ego = np.zeros((2 + NUM_CLASSES, 11, 11), np.float32)
    ego[2:] = 1.0 / NUM_CLASSES
    ego[1, 5:, :] = 1.0
    ego[2:, 5:, :] = 0.0
    ego[2 + label, 5:, :] = 1.0
    ego[0, 10, 0] = 1.0
    return ego


def test_ego_map_image_paints_labels_and_obstacles() -> None:
    img = ego_map_image(_ego(3))
    np.testing.assert_array_equal(img[7, 7], LABEL_COLORS[3])
    assert tuple(img[0, 0]) == (255, 255, 255)  # unexplored
    assert tuple(img[10, 0]) == (40, 40, 40)  # occupied
    with pytest.raises(PipelineError):
        ego_map_image(np.zeros((2, 4, 4), np.float32))


def test_recording_reads_back_with_its_entity_paths(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from semreg.online import OnlineConfig, OnlineRegionMapper
    from semreg.viz.rerun_log import RerunLogger, recorded_entity_paths

    class Uniform:
        def predict_proba(self, rgb: np.ndarray) -> np.ndarray:
            return np.full(NUM_CLASSES, 1.0 / NUM_CLASSES, np.float32)

    cfg = OnlineConfig.build(
        camera={"width": 32, "height": 24}, map={"size": 301}, localization={"mode": "odometry"}
    )
    mapper = OnlineRegionMapper.from_config(cfg, classifier=Uniform())
    logger = RerunLogger(tmp_path / "run.rrd", map_every=2)
    depth = np.full((24, 32, 1), 2.0, np.float32)
    depth[12:] = 1.0
    for k in range(3):
        obs = {
            "rgb": np.full((24, 32, 3), 40 * k, np.uint8),
            "depth": depth,
            "odometry": np.array([0.1, 0.0, 0.0]) if k else np.zeros(3),
            "pose": np.array([0.1 * k, 0.0, 0.0]),
            "stamp": 0.5 * k,
        }
        logger.log_step(obs, mapper.step(obs), mapper)
    assert logger.close(mapper) == tmp_path / "run.rrd"
    paths = recorded_entity_paths(tmp_path / "run.rrd")
    keys = ("rgb", "depth", "ego", "regions", "uncertainty", "estimate", "ground_truth")
    assert {ENTITY_PATHS[k] for k in keys} <= paths
    with pytest.raises(PipelineError, match="rrd"):
        RerunLogger(tmp_path / "run.txt")


def test_missing_extras_are_typed_errors(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from semreg.ros import BagReader
    from semreg.viz.rerun_log import RerunLogger, rerun_available

    monkeypatch.setitem(sys.modules, "rerun", None)
    monkeypatch.setitem(sys.modules, "rosbags", None)
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    assert not rerun_available()
    with pytest.raises(MissingExtraError, match="rerun"):
        RerunLogger(tmp_path / "x.rrd")
    with pytest.raises(MissingExtraError, match="ros"):
        BagReader(tmp_path / "x.bag")


def test_demo_saves_a_recording_beside_its_pngs(tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    import json

    from evaluation.demo import run_demo
    from semreg.viz.rerun_log import recorded_entity_paths

    class Uniform:
        def predict_proba(self, rgb: np.ndarray) -> np.ndarray:
            return np.full(NUM_CLASSES, 1.0 / NUM_CLASSES, np.float32)

    out = tmp_path / "demo"
    run_demo(
        out, steps=3, image_size=32, classifier=Uniform(), runs=(("none", "odometry"),), rerun=True
    )
    assert (out / "region_none_odometry.png").is_file()
    assert "none_odometry.rrd" in json.loads((out / "run.json").read_text())["files"]
    paths = recorded_entity_paths(out / "none_odometry.rrd")
    assert {ENTITY_PATHS["rgb"], ENTITY_PATHS["regions"], ENTITY_PATHS["ground_truth"]} <= paths
