"""Transactional steps: a refused step leaves the mapper and the localiser as they were, and
the stream goes on as if it had never come."""

from __future__ import annotations

import copy
import time
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reliability_helpers import STREAM, build_mapper, mapper_hash

from localization.errors import PoseError
from semreg.errors import MapError, PipelineError, SemregError

#: Steps taken before the bad input (the pose graph has a few poses then).
WARM = 4


def _glitch(obs: dict[str, Any], odometry: Any) -> dict[str, Any]:
    bad = dict(obs)
    bad["odometry"] = odometry
    return bad


@pytest.mark.parametrize("glitch", [15.0, 5.0e4])
def test_odometry_glitch_refused_in_constant_time_state_unchanged(glitch: float) -> None:
    m = build_mapper("pose_graph")
    for obs in STREAM[:WARM]:
        m.step(obs)
    before = mapper_hash(m)
    t0 = time.perf_counter()
    with pytest.raises(PipelineError, match="beyond the plausible"):
        m.step(_glitch(STREAM[WARM], np.array([glitch, 0.0, 0.0])))
    assert time.perf_counter() - t0 < 0.5
    assert mapper_hash(m) == before
    assert len(m.trajectories.estimate) == WARM and not m.events
    state = m.step(STREAM[WARM])  # the stream goes on
    assert state.step == WARM and not state.fallback


def test_refused_step_then_good_step_equals_never_refused() -> None:
    a, b = build_mapper("pose_graph"), build_mapper("pose_graph")
    for obs in STREAM[:WARM]:
        a.step(obs)
        b.step(obs)
    with pytest.raises(PipelineError):
        a.step(_glitch(STREAM[WARM], np.array([0.0, 0.0, 3.0])))
    for obs in STREAM[WARM : WARM + 3]:
        sa, sb = a.step(obs), b.step(obs)
        np.testing.assert_array_equal(sa.pose, sb.pose)
    for name, arr in a.global_map.state_arrays().items():
        np.testing.assert_array_equal(arr, b.global_map.state_arrays()[name])


def test_localizer_refuses_glitch_before_any_state_change() -> None:
    m = build_mapper("pose_graph")
    for obs in STREAM[:WARM]:
        m.step(obs)
    loc = m.localizer
    n, poses = loc.n_steps, loc.graph.n_poses
    traj = loc.trajectory().copy()
    with pytest.raises(PoseError, match=r"config\.limits"):
        loc.step(STREAM[WARM]["depth"], np.array([15.0, 0.0, 0.0]))
    assert (loc.n_steps, loc.graph.n_poses) == (n, poses)
    np.testing.assert_array_equal(loc.trajectory(), traj)
    loc.step(STREAM[WARM]["depth"], STREAM[WARM]["odometry"])
    assert loc.n_steps == n + 1


def test_map_refusing_the_pose_leaves_the_localiser_untouched() -> None:
    m = build_mapper("odometry", max_step_m=1.0e5)
    m.step(STREAM[0])
    before = mapper_hash(m)
    with pytest.raises(MapError, match="sanity bound"):
        m.step(_glitch(STREAM[1], np.array([5.0e4, 0.0, 0.0])))
    assert mapper_hash(m) == before


def test_failure_inside_integrate_rolls_the_step_back(monkeypatch: pytest.MonkeyPatch) -> None:
    m = build_mapper("odometry")
    for obs in STREAM[:WARM]:
        m.step(obs)
    before = mapper_hash(m)

    def boom(*args: Any, **kwargs: Any) -> None:
        raise MapError("injected fault")

    monkeypatch.setattr(m.global_map, "integrate", boom)
    with pytest.raises(MapError, match="injected"):
        m.step(STREAM[WARM])
    assert mapper_hash(m) == before


