"""End-to-end invariants of each sensor profile on exactly rendered box-world loops: the truth
plus the profile's kind of odometry error is recovered, and a false closure is turned away.

These replace replays of recorded simulator houses: they check what a mechanism guarantees,
not the exact steps one BLAS kernel produced.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from localization import CameraModel, Localizer, LocalizerConfig
from localization.geometry import se2_between, se2_compose, wrap_angle
from localization.synthetic import BoxWorld, biased_odometry, box_world_loop, commanded_delta
from localization.trajectory import ate

pytest.importorskip("gtsam")


@dataclass(frozen=True)
class _Loop:
    camera: CameraModel
    poses: np.ndarray  # (N + 1, 3) ground truth, world frame
    odometry: np.ndarray  # (N, 3) reported motion, base frame at each step's start
    depths: list[np.ndarray]  # N + 1 exact z-depth images (H, W) metres


def _render(world: BoxWorld, poses: np.ndarray, odometry: np.ndarray) -> _Loop:
    cam = CameraModel.from_hfov(96, hfov_deg=90.0, height_m=1.25)
    return _Loop(cam, poses, odometry, [world.render_depth(p, cam) for p in poses])


def _actuated_loop(world: BoxWorld, rng: np.random.Generator) -> _Loop:
    """Two laps whose executed motion is the command plus actuation noise (σ 1 cm along,
    0.5 cm across, 6 mrad; the box's corridors are too narrow for LoCoBot's 0.075 rad),
    while only the bare command is reported."""
    _, actions = box_world_loop(world, laps=2)
    poses = [np.array([-1.5, -1.3, 0.0])]
    for a in actions:
        cmd = commanded_delta(a)
        noise = rng.normal(0.0, [0.01, 0.005, 0.006]) * ([1.0, 1.0, 1.0] if cmd[0] else [0, 0, 1])
        nxt = se2_compose(poses[-1], cmd + noise)
        nxt[2] = float(wrap_angle(nxt[2]))
        poses.append(nxt)
    p = np.array(poses)
    assert all(world.free(q[:2], margin=0.15) for q in p)  # the noise keeps the tour free
    return _render(world, p, np.array([commanded_delta(a) for a in actions]))


@pytest.fixture(scope="module")
def loops() -> dict[str, _Loop]:
    world = BoxWorld()
    truth, _ = box_world_loop(world, laps=2)
    return {
        "exact": _render(world, truth, se2_between(truth[:-1], truth[1:])),
        "biased_odometer": _render(world, truth, biased_odometry(truth, np.random.default_rng(3))),
        "commanded_motion": _actuated_loop(world, np.random.default_rng(5)),
    }


def _localize(cfg: LocalizerConfig, ep: _Loop) -> Localizer:
    loc = Localizer(cfg, ep.camera, initial_pose=ep.poses[0])
    for k, depth in enumerate(ep.depths):
        loc.step(depth, ep.odometry[k - 1] if k else np.zeros(3))
    return loc


@pytest.fixture(scope="module")
def graphs(loops: dict[str, _Loop]) -> dict[str, Localizer]:
    return {name: _localize(LocalizerConfig.preset(name), ep) for name, ep in loops.items()}


@pytest.mark.parametrize("name", ["exact", "biased_odometer", "commanded_motion"])
def test_each_profile_recovers_the_truth_within_its_odometrys_error(
    name: str, loops: dict[str, _Loop], graphs: dict[str, Localizer]
) -> None:
    ep = loops[name]
    graph = ate(graphs[name].trajectory(), ep.poses).rmse
    reckoning = ate(
        _localize(LocalizerConfig.preset(name, mode="odometry"), ep).trajectory(), ep.poses
    ).rmse
    if name == "exact":
        assert graph <= reckoning + 1e-3  # m: the scan may only agree with a perfect report
    else:
        # the report drifts by decimetres to metres over two laps; the scan-matched graph
        # stays at centimetres (measured 5.0 cm biased, 0.1 cm commanded)
        assert reckoning > 0.1
        assert graph < min(0.1, reckoning / 5)


@pytest.mark.parametrize("name", ["biased_odometer", "commanded_motion"])
def test_a_false_closure_far_from_the_estimate_is_turned_away(
    name: str, loops: dict[str, _Loop], graphs: dict[str, Localizer]
) -> None:
    ep, loc = loops[name], graphs[name]
    before = loc.trajectory().copy()
    n = len(before)
    # pose n - 1 claimed 0.8 m and 0.5 rad away from where pose 10 sees it
    truth = se2_between(before[10], before[n - 1])
    wrong = truth + np.array([0.8, -0.4, 0.5])
    dec, _ = loc.add_loop_closure(10, n - 1, wrong, np.diag([0.05**2, 0.05**2, 0.03**2]))
    assert not dec.accepted
    after = loc.trajectory()
    assert np.abs(after[:, :2] - before[:, :2]).max() < 0.01  # m: the estimate holds
    assert ate(after, ep.poses).rmse < 0.05
