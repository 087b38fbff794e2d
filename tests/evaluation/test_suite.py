"""The evaluation suite end to end on tiny sweeps: run folders, resume, corrupt files, paired
replay, summaries equal to the aggregation of the run files, the CLI's refusals, Ray = local."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evaluation.experiments.shared_episode import Models, flipping_perturbation, run_shared_episode
from evaluation.experiments.suite import make_experiment, noise_config, parse_noise_setting
from evaluation.experiments.suite_summary import mean_ci
from evaluation.runner import RunFolderError, RunKey, run_experiment
from semreg.errors import ConfigError

HOUSES = [1100, 1101]
# Zero noise with integrated odometry: the paired replay must reproduce the clean run.
TINY: dict[str, Any] = {
    "steps": 30,
    "image_size": 48,
    "rows": ["projection_soft", "room_label_oracle"],
    "fusions": ["moving_average", "bayesian"],
    "noise": "none",
    "localization": "odometry",
}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A 2-house × 2-setting sweep, run in two parts as a killed-then-resumed sweep is."""
    out = tmp_path_factory.mktemp("eval") / "table5"
    exp = make_experiment("table5", **TINY)
    first = run_experiment(exp, HOUSES, out=out, settings=["clean"], progress=False)
    second = run_experiment(
        exp, HOUSES, out=out, resume=True, settings=["noisy_paired"], progress=False
    )
    return {"out": out, "exp": exp, "first": first, "second": second}


def test_resume_computes_only_what_is_missing(sweep: dict[str, Any]) -> None:
    first, second = sweep["first"], sweep["second"]
    assert sorted(k.setting for k in first.computed) == ["clean", "clean"]
    assert sorted(second.reused) == sorted(first.computed)  # nothing recomputed
    assert sorted(k.setting for k in second.computed) == ["noisy_paired"] * 2
    files = sorted(p.name for p in (sweep["out"] / "runs").glob("*.json"))
    assert len(files) == 4 and len(set(files)) == 4  # no duplicate, no lost run
    manifest = json.loads((sweep["out"] / "manifest.json").read_text())
    assert manifest["experiment"] == "table5" and manifest["config"]["steps"] == 30


def test_paired_run_replays_the_clean_actions(sweep: dict[str, Any]) -> None:
    runs = sweep["second"].runs
    for h in HOUSES:
        clean, paired = runs[RunKey("clean", h, 0)], runs[RunKey("noisy_paired", h, 0)]
        assert paired["actions"] == clean["actions"] and len(clean["actions"]) == 29
        # Same path, no noise: every row's map, hence every metric, is the clean one.
        for a, b in zip(clean["results"], paired["results"], strict=True):
            assert (a["row"], a["fusion"]) == (b["row"], b["fusion"])
            assert b["maskAcc"] == pytest.approx(a["maskAcc"], abs=1e-9)
            assert b["coverage"] == pytest.approx(a["coverage"], abs=1e-9)


def test_summary_equals_the_aggregation_of_the_run_files(sweep: dict[str, Any]) -> None:
    out = sweep["out"]
    vals: dict[tuple[str, str, str], list[float]] = {}
    for p in (out / "runs").glob("*.json"):
        d = json.loads(p.read_text())
        for r in d["result"]["results"]:
            vals.setdefault((d["key"]["setting"], r["row"], r["fusion"]), []).append(r["maskAcc"])
    with (out / "summary_table5.csv").open() as fh:
        table = list(csv.DictReader(fh))
    assert len(table) == len(vals) == 2 * 2 * 2
    for t in table:
        v = vals[(t["setting"], t["row"], t["fusion"])]
        assert int(t["runs"]) == len(v) == 2
        assert float(t["maskAcc"]) == pytest.approx(float(np.mean(v)), rel=1e-12)
        assert float(t["maskAcc_ci"]) == pytest.approx(mean_ci(v)[1], rel=1e-9)
    md = (out / "summary.md").read_text()
    assert md.count("\n| clean |") == 4 and "Δ maskAcc vs clean" in md
    assert (out / "figures" / "maps.png").is_file()


def test_corrupt_run_file_is_reported_and_recomputed(sweep: dict[str, Any]) -> None:
    out = sweep["out"]
    path = out / "runs" / f"{RunKey('noisy_paired', 1101, 0).run_id}.json"
    good = json.loads(path.read_text())
    path.write_text(path.read_text()[:50])  # as a crash mid-write would leave a non-atomic file
    rep = run_experiment(
        sweep["exp"], HOUSES, out=out, resume=True, settings=["noisy_paired"], progress=False
    )
    assert len(rep.corrupt) == 1 and "corrupt" in rep.corrupt[0]
    assert rep.computed == [RunKey("noisy_paired", 1101, 0)]
    again = json.loads(path.read_text())
    # Deterministic: the recomputed run equals the lost one (timing aside).
    for d in (good, again):
        d["result"].pop("wall_s")
    assert json.dumps(again, sort_keys=True) == json.dumps(good, sort_keys=True)


