"""Procedural texture atlas and type-dependent material distributions.

A *pattern* is a (T, T) float32 map in [0, 1] (T = :data:`TEX_SIZE` texels of
:data:`TEXEL_M` metres, so every texture repeats every ``T * TEXEL_M`` = 2.56 m and patterns
are drawn in metric units: a 32 cm tile is 16 texels wherever it appears). A *material* is a
pattern plus two colours; its texture is ``a + (b - a) * pattern``. The per-house atlas holds
one baked texture per material; the renderer indexes it with world-metric coordinates.

Room surfaces draw a material *family* (tiles, planks, carpet, paint, wallpaper …) and a colour
*palette* from a distribution that depends on the room type, mixed with a type-independent
distribution by the ambiguity knob ``a``: ``p = (1 - a) p_type + a p_global``. At ``a = 0``
the type-specific tables are sharp (each type has a signature); at ``a = 1`` every indoor room
draws from the same distribution.
"""

from __future__ import annotations

import colorsys
import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from semreg.labels import LABELS

#: Texels per texture side (power of two: the renderer wraps with ``& (TEX_SIZE - 1)``).
TEX_SIZE = 128
#: Size of one texel in metres.
TEXEL_M = 0.02

# ------------------------------------------------------------------------------ patterns
PATTERNS: tuple[str, ...] = (
    "flat",
    "plaster",
    "stripes",
    "dots",
    "tile_small",
    "tile_large",
    "mosaic",
    "checker",
    "planks",
    "wide_planks",
    "carpet",
    "concrete",
    "brick",
    "grass",
    "wood",
    "fabric",
    "metal",
    "pavers",
    "panel",
    "books",
    "window",
)
PATTERN_ID: dict[str, int] = {n: i for i, n in enumerate(PATTERNS)}


def _smooth_noise(rng: np.random.Generator, cells: int) -> NDArray[np.float32]:
    """Tileable value noise: random values on a ``cells`` lattice, bilinear up to T."""
    lat = rng.random((cells, cells))
    t = np.arange(TEX_SIZE) * cells / TEX_SIZE
    i0 = np.floor(t).astype(int)
    f = t - i0
    f = f * f * (3 - 2 * f)
    i1 = (i0 + 1) % cells
    rows = lat[i0] * (1 - f)[:, None] + lat[i1] * f[:, None]
    out = rows[:, i0] * (1 - f)[None, :] + rows[:, i1] * f[None, :]
    return out.astype(np.float32)


def _grid_lines(period: int, width: int) -> NDArray[np.bool_]:
    idx = np.arange(TEX_SIZE)
    return (idx % period) < width


