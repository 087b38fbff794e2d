"""One test per reported hostile-input case: typed errors, at construction or load, that
name the field, in semreg's own type at semreg's API."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from reliability_helpers import STREAM, TinyClassifier, build_mapper

from localization import LocalizerConfig
from localization.errors import LocalizationConfigError, LocalizationFormatError
from localization.io import read_pose_graph
from localization.trajectory import read_tum
from semreg.errors import ConfigError, FormatError, MapError, SemregError
from semreg.maps import GlobalRegionMap
from semreg.online import OnlineConfig, OnlineRegionMapper

ROOT = Path(__file__).resolve().parents[2]


def _rewrite(path: Path, key: str, change: Any) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[key] = change(arrays[key])
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())


def _meta(edit: Any) -> Any:
    def change(arr: np.ndarray) -> np.ndarray:
        meta = json.loads(str(arr))
        return np.array(json.dumps(edit(meta)))

    return change


@pytest.fixture
def map_file(tmp_path: Path) -> Path:
    m = build_mapper("odometry")
    m.step(STREAM[0])
    m.global_map.save(tmp_path / "map.npz")
    return tmp_path / "map.npz"


@pytest.fixture
def run_file(tmp_path: Path) -> Path:
    m = build_mapper("odometry")
    for obs in STREAM[:6]:
        m.step(obs)
    return m.save(tmp_path / "run.semreg")


def test_map_meta_as_json_list(map_file: Path) -> None:
    _rewrite(map_file, "meta", lambda a: np.array("[1, 2, 3]"))
    with pytest.raises(FormatError, match="meta must be a JSON object"):
        GlobalRegionMap.load(map_file)


def test_map_meta_size_of_ten_million_is_refused_before_allocating(map_file: Path) -> None:
    _rewrite(map_file, "meta", _meta(lambda m: {**m, "size": 10**7}))
    with pytest.raises(FormatError, match=r"meta\.size"):
        GlobalRegionMap.load(map_file)


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda m: {**m, "events": [{"step": 1, "detail": "x", "num_keyframes": 0}]}, "events"),
        (lambda m: [m], "meta must be a JSON object"),
        (lambda m: {**m, "num_steps": "many"}, "num_steps"),
    ],
    ids=["event-without-kind", "meta-list", "num-steps-many"],
)
def test_run_meta_schema(run_file: Path, edit: Any, field: str) -> None:
    _rewrite(run_file, "meta_json", _meta(edit))
    with pytest.raises(FormatError, match=field):
        OnlineRegionMapper.load(run_file, classifier=TinyClassifier())


@pytest.mark.parametrize(
    "value", [np.zeros((6, 2)), np.full((6, 3), np.nan)], ids=["shape-6x2", "nan"]
)
def test_run_estimate_malformed_is_refused_at_load(run_file: Path, value: np.ndarray) -> None:
    _rewrite(run_file, "traj_estimate", lambda a: value)
    with pytest.raises(FormatError, match="traj_estimate"):
        OnlineRegionMapper.load(run_file, classifier=TinyClassifier())


def test_reloaded_run_steps_on(run_file: Path) -> None:
    m = OnlineRegionMapper.load(run_file, classifier=TinyClassifier())
    assert m.step(STREAM[6]).step == 6


def test_g2o_vertex_id_beyond_uint64(tmp_path: Path) -> None:
    path = tmp_path / "g.g2o"
    path.write_text(f"VERTEX_SE2 0 0 0 0\nVERTEX_SE2 {2**64 + 5} 1 0 0\n")
    with pytest.raises(LocalizationFormatError, match="beyond"):
        read_pose_graph(path)


def test_tum_with_non_numeric_row(tmp_path: Path) -> None:
    path = tmp_path / "t.tum"
    path.write_text("0 0 0 0 0 0 0 1\n1 x 0 0 0 0 0 1\n")
    with pytest.raises(LocalizationFormatError, match=":2:"):
        read_tum(path)


def test_localizer_config_validates_noise_on_construction() -> None:
    with pytest.raises(LocalizationConfigError, match="noise sigmas"):
        LocalizerConfig(noise={"prior_xy": -0.02})


def test_online_config_wraps_localization_errors_as_config_error() -> None:
    with pytest.raises(ConfigError) as info:
        OnlineConfig.build(localization={"options": {"noise": {"prior_xy": -0.02}}})
    assert isinstance(info.value.__cause__, ValueError)
    with pytest.raises(SemregError):
        OnlineConfig(localization={"options": {"nonsense": {}}})  # type: ignore[arg-type]


def test_section_constructed_directly_raises_config_error() -> None:
    from semreg.online.config import CameraConfig, LocalizationConfig

    with pytest.raises(ConfigError, match="width"):
        CameraConfig(width=-3)
    with pytest.raises(ConfigError, match="max_step_m"):
        LocalizationConfig(max_step_m=float("nan"))


def test_keyframe_id_beyond_int64_is_refused_and_map_still_saves(tmp_path: Path) -> None:
    m = build_mapper("pose_graph")
    m.step(STREAM[0])
    ego = m.ego_mapper(STREAM[1]["rgb"], STREAM[1]["depth"][..., 0], np.full(14, 1 / 14, "f4"))
    with pytest.raises(MapError, match="keyframe_id"):
        m.global_map.integrate(ego, STREAM[1]["pose"], keyframe_id=2**63)
    m.global_map.save(tmp_path / "ok.npz")
    assert GlobalRegionMap.load(tmp_path / "ok.npz").keyframes.ids == [0]


@pytest.mark.parametrize(
    "flag, value", [("--fusion", "nonsense"), ("--noise", "loud"), ("--ego", "x")]
)
def test_cli_bad_choice_one_line_exit_2_nothing_created(
    tmp_path: Path, flag: str, value: str
) -> None:
    out = tmp_path / "out"
    args = [sys.executable, "-m", "semreg.cli", "map", "--out", str(out), "--house-seed", "1"]
    res = subprocess.run(
        [*args, flag, value], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and value in lines[0], res.stderr
    assert not out.exists()


def test_map_labels_as_a_string_scalar(map_file: Path) -> None:
    _rewrite(map_file, "labels", lambda a: np.array("text"))
    with pytest.raises(FormatError, match="labels"):
        GlobalRegionMap.load(map_file)
