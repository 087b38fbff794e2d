"""Renderer exactness against analytic geometry, and consistency with semreg.geometry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from semreg.errors import SemregError, SimError
from semreg.geometry import Intrinsics, depth_to_world_points
from semreg.sim import (
    Backend,
    HouseConfig,
    NumpyRenderer,
    RenderBackend,
    SceneObject,
    generate_house,
    make_backend,
)
from semreg.sim.house import House, disc_free, house_from_plan
from semreg.sim.layout import Plan, PlanRoom


def box_room(width_cells: int = 80, depth_cells: int = 60) -> House:
    plan = Plan(rooms=[PlanRoom("living room", (0, 0, width_cells, depth_cells))])
    return house_from_plan(plan, seed=0, config=HouseConfig(furnish=False))


def analytic_depth(
    rect: tuple[float, float, float, float],
    ceiling: float,
    pose: tuple[float, float, float],
    intr: Intrinsics,
    cam_h: float,
) -> np.ndarray:
    """Independent z-depth of an empty box room: nearest of 4 wall planes, floor, ceiling."""
    x0, y0, x1, y1 = rect
    px, py, th = pose
    u = np.arange(intr.width) + 0.5
    v = np.arange(intr.height) + 0.5
    # camera-frame ray (x right, y down, z forward) with z = 1, rotated into the world
    xc = (u - intr.cx) / intr.fx
    yc = (v - intr.cy) / intr.fy
    fwd = np.array([math.cos(th), math.sin(th)])
    right = np.array([math.sin(th), -math.cos(th)])
    dxy = fwd[None, :] + xc[:, None] * right[None, :]  # (W, 2) per unit z-depth
    best = np.full(intr.width, np.inf)
    for k, (lo, hi) in enumerate(((x0, x1), (y0, y1))):
        d = dxy[:, k]
        p = (px, py)[k]
        with np.errstate(divide="ignore"):
            t = np.where(d > 0, (hi - p) / d, np.where(d < 0, (lo - p) / d, np.inf))
        best = np.minimum(best, t)
    with np.errstate(divide="ignore"):
        plane = np.where(yc > 0, cam_h / yc, np.where(yc < 0, (cam_h - ceiling) / yc, np.inf))
    return np.minimum(best[None, :], plane[:, None])


@pytest.mark.parametrize("theta", [0.0, 0.3, -2.0, math.pi])
@pytest.mark.parametrize("size", [(224, 224), (128, 96)])
def test_depth_exact_in_box_room(theta: float, size: tuple[int, int]) -> None:
    house = box_room()
    intr = Intrinsics.from_hfov(size[0], size[1], 90.0)
    r = NumpyRenderer(house, intr, camera_height=1.25, max_depth=20.0)
    rect = house.rooms[0].rect
    pose = ((rect[0] + rect[2]) / 2 + 0.3, (rect[1] + rect[3]) / 2 - 0.2, theta)
    out = r.render(pose)
    expect = analytic_depth(rect, house.ceiling_height, pose, intr, 1.25)
    np.testing.assert_allclose(out.depth, expect, rtol=1e-5, atol=1e-5)
    assert out.rgb.shape == (size[1], size[0], 3) and out.rgb.dtype == np.uint8
    assert out.depth.dtype == np.float32
    assert (out.room_id == 0).all() and (out.object_id == -1).all()


def test_wall_at_known_distance() -> None:
    house = box_room()
    rect = house.rooms[0].rect
    intr = Intrinsics.from_hfov(224)
    r = NumpyRenderer(house, intr)
    dist = 1.7
    out = r.render((rect[2] - dist, (rect[1] + rect[3]) / 2, 0.0))
    # a fronto-parallel wall has constant z-depth over the rows where it is visible
    centre = out.depth[100:124, 80:144]
    np.testing.assert_allclose(centre, dist, atol=1e-5)


def test_max_depth_clips_to_zero() -> None:
    house = box_room(160, 60)
    intr = Intrinsics.from_hfov(64)
    rect = house.rooms[0].rect
    pose = (rect[0] + 0.5, (rect[1] + rect[3]) / 2, 0.0)
    far = NumpyRenderer(house, intr, max_depth=50.0).render(pose)
    near = NumpyRenderer(house, intr, max_depth=3.0).render(pose)
    beyond = far.depth > 3.0
    assert beyond.any()
    assert (near.depth[beyond] == 0).all()
    np.testing.assert_array_equal(near.depth[~beyond], far.depth[~beyond])


def test_box_faces_exact() -> None:
    house = box_room()
    rect = house.rooms[0].rect
    cx, cy = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
    box = (cx + 0.5, cy - 0.4, 0.0, cx + 1.1, cy + 0.4, 0.8)
    obj = SceneObject(0, "cabinet", 0, box, (box,), (0,), True)
    h2 = dataclasses.replace(house, objects=[obj])
    intr = Intrinsics.from_hfov(224)
    out = NumpyRenderer(h2, intr).render((cx, cy, 0.0))
    u = 112  # ray almost straight ahead: x-direction 1, tiny lateral slope
    v = np.arange(224) + 0.5
    k = (v - intr.cy) / intr.fy
    front = box[0] - cx
    height_at_front = 1.25 - k * front
    with np.errstate(divide="ignore"):
        top = np.where(k > 0, (1.25 - box[5]) / k, np.inf)
    on_front = (height_at_front >= 0) & (height_at_front <= box[5])
    on_top = ~on_front & (top >= front) & (top <= box[3] - cx)
    col = out.depth[:, u]
    np.testing.assert_allclose(col[on_front], front, atol=1e-5)
    np.testing.assert_allclose(col[on_top], top[on_top], rtol=1e-5)
    assert (out.object_id[on_front | on_top, u] == 0).all()
    assert (out.object_id[~(on_front | on_top), u] == -1).all()


@pytest.mark.parametrize("seed", [0, 3])
def test_backprojection_lands_on_surfaces(seed: int) -> None:
    """Depth → world points (semreg.geometry) land on the floor, walls or the hit object."""
    house = generate_house(seed)
    intr = Intrinsics.from_hfov(96)
    r = NumpyRenderer(house, intr)
    rng = np.random.default_rng(seed)
    agree: list[np.ndarray] = []
    for _ in range(6):
        pose = house.sample_navigable_pose(rng)
        out = r.render(pose)
        valid = out.depth.ravel() > 0
        pts = depth_to_world_points(out.depth, intr, pose)
        obj = out.object_id.ravel()[valid]
        room = out.room_id.ravel()[valid]
        assert pts.shape[0] == valid.sum()
        assert (pts[:, 2] > -1e-3).all() and (pts[:, 2] < house.ceiling_height + 1e-3).all()
        for oid in np.unique(obj[obj >= 0]):
            b = np.array(house.objects[oid].box)
            p = pts[obj == oid]
            assert (p >= b[:3] - 2e-3).all() and (p <= b[3:] + 2e-3).all()
        floor = (obj < 0) & (np.abs(pts[:, 2]) < 1e-3)
        agree.append(house.room_at(pts[floor, :2]) == room[floor])
        # wall hits lie on the boundary of a wall cell (within float32 rounding)
        wallish = (obj < 0) & (pts[:, 2] > 0.05) & (pts[:, 2] < 2.0)
        near_wall = ~disc_free(house.wall_grid, house.frame, pts[wallish, :2], 3e-3)
        assert near_wall.all()
    assert np.concatenate(agree).mean() > 0.99


def test_backend_registry() -> None:
    house = box_room()
    intr = Intrinsics.from_hfov(32)
    b = make_backend("numpy", house, intr)
    assert isinstance(b, RenderBackend) and b.name == "numpy"
    assert Backend.resolve("NumPy") is Backend.NUMPY
    with pytest.raises(SimError, match="unknown render backend"):
        make_backend("vulkan", house, intr)
    with pytest.raises(SimError, match="mujoco"):
        make_backend("mujoco", house, intr)


def test_bad_render_input() -> None:
    house = box_room()
    intr = Intrinsics.from_hfov(32)
    r = NumpyRenderer(house, intr)
    with pytest.raises(SemregError):
        r.render((np.nan, 0.0, 0.0))
    with pytest.raises(SemregError):
        r.render((0.0, 0.0))
    with pytest.raises(SimError, match="camera_height"):
        NumpyRenderer(house, intr, camera_height=5.0)
    with pytest.raises(SimError, match="intrinsics"):
        NumpyRenderer(house, (32, 32))  # type: ignore[arg-type]


@pytest.mark.parametrize("theta", [0.0, 0.7, -2.4])
def test_rendered_depth_projects_onto_the_room_walls(theta: float) -> None:
    """Render an empty room, project the depth top-down (semreg.geometry) and compare with the
    room: occupied ego cells lie on the wall faces, explored cells inside the room."""
    from semreg.geometry import base_to_world, ego_cell_to_base, project_depth_to_egocentric

    house = box_room(60, 50)  # 3.0 m x 2.5 m: every wall within the 10 m depth range
    intr = Intrinsics.from_hfov(96)
    rect = house.rooms[0].rect
    pose = ((rect[0] + rect[2]) / 2 - 0.2, (rect[1] + rect[3]) / 2 + 0.1, theta)
    out = NumpyRenderer(house, intr, camera_height=1.25).render(pose)
    ego = project_depth_to_egocentric(out.depth, intr, camera_height=1.25)
    res = 0.05

    def world(mask: np.ndarray) -> np.ndarray:
        r, c = np.nonzero(mask)
        f, lft = ego_cell_to_base(r, c, mask.shape[0], res)
        return base_to_world(np.stack([f, lft, np.zeros_like(f)], 1), pose)[:, :2]

    occ = world(ego[0] > 0)
    assert len(occ) > 20
    x0, y0, x1, y1 = rect
    # distance of each occupied cell centre to the nearest wall face (the room's boundary)
    to_face = np.minimum.reduce(
        [
            np.abs(occ[:, 0] - x0),
            np.abs(occ[:, 0] - x1),
            np.abs(occ[:, 1] - y0),
            np.abs(occ[:, 1] - y1),
        ]
    )
    assert to_face.max() <= 0.75 * res * math.sqrt(2) + 0.03  # cell rounding + face offset
    seen = world((ego[1] > 0) & (ego[0] == 0))
    margin = res
    assert (seen[:, 0] > x0 - margin).all() and (seen[:, 0] < x1 + margin).all()
    assert (seen[:, 1] > y0 - margin).all() and (seen[:, 1] < y1 + margin).all()


def test_static_box_room_lookup_has_no_invalid_cast() -> None:
    """A view where a static box's columns include ones that miss it (infinite distance):
    the per-pixel room lookup used to cast those to int (RuntimeWarning, undefined values
    that were then discarded); the view must render cleanly and its rooms stay the ones
    behind the box's visible faces."""
    import warnings

    house = generate_house(seed=900016)
    assert house.static_boxes  # the case needs a box whose room is looked up per pixel
    r = NumpyRenderer(house, Intrinsics.from_hfov(128, 128, 90.0))
    pose = (3.3, -4.0, 0.7740076575247476)  # found by sampling navigable poses of the house
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        out = r.render(pose)
    seen = out.depth > 0
    assert seen.any()
    rooms = set(np.unique(out.room_id[seen]).tolist())
    assert rooms <= {-1} | {room.id for room in house.rooms}