@functools.cache
def pattern_bank() -> NDArray[np.float32]:
    """All patterns as a (P, T, T) float32 array in [0, 1] (rows = t axis, cols = s axis).

    Deterministic (fixed internal seed); changing it requires bumping APPEARANCE_VERSION.
    """
    rng = np.random.default_rng(20260101)
    T = TEX_SIZE
    out = np.zeros((len(PATTERNS), T, T), dtype=np.float32)
    hf = rng.random((T, T)).astype(np.float32)
    s_idx = np.arange(T)[None, :]
    t_idx = np.arange(T)[:, None]

    out[PATTERN_ID["flat"]] = 0.06 * _smooth_noise(rng, 8)
    out[PATTERN_ID["plaster"]] = 0.25 * _smooth_noise(rng, 16) + 0.1 * hf
    stripes = ((s_idx // 4) % 2 == 0).astype(np.float32)
    out[PATTERN_ID["stripes"]] = np.broadcast_to(stripes, (T, T)) * 0.9 + 0.05 * hf
    dots = (((s_idx % 16) - 8) ** 2 + ((t_idx % 16) - 8) ** 2 < 9).astype(np.float32)
    shifted = np.roll(np.roll(dots, 8, 0), 8, 1)
    out[PATTERN_ID["dots"]] = np.maximum(dots, shifted) * 0.9 + 0.05 * hf
    for name, period in (("tile_small", 16), ("tile_large", 32), ("mosaic", 4)):
        grout = _grid_lines(period, 1)
        tiles = (grout[None, :] | grout[:, None]).astype(np.float32)
        tone = rng.random((T // period, T // period)).astype(np.float32)
        tone_full = np.kron(tone, np.ones((period, period), dtype=np.float32))
        vary = 0.6 if name == "mosaic" else 0.15
        out[PATTERN_ID[name]] = np.maximum(tiles, vary * tone_full) + 0.04 * hf
    checker = (((s_idx // 16) + (t_idx // 16)) % 2).astype(np.float32)
    out[PATTERN_ID["checker"]] = checker * 0.95 + 0.04 * hf
    for name, width in (("planks", 8), ("wide_planks", 12)):
        rows = t_idx // width
        plank_len = 48
        offs = rng.integers(0, plank_len, size=T // width + 1)
        seg = (s_idx + offs[rows]) // plank_len
        ptone = rng.random((T // width + 1, T // plank_len + 2))
        base = (0.45 * ptone[rows, seg % ptone.shape[1]]).astype(np.float32)
        grain = 0.25 * _smooth_noise(rng, 32)
        gap = ((t_idx % width) == 0) | (((s_idx + offs[rows]) % plank_len) == 0)
        out[PATTERN_ID[name]] = np.where(gap, 1.0, base + grain * 0.6)
    out[PATTERN_ID["carpet"]] = 0.45 * hf + 0.3 * _smooth_noise(rng, 32)
    speck = (hf > 0.97).astype(np.float32)
    out[PATTERN_ID["concrete"]] = 0.45 * _smooth_noise(rng, 8) + 0.15 * hf + 0.3 * speck
    brick_rows = t_idx // 4
    brick_off = (brick_rows % 2) * 6
    mortar = ((t_idx % 4) == 0) | (((s_idx + brick_off) % 12) == 0)
    btone = rng.random((T // 4 + 1, T // 12 + 2))
    bt = btone[brick_rows, ((s_idx + brick_off) // 12) % btone.shape[1]]
    out[PATTERN_ID["brick"]] = np.where(mortar, 1.0, 0.35 * bt)
    out[PATTERN_ID["grass"]] = 0.55 * hf + 0.35 * _smooth_noise(rng, 16)
    wood = 0.5 + 0.5 * np.sin(t_idx * 0.9 + 6 * _smooth_noise(rng, 8))
    out[PATTERN_ID["wood"]] = 0.35 * wood + 0.1 * hf
    weave = (((s_idx % 2) ^ (t_idx % 2)) * 0.3).astype(np.float32)
    out[PATTERN_ID["fabric"]] = weave + 0.2 * hf + 0.2 * _smooth_noise(rng, 16)
    streak = np.broadcast_to(rng.random((T, 1)).astype(np.float32), (T, T))
    out[PATTERN_ID["metal"]] = 0.2 * streak + 0.05 * hf
    pav = _grid_lines(24, 1)
    pav_off = ((t_idx // 24) % 2) * 12
    pav_lines = pav[:, None] | (((s_idx + pav_off) % 24) == 0)
    out[PATTERN_ID["pavers"]] = np.where(pav_lines, 1.0, 0.3 * _smooth_noise(rng, 16) + 0.1 * hf)
    panel = _grid_lines(24, 1)
    out[PATTERN_ID["panel"]] = np.where(np.broadcast_to(panel[None, :], (T, T)), 1.0, 0.3 * wood)
    spines = rng.random(T)
    book_id = np.cumsum(rng.random(T) < 0.35)
    shelf = (t_idx % 16) < 2
    out[PATTERN_ID["books"]] = np.where(shelf, 0.0, 0.2 + 0.8 * spines[book_id % T][None, :])
    mullion = ((s_idx % 20) < 1) | ((t_idx % 30) < 1)
    sky_grad = np.broadcast_to((t_idx / T).astype(np.float32), (T, T))
    out[PATTERN_ID["window"]] = np.where(mullion, 1.0, 0.15 * sky_grad + 0.05 * hf)
    return np.clip(out, 0.0, 1.0)


# ------------------------------------------------------------------------------ palettes
#: HSV ranges (h, s, v as (lo, hi) in [0, 1]) of named colour palettes.
PALETTES: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "white": ((0.0, 1.0), (0.0, 0.06), (0.85, 0.97)),
    "beige": ((0.07, 0.13), (0.12, 0.3), (0.75, 0.92)),
    "grey": ((0.0, 1.0), (0.0, 0.06), (0.45, 0.75)),
    "dark": ((0.0, 1.0), (0.05, 0.3), (0.15, 0.35)),
    "pastel": ((0.0, 1.0), (0.15, 0.35), (0.75, 0.95)),
    "saturated": ((0.0, 1.0), (0.5, 0.8), (0.55, 0.85)),
    "blue": ((0.52, 0.62), (0.2, 0.5), (0.6, 0.9)),
    "green": ((0.2, 0.38), (0.2, 0.5), (0.45, 0.8)),
    "warm": ((0.02, 0.12), (0.3, 0.6), (0.6, 0.9)),
    "wood": ((0.05, 0.1), (0.4, 0.7), (0.3, 0.65)),
    "light_wood": ((0.07, 0.12), (0.25, 0.45), (0.65, 0.85)),
    "terracotta": ((0.02, 0.06), (0.5, 0.7), (0.5, 0.75)),
    "grass": ((0.22, 0.3), (0.5, 0.75), (0.35, 0.6)),
    "steel": ((0.55, 0.6), (0.02, 0.08), (0.6, 0.8)),
    "black": ((0.0, 1.0), (0.0, 0.1), (0.05, 0.15)),
    "sky": ((0.55, 0.6), (0.25, 0.4), (0.85, 0.95)),
}


def sample_color(palette: str, rng: np.random.Generator) -> NDArray[np.float32]:
    """An RGB colour in [0, 255] from a named HSV palette."""
    (h0, h1), (s0, s1), (v0, v1) = PALETTES[palette]
    rgb = colorsys.hsv_to_rgb(rng.uniform(h0, h1), rng.uniform(s0, s1), rng.uniform(v0, v1))
    return np.array(rgb, dtype=np.float32) * 255.0


# ------------------------------------------------------------------------------ families
@dataclass(frozen=True)
class Family:
    """A material family: candidate patterns, palettes for colour a and how b relates to a.

    ``contrast`` scales colour b = a * (1 - contrast) (darker) or, if negative, towards white.
    """

    patterns: tuple[str, ...]
    palettes: tuple[str, ...]
    contrast: float


FAMILIES: dict[str, Family] = {
    # floors
    "tiles": Family(("tile_small", "tile_large"), ("white", "beige", "grey", "blue"), -0.5),
    "checker_tiles": Family(("checker",), ("white", "grey", "black", "terracotta"), 0.7),
    "mosaic": Family(("mosaic",), ("blue", "white", "green", "grey"), 0.35),
    "planks": Family(("planks", "wide_planks"), ("wood", "light_wood", "grey"), 0.45),
    "carpet": Family(("carpet",), ("beige", "grey", "pastel", "blue", "warm"), 0.35),
    "concrete": Family(("concrete",), ("grey", "beige"), 0.4),
    "stone": Family(("pavers", "tile_large"), ("grey", "beige", "terracotta"), 0.35),
    "grass": Family(("grass",), ("grass",), 0.5),
    # walls
    "paint": Family(("flat",), ("white", "beige", "pastel", "grey", "blue", "green"), 0.3),
    "bold_paint": Family(("flat",), ("saturated", "dark", "warm"), 0.3),
    "plaster": Family(("plaster",), ("white", "beige", "grey"), 0.25),
    "wallpaper": Family(("stripes", "dots"), ("pastel", "beige", "warm", "blue"), 0.25),
    "wall_tiles": Family(("tile_small", "mosaic"), ("white", "blue", "green", "beige"), -0.4),
    "brick": Family(("brick",), ("terracotta", "grey", "white"), -0.4),
    "wood_panel": Family(("panel", "planks"), ("wood", "light_wood", "dark"), 0.35),
    "hedge": Family(("grass",), ("grass", "green"), 0.55),
    "fence": Family(("wide_planks",), ("wood", "grey", "light_wood"), 0.4),
    # ceilings
    "ceiling": Family(("flat", "plaster"), ("white",), 0.15),
    "ceiling_panel": Family(("tile_large", "panel"), ("white", "beige", "light_wood"), 0.2),
    # furniture / objects
    "wood": Family(("wood",), ("wood", "light_wood", "dark"), 0.3),
    "fabric": Family(("fabric", "carpet"), ("beige", "grey", "pastel", "saturated", "dark"), 0.3),
    "metal": Family(("metal",), ("steel", "grey", "dark"), 0.2),
    "enamel": Family(("flat",), ("white",), 0.1),
    "appliance": Family(("metal", "flat"), ("steel", "white", "black"), 0.15),
    "screen": Family(("flat",), ("black",), 0.1),
    "books": Family(("books",), ("saturated", "warm", "pastel"), 0.8),
    "plant": Family(("grass",), ("green", "grass"), 0.6),
    "car_paint": Family(("metal",), ("saturated", "black", "white", "grey", "blue"), 0.25),
    "glass": Family(("flat",), ("blue", "steel"), 0.1),
    "sky": Family(("flat",), ("sky",), 0.05),
    "window": Family(("window",), ("sky",), -0.8),
    "light": Family(("flat",), ("white",), -0.9),
    "trim": Family(("flat",), ("white", "beige", "wood"), 0.1),
    "rubber": Family(("carpet",), ("black", "dark", "saturated"), 0.3),
    "terracotta_pot": Family(("flat",), ("terracotta", "white", "dark"), 0.2),
    "stone_top": Family(("concrete", "flat"), ("grey", "white", "black", "beige"), 0.3),
    "cardboard": Family(("flat",), ("light_wood",), 0.2),
}

# Type-specific family weights per surface. Labels missing use the global distribution.
_FLOOR: dict[str, dict[str, float]] = {
    "bathroom": {"tiles": 0.55, "mosaic": 0.3, "checker_tiles": 0.15},
    "bedroom": {"carpet": 0.6, "planks": 0.4},
    "closet": {"carpet": 0.5, "planks": 0.5},
    "dining room": {"planks": 0.6, "stone": 0.25, "tiles": 0.15},
    "garage": {"concrete": 0.95, "stone": 0.05},
    "gym": {"concrete": 0.3, "planks": 0.4, "carpet": 0.3},
    "hallway": {"planks": 0.45, "stone": 0.3, "tiles": 0.25},
    "kitchen": {"tiles": 0.45, "checker_tiles": 0.35, "stone": 0.2},
    "library": {"carpet": 0.5, "planks": 0.5},
    "living room": {"planks": 0.55, "carpet": 0.35, "stone": 0.1},
    "office": {"carpet": 0.55, "planks": 0.45},
    "other room": {"tiles": 0.3, "concrete": 0.3, "planks": 0.2, "carpet": 0.2},
    "stairs": {"planks": 0.6, "carpet": 0.3, "stone": 0.1},
}
_WALL: dict[str, dict[str, float]] = {
    "bathroom": {"wall_tiles": 0.7, "paint": 0.3},
    "bedroom": {"wallpaper": 0.45, "paint": 0.45, "bold_paint": 0.1},
    "closet": {"paint": 0.7, "wood_panel": 0.3},
    "dining room": {"wallpaper": 0.35, "paint": 0.35, "wood_panel": 0.3},
    "garage": {"brick": 0.45, "plaster": 0.45, "paint": 0.1},
    "gym": {"bold_paint": 0.6, "paint": 0.2, "brick": 0.2},
    "hallway": {"paint": 0.6, "plaster": 0.3, "wallpaper": 0.1},
    "kitchen": {"wall_tiles": 0.5, "paint": 0.4, "brick": 0.1},
    "library": {"wood_panel": 0.7, "wallpaper": 0.2, "bold_paint": 0.1},
    "living room": {"paint": 0.5, "wallpaper": 0.25, "brick": 0.15, "bold_paint": 0.1},
    "office": {"paint": 0.7, "plaster": 0.2, "wood_panel": 0.1},
    "other room": {"paint": 0.4, "plaster": 0.4, "brick": 0.2},
    "stairs": {"paint": 0.5, "wood_panel": 0.3, "plaster": 0.2},
}
_CEILING: dict[str, dict[str, float]] = {
    "garage": {"ceiling_panel": 0.5, "ceiling": 0.5},
    "gym": {"ceiling_panel": 0.6, "ceiling": 0.4},
    "office": {"ceiling_panel": 0.5, "ceiling": 0.5},
    "library": {"ceiling_panel": 0.4, "ceiling": 0.6},
}
_OUTDOOR_FLOOR = {"grass": 0.5, "stone": 0.3, "planks": 0.2}
_OUTDOOR_WALL = {"hedge": 0.4, "fence": 0.4, "brick": 0.2}


def _global(
    table: dict[str, dict[str, float]], default: dict[str, float] | None = None
) -> dict[str, float]:
    """The type-independent distribution: the average of the indoor types' tables (types
    missing from ``table`` count with ``default``)."""
    tot: dict[str, float] = {}
    indoor = [lab for lab in LABELS if lab != "outdoor"]
    for lab in indoor:
        for fam, w in table.get(lab, default or {"paint": 1.0}).items():
            tot[fam] = tot.get(fam, 0.0) + w / len(indoor)
    return tot


def _mix(specific: dict[str, float], glob: dict[str, float], a: float) -> dict[str, float]:
    keys = sorted(set(specific) | set(glob))
    return {k: (1 - a) * specific.get(k, 0.0) + a * glob.get(k, 0.0) for k in keys}


def _draw(weights: dict[str, float], rng: np.random.Generator) -> str:
    keys = list(weights)
    p = np.array([weights[k] for k in keys], dtype=np.float64)
    return keys[int(rng.choice(len(keys), p=p / p.sum()))]


@dataclass(frozen=True)
class Material:
    """A texture: ``pattern`` id into :func:`pattern_bank`, colours ``a``, ``b`` (RGB 0..255)."""

    family: str
    pattern: int
    color_a: tuple[float, float, float]
    color_b: tuple[float, float, float]


def make_material(
    family: str,
    rng: np.random.Generator,
    palette: str | None = None,
    brightness: float = 1.0,
) -> Material:
    """Sample a material of ``family`` (palette drawn from the family unless given)."""
    fam = FAMILIES[family]
    pat = PATTERN_ID[fam.patterns[int(rng.integers(len(fam.patterns)))]]
    pal = palette if palette is not None else fam.palettes[int(rng.integers(len(fam.palettes)))]
    a = sample_color(pal, rng) * brightness
    c = fam.contrast * rng.uniform(0.7, 1.3)
    b = a * (1 - c) if c >= 0 else a + (255.0 - a) * (-c)
    a = np.clip(a, 0, 255)
    b = np.clip(b, 0, 255)
    return Material(
        family,
        pat,
        (float(a[0]), float(a[1]), float(a[2])),
        (float(b[0]), float(b[1]), float(b[2])),
    )


@dataclass(frozen=True)
class SurfaceMaterials:
    """Materials of one room's floor, walls (as seen from inside the room) and ceiling."""

    floor: Material
    wall: Material
    ceiling: Material


#: The a = 0 look of each type: (floor family, floor palette, wall family, wall palette).
SIGNATURE: dict[str, tuple[str, str, str, str]] = {
    "bathroom": ("mosaic", "white", "wall_tiles", "blue"),
    "bedroom": ("carpet", "beige", "wallpaper", "pastel"),
    "closet": ("planks", "light_wood", "paint", "white"),
    "dining room": ("planks", "wood", "wallpaper", "warm"),
    "garage": ("concrete", "grey", "brick", "grey"),
    "gym": ("carpet", "black", "bold_paint", "saturated"),
    "hallway": ("stone", "beige", "paint", "beige"),
    "kitchen": ("checker_tiles", "white", "wall_tiles", "white"),
    "library": ("carpet", "terracotta", "wood_panel", "wood"),
    "living room": ("planks", "wood", "paint", "warm"),
    "office": ("carpet", "grey", "paint", "grey"),
    "other room": ("tiles", "grey", "plaster", "white"),
    "stairs": ("planks", "dark", "paint", "green"),
}


def sample_room_materials(
    label: str, ambiguity: float, rng: np.random.Generator
) -> SurfaceMaterials:
    """Draw floor/wall/ceiling materials for a room of type ``label``.

    Each surface independently takes the type's :data:`SIGNATURE` (family and palette) with
    probability ``(1 - a)^2``; otherwise its family comes from ``(1 - a) p_type + a p_global``
    and its palette from the family. So ``a = 0`` gives every type its signature look and
    ``a = 1`` the same distribution for every indoor type. A per-room brightness in
    [0.8, 1.1] adds lighting variation that carries no type information.
    """
    brightness = float(rng.uniform(0.8, 1.1))
    if label == "outdoor":
        floor = make_material(_draw(_OUTDOOR_FLOOR, rng), rng, brightness=1.0)
        wall = make_material(_draw(_OUTDOOR_WALL, rng), rng, brightness=1.0)
        return SurfaceMaterials(floor, wall, make_material("sky", rng))
    a = ambiguity
    p_sig = (1.0 - a) ** 2
    sig = SIGNATURE[label]
    surfaces: list[Material] = []
    for table, fam_i, pal_i in ((_FLOOR, 0, 1), (_WALL, 2, 3)):
        if rng.random() < p_sig:
            surfaces.append(
                make_material(sig[fam_i], rng, palette=sig[pal_i], brightness=brightness)
            )
        else:
            fam = _draw(_mix(table.get(label, _global(table)), _global(table), a), rng)
            surfaces.append(make_material(fam, rng, brightness=brightness))
    plain = {"ceiling": 1.0}
    c_fam = _draw(_mix(_CEILING.get(label, plain), _global(_CEILING, plain), a), rng)
    return SurfaceMaterials(
        floor=surfaces[0],
        wall=surfaces[1],
        ceiling=make_material(c_fam, rng, brightness=brightness),
    )


def build_atlas(materials: list[Material]) -> NDArray[np.uint8]:
    """Bake materials into a flat atlas of shape (M * T * T, 3) uint8.

    Texel ``(t, s)`` of material ``m`` sits at row ``m * T * T + t * T + s``.
    """
    bank = pattern_bank()
    out = np.empty((len(materials), TEX_SIZE, TEX_SIZE, 3), dtype=np.float32)
    for i, m in enumerate(materials):
        pat = bank[m.pattern][..., None]
        a = np.asarray(m.color_a, dtype=np.float32)
        b = np.asarray(m.color_b, dtype=np.float32)
        out[i] = a + (b - a) * pat
    return np.clip(out, 0, 255).astype(np.uint8).reshape(-1, 3)
