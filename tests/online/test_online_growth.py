"""The online mapper needs no map size: a drifting run and a far start both finish."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from online_helpers import TinyClassifier, box_stream

from semreg.errors import MapError
from semreg.maps import MAX_EXTENT_M
from semreg.maps.registration import Window
from semreg.online import OnlineConfig, OnlineRegionMapper


@pytest.fixture(scope="module")
def stream() -> list[dict[str, Any]]:
    return box_stream(48, 40, odometry_noise=0.0)


def _run(stream: list[dict[str, Any]], start: np.ndarray, bias: float, **map_section: Any):
    cfg = OnlineConfig.build(
        camera={"width": 48, "height": 48},
        map={"fusion": "dirichlet", **map_section},
        # a 1 m bias per step is beyond the default plausibility bound (1 m): widen it
        localization={"mode": "odometry", "max_step_m": 2.0},
    )
    m = OnlineRegionMapper.from_config(cfg, classifier=TinyClassifier(), initial_pose=start)
    extents = []
    for t, obs in enumerate(stream):
        o = dict(obs)
        if t > 0:  # an odometer that over-reports every step by ``bias`` metres forward
            o["odometry"] = np.asarray(obs["odometry"]) + np.array([bias, 0.0, 0.0])
        m.step(o)
        extents.append(m.global_map.extent())
    return m, extents


def _overlaps(a: Window, b: Window) -> bool:
    return a.r0 < b.r1 and b.r0 < a.r1 and a.c0 < b.c1 and b.c0 < a.c1


def test_a_run_whose_drift_leaves_the_first_tiles_extent_finishes(
    stream: list[dict[str, Any]],
) -> None:
    m, extents = _run(stream, stream[0]["pose"], bias=1.0)
    assert m.num_steps == len(stream)
    drift = np.linalg.norm(m.pose[:2] - stream[-1]["pose"][:2])
    assert drift > 20.0  # tens of metres off: far past a map sized from the house
    first = extents[0]
    last_window = m.global_map.window_for(m.pose)
    assert not _overlaps(first, last_window)  # the last view lies outside the first tiles
    assert m.global_map.explored_mask(last_window).sum() > 100  # and it was mapped
    rmap = m.region_map()
    assert rmap.explored.sum() > 1000 and rmap.frame.shape == rmap.explored.shape
    # memory follows the path, not the bounding box of the drift
    ext = m.global_map.extent()
    box_tiles = ext.shape[0] * ext.shape[1] // m.global_map.tile_size**2
    assert m.global_map.num_tiles < box_tiles
    # a map given a small view frame grows past it the same way
    sized, _ = _run(stream, stream[0]["pose"], bias=1.0, size=201)
    assert sized.num_steps == len(stream)
    sized_map = sized.region_map()  # the crop reaches past its view frame
    assert (
        abs(int(sized_map.explored.sum()) - int(rmap.explored.sum())) < 0.01 * rmap.explored.sum()
    )


def test_any_start_works_with_the_default_map(stream: list[dict[str, Any]]) -> None:
    offset = np.array([5.0e5, -3.0e6, 0.0])  # e.g. UTM-like world coordinates
    near, _ = _run(stream[:10], stream[0]["pose"], bias=0.0)
    far, _ = _run(
        [{**o, "pose": o["pose"] + offset} for o in stream[:10]], stream[0]["pose"] + offset, 0.0
    )
    assert far.num_steps == 10
    # the same cells, shifted by the offset (a multiple of the lattice)
    np.testing.assert_array_equal(far.region_map().argmax, near.region_map().argmax)
    np.testing.assert_allclose(
        far.region_map().frame.x0 - near.region_map().frame.x0, offset[0], atol=1e-6
    )


def test_a_pose_beyond_the_sanity_bound_raises_before_any_change(
    stream: list[dict[str, Any]],
) -> None:
    m, _ = _run(stream[:3], stream[0]["pose"], bias=0.0)
    before = {k: v.copy() for k, v in m.global_map.state_arrays().items()}
    with pytest.raises(MapError, match="sanity"):
        m.global_map.integrate(
            np.zeros((16, 101, 101), np.float32), np.array([2 * MAX_EXTENT_M, 0.0, 0.0])
        )
    after = m.global_map.state_arrays()
    assert before.keys() == after.keys()
    for key, arr in before.items():
        np.testing.assert_array_equal(after[key], arr)