def _bad_observations() -> st.SearchStrategy[dict[str, Any]]:
    """Observations broken in one field: odometry, depth, rgb, action, pose."""
    base = STREAM[WARM]
    odometry = st.one_of(
        st.tuples(st.floats(1.5, 1e9), st.floats(-1, 1), st.floats(-0.5, 0.5)).map(np.array),
        st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(1.2, 1e6)).map(np.array),
        st.sampled_from([np.array([np.nan, 0, 0]), np.array([0, np.inf, 0]), np.zeros(2)]),
        st.sampled_from(["far", [1, 2, 3, 4], np.zeros((3, 3))]),
    )
    depth = st.sampled_from(
        [
            np.full((48, 48, 1), np.nan, np.float32),
            np.full((48, 48, 1), -1.0, np.float32),
            np.zeros((47, 48, 1), np.float32),
            np.zeros((48, 48, 3), np.float32),
            "depth",
        ]
    )
    rgb = st.sampled_from(
        [np.zeros((48, 48), np.uint8), np.zeros((48, 48, 3), np.float64), np.zeros((8, 8, 3))]
    )

    def with_(key: str) -> Any:
        return lambda v: {**base, key: v}

    return st.one_of(
        odometry.map(with_("odometry")),
        depth.map(with_("depth")),
        rgb.map(with_("rgb")),
        st.sampled_from([{k: v for k, v in base.items() if k != "rgb"}, {}]),
    )


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(bad=_bad_observations())
def test_random_bad_step_is_typed_and_changes_nothing(bad: dict[str, Any]) -> None:
    m = _WARM_MAPPER
    before = mapper_hash(m)
    with pytest.raises(SemregError):
        m.step(bad)
    assert mapper_hash(m) == before


def test_after_random_bad_steps_the_next_good_step_is_unchanged() -> None:
    # runs after the property test above (file order): the shared mapper saw every bad input
    ref = build_mapper("pose_graph")
    for obs in STREAM[:WARM]:
        ref.step(obs)
    got, want = _WARM_MAPPER.step(STREAM[WARM]), ref.step(STREAM[WARM])
    np.testing.assert_array_equal(got.pose, want.pose)
    assert got.fallback == want.fallback


def _warm() -> Any:
    m = build_mapper("pose_graph")
    for obs in STREAM[:WARM]:
        m.step(copy.deepcopy(obs))
    return m


_WARM_MAPPER = _warm()


def _localizer_state(loc: Any) -> tuple[Any, ...]:
    graph = loc.graph
    return (loc.n_steps, None if graph is None else graph.n_poses, loc.trajectory().tobytes())


_BAD_MOTION = st.one_of(
    st.tuples(st.floats(1.01, 1e12), st.floats(-1, 1), st.floats(-0.5, 0.5)),
    st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1), st.floats(1.01, 1e6)),
    st.tuples(st.just(np.nan), st.floats(-1, 1), st.floats(-1, 1)),
    st.tuples(st.floats(-1, 1), st.just(-np.inf), st.floats(-1, 1)),
)
_BAD_DEPTH = st.sampled_from(
    [
        np.full((48, 48), np.nan, np.float32),
        np.full((48, 48), np.inf, np.float32),
        np.zeros((48, 47), np.float32),
        np.zeros((48, 48), np.float32),  # no valid return
    ]
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    motion=st.one_of(_BAD_MOTION.map(np.array), st.none()), depth=st.one_of(_BAD_DEPTH, st.none())
)
def test_random_bad_localizer_step_is_typed_and_changes_nothing(motion: Any, depth: Any) -> None:
    from localization.errors import LocalizationError

    loc = _WARM_MAPPER.localizer
    good_depth, good_motion = STREAM[WARM]["depth"], STREAM[WARM]["odometry"]
    if motion is None and depth is None:
        motion = np.array([2.0, 0.0, 0.0])
    before = _localizer_state(loc)
    with pytest.raises(LocalizationError):
        loc.step(good_depth if depth is None else depth, good_motion if motion is None else motion)
    assert _localizer_state(loc) == before


def test_loading_bad_state_into_a_map_leaves_it_unchanged() -> None:
    m = _warm()
    gmap = m.global_map
    arrays = gmap.state_arrays()
    before = mapper_hash(m)
    for name in arrays:
        bad = dict(arrays)
        bad[name] = np.full_like(arrays[name], np.nan) if name != "tiles/keys" else arrays[name][:0]
        with pytest.raises(MapError):
            gmap.load_state_arrays(bad)
        assert mapper_hash(m) == before, name
