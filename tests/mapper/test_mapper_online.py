"""The learned mapper inside the online pipeline and the online comparison experiment."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from evaluation.experiments.mapper_online import ROWS, compare_mappers, summarize
from semreg.errors import ConfigError, PipelineError
from semreg.mapper.neural import NeuralMapper
from semreg.online import OnlineRegionMapper


def test_online_pipeline_runs_the_neural_mapper(tiny_run: Any) -> None:
    from semreg.sim import Env, EnvConfig, generate_house

    env = Env(generate_house(seed=3001), EnvConfig(width=96, height=96), seed=0)
    obs = env.reset()
    mapper = OnlineRegionMapper.from_pretrained(
        "embedded",
        fusion="moving_average",
        localization="ground_truth",
        image_size=(96, 96),
        initial_pose=obs["pose"],
        ego={"kind": "neural", "checkpoint": str(tiny_run.checkpoint)},
    )
    assert isinstance(mapper.ego_mapper, NeuralMapper)
    for action in ["forward", "left", "forward", "right", "forward"]:
        state = mapper.step(obs)
        seen = state.ego_map[1] > 0
        np.testing.assert_allclose(state.ego_map[2:, seen].sum(axis=0), 1.0, atol=1e-5)
        obs = env.step(action)
    rm = mapper.region_map()
    assert rm.explored.sum() > 100


def test_pipeline_refuses_a_mapper_of_another_lattice(tiny_run: Any) -> None:
    with pytest.raises(PipelineError, match="cells"):
        OnlineRegionMapper.from_pretrained(
            "embedded",
            localization="ground_truth",
            image_size=(64, 64),
            ego={"kind": "neural", "checkpoint": str(tiny_run.checkpoint), "map_size": 81},
        )


def test_comparison_runs_resumes_and_summarises(tiny_run: Any, tmp_path: Path) -> None:
    kw: dict[str, Any] = dict(
        steps=12, image_size=64, fusions=("moving_average",), mapper=str(tiny_run.checkpoint)
    )
    out = tmp_path / "cmp"
    res = compare_mappers([1060], out=out, progress=False, **kw)
    assert {r["row"] for r in res.runs} == set(ROWS)
    for r in res.runs:
        assert 0.0 <= r["coverage"] <= 1.0 and r["steps"] == 12
    # The room-label oracle paints the true room: never wrong where the agent stood.
    by = {r["row"]: r for r in res.runs}
    assert by["room_label_oracle"]["maskAcc"] > 0.0
    assert by["object_oracle"]["coverage"] == pytest.approx(by["projection_soft"]["coverage"])
    with pytest.raises(ConfigError, match="resume"):
        compare_mappers([1060], out=out, progress=False, **kw)
    with pytest.raises(ConfigError, match="other settings"):
        compare_mappers([1060], out=out, resume=True, progress=False, **{**kw, "steps": 13})
    # A second house on resume: the first is read back, not recomputed.
    (out / "house_0001060.json").write_text(
        json.dumps({"format_version": 1, "runs": [{**r, "maskAcc": 0.5} for r in res.runs]})
    )
    again = compare_mappers([1060, 1061], out=out, resume=True, progress=False, **kw)
    first = [r for r in again.runs if r["house"] == 1060]
    assert all(r["maskAcc"] == 0.5 for r in first)
    assert {r["house"] for r in again.runs} == {1060, 1061}
    assert again.summary == summarize(again.runs)
    with pytest.raises(ConfigError, match="unknown rows"):
        compare_mappers([1060], rows=("nonsense",), progress=False)


def test_summary_intervals_and_paired_differences() -> None:
    runs = []
    for h, (a, b) in enumerate([(0.6, 0.5), (0.7, 0.55), (0.65, 0.6)]):
        base = {"house": h, "fusion": "moving_average", "ovrAcc": 0.1, "IoU": 0.1, "ECE": 0.1}
        runs.append({**base, "row": "neural", "maskAcc": a, "coverage": 0.5})
        runs.append({**base, "row": "projection_soft", "maskAcc": b, "coverage": 0.4})
    s = {x["row"]: x for x in summarize(runs)}
    assert s["neural"]["maskAcc"]["mean"] == pytest.approx(0.65)
    d = s["neural"]["paired_maskAcc"]
    assert d["mean"] == pytest.approx(np.mean([0.1, 0.15, 0.05]))
    from scipy import stats

    half = stats.t.ppf(0.975, 2) * np.std([0.1, 0.15, 0.05], ddof=1) / np.sqrt(3)
    assert d["ci95"] == pytest.approx(half)
    assert "paired_maskAcc" not in s["projection_soft"]
