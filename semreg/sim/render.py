"""Pure-numpy RGB-D ray caster for :class:`~semreg.sim.house.House` scenes.

The camera is level (no pitch or roll), so every image column is one horizontal ray in the
floor plane and every image row one vertical slope. That splits the work:

* **walls** (full height, from the wall cells of the house grid, merged into axis-aligned face
  segments once per house): one 2-D ray/segment intersection per *column*;
* **floor and ceiling**: the z-depth of the floor (ceiling) plane is constant along a *row*,
  ``h / k_v`` (``(h - H_c) / k_v``), with ``k_v = (v + 0.5 - c_y) / f_y``;
* **boxes** (furniture parts, door lintels): a 2-D slab test per column gives the depth
  interval ``[t_in, t_out]`` in which the column's ray is inside the box footprint, a
  precomputed per-row interval gives where the row's slope is inside the box's height band;
  the hit is the maximum of the two lower bounds. Only boxes whose footprint is hit in front of
  the wall are rasterised, and only over their bounding columns and rows.

All depths are z-depths along the optical axis (the ray direction of column ``u`` is
``forward + a_u * right`` with ``a_u = (u + 0.5 - c_x) / f_x``, so the ray parameter *is* the
z-depth): exact up to float rounding. A G-buffer (depth, material, texture coordinates in
metres, shade, room id, object id) is shaded once at the end from the house's texture atlas.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from semreg.errors import SimError
from semreg.geometry import Intrinsics, as_pose
from semreg.labels import LABEL_TO_ID
from semreg.sim.house import MAT_LIGHT, MAT_SKY, MAT_VOID, House
from semreg.sim.materials import TEX_SIZE, TEXEL_M, build_atlas

#: Bump whenever rendering, textures or material distributions change (classifier checkpoints
#: record it and refuse images of another appearance). 3: DEFAULT_AMBIGUITY 0.45 -> 0.25.
APPEARANCE_VERSION = 3

_NEAR = 1e-3
_FAR = 1e4
# texture coordinates (texels, |s| < 2^15 anywhere visible) are shifted by a multiple of
# TEX_SIZE so that truncation equals floor; float32 keeps 1/256-texel precision there
_TEX_OFFSET = float(2**15)


@dataclass(frozen=True)
class RenderOutput:
    """One rendered view.

    ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32 z-depth in metres, 0 where there is no
    return (sky) or beyond ``max_depth``; ``room_id`` (H, W) int32 room id, -1 none;
    ``object_id`` (H, W) int32 object id (index into ``House.objects``), -1 none.
    """

    rgb: NDArray[np.uint8]
    depth: NDArray[np.float32]
    room_id: NDArray[np.int32]
    object_id: NDArray[np.int32]


@runtime_checkable
class RenderBackend(Protocol):
    """What the environment needs from a renderer."""

    name: str
    intrinsics: Intrinsics

    def render(self, pose: ArrayLike) -> RenderOutput:
        """Render the view of an agent at world pose (x, y, θ) (camera at ``camera_height``)."""
        ...


# --------------------------------------------------------------------------------- segments
def wall_segments(house: House) -> dict[str, NDArray[np.float64]]:
    """Merge the wall cells' boundary edges into axis-aligned face segments.

    Returns arrays for vertical faces (``vx`` x, ``vy0``/``vy1`` y range, ``vn`` ±1 normal
    along x) and horizontal faces (``hy`` y, ``hx0``/``hx1``, ``hn`` ±1 normal along y). The
    normal points from the wall into free space (a face is only visible from that side).
    """
    wall = house.wall_grid
    f = house.frame
    res = f.resolution
    out: dict[str, list[float]] = {
        k: [] for k in ("vx", "vy0", "vy1", "vn", "hy", "hx0", "hx1", "hn")
    }
    # vertical faces between columns c and c+1
    d = wall[:, :-1].astype(np.int8) - wall[:, 1:].astype(np.int8)  # +1: wall left, free right
    for c in range(d.shape[1]):
        col = d[:, c]
        if not col.any():
            continue
        x = f.x0 + (c + 0.5) * res
        for sign in (1, -1):
            runs = _runs(col == sign)
            for r0, r1 in runs:
                out["vx"].append(x)
                out["vy0"].append(f.y0 - (r1 - 0.5) * res)
                out["vy1"].append(f.y0 - (r0 - 0.5) * res)
                out["vn"].append(float(sign))
    # horizontal faces between rows r and r+1 (row r is north of row r+1)
    d = wall[:-1, :].astype(np.int8) - wall[1:, :].astype(np.int8)  # +1: wall north, free south
    for r in range(d.shape[0]):
        row = d[r]
        if not row.any():
            continue
        y = f.y0 - (r + 0.5) * res
        for sign in (1, -1):
            for c0, c1 in _runs(row == sign):
                out["hy"].append(y)
                out["hx0"].append(f.x0 + (c0 - 0.5) * res)
                out["hx1"].append(f.x0 + (c1 - 0.5) * res)
                out["hn"].append(-float(sign))  # wall north -> face looks south (-y)
    return {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Half-open index runs [a, b) where ``mask`` is True."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    dm = np.diff(m)
    starts = np.flatnonzero(dm == 1)
    ends = np.flatnonzero(dm == -1)
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


# --------------------------------------------------------------------------------- renderer
class NumpyRenderer:
    """The embedded renderer (see module docstring). Construct once per house and camera.

    ``intrinsics`` fix the image size; ``camera_height`` (m) must lie strictly between the
    floor and the ceiling; ``max_depth`` (m) is the depth clip (beyond it depth is 0).
    """

    name = "numpy"

    def __init__(
        self,
        house: House,
        intrinsics: Intrinsics,
        camera_height: float = 1.25,
        max_depth: float = 10.0,
    ) -> None:
        if not isinstance(intrinsics, Intrinsics):
            raise SimError(f"intrinsics must be an Intrinsics, got {type(intrinsics).__name__}")
        if not (math.isfinite(camera_height) and 0.0 < camera_height < house.ceiling_height):
            raise SimError(
                f"camera_height must be in (0, {house.ceiling_height:.2f}) m, got {camera_height}"
            )
        if not (math.isfinite(max_depth) and max_depth > 0):
            raise SimError(f"max_depth must be positive, got {max_depth}")
        self.house = house
        self.intrinsics = intrinsics
        self.camera_height = float(camera_height)
        self.max_depth = float(max_depth)
        W, H = intrinsics.width, intrinsics.height
        self._a = ((np.arange(W) + 0.5 - intrinsics.cx) / intrinsics.fx).astype(np.float64)
        k = ((np.arange(H) + 0.5 - intrinsics.cy) / intrinsics.fy).astype(np.float64)
        self._k = k
        h, hc = self.camera_height, house.ceiling_height
        with np.errstate(divide="ignore"):
            zp = np.where(k > 0, h / k, np.where(k < 0, (h - hc) / k, np.inf))
        self._zp = np.minimum(zp, _FAR)
        self._floor_row = k > 0
        self._k32 = k.astype(np.float32)
        self._zp32 = self._zp.astype(np.float32)
        # geometry
        self._seg = wall_segments(house)
        self._atlas = build_atlas(house.materials)
        rooms = house.rooms
        outdoor = LABEL_TO_ID["outdoor"]
        floor_lut = np.array([MAT_VOID] + [r.materials[0] for r in rooms], dtype=np.int32)
        wall_lut = np.array([MAT_VOID] + [r.materials[1] for r in rooms], dtype=np.int32)
        ceil_lut = np.array(
            [MAT_SKY] + [MAT_SKY if r.label == outdoor else r.materials[2] for r in rooms],
            dtype=np.int32,
        )
        self._floor_lut, self._wall_lut, self._ceil_lut = floor_lut, wall_lut, ceil_lut
        self._sky_room = np.array([True] + [r.label == outdoor for r in rooms])
        self._rooms = house.room_grid  # lookups clip indices into the grid
        boxes: list[tuple[float, ...]] = []
        mats: list[int] = []
        objs: list[int] = []
        broom: list[int] = []
        for box, mat in house.static_boxes:
            boxes.append(box)
            mats.append(mat)
            objs.append(-1)
            broom.append(-2)  # look up per pixel
        for o in house.objects:
            for part, mat in zip(o.parts, o.part_materials, strict=True):
                boxes.append(part)
                mats.append(mat)
                objs.append(o.id)
                broom.append(o.room_id)
        self._boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 6)
        self._bmat = np.asarray(mats, dtype=np.int32)
        self._bobj = np.asarray(objs, dtype=np.int32)
        self._broom = np.asarray(broom, dtype=np.int32)
        # per box and row: depth interval in which the row's slope is inside [z0, z1]
        z0 = self._boxes[:, 2:3]
        z1 = self._boxes[:, 5:6]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(k != 0, 1.0 / np.where(k != 0, k, 1.0), np.inf)[None, :]
            da = (h - z1) * inv
            db = (h - z0) * inv
            lo = np.minimum(da, db)
            hi = np.maximum(da, db)
        flat = k[None, :] == 0
        inside = (z0 <= h) & (h <= z1)
        lo = np.where(flat, np.where(inside, -np.inf, np.inf), lo)
        hi = np.where(flat, np.where(inside, np.inf, -np.inf), hi)
        self._blo, self._bhi = lo, hi
        self._blo32 = lo.astype(np.float32)
        self._bhi32 = hi.astype(np.float32)
        # shade of horizontal faces per box and row: tops 1.0, undersides 0.6, lights 1.0
        light = (self._bmat == MAT_LIGHT)[:, None]
        self._bcap_shade = np.where(
            k[None, :] > 0, np.float32(1.0), np.where(light, np.float32(1.0), np.float32(0.6))
        ).astype(np.float32)
        # plane lookups: rows select the floor or the ceiling table, offset by the room id + 1
        n_lut = len(rooms) + 1
        self._plane_lut = np.concatenate([floor_lut, ceil_lut]).astype(np.int32)
        self._sky_lut = np.concatenate([np.zeros(n_lut, dtype=bool), self._sky_room])
        self._plane_sel = np.where(k > 0, 1, n_lut + 1).astype(np.int32)[:, None]
        self._plane_shade = np.where(k > 0, np.float32(0.85), np.float32(1.0)).astype(np.float32)[
            :, None
        ]
        self._rooms_flat = np.ascontiguousarray(house.room_grid.ravel())
        self._h_tex = np.float32(self.camera_height / TEXEL_M)
        self._k_tex = (k / TEXEL_M).astype(np.float32)[:, None]

    # ------------------------------------------------------------------ helpers
    def _room_lookup(self, x: NDArray[np.floating], y: NDArray[np.floating]) -> NDArray[np.int32]:
        f = self.house.frame
        inv = 1.0 / f.resolution
        c = ((x - f.x0) * inv + 0.5).astype(np.int32)
        r = ((f.y0 - y) * inv + 0.5).astype(np.int32)
        np.clip(c, 0, f.cols - 1, out=c)
        np.clip(r, 0, f.rows - 1, out=r)
        return self._rooms[r, c]

    def _walls(
        self, px: float, py: float, dx: NDArray[np.float64], dy: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.int32]]:
        """Per column: wall z-depth, whether it is a vertical (x) face, coordinate along the
        face (m) and the room on the camera side (-1 none)."""
        s = self._seg
        W = dx.shape[0]
        best = np.full(W, np.inf)
        xface = np.zeros(W, dtype=bool)
        along = np.zeros(W)
        with np.errstate(divide="ignore", invalid="ignore"):
            if s["vx"].size:
                t = (s["vx"][None, :] - px) / dx[:, None]
                yy = py + t * dy[:, None]
                ok = (
                    (t > _NEAR)
                    & (yy >= s["vy0"][None, :])
                    & (yy <= s["vy1"][None, :])
                    & (s["vn"][None, :] * dx[:, None] < 0)
                )
                t = np.where(ok, t, np.inf)
                j = np.argmin(t, axis=1)
                tv = t[np.arange(W), j]
                better = tv < best
                best = np.where(better, tv, best)
                xface |= better
                along = np.where(better, py + tv * dy, along)
            if s["hy"].size:
                t = (s["hy"][None, :] - py) / dy[:, None]
                xx = px + t * dx[:, None]
                ok = (
                    (t > _NEAR)
                    & (xx >= s["hx0"][None, :])
                    & (xx <= s["hx1"][None, :])
                    & (s["hn"][None, :] * dy[:, None] < 0)
                )
                t = np.where(ok, t, np.inf)
                j = np.argmin(t, axis=1)
                th = t[np.arange(W), j]
                better = th < best
                best = np.where(better, th, best)
                xface &= ~better
                along = np.where(better, px + th * dx, along)
        fin = np.isfinite(best)
        bt = np.where(fin, best, _FAR)
        # room on the camera side: step back half a cell from the hit along the ray
        back = bt - 0.5 * self.house.frame.resolution / np.hypot(dx, dy)
        room = self._room_lookup(px + back * dx, py + back * dy)
        return bt, xface, along, room

    # ------------------------------------------------------------------ render
    def render(self, pose: ArrayLike) -> RenderOutput:
        """Render the view from world pose (x, y, θ); see :class:`RenderOutput`."""
        p = as_pose(pose)
        if p.shape != (3,):
            raise SimError(f"pose must have shape (3,), got {p.shape}")
        px, py, th = float(p[0]), float(p[1]), float(p[2])
        c, s = math.cos(th), math.sin(th)
        a = self._a
        dx = c + a * s
        dy = s - a * c
        H, W = self.intrinsics.height, self.intrinsics.width
        f = self.house.frame
        inv_res = 1.0 / f.resolution
        inv_tex = 1.0 / TEXEL_M
        zw, xface, along, wroom = self._walls(px, py, dx, dy)
        zp = self._zp32[:, None]
        # ---- floor / ceiling plane for every pixel (grid cell, room, texture coordinates)
        dxr = (dx * inv_res).astype(np.float32)[None, :]
        dyr = (dy * inv_res).astype(np.float32)[None, :]
        col = (zp * dxr + np.float32((px - f.x0) * inv_res + 0.5)).astype(np.int32)
        row = (zp * -dyr + np.float32((f.y0 - py) * inv_res + 0.5)).astype(np.int32)
        flat = row * f.cols + col
        np.clip(flat, 0, f.rows * f.cols - 1, out=flat)
        proom = self._rooms_flat[flat]
        # float rounding can put a plane hit right at a wall's foot into the wall cell: such a
        # pixel belongs to the room of the wall face behind it
        np.copyto(proom, np.broadcast_to(wroom[None, :], proom.shape), where=proom < 0)
        mat = self._plane_lut[self._plane_sel + proom]
        sky = self._sky_lut[self._plane_sel + proom]
        tex_s = zp * (dx * inv_tex).astype(np.float32)[None, :] + np.float32(px * inv_tex)
        tex_t = zp * (dy * inv_tex).astype(np.float32)[None, :] + np.float32(py * inv_tex)
        # ---- walls per column
        zw32 = zw.astype(np.float32)
        wmask = zw32[None, :] < zp
        depth = np.where(wmask, zw32[None, :], zp)
        np.copyto(tex_s, (along * inv_tex).astype(np.float32)[None, :], where=wmask)
        wheight = self._height_tex(zw32)
        np.copyto(tex_t, wheight, where=wmask)
        np.copyto(mat, self._wall_lut[wroom + 1][None, :], where=wmask)
        wshade = np.where(xface, np.float32(0.78), np.float32(0.92)).astype(np.float32)
        shade = np.where(wmask, wshade[None, :], self._plane_shade)
        # baseboards: the lowest 8 cm of every wall a little darker
        shade[wmask & (wheight < np.float32(0.08 * inv_tex))] *= np.float32(0.8)
        room = np.where(wmask, wroom[None, :], proom)
        sky &= ~wmask
        room[sky] = -1
        obj = np.full((H, W), -1, dtype=np.int32)
        # ---- boxes
        if self._boxes.shape[0]:
            self._draw_boxes(px, py, dx, dy, zw, depth, tex_s, tex_t, mat, shade, room, obj)
        # ---- shade
        T = TEX_SIZE
        si = (tex_s + np.float32(_TEX_OFFSET)).astype(np.int32)
        ti = (tex_t + np.float32(_TEX_OFFSET)).astype(np.int32)
        si &= T - 1
        ti &= T - 1
        ti *= T
        idx = mat * (T * T)
        idx += ti
        idx += si
        texel = self._atlas[idx]
        light = shade / (np.float32(1.0) + np.float32(0.06) * depth)
        light[sky] = 1.0
        rgb = (texel * light[..., None]).astype(np.uint8)
        depth[sky | (depth > self.max_depth)] = 0.0
        return RenderOutput(rgb=rgb, depth=depth, room_id=room, object_id=obj)

    def _height_tex(self, zw32: NDArray[np.float32]) -> NDArray[np.float32]:
        """(H, W) texture t coordinate (height above the floor, in texels) on the walls."""
        return (self._h_tex - self._k_tex * zw32[None, :]).astype(np.float32, copy=False)

    def _draw_boxes(
        self,
        px: float,
        py: float,
        dx: NDArray[np.float64],
        dy: NDArray[np.float64],
        zw: NDArray[np.float64],
        depth: NDArray[np.float32],
        tex_s: NDArray[np.float32],
        tex_t: NDArray[np.float32],
        mat: NDArray[np.int32],
        shade: NDArray[np.float32],
        room: NDArray[np.int32],
        obj: NDArray[np.int32],
    ) -> None:
        B = self._boxes
        with np.errstate(divide="ignore", invalid="ignore"):
            idx_ = 1.0 / np.where(dx == 0, 1e-12, dx)
            idy_ = 1.0 / np.where(dy == 0, 1e-12, dy)
            tx0 = (B[None, :, 0] - px) * idx_[:, None]
            tx1 = (B[None, :, 3] - px) * idx_[:, None]
            ty0 = (B[None, :, 1] - py) * idy_[:, None]
            ty1 = (B[None, :, 4] - py) * idy_[:, None]
        txn = np.minimum(tx0, tx1)
        tyn = np.minimum(ty0, ty1)
        tin = np.maximum(txn, tyn)
        tout = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
        np.minimum(tout, zw[:, None], out=tout)
        hit = tout > np.maximum(tin, _NEAR)
        cand = np.flatnonzero(hit.any(axis=0))
        if cand.size == 0:
            return
        hit = hit[:, cand]
        tin = tin[:, cand]
        tout = tout[:, cand]
        xslab = (txn > tyn)[:, cand]
        W = hit.shape[0]
        first = hit.argmax(axis=0)
        last = W - hit[::-1].argmax(axis=0)
        ti_all = np.where(hit, tin, np.inf)
        to_all = np.where(hit, tout, -np.inf)
        ti_min = np.maximum(ti_all.min(axis=0), _NEAR)
        to_max = to_all.max(axis=0)
        lo_r = self._blo[cand]
        hi_r = self._bhi[cand]
        rows_ok = np.maximum(lo_r, ti_min[:, None]) <= np.minimum(hi_r, to_max[:, None])
        has_rows = rows_ok.any(axis=1)
        H = rows_ok.shape[1]
        r_first = rows_ok.argmax(axis=1)
        r_last = H - rows_ok[:, ::-1].argmax(axis=1)
        dx32 = dx.astype(np.float32)
        dy32 = dy.astype(np.float32)
        inv_tex = np.float32(1.0 / TEXEL_M)
        k = self._k32
        h = np.float32(self.camera_height)
        pxt, pyt = np.float32(px * inv_tex), np.float32(py * inv_tex)
        for j in np.flatnonzero(has_rows).tolist():
            b = int(cand[j])
            u0, u1 = int(first[j]), int(last[j])
            v0, v1 = int(r_first[j]), int(r_last[j])
            ti = ti_all[u0:u1, j].astype(np.float32)
            tin_c = np.maximum(ti, np.float32(_NEAR))[None, :]
            dhit = np.maximum(tin_c, self._blo32[b, v0:v1, None])
            ok = dhit <= np.minimum(
                to_all[u0:u1, j].astype(np.float32)[None, :], self._bhi32[b, v0:v1, None]
            )
            dsub = depth[v0:v1, u0:u1]
            ok &= dhit < dsub
            if not ok.any():
                continue
            side = (dhit == tin_c) & (ti[None, :] > np.float32(_NEAR))
            xh = pxt + dhit * (dx32[u0:u1] * inv_tex)[None, :]
            yh = pyt + dhit * (dy32[u0:u1] * inv_tex)[None, :]
            zh = (h - k[v0:v1, None] * dhit) * inv_tex
            xs = xslab[u0:u1, j][None, :]
            s_val = np.where(side & xs, yh, xh)
            t_val = np.where(side, zh, yh)
            sh = np.where(
                side,
                np.where(xs, np.float32(0.78), np.float32(0.92))[0][None, :],
                self._bcap_shade[b, v0:v1, None],
            )
            np.copyto(dsub, dhit, where=ok)
            np.copyto(tex_s[v0:v1, u0:u1], s_val, where=ok)
            np.copyto(tex_t[v0:v1, u0:u1], t_val, where=ok)
            np.copyto(mat[v0:v1, u0:u1], self._bmat[b], where=ok)
            np.copyto(shade[v0:v1, u0:u1], sh, where=ok)
            np.copyto(obj[v0:v1, u0:u1], self._bobj[b], where=ok)
            rid = int(self._broom[b])
            if rid == -2:
                # columns between the block's first and last hit that miss it carry an
                # infinite distance; their lookups are discarded, so keep them finite
                back = np.where(ok, dhit - np.float32(0.03), np.float32(0.0))
                rvals = self._room_lookup(
                    px + back * dx32[None, u0:u1], py + back * dy32[None, u0:u1]
                )
                np.copyto(room[v0:v1, u0:u1], rvals, where=ok)
            else:
                np.copyto(room[v0:v1, u0:u1], rid, where=ok)


# --------------------------------------------------------------------------------- registry
class Backend(str, Enum):
    """Render backends by name."""

    NUMPY = "numpy"
    MUJOCO = "mujoco"
    HABITAT = "habitat"

    @classmethod
    def resolve(cls, name: Backend | str) -> Backend:
        if isinstance(name, Backend):
            return name
        if isinstance(name, str):
            try:
                return cls(name.strip().lower())
            except ValueError:
                pass
        raise SimError(f"unknown render backend {name!r}; expected one of {[b.value for b in cls]}")


BackendFactory = Callable[[House, Intrinsics, float, float], RenderBackend]


def _mujoco_factory(house: House, intr: Intrinsics, cam_h: float, max_d: float) -> RenderBackend:
    try:
        import mujoco  # noqa: F401
    except ImportError as exc:
        raise SimError("the mujoco backend needs `pip install semreg[mujoco]`") from exc
    raise SimError("the mujoco backend is not implemented yet; use backend='numpy'")


def _habitat_factory(house: House, intr: Intrinsics, cam_h: float, max_d: float) -> RenderBackend:
    try:
        import habitat_sim  # noqa: F401
    except ImportError as exc:
        raise SimError("the habitat backend needs habitat-sim installed") from exc
    raise SimError("the habitat backend renders Matterport3D scenes, not generated houses")


_BACKENDS: dict[Backend, BackendFactory] = {
    Backend.NUMPY: lambda house, intr, cam_h, max_d: NumpyRenderer(house, intr, cam_h, max_d),
    Backend.MUJOCO: _mujoco_factory,
    Backend.HABITAT: _habitat_factory,
}


def register_backend(name: Backend, factory: BackendFactory) -> None:
    """Replace the factory of a backend (e.g. a user's own MuJoCo renderer)."""
    _BACKENDS[Backend.resolve(name)] = factory


def make_backend(
    name: Backend | str,
    house: House,
    intrinsics: Intrinsics,
    camera_height: float = 1.25,
    max_depth: float = 10.0,
) -> RenderBackend:
    """Build the named backend for ``house``; SimError for unknown or unavailable ones."""
    return _BACKENDS[Backend.resolve(name)](house, intrinsics, camera_height, max_depth)
