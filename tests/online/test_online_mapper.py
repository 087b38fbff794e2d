"""OnlineRegionMapper on a synthetic stream (analytic box world, tiny classifier double)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from online_helpers import TinyClassifier, box_stream

from semreg.errors import FormatError, PipelineError
from semreg.geometry import se2_compose
from semreg.labels import NUM_CLASSES
from semreg.online import OnlineConfig, OnlineRegionMapper
from semreg.online.io import FORMAT_VERSION, read_run_file, write_run_file


@pytest.fixture(scope="module")
def stream48() -> list[dict[str, Any]]:
    """40 observations along the analytic box-world loop, 48² images, exact odometry."""
    return box_stream(48, 40, odometry_noise=0.0)


def _mapper(mode: str = "ground_truth", fusion: str = "moving_average", **kw: Any) -> Any:
    cfg = OnlineConfig.build(
        camera={"width": 48, "height": 48},
        map={"fusion": fusion, **kw.pop("map", {})},
        localization={"mode": mode},
        **kw,
    )
    return cfg


def _build(stream: list[dict[str, Any]], cfg: OnlineConfig, **kw: Any) -> OnlineRegionMapper:
    clf = kw.pop("classifier", TinyClassifier())
    return OnlineRegionMapper.from_config(cfg, classifier=clf, initial_pose=stream[0]["pose"], **kw)


class ConstantClassifier:
    def __init__(self, p: np.ndarray) -> None:
        self.p = p.astype(np.float32)

    def predict_proba(self, rgb: np.ndarray) -> np.ndarray:
        return self.p.copy()


def _state(m: OnlineRegionMapper) -> dict[str, Any]:
    return {
        "steps": m.num_steps,
        "traj": copy.deepcopy(m.trajectories.as_arrays()),
        "events": list(m.events),
        "map": {k: v.copy() for k, v in m.global_map.state_arrays().items()},
    }


def _same_state(a: dict[str, Any], b: dict[str, Any]) -> bool:
    if a["steps"] != b["steps"] or a["events"] != b["events"]:
        return False
    if a["traj"].keys() != b["traj"].keys():
        return False
    if not all(np.array_equal(a["traj"][k], b["traj"][k]) for k in a["traj"]):
        return False
    return all(np.array_equal(a["map"][k], b["map"][k]) for k in a["map"])


@pytest.mark.parametrize("fusion", ["moving_average", "bayesian", "dirichlet"])
def test_constant_classifier_gives_its_argmax_everywhere(
    stream48: list[dict[str, Any]], fusion: str
) -> None:
    rng = np.random.default_rng(1)
    p = rng.dirichlet(np.ones(NUM_CLASSES) * 2.0)
    # The projection mapper paints the classifier's distribution: a constant classifier must
    # then come out unchanged through every fusion.
    cfg = _mapper(fusion=fusion, ego={"kind": "projection_soft"})
    m = _build(stream48[:15], cfg, classifier=ConstantClassifier(p))
    for obs in stream48[:15]:
        state = m.step(obs)
        assert state.ego_map.shape == (2 + NUM_CLASSES, 101, 101)
        np.testing.assert_array_equal(state.pose, obs["pose"])
    r = m.region_map()
    assert r.explored.sum() > 500
    probs = r.probabilities[:, r.explored]
    np.testing.assert_allclose(probs.sum(axis=0), 1.0, atol=1e-4)
    assert np.all(r.argmax[r.explored] == int(np.argmax(p)))
    assert np.all(r.argmax[~r.explored] == -1)
    if fusion == "moving_average":  # the running average of identical views is that view
        np.testing.assert_allclose(probs, np.repeat(p[:, None], probs.shape[1], 1), atol=2e-3)
    assert np.all((r.uncertainty >= 0) & (r.uncertainty <= 1.0 + 1e-6))


def test_explored_cells_lie_in_the_box_world(stream48: list[dict[str, Any]]) -> None:
    m = _build(stream48, _mapper())
    m.run(stream48)
    r = m.region_map()
    rr, cc = np.nonzero(r.explored)
    xy = r.frame.cell_to_world(np.stack([rr, cc], 1))
    # BoxWorld spans [-3, 3] x [-2.5, 2.5]; allow one cell plus the bilinear footprint.
    assert xy[:, 0].min() >= -3.15 and xy[:, 0].max() <= 3.15
    assert xy[:, 1].min() >= -2.65 and xy[:, 1].max() <= 2.65


def test_odometry_mode_integrates_reported_odometry(stream48: list[dict[str, Any]]) -> None:
    stream = [dict(o) for o in stream48[:20]]
    for o in stream[1:]:
        o["odometry"] = np.asarray(o["odometry"]) + np.array([0.01, 0.0, 0.005])
    m = _build(stream, _mapper("odometry"))
    m.run(stream)
    est = m.trajectories.as_arrays()["estimate"]
    expected = [np.asarray(stream[0]["pose"])]
    for o in stream[1:]:
        expected.append(se2_compose(expected[-1], o["odometry"]))
    np.testing.assert_allclose(est, np.stack(expected), atol=1e-12)
    np.testing.assert_allclose(est, m.trajectories.as_arrays()["dead_reckoning"], atol=1e-12)


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda o: o.pop("depth"),
        lambda o: o.__setitem__("rgb", o["rgb"][:-2]),
        lambda o: o.__setitem__("depth", o["depth"][:, :-1]),
        lambda o: o.__setitem__("odometry", np.array([np.nan, 0.0, 0.0])),
        lambda o: o.pop("pose"),
    ],
)
def test_malformed_observation_mid_stream_leaves_state_unchanged(
    stream48: list[dict[str, Any]], corrupt: Any
) -> None:
    m = _build(stream48, _mapper())
    for obs in stream48[:6]:
        m.step(obs)
    before = _state(m)
    bad = dict(stream48[6])
    corrupt(bad)
    with pytest.raises(PipelineError):
        m.step(bad)
    assert _same_state(before, _state(m))
    m.step(stream48[6])  # and the stream goes on
    assert m.num_steps == 7


class FlakyLocalizer:
    """Localizer double: dead reckoning that raises at the given call numbers."""

    def __init__(self, pose: np.ndarray, fail_at: set[int], counter: list[int]) -> None:
        self.pose = np.asarray(pose, dtype=np.float64)
        self.fail_at = fail_at
        self.counter = counter
        self.started = False

    def step(self, depth: np.ndarray, odometry: np.ndarray) -> Any:
        self.counter[0] += 1
        if self.counter[0] in self.fail_at:
            raise RuntimeError("ICP diverged")
        if self.started:  # like localization.Localizer: the first call ignores odometry
            self.pose = se2_compose(self.pose, odometry)
        self.started = True
        return type(
            "Res",
            (),
            {
                "pose": self.pose,
                "covariance": None,
                "source": "fake",
                "fallback": False,
                "correction": None,
            },
        )()


def test_localisation_failure_falls_back_records_and_continues(
    stream48: list[dict[str, Any]],
) -> None:
    counter = [0]
    cfg = _mapper("icp")
    m = OnlineRegionMapper(
        cfg,
        TinyClassifier(),
        __import__("semreg.online.components", fromlist=["build_ego_mapper"]).build_ego_mapper(cfg),
        __import__("semreg.online.components", fromlist=["x"]).build_global_map(cfg),
        localizer_factory=lambda pose: FlakyLocalizer(pose, {5, 9}, counter),
        initial_pose=stream48[0]["pose"],
    )
    states = [m.step(o) for o in stream48[:15]]
    fallbacks = [e for e in m.events if e.kind == "fallback"]
    assert [e.step for e in fallbacks] == [4, 8]
    assert all("ICP diverged" in e.detail for e in fallbacks)
    assert states[4].fallback and states[4].source == "dead_reckoning"
    assert not states[5].fallback
    # The odometry is exact here, so dead reckoning across the failures stays on the truth.
    est = m.trajectories.as_arrays()["estimate"]
    gt = np.stack([o["pose"] for o in stream48[:15]])
    np.testing.assert_allclose(est, gt, atol=1e-9)
    assert m.num_steps == 15


def test_save_load_is_bit_exact(stream48: list[dict[str, Any]], tmp_path: Path) -> None:
    m = _build(stream48, _mapper(fusion="dirichlet"))
    m.run(stream48[:20])
    path = m.save(tmp_path / "house.semreg")
    m2 = OnlineRegionMapper.load(path, classifier=TinyClassifier())
    assert m2.config == m.config and m2.num_steps == m.num_steps
    a, b = m.global_map.state_arrays(), m2.global_map.state_arrays()
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), k
    r1, r2 = m.region_map(), m2.region_map()
    for name in ("probabilities", "argmax", "uncertainty", "explored", "occupancy"):
        assert np.array_equal(getattr(r1, name), getattr(r2, name)), name
    for k, v in m.trajectories.as_arrays().items():
        assert np.array_equal(v, m2.trajectories.as_arrays()[k])
    # Stepping on after the reload works and continues from the last pose.
    m2.step(stream48[20])
    assert m2.num_steps == 21


def test_run_file_refuses_foreign_or_other_versions(
    stream48: list[dict[str, Any]], tmp_path: Path
) -> None:
    m = _build(stream48, _mapper())
    m.run(stream48[:3])
    path = m.save(tmp_path / "a.semreg")
    run = read_run_file(path)
    (tmp_path / "junk.semreg").write_bytes(b"not a zip")
    with pytest.raises(FormatError):
        read_run_file(tmp_path / "junk.semreg")
    with pytest.raises(FormatError, match="does not exist"):
        read_run_file(tmp_path / "missing.semreg")
    import semreg.online.io as io_mod

    write_run_file(tmp_path / "b.semreg", run)
    data = dict(np.load(tmp_path / "b.semreg"))
    data["format_version"] = np.asarray(FORMAT_VERSION + 1)
    np.savez(tmp_path / "c.npz", **data)
    with pytest.raises(FormatError, match="version"):
        io_mod.read_run_file(tmp_path / "c.npz")
    data["format_version"] = np.asarray(FORMAT_VERSION)
    data["labels"] = np.asarray(["a", "b"])
    np.savez(tmp_path / "d.npz", **data)
    with pytest.raises(FormatError, match="labels"):
        io_mod.read_run_file(tmp_path / "d.npz")


class CorrectingLocalizer:
    """Localizer double: reports the true pose plus a growing drift, and at ``correct_at``
    a PoseCorrection-like event with the true past poses (the drift removed)."""

    def __init__(self, truth: np.ndarray, correct_at: int) -> None:
        self.truth = truth
        self.correct_at = correct_at
        self.k = 0

    def step(self, depth: np.ndarray, odometry: np.ndarray) -> Any:
        k = self.k
        self.k += 1
        drift = 0.0 if k >= self.correct_at else 0.02 * k
        pose = self.truth[k] + np.array([drift, -drift, 0.0])
        correction = None
        if k == self.correct_at:
            correction = type("Corr", (), {"poses": self.truth[: k + 1].copy()})()
        return type(
            "Res",
            (),
            {
                "pose": pose,
                "covariance": None,
                "source": "graph",
                "fallback": None,
                "correction": correction,
            },
        )()


def test_pose_correction_refuses_keyframes_at_corrected_poses(
    stream48: list[dict[str, Any]],
) -> None:
    from semreg.online.components import build_ego_mapper, build_global_map

    stream = stream48[:30]
    truth = np.stack([o["pose"] for o in stream])
    cfg = _mapper("pose_graph", fusion="dirichlet")
    m = OnlineRegionMapper(
        cfg,
        TinyClassifier(),
        build_ego_mapper(cfg),
        build_global_map(cfg, truth[0]),
        localizer_factory=lambda pose: CorrectingLocalizer(truth, correct_at=20),
        initial_pose=truth[0],
    )
    assert m.global_map.keep_keyframes  # pose_graph keeps keyframes by default
    egos = []
    for obs in stream:
        st = m.step(obs)
        egos.append(st.ego_map)
        assert st.refused == (st.step == 20)
    corrections = [e for e in m.events if e.kind == "correction"]
    assert [e.step for e in corrections] == [20] and corrections[0].num_keyframes == 21
    # The recorded mapping trajectory is the corrected one (the truth here) ...
    np.testing.assert_allclose(m.trajectories.as_arrays()["estimate"], truth, atol=1e-12)
    # ... and the map equals one built step by step at those poses.
    ref = build_global_map(cfg, truth[0])
    for k, (ego, pose) in enumerate(zip(egos, truth, strict=True)):
        ref.integrate(ego, pose, keyframe_id=k)
    a, b = m.global_map.state_arrays(), ref.state_arrays()
    for key in a:
        np.testing.assert_allclose(a[key], b[key], atol=1e-5, err_msg=key)
    # Without the correction the drifted map differs (the test can fail).
    drifted = build_global_map(cfg, truth[0])
    for k, ego in enumerate(egos):
        drift = 0.0 if k >= 20 else 0.02 * k
        drifted.integrate(ego, truth[k] + np.array([drift, -drift, 0.0]), keyframe_id=k)
    window = m.global_map.extent()
    key = "fusion/counts"
    assert not np.allclose(
        m.global_map.state_over(window)[key], drifted.state_over(window)[key], atol=1e-5
    )


def test_habitat_like_stream_without_odometry_uses_commanded_actions(
    stream48: list[dict[str, Any]],
) -> None:
    # Only rgb, depth and action, as a Habitat agent would give: the noise-free box loop is
    # exactly the commanded motion, so odometry-mode dead reckoning recovers the truth.
    bare = [{"rgb": o["rgb"], "depth": o["depth"], "action": o["action"]} for o in stream48]
    m = _build(stream48, _mapper("odometry"))
    m.run(bare)
    gt = np.stack([o["pose"] for o in stream48])
    np.testing.assert_allclose(m.trajectories.as_arrays()["estimate"], gt, atol=1e-9)
    assert "ground_truth" not in m.trajectories.as_arrays()
    with pytest.raises(PipelineError, match="ground_truth"):
        _build(stream48, _mapper("ground_truth")).step(bare[0])


@pytest.mark.parametrize("mode", ["icp", "pose_graph"])
def test_real_localizer_failure_on_blank_depth_falls_back(
    stream48: list[dict[str, Any]], mode: str
) -> None:
    stream = [dict(o) for o in stream48[:14]]
    stream[6]["depth"] = np.zeros_like(stream[6]["depth"])  # no return at all: ICP cannot run
    m = _build(stream, _mapper(mode, fusion="dirichlet"))
    states = [m.step(o) for o in stream]
    failures = [e for e in m.events if e.kind == "fallback" and e.step == 6]
    assert failures and "no valid return" in failures[0].detail
    assert states[6].fallback and states[6].source == "dead_reckoning"
    assert m.num_steps == 14
    assert states[7].source != "dead_reckoning"  # a fresh localiser took over after the failure
    est = m.trajectories.as_arrays()["estimate"]
    gt = np.stack([o["pose"] for o in stream])
    assert np.abs(est[:, :2] - gt[:, :2]).max() < 0.15  # exact odometry: stays on track
