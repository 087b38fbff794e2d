"""``semreg map`` / the demo write every trajectory as a TUM file that reads back to the
poses of the run, and pick the localiser's sensor profile matching the noise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from online_helpers import TinyClassifier

from evaluation.demo import matching_sensor, run_demo, run_map
from localization.trajectory import read_tum


def _check_tum(out: Path, tag: str, result_json: Path) -> None:
    saved = json.loads(result_json.read_text())["trajectories"]
    assert set(saved) >= {"estimate", "dead_reckoning", "ground_truth"}
    for name, poses in saved.items():
        path = out / f"trajectory_{tag}_{name}.tum"
        lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
        assert all(len(ln.split()) == 8 for ln in lines)  # evo: t x y z qx qy qz qw
        t, back = read_tum(path)
        np.testing.assert_allclose(t, np.arange(len(poses)))
        np.testing.assert_allclose(back, np.asarray(poses), atol=1e-8)


def test_map_writes_tum_trajectories_that_read_back(tmp_path: Path) -> None:
    out = tmp_path / "m"
    res = run_map(
        out,
        house_seed=3,
        steps=4,
        image_size=32,
        noise="actuation_only",
        classifier=TinyClassifier(),
        ego="projection_soft",
    )
    _check_tum(out, "map", out / "map.json")
    manifest = json.loads((out / "run.json").read_text())
    assert "trajectory_map_estimate.tum" in manifest["files"]
    # actuation_only ran with the commanded-motion sensor profile, without being told to
    assert res.results[0].spec.online.localization.sensor == "commanded_motion"


def test_demo_writes_tum_trajectories(tmp_path: Path) -> None:
    out = tmp_path / "d"
    run_demo(
        out, steps=3, image_size=32, classifier=TinyClassifier(), runs=(("seed_noisy", "odometry"),)
    )
    _check_tum(out, "seed_noisy_odometry", out / "seed_noisy_odometry.json")


@pytest.mark.parametrize(
    ("noise", "sensor"), [("none", "auto"), ("seed_noisy", "auto"), ("custom", None)]
)
def test_matching_sensor(noise: str, sensor: str | None) -> None:
    assert matching_sensor(noise) == sensor
