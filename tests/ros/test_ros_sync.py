"""Pairing depth with colour under jittered stamps; odometry interpolation on an analytic path."""

from __future__ import annotations

import numpy as np
import pytest

from semreg.errors import BagSyncError
from semreg.geometry import wrap_angle
from semreg.ros.sync import PoseTrack, check_monotonic, pair_nearest

MS = 1_000_000


def test_jittered_pairs_find_their_partner() -> None:
    rng = np.random.default_rng(3)
    n = 200
    color = np.arange(n, dtype=np.int64) * 33 * MS
    depth = color + rng.integers(-5 * MS, 5 * MS, n)
    drop = rng.random(n) < 0.1  # depth frames the camera never sent
    depth = depth[~drop]
    ci, di = pair_nearest(color, depth, 8 * MS)
    expected = np.nonzero(~drop)[0]
    np.testing.assert_array_equal(ci, expected)
    np.testing.assert_array_equal(di, np.arange(depth.size))
    assert np.all(np.abs(color[ci] - depth[di]) <= 8 * MS)


def test_a_depth_frame_is_used_once_by_the_closest() -> None:
    color = np.array([0, 10, 20], np.int64) * MS
    depth = np.array([12], np.int64) * MS
    ci, di = pair_nearest(color, depth, 20 * MS)
    np.testing.assert_array_equal(ci, [1])
    np.testing.assert_array_equal(di, [0])
    assert pair_nearest(color, depth, 1 * MS)[0].size == 0


def _path(t: np.ndarray) -> np.ndarray:
    # A constant-speed arc: x = R sin(w t), y = R (1 - cos(w t)), heading w t.
    r, w = 2.0, 0.8
    return np.stack([r * np.sin(w * t), r * (1 - np.cos(w * t)), wrap_angle(w * t)], axis=1)


def test_interpolation_follows_an_analytic_arc() -> None:
    st = np.arange(0, 10_000, 10, dtype=np.int64) * MS  # 100 Hz for 10 s (wraps the heading)
    track = PoseTrack(st, _path(st * 1e-9))
    q = np.arange(5, 9_990, 33, dtype=np.int64) * MS + 3 * MS
    poses, ok = track.interpolate(q, 20 * MS)
    assert ok.all()
    truth = _path(q * 1e-9)
    # Chord error of linear interpolation over 10 ms of a 2 m radius arc: < R (w dt)^2 / 8.
    assert np.abs(poses[:, :2] - truth[:, :2]).max() < 2.0 * (0.8 * 0.01) ** 2 / 8 + 1e-9
    assert np.abs(wrap_angle(poses[:, 2] - truth[:, 2])).max() < 1e-9
    on, ok_on = track.interpolate(st[:5], 0)
    assert ok_on.all()
    np.testing.assert_array_equal(on, track.poses[:5])


def test_gaps_and_outside_are_invalid() -> None:
    st = np.array([0, 100, 500, 600], np.int64) * MS
    track = PoseTrack(st, np.zeros((4, 3)))
    q = np.array([-1, 50, 300, 550, 601], np.int64) * MS
    _, ok = track.interpolate(q, 150 * MS)
    np.testing.assert_array_equal(ok, [False, True, False, True, False])


def test_non_monotonic_stamps_are_refused() -> None:
    check_monotonic(np.array([1, 2, 3]), "x")
    with pytest.raises(BagSyncError, match="/topic"):
        check_monotonic(np.array([1, 3, 2]), "bag /topic")
    with pytest.raises(BagSyncError):
        check_monotonic(np.array([1, 1]), "bag /topic")
