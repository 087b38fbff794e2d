"""``semreg sim record`` → ``semreg map --bag`` end to end on a 30-step episode under the
``actuation_only`` noise preset: the bag holds the episode, mapping it (CLI and library
function, each with its own defaults) uses the direct run's configuration and repeats its
map and trajectory."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rosbags")

from typer.testing import CliRunner

from semreg.errors import BagTopicError, PipelineError, RosError
from semreg.geometry import Intrinsics
from semreg.online.cli import app as online_app
from semreg.ros import BagReader
from semreg.sim.cli import app as sim_app

STEPS, SIZE, HOUSE, NOISE = 30, 48, 1007, "actuation_only"


def _needs_classifier() -> None:
    from semreg.classify.model import shipped_checkpoint_path

    if not shipped_checkpoint_path("embedded").is_file():
        pytest.skip("the shipped embedded classifier checkpoint is not built yet")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Any:
    _needs_classifier()
    from evaluation.ros_record import record_episode

    out = tmp_path_factory.mktemp("rec") / "bag"
    return record_episode(out, HOUSE, STEPS, image_size=SIZE, noise=NOISE)


def test_recorded_bag_holds_the_episode(recorded: Any) -> None:
    reader = BagReader(recorded.path)
    assert len(reader) == recorded.frames == STEPS
    assert reader.intrinsics == Intrinsics.from_hfov(SIZE, SIZE, 90.0)
    assert reader.plan.gt_poses is not None
    np.testing.assert_allclose(
        reader.plan.gt_poses, recorded.episode.trajectories["ground_truth"], atol=1e-12
    )
    assert set(reader.topics) >= {
        "/camera/color/image_raw",
        "/camera/aligned_depth_to_color/image_raw",
        "/camera/color/camera_info",
        "/odom",
        "/ground_truth/pose",
    }


def _agreement(direct: Any, bag: Any) -> tuple[float, int]:
    """Fraction of the direct run's explored cells whose argmax the bag run's map shares
    (the two maps lie on one world lattice, with different extents)."""
    ra = direct.region_map(crop=True)
    rb = bag.region_map(crop=False)
    rr, cc = np.nonzero(ra.explored)
    rc = rb.frame.world_to_cell(ra.frame.cell_to_world(np.stack([rr, cc], axis=1)))
    assert rb.frame.contains(rc).all()
    same = ra.argmax[rr, cc] == rb.argmax[rc[:, 0], rc[:, 1]]
    return float(same.mean()), int(rr.size)


def _differences(a: Any, b: Any) -> set[str]:
    """Dotted names of the fields where two online configs differ (map size/centre, ego
    kind, fusion, localisation mode, sensor profile and options all count)."""
    out: set[str] = set()

    def walk(x: Any, y: Any, name: str) -> None:
        if isinstance(x, dict) and isinstance(y, dict):
            for key in set(x) | set(y):
                walk(x.get(key), y.get(key), f"{name}.{key}" if name else key)
        elif x != y:
            out.add(name)

    walk(a.model_dump(mode="json"), b.model_dump(mode="json"), "")
    return out


def test_map_bag_with_its_defaults_is_the_direct_run(recorded: Any, tmp_path: Path) -> None:
    """The library function, called with nothing but the bag, maps with the direct run's
    configuration (the camera's K given in place of its hfov, the same numbers) and gives
    its map and trajectory. The bag path keeps no defaults of its own: another ego mapper
    alone moves the argmax of ~40 % of a noisy episode's cells (docs/results/ros.md)."""
    from semreg.ros.mapping import map_bag

    res = map_bag(recorded.path, tmp_path / "map")
    direct = recorded.episode
    assert _differences(direct.mapper.config, res.mapper.config) == {
        "camera.cx", "camera.cy", "camera.fx", "camera.fy"
    }  # fmt: skip
    assert res.mapper.config.camera.intrinsics() == direct.mapper.config.camera.intrinsics()
    assert any(e["kind"] == "fallback" for e in direct.events)  # the noise reached the localiser
    est = res.mapper.trajectories.as_arrays()["estimate"]
    assert np.abs(est - direct.trajectories["estimate"]).max() < 1e-3
    agree, cells = _agreement(direct.mapper, res.mapper)
    assert cells > 500 and agree >= 0.99


def test_map_bag_cli_repeats_the_direct_run(recorded: Any, tmp_path: Path) -> None:
    from localization.trajectory import read_tum
    from semreg.online import OnlineConfig, OnlineRegionMapper
    from semreg.viz.rerun_log import ENTITY_PATHS, recorded_entity_paths

    out = tmp_path / "map"
    rrd = out / "live.rrd"
    args = ["map", "--bag", str(recorded.path), "--out", str(out)]
    res = CliRunner().invoke(online_app, [*args, "--rerun", str(rrd)])
    assert res.exit_code == 0, res.output
    manifest = json.loads((out / "run.json").read_text())
    for name in (
        "region_map.png",
        "uncertainty_map.png",
        "trajectory_map.png",
        "map.semreg",
        "map_ros.pgm",
        "map_ros.yaml",
        "trajectory_estimate.tum",
        "trajectory_ground_truth.tum",
        "map.json",
        "config.json",
        "live.rrd",
    ):
        assert (out / name).stat().st_size > 0, name
        assert name in manifest["files"], name
    summary = json.loads((out / "map.json").read_text())
    assert summary["frames"] == STEPS and summary["skipped"] == {"no_depth": 0, "no_odometry": 0}
    direct = recorded.episode
    stamps, est = read_tum(out / "trajectory_estimate.tum")
    np.testing.assert_allclose(stamps, 1.0 + np.arange(STEPS) / 10.0, atol=1e-9)
    assert np.abs(est[:, :2] - direct.trajectories["estimate"][:, :2]).max() < 1e-3
    agree, cells = _agreement(direct.mapper, OnlineRegionMapper.load(out / "map.semreg"))
    assert cells > 500 and agree >= 0.99
    used = OnlineConfig.model_validate(json.loads((out / "config.json").read_text()))
    assert _differences(direct.mapper.config, used) == {
        "camera.cx",
        "camera.cy",
        "camera.fx",
        "camera.fy",
    }
    paths = recorded_entity_paths(rrd)
    expected = {ENTITY_PATHS[k] for k in ("rgb", "depth", "ego", "regions", "uncertainty")}
    expected |= {ENTITY_PATHS[k] for k in ("estimate", "ground_truth", "edges")}
    assert expected <= paths, expected - paths


def test_map_bag_refusals_leave_nothing(recorded: Any, tmp_path: Path) -> None:
    out = tmp_path / "m"
    res = CliRunner().invoke(
        online_app,
        ["map", "--bag", str(recorded.path), "--rgb-topic", "/nope", "--out", str(out)],
    )
    assert isinstance(res.exception, BagTopicError)
    assert "/camera/color/image_raw" in str(res.exception)
    assert not out.exists()
    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("mine")
    res = CliRunner().invoke(online_app, ["map", "--bag", str(recorded.path), "--out", str(used)])
    assert isinstance(res.exception, PipelineError)
    assert [p.name for p in used.iterdir()] == ["notes.txt"]
    both = ["map", "--bag", str(recorded.path), "--house-seed", "3", "--out", str(out)]
    assert CliRunner().invoke(online_app, both).exit_code != 0
    assert not out.exists()


def test_sim_record_cli_writes_a_bag_once(tmp_path: Path) -> None:
    _needs_classifier()
    bag = tmp_path / "b"
    args = ["record", "--house-seed", "3", "--steps", "3", "--image-size", "32", "--out", str(bag)]
    res = CliRunner().invoke(sim_app, args)
    assert res.exit_code == 0, res.output
    assert len(BagReader(bag)) == 3
    before = sorted(p.name for p in bag.iterdir())
    res = CliRunner().invoke(sim_app, args)
    assert isinstance(res.exception, RosError)
    assert sorted(p.name for p in bag.iterdir()) == before


def test_map_help_lists_the_bag_options() -> None:
    res = CliRunner().invoke(online_app, ["map", "--help"])
    assert res.exit_code == 0
    for opt in ("--bag", "--rgb-topic", "--depth-topic", "--info-topic", "--odom-topic"):
        assert opt in res.output, opt
    for opt in ("--strict-odometry", "--camera-height", "--camera-pitch", "--rerun"):
        assert opt in res.output, opt
    res = CliRunner().invoke(sim_app, ["record", "--help"])
    assert res.exit_code == 0 and "--house-seed" in res.output


def test_a_bad_frame_half_way_leaves_no_output(tmp_path: Path) -> None:
    from ros_helpers import K, RawBag, frames

    from semreg.errors import BagSyncError
    from semreg.labels import NUM_CLASSES
    from semreg.ros.mapping import map_bag

    class Uniform:
        def predict_proba(self, rgb: np.ndarray) -> np.ndarray:
            return np.full(NUM_CLASSES, 1.0 / NUM_CLASSES, np.float32)

    fr = frames(5)
    bag = RawBag(tmp_path / "b")
    for i, (rgb, depth, pose) in enumerate(fr):
        ns = 10**9 + i * 10**8
        if i == 3:  # the scan checks the first frame only; this one fails while mapping
            depth = np.ones((24, 32, 1), np.float32)
        bag.image("/camera/color/image_raw", ns, rgb, "rgb8")
        bag.image("/camera/aligned_depth_to_color/image_raw", ns, depth, "32FC1")
        bag.info("/camera/color/camera_info", ns, K)
        bag.odom("/odom", ns, pose)
    bag.close()
    out = tmp_path / "out"
    with pytest.raises(BagSyncError, match="message 3"):
        map_bag(
            tmp_path / "b",
            out,
            classifier=Uniform(),
            localization="odometry",
            map_size=301,
            rerun=out / "live.rrd",
        )
    assert not out.exists()