def test_foreign_or_occupied_folders_are_refused(sweep: dict[str, Any], tmp_path: Path) -> None:
    out = sweep["out"]
    before = sorted(p.name for p in out.rglob("*"))
    with pytest.raises(RunFolderError, match="not 'fusion'"):
        run_experiment(
            make_experiment("fusion", steps=5), HOUSES, out=out, resume=True, progress=False
        )
    with pytest.raises(RunFolderError, match="another config"):
        run_experiment(
            make_experiment("table5", **{**TINY, "steps": 31}),
            HOUSES,
            out=out,
            resume=True,
            progress=False,
        )
    with pytest.raises(RunFolderError, match="--resume"):
        run_experiment(sweep["exp"], HOUSES, out=out, progress=False)
    assert sorted(p.name for p in out.rglob("*")) == before
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(RunFolderError, match="no evaluation manifest"):
        run_experiment(sweep["exp"], HOUSES, out=tmp_path / "other", progress=False)
    with pytest.raises(ConfigError, match="unknown settings"):
        run_experiment(sweep["exp"], HOUSES, out=tmp_path / "new", settings=["bogus"])
    assert not (tmp_path / "new").exists()


def test_bad_names_are_typed_errors() -> None:
    with pytest.raises(ConfigError, match="unknown experiment"):
        make_experiment("table6")
    with pytest.raises(ConfigError, match="unknown rows"):
        make_experiment("table5", rows=["neural", "oracle"])
    with pytest.raises(ConfigError, match="unknown localizations"):
        make_experiment("noise", localizations=["slam"])
    with pytest.raises(ConfigError, match="bad noise setting"):
        parse_noise_setting("depth-x1-ilqr-odometry")
    with pytest.raises(ConfigError, match="controller"):
        noise_config("actuation", 1.0, "pid")
    p = parse_noise_setting("all-x0.5-movebase-pose_graph-paired")
    assert p == {
        "component": "all",
        "multiplier": 0.5,
        "controller": "movebase",
        "localization": "pose_graph",
        "drive": "paired",
    }
    cfg = noise_config("all", 2.0, "movebase")
    assert cfg.actuation.noise_multiplier == 2.0 and cfg.depth.noise_multiplier == 2.0
    assert cfg.odometry.value == "sensor" and noise_config("rgb", 0.0).name == "none"
    names = [s for ph in make_experiment("noise").phases() for s in ph]
    # 3 multipliers × 4 localisations × 2 drives × (3 + 1 + 1 + 3 controllers by component)
    assert len(names) == 1 + 3 * 4 * 2 * 8 and len(set(names)) == len(names)


def test_cli_refuses_bad_input_in_one_line_and_creates_nothing(tmp_path: Path) -> None:
    out = tmp_path / "never"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "semreg.cli",
            "eval",
            "noise",
            "--out",
            str(out),
            "--settings",
            "depth-x9-ilqr-slam-free",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "unknown settings" in lines[0]
    assert not out.exists()


def test_paired_replay_under_noise_and_flipping_classifier() -> None:
    from evaluation.scene_classifier import SceneClassifier
    from semreg.classify.model import RegionClassifier

    tower = RegionClassifier.from_pretrained()
    f = int(tower.bb.pooled_dim)
    models = Models(
        tower, SceneClassifier(tower, np.zeros((14, f), np.float32), np.zeros(14, np.float32))
    )
    kw: dict[str, Any] = {
        "models": models,
        "steps": 12,
        "image_size": 48,
        "rows": ["projection_soft"],
        "fusions": ["moving_average"],
    }
    clean = run_shared_episode(1102, **kw)
    noisy = run_shared_episode(
        1102, noise="seed_noisy", localization="odometry", actions=clean["actions"], **kw
    )
    assert noisy["actions"] == clean["actions"]
    assert noisy["ate"] > 0.0 and clean["ate"] == 0.0  # the biased odometer drifts
    rng = np.random.default_rng(0)
    perturb = flipping_perturbation(0.9, 0.3)
    p = np.eye(14, dtype=np.float32)[3] * 0.6 + 0.4 / 14
    outs = np.stack([perturb(p, rng) for _ in range(2000)])
    np.testing.assert_allclose(outs.sum(1), 1.0, atol=1e-6)
    assert np.all(outs.max(1) == np.float32(0.9))
    assert abs(float((outs.argmax(1) != 3).mean()) - 0.3) < 0.04


def test_ray_executor_matches_local(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    exp = make_experiment("table5", **{**TINY, "steps": 10})
    kw: dict[str, Any] = {"settings": ["clean"], "progress": False}
    local = run_experiment(exp, [1100], out=tmp_path / "local", **kw)
    ray_rep = run_experiment(exp, [1100], out=tmp_path / "ray", executor="ray", **kw)
    a, b = local.runs[RunKey("clean", 1100, 0)], ray_rep.runs[RunKey("clean", 1100, 0)]
    a.pop("wall_s"), b.pop("wall_s")
    # Compared as JSON text: empty reliability bins are NaN, and NaN != NaN as objects.
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
    assert a["results"] and a["actions"]
