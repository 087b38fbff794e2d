"""The tiled global map: exact placement across tile edges, agreement with a dense map, growth,
reads that never allocate, the sparse file format, compact keyframes, partial rebuilds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from maps_testutil import one_hot_ego, random_ego, state_digest

from semreg._io import atomic_savez
from semreg.errors import FormatError, MapError
from semreg.geometry import GridFrame
from semreg.maps import GlobalRegionMap, OccupancyLayer, compute_warp, fused, make_fusion
from semreg.maps.io import DENSE_FORMAT_VERSION, FORMAT_NAME, FORMAT_VERSION, load_map
from semreg.maps.keyframes import compress, quantize
from semreg.maps.registration import Window, ego_support_window
from semreg.maps.tiles import TILE_SIZE, max_window_side, tile_size_for

C, L, RES = 14, 101, 0.05
T = TILE_SIZE
needs_numba = pytest.mark.skipif(not fused.numba_available(), reason="numba not installed")
BACKENDS = ["numpy", pytest.param("numba", marks=needs_numba)]


def marked_ego(i: int, j: int, label: int = 3) -> np.ndarray:
    """One explored ego cell (i, j) with a one-hot label; everything else unexplored."""
    ego = np.zeros((2 + C, L, L), np.float32)
    ego[2 + label] = 1.0
    ego[1, i, j] = 1.0
    return ego


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("theta", [0.0, math.pi / 2, math.pi, -math.pi / 2])
@pytest.mark.parametrize(
    ("row", "col"), [(0, 0), (-1, -1), (-T, T - 1), (T - 1, -T - 1), (-2 * T - 1, 2 * T)]
)
def test_a_marked_cell_lands_on_the_analytic_lattice_cell(
    backend: str, theta: float, row: int, col: int
) -> None:
    """The agent's own ego cell (L - 1, L // 2) and a cell 7 forward / 5 left of it land on
    the lattice cells the pose predicts, on both sides of tile edges and at negative indices."""
    for di, dj in [(0, 0), (7, 5)]:
        gmap = GlobalRegionMap(backend=backend)
        # pose on the centre of lattice cell (row, col): x = C res, y = -R res
        pose = np.array([col * RES, -row * RES, theta])
        gmap.integrate(marked_ego(L - 1 - di, L // 2 - dj), pose)
        fwd, left = di * RES, dj * RES
        x = pose[0] + math.cos(theta) * fwd - math.sin(theta) * left
        y = pose[1] + math.sin(theta) * fwd + math.cos(theta) * left
        expect = (round(-y / RES), round(x / RES))
        ext = gmap.extent()
        hits = np.argwhere(gmap.explored_mask(ext))
        assert [(int(r) + ext.r0, int(c) + ext.c0) for r, c in hits] == [expect]
        assert gmap.labels_at([[x, y]])[0] == 3
        cell = Window(expect[0], expect[0] + 1, expect[1], expect[1] + 1)
        assert gmap.argmax(cell)[0, 0] == 3


def dense_reference(egos, poses, frame: GridFrame, fusion: str, params: dict, occupancy: str):
    """The dense reference: the strategies' numpy update on a (G, G) state (the previous map)."""
    strategy = make_fusion(fusion, C, RES, dict(params))
    occ = OccupancyLayer(occupancy)
    strategy.reset(frame.shape)
    occ.reset(frame.shape)
    for ego, pose in zip(egos, poses, strict=True):
        warp = compute_warp(pose, frame, L, RES, strategy.margin)
        evidence = warp.apply(ego)
        occ.integrate(warp.window, evidence)
        strategy.integrate(warp.window, evidence, validate=False)
    out = {f"fusion/{k}": v for k, v in strategy.state().items()}
    out.update({f"occupancy/{k}": v for k, v in occ.state().items()})
    return out


