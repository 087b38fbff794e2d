"""Observation validation at the pipeline boundary."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from semreg.errors import PipelineError
from semreg.online.observation import COMMANDED_DELTAS, validate_observation


def _obs(h: int = 8, w: int = 10, **extra: Any) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    o: dict[str, Any] = {
        "rgb": rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
        "depth": rng.uniform(0.5, 4.0, (h, w, 1)).astype(np.float32),
        "action": None,
    }
    o.update(extra)
    return o


def test_valid_observation_round_trips_arrays() -> None:
    raw = _obs(odometry=np.array([0.25, 0.0, 0.01]), pose=[1.0, 2.0, 0.3], step=4)
    o = validate_observation(raw)
    np.testing.assert_array_equal(o.rgb, raw["rgb"])
    np.testing.assert_array_equal(o.depth, raw["depth"][..., 0])
    np.testing.assert_array_equal(o.odometry, raw["odometry"])
    assert o.odometry_reported and o.step == 4 and o.image_shape == (8, 10)
    np.testing.assert_array_equal(o.pose, [1.0, 2.0, 0.3])


@pytest.mark.parametrize("action", ["forward", "left", "right", None])
def test_missing_odometry_falls_back_to_the_commanded_motion(action: str | None) -> None:
    o = validate_observation(_obs(action=action))
    expected = COMMANDED_DELTAS[action] if action else (0.0, 0.0, 0.0)
    np.testing.assert_allclose(o.odometry, expected)
    assert not o.odometry_reported


def test_commanded_deltas_match_the_simulator_actions() -> None:
    actions = pytest.importorskip("semreg.sim.actions")
    for a in actions.Action:
        np.testing.assert_allclose(COMMANDED_DELTAS[a.value], a.commanded_delta())


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda o: o.pop("rgb"), "missing"),
        (lambda o: o.pop("depth"), "missing"),
        (lambda o: o.__setitem__("rgb", o["rgb"][..., :2]), "rgb"),
        (lambda o: o.__setitem__("rgb", o["rgb"].astype(np.float32)), "uint8"),
        (lambda o: o.__setitem__("depth", o["depth"][:-1]), "depth"),
        (lambda o: o.__setitem__("depth", o["depth"].astype(np.int32)), "float"),
        (lambda o: o.__setitem__("depth", np.full_like(o["depth"], np.nan)), "NaN"),
        (lambda o: o.__setitem__("depth", -o["depth"]), "negative"),
        (lambda o: o.__setitem__("action", "jump"), "action"),
        (lambda o: o.__setitem__("odometry", [0.0, 1.0]), "odometry"),
        (lambda o: o.__setitem__("odometry", [0.0, np.inf, 0.0]), "finite"),
        (lambda o: o.__setitem__("pose", [0.0, 0.0, 0.0, 1.0]), "pose"),
    ],
)
def test_malformed_observations_raise(mutate: Any, message: str) -> None:
    o = _obs()
    mutate(o)
    with pytest.raises(PipelineError, match=message):
        validate_observation(o)


def test_size_change_mid_stream_and_missing_pose_raise() -> None:
    with pytest.raises(PipelineError, match="expected"):
        validate_observation(_obs(h=8, w=10), expected_shape=(8, 12))
    with pytest.raises(PipelineError, match="ground_truth"):
        validate_observation(_obs(), require_pose=True)
    with pytest.raises(PipelineError, match="dict"):
        validate_observation([1, 2, 3])  # type: ignore[arg-type]


def test_odometry_written_as_poses_and_differenced_back_is_the_same_input() -> None:
    # A bag stores odometry as poses; differencing them back is off by ~1e-15.
    from semreg.geometry import se2_between, se2_compose

    rng = np.random.default_rng(3)
    pose = np.array([12.3, -4.5, 0.7])
    for _ in range(200):
        step = np.array([0.25, 0.0, 0.0]) + rng.normal(scale=[0.01, 0.01, 0.02])
        nxt = se2_compose(pose, step)
        back = se2_between(pose, nxt)
        assert np.abs(back - step).max() < 1e-12
        a = validate_observation(_obs(odometry=step)).odometry
        b = validate_observation(_obs(odometry=back)).odometry
        np.testing.assert_array_equal(a, b)
        assert np.abs(a - step).max() <= 5e-10
        pose = nxt
