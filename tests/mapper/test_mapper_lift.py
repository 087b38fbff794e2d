"""The mapper's torch geometry against the numpy projection and exact analytic cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from semreg.errors import MapperError
from semreg.geometry import Intrinsics, project_depth_to_egocentric
from semreg.mapper.lift import PaddedGrid, depth_cells, lift_features, pixel_rays, topdown_depth


def _floor_and_wall(k: Intrinsics, wall_at: float, camera_height: float = 1.25) -> np.ndarray:
    """z-depth of a floor plane under a camera at ``camera_height`` and a fronto-parallel
    wall ``wall_at`` metres ahead (whichever the pixel's ray meets first)."""
    v = (np.arange(k.height) + 0.5 - k.cy) / k.fy  # y/z of each row (down positive)
    with np.errstate(divide="ignore"):
        floor_z = np.where(v > 0, camera_height / np.maximum(v, 1e-12), np.inf)
    z = np.minimum(floor_z, wall_at)[:, None]
    return np.broadcast_to(z, (k.height, k.width)).astype(np.float32).copy()


@pytest.mark.parametrize("size", [32, 64, 96])
def test_topdown_equals_numpy_projection(size: int) -> None:
    k = Intrinsics.from_hfov(size, size, 90.0)
    depth = _floor_and_wall(k, wall_at=3.3)
    depth[: size // 4, : size // 3] = 0.0  # a hole: no return
    grid = PaddedGrid(101, 0.05)
    flat, height, valid = depth_cells(
        torch.from_numpy(depth)[None], pixel_rays(k), grid, 1.25, 10.0
    )
    got = grid.crop(topdown_depth(flat, height, valid, grid, (0.1, 1.5)))[0].numpy()
    ref = project_depth_to_egocentric(depth, k)
    assert ref[1].sum() > 0 and ref[0].sum() > 0
    np.testing.assert_array_equal(got, ref)


def test_wall_lands_on_its_row() -> None:
    # A wall 2.0 m ahead: every obstacle cell is the row 2.0 / 0.05 = 40 cells ahead.
    k = Intrinsics.from_hfov(64, 64, 90.0)
    depth = np.full((64, 64), 2.0, dtype=np.float32)
    grid = PaddedGrid(101, 0.05)
    flat, height, valid = depth_cells(
        torch.from_numpy(depth)[None], pixel_rays(k), grid, 1.25, 10.0
    )
    occ = grid.crop(topdown_depth(flat, height, valid, grid, (0.1, 1.5)))[0, 0].numpy()
    rows = np.nonzero(occ)[0]
    assert set(rows.tolist()) == {100 - 40}
    cols = np.nonzero(occ)[1]
    # ±45° field of view at 2 m spans ±2 m = ±40 cells about the centre column 50.
    assert cols.min() >= 50 - 40 and cols.max() <= 50 + 40 and cols.max() - cols.min() >= 76


def test_padded_grid_round_trip_and_agent_cell() -> None:
    g = PaddedGrid(101, 0.05)
    assert g.size == 104 and g.size % 8 == 0
    x = torch.arange(101 * 101, dtype=torch.float32).reshape(101, 101)
    padded = g.pad(x)
    assert padded.shape == (104, 104)
    torch.testing.assert_close(g.crop(padded), x)
    # The agent's cell (L-1, L//2) sits at the padded grid's bottom row.
    assert padded[g.size - 1, 101 // 2 + g.left] == x[100, 50]


def test_lift_features_is_a_scatter_mean() -> None:
    g = PaddedGrid(9, 1.0)  # P = 16
    P = g.size
    feats = torch.tensor([[[[1.0, 3.0], [5.0, 7.0]]]])  # (1, 1, 2, 2)
    # Pixels 0 and 1 into cell (15, 4); pixel 2 into (0, 0); pixel 3 invalid.
    flat = torch.tensor([[[15 * P + 4, 15 * P + 5], [0, 0]]])
    valid = torch.tensor([[[True, True], [True, False]]])
    out = lift_features(feats, flat, valid, g, scale=2)  # cells of 2 × 2
    assert out.shape == (1, 2, P // 2, P // 2)
    assert out[0, 0, 7, 2] == pytest.approx(2.0)  # mean of 1 and 3
    assert out[0, 1, 7, 2] == pytest.approx(math.log(3.0))  # two points
    assert out[0, 0, 0, 0] == pytest.approx(5.0)
    assert out[0, 1, 0, 0] == pytest.approx(math.log(2.0))
    assert float(out[0, 1].sum()) == pytest.approx(math.log(3.0) + math.log(2.0))


def test_lift_rejects_bad_shapes() -> None:
    k = Intrinsics.from_hfov(32, 32, 90.0)
    with pytest.raises(MapperError):
        depth_cells(torch.zeros(1, 16, 16), pixel_rays(k), PaddedGrid(101, 0.05), 1.25, 10.0)
    with pytest.raises(MapperError):
        pixel_rays(k, 0)


@pytest.mark.parametrize("pitch", [0.0, 0.25])
def test_topdown_matches_numpy_for_an_off_centre_pitched_camera(pitch: float) -> None:
    k = Intrinsics(64, 64, fx=40.0, fy=55.0, cx=27.0, cy=35.5)
    rng = np.random.default_rng(5)
    depth = rng.uniform(0.3, 4.5, (64, 64)).astype(np.float32)
    grid = PaddedGrid(101, 0.05)
    flat, height, valid = depth_cells(
        torch.from_numpy(depth)[None], pixel_rays(k), grid, 0.6, 10.0, pitch=pitch
    )
    got = grid.crop(topdown_depth(flat, height, valid, grid, (0.1, 1.5)))[0].numpy()
    ref = project_depth_to_egocentric(depth, k, camera_height=0.6, pitch=pitch)
    assert ref[0].sum() > 50
    # float32 rounding of a point on a cell edge may land it in the neighbour: allow a few
    assert (got != ref).sum() <= 0.002 * ref.size