CASES = [
    ("moving_average", {}, "moving_average"),
    ("moving_average", {"mode": "count"}, "log_odds"),
    ("bayesian", {"temperature": 2.0, "max_log_ratio": 5.0}, "moving_average"),
    ("dirichlet", {}, "log_odds"),
    ("dirichlet", {"length_scale": 0.1}, "moving_average"),
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("fusion", "params", "occupancy"), CASES)
def test_sparse_equals_dense_on_the_same_sequence(
    backend: str, fusion: str, params: dict, occupancy: str
) -> None:
    rng = np.random.default_rng(len(fusion) + len(params))
    frame = GridFrame.centered(401, RES, (0.0, 0.0))
    poses = [
        np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-3, 3)]) for _ in range(6)
    ]
    egos = [random_ego(rng) for _ in poses]
    ref = dense_reference(egos, poses, frame, fusion, params, occupancy)
    gmap = GlobalRegionMap(
        size=401, fusion=fusion, fusion_params=params, occupancy=occupancy, backend=backend
    )
    for ego, pose in zip(egos, poses, strict=True):
        gmap.integrate(ego, pose)
    got = gmap.state_over(Window(0, 401, 0, 401))
    assert got.keys() == ref.keys()
    exact = backend == "numpy" or (fusion != "bayesian" and occupancy != "log_odds")
    for key, arr in ref.items():
        assert np.count_nonzero(arr) > 0, key
        if exact:
            np.testing.assert_array_equal(got[key], arr, err_msg=key)
        else:  # numba's scalar log vs numpy's SIMD log: an ulp apart
            np.testing.assert_allclose(got[key], arr, rtol=1e-5, atol=1e-5, err_msg=key)


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_map_grows_in_all_four_directions(backend: str) -> None:
    gmap = GlobalRegionMap(backend=backend)
    ego = one_hot_ego(5)
    gmap.integrate(ego, np.zeros(3))
    first = gmap.extent()
    for k, (x, y) in enumerate([(80.0, 0.0), (-80.0, 0.0), (0.0, 80.0), (0.0, -80.0)]):
        before = gmap.extent()
        label = 6 + k
        gmap.integrate(one_hot_ego(label), np.array([x, y, 0.0]))
        after = gmap.extent()
        grew = [
            after.c1 > before.c1,
            after.c0 < before.c0,
            after.r0 < before.r0,
            after.r1 > before.r1,
        ]
        assert grew[k] and sum(grew) == 1
        assert gmap.labels_at([[x + 1.0, y]])[0] == label  # 1 m ahead of the pose
    assert gmap.labels_at([[1.0, 0.0]])[0] == 5
    # memory follows what was seen, not the bounding box
    tiles_in_box = (after.shape[0] // T) * (after.shape[1] // T)
    assert gmap.num_tiles * 10 < tiles_in_box
    assert first.shape[0] < after.shape[0] and first.shape[1] < after.shape[1]
    assert gmap.frame.shape == after.shape


@pytest.mark.parametrize(("ego_size", "pad"), [(101, 0), (101, 3), (64, 0), (33, 2)])
def test_any_window_touches_at_most_four_tiles(ego_size: int, pad: int) -> None:
    """Seeded random poses (any heading, off-lattice positions, negative coordinates): the
    window never exceeds the bound, and with the derived tile side it overlaps <= 2 x 2 tiles."""
    rng = np.random.default_rng(ego_size + pad)
    t = tile_size_for(ego_size, 1.0, pad)
    gmap = GlobalRegionMap(ego_size=ego_size)
    lattice = gmap.lattice
    widest = 0
    for _ in range(400):
        pose = np.array([rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-4, 4)])
        win = ego_support_window(pose, lattice, ego_size, RES, pad)
        widest = max(widest, *win.shape)
        rows = win.r1 - 1 - (win.r0 // t) * t
        cols = win.c1 - 1 - (win.c0 // t) * t
        assert rows // t <= 1 and cols // t <= 1, (pose, win)
    assert widest <= max_window_side(ego_size, 1.0, pad) <= t
    assert widest > max_window_side(ego_size, 1.0, pad) - 3  # the bound is tight
    if pad == 0:
        assert gmap.tile_size == t
        win = gmap.window_for(np.array([0.01, -0.02, math.pi / 4]))
        assert len(gmap._tiles.keys_over(win)) <= 4


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_state_does_not_depend_on_the_tile_size(backend: str) -> None:
    """Lattice arithmetic per cell: 64-cell, odd-sized and default tiles give one map."""
    rng = np.random.default_rng(7)
    poses = [
        np.array([rng.uniform(-9, 9), rng.uniform(-9, 9), rng.uniform(-4, 4)]) for _ in range(5)
    ]
    egos = [random_ego(rng) for _ in poses]
    states = []
    for tile in (64, 100, None):
        gmap = GlobalRegionMap(fusion="dirichlet", backend=backend, tile_size=tile)
        for ego, pose in zip(egos, poses, strict=True):
            gmap.integrate(ego, pose)
        states.append(gmap.state_over(Window(-300, 300, -300, 300)))
    assert states[2]["fusion/evidence"].max() > 0
    for other in states[:2]:
        for key, arr in states[2].items():
            np.testing.assert_array_equal(other[key], arr, err_msg=key)


def test_reads_never_allocate() -> None:
    rng = np.random.default_rng(1)
    gmap = GlobalRegionMap(fusion="dirichlet")
    gmap.integrate(random_ego(rng), np.array([0.2, 0.1, 0.3]))
    tiles, nbytes, digest = gmap.num_tiles, gmap.nbytes, state_digest(gmap)
    far = Window(5000, 5100, -7000, -6900)
    for window in (None, far, Window(-300, 300, -300, 300)):
        probs = gmap.probabilities(window)
        gmap.argmax(window), gmap.uncertainty(window), gmap.variance(window)
        gmap.confidence(window), gmap.occupancy(window), gmap.explored(window)
        assert gmap.explored_mask(window).shape == probs.shape[1:]
    assert not gmap.explored_mask(far).any() and np.all(gmap.argmax(far) == -1)
    np.testing.assert_allclose(gmap.uncertainty(far), math.log(C), rtol=1e-6)
    pts = np.array([[0.5, 0.0], [300.0, -200.0], [-1e6, 1e6]])
    assert gmap.labels_at(pts)[1:].tolist() == [-1, -1]
    assert not gmap.explored_at(pts)[1:].any() and not gmap.probabilities_at(pts)[1:].any()
    crop = gmap.crop(np.array([250.0, 250.0, 0.0]))
    assert crop.shape == (2 + C, L, L) and not crop.any()
    gmap.on_frame(GridFrame(50, 60, RES, -400.0, 300.0))
    assert (gmap.num_tiles, gmap.nbytes, state_digest(gmap)) == (tiles, nbytes, digest)


@pytest.mark.parametrize("backend", BACKENDS)
def test_far_and_non_finite_poses_raise_with_the_state_unchanged(backend: str) -> None:
    rng = np.random.default_rng(2)
    gmap = GlobalRegionMap(backend=backend, keep_keyframes=True)
    gmap.integrate(random_ego(rng), np.zeros(3))
    digest, tiles = state_digest(gmap), gmap.num_tiles
    for pose in ([1.0e4 + 1.0, 0.0, 0.0], [0.0, -2e4, 0.0], [np.nan, 0, 0], [0, 0, np.inf]):
        with pytest.raises(MapError):
            gmap.integrate(random_ego(rng), np.array(pose))
        assert state_digest(gmap) == digest and gmap.num_tiles == tiles
    with pytest.raises(MapError, match="sanity"):
        gmap.rebuild({0: np.array([0.0, 3e4, 0.0])})
    assert state_digest(gmap) == digest
    # 9.9 km is still a place (the bound is documented, not a size)
    gmap.integrate(random_ego(rng), np.array([9900.0, -9900.0, 1.0]))
    assert gmap.num_tiles > tiles


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("fusion", ["moving_average", "bayesian", "dirichlet"])
def test_a_partial_rebuild_equals_integrating_at_the_corrected_poses(
    backend: str, fusion: str
) -> None:
    rng = np.random.default_rng(5)
    poses = [np.array([0.25 * k, 0.1 * math.sin(k), 0.2 * k]) for k in range(12)]
    poses += [np.array([30.0 + 0.25 * k, -20.0, -0.1 * k]) for k in range(6)]
    egos = [random_ego(rng) for _ in poses]
    gmap = GlobalRegionMap(fusion=fusion, backend=backend, keep_keyframes=True)
    for k, (ego, pose) in enumerate(zip(egos, poses, strict=True)):
        gmap.integrate(ego, pose, keyframe_id=k)
    corrected = [p.copy() for p in poses]
    for k in range(14, 18):  # the far part moves; the tiles near the start stay as they are
        corrected[k] = corrected[k] + np.array([0.37, -0.81, 0.05])
    gmap.rebuild(np.stack(corrected))
    ref = GlobalRegionMap(fusion=fusion, backend=backend, keep_keyframes=True)
    for k, (ego, pose) in enumerate(zip(egos, corrected, strict=True)):
        ref.integrate(ego, pose, keyframe_id=k)
    assert state_digest(gmap) == state_digest(ref)
    gmap.rebuild(np.stack(poses))  # and back: tiles only the moved poses touched go away
    back = GlobalRegionMap(fusion=fusion, backend=backend, keep_keyframes=True)
    for k, (ego, pose) in enumerate(zip(egos, poses, strict=True)):
        back.integrate(ego, pose, keyframe_id=k)
    assert state_digest(gmap) == state_digest(back)


def test_compact_keyframes_restore_the_quantised_ego_map_exactly() -> None:
    rng = np.random.default_rng(6)
    soft = random_ego(rng)
    painted = one_hot_ego(4)  # one distribution everywhere seen, like the projection mappers
    painted[1, :40] = 0.0
    painted[0, 60:70] = 1.0
    for ego in (soft, painted):
        q = quantize(ego)
        frame = compress(3, q, np.array([1.0, 2.0, 0.5]))
        np.testing.assert_array_equal(frame.ego_map, q)
        assert frame.ego_map.dtype == np.float16
        assert frame.nbytes < q.nbytes
    assert compress(0, quantize(painted), np.zeros(3)).nbytes * 20 < quantize(painted).nbytes
    assert compress(0, quantize(painted), np.zeros(3)).index is not None


@pytest.mark.parametrize("keep", [False, True])
def test_sparse_round_trip_is_bit_exact(tmp_path: Path, keep: bool) -> None:
    rng = np.random.default_rng(7)
    gmap = GlobalRegionMap(fusion="bayesian", keep_keyframes=keep, center=(0.5, -1.0))
    for k, pose in enumerate([[-7.0, 3.0, 0.2], [0.0, 0.0, 2.0], [12.0, -9.0, -1.0]]):
        gmap.integrate(random_ego(rng), np.array(pose), keyframe_id=k)
    path = tmp_path / "tiles.npz"
    gmap.save(path)
    back = GlobalRegionMap.load(path)
    assert state_digest(back) == state_digest(gmap)
    assert back.extent() == gmap.extent() and back.frame == gmap.frame and back.size is None
    np.testing.assert_array_equal(back.probabilities(), gmap.probabilities())
    if keep:
        back.rebuild({f.id: f.pose for f in back.keyframes})
        assert state_digest(back) == state_digest(gmap)


def test_a_dense_file_of_the_previous_format_loads_and_others_are_refused(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(8)
    gmap = GlobalRegionMap(size=301, fusion="dirichlet", keep_keyframes=True, center=(0.5, -1.0))
    for k in range(3):
        gmap.integrate(random_ego(rng), np.array([0.5 + 0.3 * k, -1.0, 0.4 * k]), keyframe_id=k)
    # The previous writer's layout: dense (..., G, G) state, dense float16 keyframes.
    meta = {
        "format": FORMAT_NAME, "format_version": DENSE_FORMAT_VERSION, "size": 301,
        "resolution": RES, "center": [0.5, -1.0], "origin": [gmap.frame.x0, gmap.frame.y0],
        "labels": list(gmap.labels), "num_classes": C, "ego_size": L,
        "explored_threshold": 0.5,
        "fusion": {"name": "dirichlet", "params": gmap.fusion.params()},
        "occupancy": gmap.occupancy_layer.params(), "keep_keyframes": True, "num_integrated": 3,
    }  # fmt: skip
    files = {
        "format_version": np.array(DENSE_FORMAT_VERSION, np.int64),
        "meta": np.array(json.dumps(meta)),
        "labels": np.array(list(gmap.labels)),
        "keyframes__ids": np.array(gmap.keyframes.ids, np.int64),
        "keyframes__ego_maps": np.stack([f.ego_map for f in gmap.keyframes]),
        "keyframes__poses": np.stack([f.pose for f in gmap.keyframes]),
    }
    for key, arr in gmap.state_over().items():
        files[key.replace("/", "__")] = arr
    atomic_savez(tmp_path / "v1.npz", True, **files)
    back = load_map(tmp_path / "v1.npz")
    a, b = back.state_over(), gmap.state_over()
    for key in b:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert back.num_tiles <= gmap.num_tiles  # tiles of fresh state only stay unallocated
    for fa, fb in zip(back.keyframes, gmap.keyframes, strict=True):
        np.testing.assert_array_equal(fa.ego_map, fb.ego_map)
    back.rebuild({f.id: f.pose + 0.01 for f in back.keyframes})  # still re-fuses
    assert back.explored_mask().sum() > 1000
    files["format_version"] = np.array(FORMAT_VERSION + 1, np.int64)
    atomic_savez(tmp_path / "v3.npz", True, **files)
    with pytest.raises(FormatError, match=f"version {FORMAT_VERSION + 1}"):
        load_map(tmp_path / "v3.npz")
