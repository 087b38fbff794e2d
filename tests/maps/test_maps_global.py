"""GlobalRegionMap: integration, queries, bad input, keyframes and rebuild."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from maps_testutil import lattice_pose, one_hot_ego, random_ego, state_digest

from semreg.errors import MapError
from semreg.geometry import GridFrame
from semreg.labels import LABEL_COLORS, NO_LABEL_COLOR
from semreg.maps import DirichletFusion, GlobalRegionMap, compute_warp
from semreg.maps.base import BaseFusion
from semreg.maps.registration import crop_evidence

C = 14
L = 101
FUSIONS = ["moving_average", "bayesian", "dirichlet"]


def trajectory(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    poses = [np.array([0.0, 0.0, 0.0])]
    for _ in range(n - 1):
        x, y, t = poses[-1]
        t = t + rng.choice([0.0, 0.1745, -0.1745])
        poses.append(np.array([x + 0.25 * math.cos(t), y + 0.25 * math.sin(t), t]))
    return poses


@pytest.mark.parametrize("fusion", FUSIONS)
def test_integrate_touches_only_the_window_and_sums_to_one(fusion: str) -> None:
    rng = np.random.default_rng(0)
    gmap = GlobalRegionMap(size=401, fusion=fusion)
    res = gmap.integrate(random_ego(rng), np.array([0.3, -0.2, 0.7]))
    outside = np.ones(gmap.shape, bool)
    outside[res.window.slices] = False
    for arr in gmap.state_over().values():
        assert np.all(arr[..., outside] == 0.0)
    probs = gmap.probabilities()
    mask = gmap.explored_mask()
    assert mask.sum() > 1000
    np.testing.assert_allclose(probs.sum(axis=0)[mask], 1.0, atol=1e-5)
    assert np.all(probs[:, ~mask] == 0.0)
    labels = gmap.argmax()
    assert np.all(labels[~mask] == -1) and np.all(labels[mask] >= 0)
    np.testing.assert_array_equal(gmap.argmax(res.window), labels[res.window.slices])


@pytest.mark.parametrize("fusion", FUSIONS)
def test_repeated_one_hot_view_gives_that_label_everywhere_seen(fusion: str) -> None:
    gmap = GlobalRegionMap(size=401, fusion=fusion)
    pose = np.array([0.0, 0.0, 0.4])
    for _ in range(3):
        gmap.integrate(one_hot_ego(7), pose)
    mask = gmap.explored_mask()
    assert np.all(gmap.argmax()[mask] == 7)
    pts = gmap.frame.cell_to_world(np.argwhere(mask)[:50])
    assert np.all(gmap.labels_at(pts) == 7)
    probs = gmap.probabilities_at(pts)
    assert probs.shape == (50, C)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    far = np.array([[9.0, 9.0], [1e4, 0.0]])  # unexplored; outside the map
    assert list(gmap.labels_at(far)) == [-1, -1]
    assert np.all(gmap.probabilities_at(far) == 0.0)
    assert not gmap.explored_at(far).any()


def test_uncertainty_variance_confidence() -> None:
    rng = np.random.default_rng(1)
    gmap = GlobalRegionMap(size=301, fusion="dirichlet")
    pose = np.array([0.0, 0.0, 1.0])
    gmap.integrate(random_ego(rng), pose)
    win = gmap.window_for(pose)
    h1 = gmap.uncertainty(win)
    mask = gmap.explored_mask(win)
    assert np.all(h1[~mask] == np.float32(math.log(C)))
    conf1 = gmap.confidence(win).copy()
    var1 = gmap.variance(win).copy()
    for _ in range(3):
        gmap.integrate(one_hot_ego(2), pose)
    assert np.all(gmap.confidence(win) >= conf1)
    assert gmap.variance(win)[:, mask].mean() < var1[:, mask].mean()
    assert gmap.uncertainty(win)[mask].mean() < h1[mask].mean()
    with pytest.raises(MapError, match="Dirichlet"):
        GlobalRegionMap(size=301).variance()


def test_crop_reproduces_the_ego_map_at_its_pose() -> None:
    rng = np.random.default_rng(2)
    gmap = GlobalRegionMap(size=601)
    ego = random_ego(rng, soft_explored=False)
    for quarter in (0, 1, 2, 3):
        gmap.reset()
        pose = lattice_pose(gmap, 300, 300, quarter * math.pi / 2)
        gmap.integrate(ego, pose)
        crop = gmap.crop(pose, size=2 * L - 1, rotate=True)
        assert crop.shape == (2 + C, 2 * L - 1, 2 * L - 1)
        block = crop[:, :L, L // 2 : L // 2 + L]  # agent at crop centre (L - 1, L - 1)
        np.testing.assert_array_equal(block[1], ego[1])
        seen = ego[1] > 0
        np.testing.assert_array_equal(block[0][seen], ego[0][seen])
        np.testing.assert_allclose(block[2:][:, seen], ego[2:][:, seen], atol=1e-6)
    north = gmap.crop(lattice_pose(gmap, 300, 300, 0.7), size=2 * L - 1, rotate=False)
    block = gmap.as_ego_layout()[:, 300 - (L - 1) : 300 + L, 300 - (L - 1) : 300 + L]
    np.testing.assert_array_equal(north, block)


def test_to_rgb_uses_label_colours() -> None:
    gmap = GlobalRegionMap(size=301)
    gmap.integrate(one_hot_ego(4), np.array([0.0, 0.0, 0.0]))
    rgb = gmap.to_rgb()
    mask = gmap.explored_mask()
    assert rgb.shape == (301, 301, 3) and rgb.dtype == np.uint8
    assert np.all(rgb[mask] == LABEL_COLORS[4])
    assert np.all(rgb[~mask] == NO_LABEL_COLOR)


def test_log_odds_occupancy_mode() -> None:
    gmap = GlobalRegionMap(size=301, occupancy="log_odds")
    ego = one_hot_ego(0)
    ego[0, :50] = 1.0  # far half occupied
    pose = np.array([0.0, 0.0, math.pi / 2])
    gmap.integrate(ego, pose)
    first = gmap.occupancy().copy()
    gmap.integrate(ego, pose)
    occ = gmap.occupancy()
    mask = gmap.explored_mask()
    r = np.argwhere(mask)
    top = r[:, 0] < r[:, 0].min() + 50
    occupied = occ[r[top, 0], r[top, 1]]
    free = occ[r[~top, 0], r[~top, 1]]
    assert occupied.min() > 0.98 and free.max() < 0.02
    assert np.all(occ[mask][occ[mask] > 0.5] >= first[mask][occ[mask] > 0.5])


def test_occupancy_moving_average_follows_occupancy_anticipation() -> None:
    gmap = GlobalRegionMap(size=301)
    pose = np.array([0.0, 0.0, math.pi / 2])
    ego = one_hot_ego(0)
    gmap.integrate(ego, pose)
    assert gmap.occupancy().max() == 0.0
    ego[0] = 1.0
    gmap.integrate(ego, pose)
    mask = gmap.explored_mask()
    np.testing.assert_allclose(gmap.occupancy()[mask], 0.1, atol=1e-6)  # β = 0.9
    ego[1] = 0.3  # below the 0.5 threshold: no update at all
    before = gmap.occupancy().copy()
    gmap.integrate(ego, pose)
    np.testing.assert_array_equal(gmap.occupancy(), before)


def _bad_inputs(gmap: GlobalRegionMap, rng: np.random.Generator):
    good = random_ego(rng)
    pose = np.array([0.1, 0.2, 0.3])

    def variant(fn):
        e = good.copy()
        fn(e)
        return e

    yield "float64", good.astype(np.float64), pose
    yield "float16", good.astype(np.float16), pose
    yield "list", good.tolist(), pose
    yield "2-D", good[0], pose
    yield "wrong size", good[:, :-1, :-1], pose
    yield "label count", good[:-1], pose
    yield "nan", variant(lambda e: e.__setitem__((3, 5, 5), np.nan)), pose
    yield "inf", variant(lambda e: e.__setitem__((0, 5, 5), np.inf)), pose
    yield "negative", variant(lambda e: e.__setitem__((4, 7, 7), -0.1)), pose
    yield "explored > 1", variant(lambda e: e.__setitem__((1, 7, 7), 1.5)), pose
    yield "occupancy > 1", variant(lambda e: e.__setitem__((0, 7, 7), 1.2)), pose
    yield "not normalised", variant(lambda e: e.__setitem__((slice(2, None),), e[2:] * 1.1)), pose
    yield "pose nan", good, np.array([0.0, np.nan, 0.0])
    yield "pose inf", good, np.array([np.inf, 0.0, 0.0])
    yield "pose shape", good, np.array([0.0, 0.0])
    yield "pose text", good, "north"
    yield "beyond the sanity bound", good, np.array([0.0, -1.5e4, 0.0])


@pytest.mark.parametrize("fusion", FUSIONS)
def test_bad_input_raises_and_leaves_state_byte_identical(fusion: str) -> None:
    rng = np.random.default_rng(3)
    gmap = GlobalRegionMap(size=401, fusion=fusion, keep_keyframes=True)
    gmap.integrate(random_ego(rng), np.array([0.0, 0.0, 0.0]), keyframe_id=5)
    digest = state_digest(gmap)
    for name, ego, pose in _bad_inputs(gmap, rng):
        with pytest.raises(MapError):
            gmap.integrate(ego, pose)
        assert state_digest(gmap) == digest, name
    for bad_id in (5, -1, "x", 1.5, True):
        with pytest.raises(MapError):
            gmap.integrate(random_ego(rng), np.zeros(3), keyframe_id=bad_id)  # type: ignore[arg-type]
        assert state_digest(gmap) == digest
    # Unexplored cells may hold anything non-negative: they carry no evidence.
    ego = random_ego(rng)
    ego[2:, ego[1] == 0] = 0.0
    gmap.integrate(ego, np.zeros(3))
    assert state_digest(gmap) != digest


def test_bad_rebuild_leaves_state_byte_identical() -> None:
    rng = np.random.default_rng(4)
    gmap = GlobalRegionMap(size=301, keep_keyframes=True)
    for k, pose in enumerate(trajectory(rng, 3)):
        gmap.integrate(random_ego(rng), pose, keyframe_id=k)
    digest = state_digest(gmap)
    bad: list[Any] = [
        {0: np.zeros(3), 1: np.zeros(3)},  # id 2 missing
        {0: np.zeros(3), 1: np.zeros(3), 2: np.array([np.nan, 0, 0])},
        {0: np.zeros(3), 1: np.zeros(3), 2: np.array([2e4, 0, 0])},  # beyond the bound
        np.zeros((2, 3)),
        np.zeros((3, 2)),
    ]
    for poses in bad:
        with pytest.raises(MapError):
            gmap.rebuild(poses)
        assert state_digest(gmap) == digest
    with pytest.raises(MapError, match="keep_keyframes"):
        GlobalRegionMap(size=301).rebuild({})


@pytest.mark.parametrize("fusion", [*FUSIONS, "dirichlet-kernel"])
def test_rebuild_equals_incremental_integration(fusion: str) -> None:
    rng = np.random.default_rng(5)
    kwargs: dict = {"fusion": fusion}
    if fusion == "dirichlet-kernel":
        kwargs = {"fusion": "dirichlet", "fusion_params": {"length_scale": 0.1}}
    egos = [random_ego(rng) for _ in range(6)]
    poses = trajectory(rng, 6)
    ids = [3, 7, 8, 10, 11, 12]
    gmap = GlobalRegionMap(size=401, keep_keyframes=True, **kwargs)
    for kid, ego, pose in zip(ids, egos, poses, strict=True):
        gmap.integrate(ego, pose, keyframe_id=kid)
    # Corrected poses: a small rotation + shift of the whole trajectory.
    corrected = [p + np.array([0.07, -0.04, 0.02]) for p in poses]
    gmap.rebuild(dict(zip(ids, corrected, strict=True)))
    step = GlobalRegionMap(size=401, keep_keyframes=True, **kwargs)
    for kid, ego, pose in zip(ids, egos, corrected, strict=True):
        step.integrate(ego, pose, keyframe_id=kid)
    assert state_digest(gmap) == state_digest(step)
    # Array form: row k is the pose of id k.
    table = np.zeros((13, 3))
    for kid, pose in zip(ids, poses, strict=True):
        table[kid] = pose
    gmap.rebuild(table)
    again = GlobalRegionMap(size=401, keep_keyframes=True, **kwargs)
    for kid, ego, pose in zip(ids, egos, poses, strict=True):
        again.integrate(ego, pose, keyframe_id=kid)
    assert state_digest(gmap) == state_digest(again)
    assert gmap.keyframes.ids == ids
    np.testing.assert_array_equal(gmap.keyframes.get(8).pose, poses[2])


def test_keyframes_are_float16_and_auto_numbered() -> None:
    rng = np.random.default_rng(6)
    gmap = GlobalRegionMap(size=301, keep_keyframes=True)
    assert gmap.integrate(random_ego(rng), np.zeros(3)).keyframe_id == 0
    assert gmap.integrate(random_ego(rng), np.zeros(3), keyframe_id=9).keyframe_id == 9
    assert gmap.integrate(random_ego(rng), np.zeros(3)).keyframe_id == 10
    assert gmap.keyframes.get(9).ego_map.dtype == np.float16
    assert GlobalRegionMap(size=301).integrate(random_ego(rng), np.zeros(3)).keyframe_id is None


def test_constructor_validation_and_frame() -> None:
    gmap = GlobalRegionMap(size=2001, resolution=0.05, center=(1.0, -2.0))
    assert isinstance(gmap.frame, GridFrame)
    np.testing.assert_allclose(gmap.frame.cell_to_world([[1000, 1000]])[0], [1.0, -2.0])
    for kwargs in (
        {"size": 0},
        {"resolution": -1.0},
        {"fusion": "kalman"},
        {"occupancy": "max"},
        {"num_classes": 1},
        {"center": (np.nan, 0.0)},
        {"labels": ("a", "b")},
        {"fusion": DirichletFusion(3)},
    ):
        with pytest.raises(MapError):
            GlobalRegionMap(**kwargs)


def test_on_frame_samples_the_house_lattice() -> None:
    gmap = GlobalRegionMap(size=401)
    gmap.integrate(one_hot_ego(9), np.array([0.0, 0.0, 0.0]))
    house = GridFrame(40, 60, 0.05, 0.5, 1.0)  # top-left cell centre on a 5 cm multiple
    probs, explored = gmap.on_frame(house)
    assert probs.shape == (C, 40, 60) and explored.shape == (40, 60)
    rc = gmap.frame.world_to_cell(house.cell_to_world(np.argwhere(np.ones((40, 60)))))
    np.testing.assert_array_equal(explored.ravel(), gmap.explored_mask()[rc[:, 0], rc[:, 1]])
    assert np.all(probs[9][explored] == pytest.approx(1.0))


@pytest.mark.parametrize(
    ("fusion", "params"),
    [
        ("moving_average", {}),
        ("moving_average", {"mode": "count"}),
        ("bayesian", {}),
        ("bayesian", {"temperature": 2.0, "max_log_ratio": 4.0, "prob_floor": 1e-3}),
        ("dirichlet", {}),
        ("dirichlet", {"evidence_weight": 0.5}),
    ],
)
def test_fusing_only_the_seen_bounding_box_is_bit_exact(fusion: str, params: dict) -> None:
    """The map hands built-in strategies only the bounding box of the cells with weight > 0
    (crop_evidence); the state must equal fusing the whole window."""
    rng = np.random.default_rng(11)
    egos = []
    for _ in range(4):
        ego = random_ego(rng)
        r0, c0 = int(rng.integers(30, 70)), int(rng.integers(0, 60))
        keep = np.zeros((L, L), dtype=bool)
        keep[r0:, c0 : c0 + 40] = True  # a partial view: most of the window stays unseen
        ego[:2, ~keep] = 0.0
        egos.append(ego)
    poses = trajectory(rng, 8)
    maps = []
    for crop in (True, False):
        # the crop belongs to the numpy path (the numba kernel skips weight-0 cells itself)
        gmap = GlobalRegionMap(size=301, fusion=fusion, fusion_params=params, backend="numpy")
        fus = gmap.fusion
        assert isinstance(fus, BaseFusion) and fus.zero_weight_noop  # built-ins declare it
        fus.zero_weight_noop = crop
        for k, pose in enumerate(poses):
            gmap.integrate(egos[k % 4], pose)
        maps.append(gmap)
    assert state_digest(maps[0]) == state_digest(maps[1])
    # ... and the crop really is smaller than the window for such views
    warp = compute_warp(poses[0], maps[0].frame, L)
    ev = warp.apply(egos[0])
    sub_ev, sub = crop_evidence(ev, warp.window)
    assert sub.shape[0] * sub.shape[1] < warp.window.shape[0] * warp.window.shape[1]
    assert (sub_ev.weight > 0).sum() == (ev.weight > 0).sum()  # every seen cell is inside
    np.testing.assert_array_equal(
        sub_ev.probs,
        ev.probs[
            :,
            sub.r0 - warp.window.r0 : sub.r1 - warp.window.r0,
            sub.c0 - warp.window.c0 : sub.c1 - warp.window.c0,
        ],
    )
