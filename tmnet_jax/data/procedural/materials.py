"""Procedural, seamlessly tiling material textures for synthetic furniture.

Every part of a synthetic shape gets an image texture chosen by its part role
and the shape's style, so texture and geometry correlate like real furniture,
and all parts of one shape share one `Palette`. The textures are mapped with
wrapping UVs in world units, so every texture is built from functions that are
periodic on the image torus (integer-frequency sinusoids, FFT-filtered white
noise, integer counts of threads / cells / stripe periods): pixel column W-1
continues into column 0, row H-1 into row 0.

Images are (size, size, 4) uint8 RGBA with alpha 255; row index = image v
(down), column index = image u (right). Colors are RGB floats in [0, 1].
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tmnet_jax.data.procedural.meshing import RGB, to_rgba

STYLES: tuple[str, ...] = ("wooden", "upholstered", "modern", "kids")
ROLES: tuple[str, ...] = ("back", "seat", "leg", "arm", "surface", "table_leg")

# Style probabilities per category; tables are never upholstered.
STYLE_PROBABILITIES: dict[str, dict[str, float]] = {
    "chair": {"wooden": 0.35, "upholstered": 0.3, "modern": 0.25, "kids": 0.1},
    "table": {"wooden": 0.5, "modern": 0.35, "kids": 0.15},
}


# ----------------------------------------------------------------------------- palettes

# Reference tones (sRGB floats); Palette.random jitters them.
_WOODS: tuple[RGB, ...] = (
    (0.85, 0.68, 0.45),  # pine
    (0.78, 0.60, 0.38),  # oak
    (0.88, 0.78, 0.62),  # ash / birch
    (0.66, 0.40, 0.25),  # cherry
    (0.55, 0.30, 0.18),  # mahogany
    (0.42, 0.29, 0.19),  # walnut
    (0.62, 0.45, 0.26),  # teak
)
_FABRICS: tuple[RGB, ...] = (
    (0.55, 0.55, 0.56),
    (0.32, 0.33, 0.35),
    (0.72, 0.71, 0.69),  # greys
    (0.20, 0.30, 0.52),
    (0.35, 0.50, 0.68),
    (0.15, 0.20, 0.35),  # blues
    (0.60, 0.15, 0.15),
    (0.72, 0.32, 0.28),  # reds
    (0.25, 0.42, 0.28),
    (0.45, 0.52, 0.32),  # greens
    (0.80, 0.72, 0.58),
    (0.70, 0.62, 0.50),  # beige
)
_MODERN: tuple[RGB, ...] = (
    (0.93, 0.93, 0.92),
    (0.08, 0.08, 0.09),
    (0.55, 0.56, 0.58),  # white, black, grey
    (0.85, 0.20, 0.15),
    (0.95, 0.75, 0.10),
    (0.10, 0.45, 0.75),  # red, yellow, blue
    (0.15, 0.60, 0.45),
    (0.95, 0.45, 0.15),  # teal, orange
)
_METALS: tuple[RGB, ...] = ((0.10, 0.10, 0.11), (0.60, 0.61, 0.63), (0.80, 0.80, 0.80), (0.72, 0.58, 0.32))
_BRIGHT: tuple[RGB, ...] = (
    (0.95, 0.20, 0.20),
    (1.00, 0.80, 0.10),
    (0.15, 0.50, 0.95),
    (0.20, 0.75, 0.30),
    (0.95, 0.45, 0.70),
    (0.60, 0.30, 0.85),
    (1.00, 0.55, 0.10),
    (0.10, 0.80, 0.80),
)


def _jitter(rng: np.random.Generator, rgb: RGB, brightness: float = 0.08, tint: float = 0.03) -> RGB:
    """`rgb` scaled by a random brightness factor and per-channel factors 1 +- `tint`, clipped to [0, 1].

    Multiplicative, so hues stay recognisable (wood stays r > g > b).
    """
    c = np.asarray(rgb) * rng.uniform(1 - brightness, 1 + brightness) * (1 + rng.normal(0.0, tint, 3))
    return tuple(float(v) for v in np.clip(c, 0.0, 1.0))


def _scaled(rgb: RGB, factor: float) -> RGB:
    return tuple(float(v) for v in np.clip(np.asarray(rgb) * factor, 0.0, 1.0))


def _pick(rng: np.random.Generator, colors: tuple[RGB, ...], exclude: RGB | None = None, min_dist: float = 0.25) -> RGB:
    """A random entry of `colors`, at least `min_dist` (RGB Euclidean) from `exclude` when one qualifies."""
    pool = [c for c in colors if exclude is None or np.linalg.norm(np.subtract(c, exclude)) >= min_dist] or list(colors)
    return pool[int(rng.integers(len(pool)))]


@dataclass(frozen=True)
class Palette:
    """The named colors of one shape, RGB floats in [0, 1].

    base: main surface color (fabric, plastic, first stripe / check color);
    accent: second pattern color; dark: shadows, third stripe color, speckles;
    wood / wood_dark: light and dark wood (wood_grain); metal: painted frames.
    """

    base: RGB
    accent: RGB
    dark: RGB
    wood: RGB
    wood_dark: RGB
    metal: RGB

    def __post_init__(self):
        for name in ("base", "accent", "dark", "wood", "wood_dark", "metal"):
            c = getattr(self, name)
            if len(c) != 3 or not all(0.0 <= float(v) <= 1.0 for v in c):
                raise ValueError(f"palette color {name} must be 3 floats in [0, 1], got {c!r}")

    @classmethod
    def random(cls, rng: np.random.Generator, style: str) -> "Palette":
        """Plausible colors for `style` (one of STYLES), drawn from `rng`."""
        _check_style(style)
        wood = _jitter(rng, _pick(rng, _WOODS), tint=0.02)
        wood_dark = _scaled(wood, rng.uniform(0.5, 0.68))
        if style == "wooden":
            base = wood
            accent = _jitter(rng, _pick(rng, _WOODS, exclude=wood, min_dist=0.15), tint=0.02)
            metal = _jitter(rng, _METALS[0])
        elif style == "upholstered":
            base = _jitter(rng, _pick(rng, _FABRICS))
            accent = _jitter(rng, _pick(rng, _FABRICS + ((0.9, 0.88, 0.84),), exclude=base))
            metal = _jitter(rng, _pick(rng, _METALS), brightness=0.05, tint=0.01)
        elif style == "modern":
            base = _jitter(rng, _pick(rng, _MODERN), brightness=0.05, tint=0.02)
            accent = _jitter(rng, _pick(rng, _MODERN, exclude=base), brightness=0.05, tint=0.02)
            metal = (
                base
                if rng.random() < 0.4
                else _jitter(rng, _pick(rng, _METALS + _MODERN[:2]), brightness=0.05, tint=0.01)
            )
        else:  # kids
            base = _jitter(rng, _pick(rng, _BRIGHT), brightness=0.05, tint=0.02)
            accent = _jitter(
                rng, _pick(rng, _BRIGHT + ((0.97, 0.97, 0.95),), exclude=base, min_dist=0.4), brightness=0.05, tint=0.02
            )
            metal = base if rng.random() < 0.5 else accent
        dark = (
            _scaled(base, rng.uniform(0.3, 0.5))
            if np.mean(base) > 0.25
            else _scaled((0.5, 0.5, 0.5), rng.uniform(0.7, 1.1))
        )
        return cls(base, accent, dark, wood, wood_dark, metal)


# ----------------------------------------------------------------------------- periodic building blocks


def _frequencies(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer frequencies (cycles per image) of an rfft2 grid: fy (size, 1), fx (1, size//2+1)."""
    return np.fft.fftfreq(size, 1.0 / size)[:, None], np.fft.rfftfreq(size, 1.0 / size)[None, :]


def _filtered_noise(rng: np.random.Generator, size: int, amplitude: np.ndarray) -> np.ndarray:
    """White noise filtered by `amplitude` (rfft2 grid): (size, size) float, zero mean, unit std.

    Periodic on the torus by construction (a sum of integer-frequency sinusoids).
    """
    amplitude = amplitude.copy()
    amplitude[0, 0] = 0.0
    field = np.fft.irfft2(np.fft.rfft2(rng.standard_normal((size, size))) * amplitude, s=(size, size))
    return field / max(float(field.std()), 1e-12)


def _smooth_noise(rng: np.random.Generator, size: int, cycles_x: float, cycles_y: float) -> np.ndarray:
    """Gaussian-spectrum noise, (size, size) unit std; features ~size/cycles px wide along each axis."""
    fy, fx = _frequencies(size)
    return _filtered_noise(rng, size, np.exp(-0.5 * ((fx / cycles_x) ** 2 + (fy / cycles_y) ** 2)))


def _fractal_noise(rng: np.random.Generator, size: int, lowest: float = 1.0, slope: float = 1.0) -> np.ndarray:
    """1/f^slope noise from `lowest` cycles per image up to Nyquist, (size, size) unit std.

    slope 1 gives equal energy per octave, i.e. detail at every scale.
    """
    fy, fx = _frequencies(size)
    f = np.hypot(fx, fy)
    return _filtered_noise(rng, size, np.where(f >= lowest, np.maximum(f, 1.0) ** -slope, 0.0))


def _lerp(a: RGB, b: RGB, t: np.ndarray) -> np.ndarray:
    """Per-pixel blend (..., 3) of colors a (t=0) and b (t=1)."""
    t = np.asarray(t)[..., None]
    return np.asarray(a) * (1.0 - t) + np.asarray(b) * t


_LUMA = np.array([0.2126, 0.7152, 0.0722])


def _luma(rgb) -> float:
    return float(np.asarray(rgb) @ _LUMA)


def _contrasting(a: RGB, b: RGB, min_dist: float = 0.2, min_luma: float = 0.08) -> RGB:
    """`b`, adjusted so that it stays visible next to `a`: at least `min_dist` apart
    (RGB Euclidean) and `min_luma` apart in luminance (patterns survive shading)."""
    a_, b_ = np.asarray(a, float), np.asarray(b, float)
    if np.linalg.norm(a_ - b_) < min_dist:
        b_ = 0.45 * a_ if _luma(a_) > 0.5 else 0.55 + 0.45 * a_
    la, lb = _luma(a_), _luma(b_)
    if abs(la - lb) < min_luma:
        if la >= 0.5:  # darken b (luminance is linear in the channels)
            b_ = b_ * max(0.0, la - min_luma) / max(lb, 1e-6)
        else:  # lighten b toward white
            b_ = 1.0 - (1.0 - b_) * (1.0 - la - min_luma) / max(1.0 - lb, 1e-6)
    return tuple(float(v) for v in np.clip(b_, 0.0, 1.0))


def _band_index(size: int, repeats: int, edges: np.ndarray, shift: float) -> np.ndarray:
    """(size,) band number of each pixel for `repeats` periods per image, bands split at `edges`
    (increasing, in (0, 1)) of a period; `shift` (periods) moves the pattern."""
    u = ((np.arange(size) + 0.5) * repeats / size + shift) % 1.0
    return np.searchsorted(edges, u, side="right")


# ----------------------------------------------------------------------------- materials


def wood_grain(rng: np.random.Generator, palette: Palette, size: int = 256) -> np.ndarray:
    """Wood with the grain along the vertical axis (rows run along the board).

    Ring bands across the columns (an integer number per image width) are
    displaced by low-frequency noise; fine fibres are vertical streaks. Colors
    palette.wood (light) to palette.wood_dark. Returns (size, size, 4) uint8 RGBA.
    """
    rings = int(rng.integers(4, 11))
    x = np.arange(size)[None, :] / size
    # Rings drift slowly along the board (about one wave per image) and a little across it.
    warp = rng.uniform(0.1, 0.25) * _smooth_noise(rng, size, cycles_x=2.5, cycles_y=0.8)
    phase = rings * x + warp + rng.random()
    late = (0.5 - 0.5 * np.cos(2 * np.pi * phase)) ** rng.uniform(1.5, 3.0)  # darker latewood bands
    fibres = _smooth_noise(rng, size, cycles_x=size / 3.0, cycles_y=rng.uniform(3.0, 6.0))
    streaks = _smooth_noise(rng, size, cycles_x=size / 12.0, cycles_y=1.5)
    t = np.clip(0.75 * late + 0.06 * fibres + 0.06 * streaks + 0.08, 0.0, 1.0)
    rgb = _lerp(palette.wood, palette.wood_dark, t)
    return to_rgba(rgb)


def fabric_weave(rng: np.random.Generator, palette: Palette, size: int = 256) -> np.ndarray:
    """A plain or 2/2 twill weave of round threads, a few pixels per thread.

    Warp threads run vertically (one per column band), weft horizontally; the
    thread count per image is a multiple of 4 so both weaves tile. Warp in
    palette.base, weft tinted slightly toward palette.accent, per-thread color
    jitter. Returns (size, size, 4) uint8 RGBA.
    """
    per_thread = rng.uniform(4.0, 8.0)
    threads = max(4, 4 * round(size / per_thread / 4))
    twill = rng.random() < 0.4
    # Half-thread shift: the image seam falls in the middle of a thread, like any interior column.
    u = (np.arange(size) + 0.5) * threads / size + 0.5
    i, fu = np.floor(u).astype(int) % threads, u % 1.0
    warp_on_top = ((i[None, :] + i[:, None]) % 4 < 2) if twill else ((i[None, :] + i[:, None]) % 2 == 0)
    across = np.sin(np.pi * fu) ** 0.6  # round thread cross-section
    along = 0.8 + 0.2 * np.sin(np.pi * fu)  # a thread bulges where it crosses over
    warp_shade = across[None, :] * along[:, None]
    weft_shade = across[:, None] * along[None, :]
    shade = np.where(warp_on_top, warp_shade, weft_shade)
    warp_color = np.asarray(palette.base) * (1 + rng.normal(0, 0.04, (threads, 1)))
    weft_color = _lerp(palette.base, palette.accent, 0.15) * (1 + rng.normal(0, 0.04, (threads, 1)))
    color = np.where(warp_on_top[..., None], warp_color[i][None, :, :], weft_color[i][:, None, :])
    fuzz = 0.03 * _smooth_noise(rng, size, size / 4.0, size / 4.0)
    rgb = color * (0.55 + 0.45 * shade + fuzz)[..., None]
    return to_rgba(rgb)


def painted_metal(rng: np.random.Generator, palette: Palette, size: int = 256) -> np.ndarray:
    """Nearly uniform palette.metal with fine grain and faint brushed streaks.

    Streaks run horizontally (long along rows). Variations are additive
    (about 1.5% of full scale) so black paint varies too. Returns
    (size, size, 4) uint8 RGBA.
    """
    streaks = _smooth_noise(rng, size, cycles_x=rng.uniform(1.0, 3.0), cycles_y=size / 3.0)
    unevenness = _smooth_noise(rng, size, 2.0, 2.0)
    grain = rng.standard_normal((size, size))
    v = 0.008 * streaks + 0.006 * unevenness + 0.006 * grain
    return to_rgba(np.asarray(palette.metal) + v[..., None])


def stripes(rng: np.random.Generator, palette: Palette, size: int = 256) -> np.ndarray:
    """Two or three flat color bands (base, accent[, dark]) of random widths,
    repeated an integer number of times, horizontal or vertical; exactly as
    many distinct colors as bands. Returns (size, size, 4) uint8 RGBA.
    """
    colors = [palette.base, _contrasting(palette.base, palette.accent)]
    if rng.random() < 0.4:
        colors.append(_contrasting(palette.base, palette.dark))
    repeats = int(rng.integers(1, max(2, min(9, size // (6 * len(colors))) + 1)))
    widths = rng.dirichlet(np.full(len(colors), 2.0)) * 0.7 + 0.3 / len(colors)  # every band >= 10% of a period
    edges = np.cumsum(widths)[:-1]
    # The seam sits strictly inside band 0, away from any band edge.
    shift = rng.uniform(0.25, 0.75) * widths[0]
    band = _band_index(size, repeats, edges, shift)
    line = to_rgba(np.asarray(colors)[band][None, :, :])[0]  # (size, 4)
    vertical = rng.random() < 0.5
    return np.ascontiguousarray(np.broadcast_to(line[None, :, :] if vertical else line[:, None, :], (size, size, 4)))


def checks(rng: np.random.Generator, palette: Palette, size: int = 256) -> np.ndarray:
    """A checkerboard of palette.base and palette.accent.

    The cell count per side is even (so the parity tiles) and divides `size`
    where possible (equal cells); cells are 8 to size/4 px (at least 4 cells). Returns
    (size, size, 4) uint8 RGBA.
    """
    counts = [n for n in range(4, size // 8 + 1, 2) if size % n == 0] or list(range(4, max(5, size // 8 + 1), 2))
    cells = int(counts[int(rng.integers(len(counts)))])
    cell = size / cells
    # Random offsets of at least a pixel keep the seam off cell edges.
    offset_x, offset_y = rng.uniform(1.0, max(1.0, cell - 1.0), 2)
    col = np.floor((np.arange(size) + offset_x) / cell).astype(int)
    row = np.floor((np.arange(size) + offset_y) / cell).astype(int)
    parity = (row[:, None] + col[None, :]) % 2
    a, b = (palette.base, palette.accent) if rng.random() < 0.5 else (palette.accent, palette.base)
    colors = np.asarray([a, _contrasting(a, b)])
    return to_rgba(colors[parity])


def noise(rng: np.random.Generator, palette: Palette, size: int = 256) -> np.ndarray:
    """Fractal (1/f, every octave) noise blending palette.base into palette.accent,
    with sparse palette.dark speckles: stone / speckled plastic. Returns
    (size, size, 4) uint8 RGBA.
    """
    field = _fractal_noise(rng, size, lowest=1.0, slope=rng.uniform(0.9, 1.1))
    t = np.clip(0.5 + rng.uniform(0.15, 0.25) * field, 0.0, 1.0)
    rgb = _lerp(palette.base, _contrasting(palette.base, palette.accent, 0.15), t)
    speckle = _smooth_noise(rng, size, size / 6.0, size / 6.0) > rng.uniform(2.3, 3.0)
    rgb[speckle] = 0.5 * rgb[speckle] + 0.5 * np.asarray(palette.dark)
    return to_rgba(rgb)


MaterialFn = Callable[[np.random.Generator, Palette, int], np.ndarray]

MATERIALS: dict[str, MaterialFn] = {
    "wood_grain": wood_grain,
    "fabric_weave": fabric_weave,
    "painted_metal": painted_metal,
    "stripes": stripes,
    "checks": checks,
    "noise": noise,
}


def make_texture(kind: str, rng: np.random.Generator, palette: Palette, size: int = 256) -> np.ndarray:
    """The texture of material `kind` (a MATERIALS key): (size, size, 4) uint8 RGBA, size >= 16."""
    if kind not in MATERIALS:
        raise ValueError(f"unknown material kind {kind!r}; expected one of: {', '.join(MATERIALS)}")
    if size < 16:
        raise ValueError(f"texture size must be at least 16 pixels, got {size}")
    return MATERIALS[kind](rng, palette, int(size))


# ----------------------------------------------------------------------------- material choice

_FABRIC_BACK = (("fabric_weave", 0.7), ("checks", 0.15), ("stripes", 0.15))
_MODERN_BACK = (("noise", 0.45), ("painted_metal", 0.45), ("wood_grain", 0.1))
_KIDS_BACK = (("stripes", 0.35), ("checks", 0.35), ("painted_metal", 0.3))
_METAL_LEG = (("painted_metal", 0.9), ("wood_grain", 0.1))
_KIDS_LEG = (("painted_metal", 0.8), ("stripes", 0.2))

# MATERIAL_TABLE[style][role] = ((kind, probability), ...); each row sums to 1.
MATERIAL_TABLE: dict[str, dict[str, tuple[tuple[str, float], ...]]] = {
    "wooden": {role: (("wood_grain", 1.0),) for role in ROLES},
    "upholstered": {
        "back": _FABRIC_BACK,
        "seat": _FABRIC_BACK,
        "arm": (("wood_grain", 0.5), ("fabric_weave", 0.3), ("painted_metal", 0.2)),
        "leg": (("wood_grain", 0.6), ("painted_metal", 0.4)),
        "surface": (("wood_grain", 0.8), ("noise", 0.2)),
        "table_leg": (("wood_grain", 0.6), ("painted_metal", 0.4)),
    },
    "modern": {
        "back": _MODERN_BACK,
        "seat": _MODERN_BACK,
        "arm": (("painted_metal", 0.8), ("noise", 0.2)),
        "leg": _METAL_LEG,
        "surface": (("noise", 0.4), ("painted_metal", 0.3), ("wood_grain", 0.3)),
        "table_leg": _METAL_LEG,
    },
    "kids": {
        "back": _KIDS_BACK,
        "seat": _KIDS_BACK,
        "arm": (("painted_metal", 0.5), ("stripes", 0.25), ("checks", 0.25)),
        "leg": _KIDS_LEG,
        "surface": (("painted_metal", 0.4), ("checks", 0.35), ("stripes", 0.25)),
        "table_leg": _KIDS_LEG,
    },
}


def _check_style(style: str) -> None:
    if style not in STYLES:
        raise ValueError(f"unknown style {style!r}; expected one of: {', '.join(STYLES)}")


def choose_material(part_role: str, style: str, rng: np.random.Generator) -> str:
    """The material kind (a MATERIALS key) for a part role in a style, drawn from MATERIAL_TABLE:

    ============  =========================  ====================================  ===============================
    style         back, seat                 arm                                   leg, table_leg
    ============  =========================  ====================================  ===============================
    wooden        wood_grain 1               wood_grain 1                          wood_grain 1
    upholstered   fabric_weave .7,           wood_grain .5, fabric_weave .3,       wood_grain .6, painted_metal .4
                  checks .15, stripes .15    painted_metal .2
    modern        noise .45, painted_metal   painted_metal .8, noise .2            painted_metal .9, wood_grain .1
                  .45, wood_grain .1
    kids          stripes .35, checks .35,   painted_metal .5, stripes .25,        painted_metal .8, stripes .2
                  painted_metal .3           checks .25
    ============  =========================  ====================================  ===============================

    surface (table top): wooden wood_grain 1; upholstered wood_grain .8, noise .2;
    modern noise .4, painted_metal .3, wood_grain .3; kids painted_metal .4, checks .35, stripes .25.
    """
    _check_style(style)
    if part_role not in ROLES:
        raise ValueError(f"unknown part role {part_role!r}; expected one of: {', '.join(ROLES)}")
    kinds, probabilities = zip(*MATERIAL_TABLE[style][part_role])
    return kinds[int(rng.choice(len(kinds), p=probabilities))]


def random_style(rng: np.random.Generator, category: str) -> str:
    """A style for a shape of `category` ("chair": all STYLES; "table": wooden, modern, kids),
    drawn with STYLE_PROBABILITIES."""
    if category not in STYLE_PROBABILITIES:
        raise ValueError(
            f"no furniture styles for category {category!r}; expected one of: {', '.join(STYLE_PROBABILITIES)}"
        )
    styles, probabilities = zip(*STYLE_PROBABILITIES[category].items())
    return styles[int(rng.choice(len(styles), p=probabilities))]


# ----------------------------------------------------------------------------- whole shapes


@dataclass(frozen=True)
class ShapeTextures:
    """The textures of one shape: its style and palette, and per part name the
    material kind and the (size, size, 4) uint8 RGBA image (read-only; parts
    with the same role share one array)."""

    style: str
    palette: Palette
    materials: dict[str, str]
    images: dict[str, np.ndarray]


def _seed_words(seed: int | tuple[int, ...]) -> list[int]:
    words = [int(s) for s in (seed if isinstance(seed, (tuple, list)) else (seed,))]
    if not words or any(w < 0 for w in words):
        raise ValueError(f"seed must be a non-negative int or a non-empty tuple of them, got {seed!r}")
    return words


def shape_textures(roles: dict[str, str], category: str, seed: int | tuple[int, ...], size: int = 256) -> ShapeTextures:
    """Textures for the parts of one shape, deterministic for `seed`.

    roles: {part name: role (one of ROLES)}; category: "chair" or "table";
    seed: non-negative int or tuple of them; size: texture side in pixels.
    One style and one palette for the whole shape; one material and one image
    per distinct role, shared by all parts with that role (the four legs look
    alike). Each role's draws come from its own stream (seed, role name), so a
    role's texture does not depend on which other roles are present.
    """
    words = _seed_words(seed)
    shape_rng = np.random.default_rng(words + [0])
    style = random_style(shape_rng, category)
    palette = Palette.random(shape_rng, style)
    by_role: dict[str, tuple[str, np.ndarray]] = {}
    for role in sorted(set(roles.values())):
        role_rng = np.random.default_rng(words + [1, zlib.crc32(role.encode())])
        kind = choose_material(role, style, role_rng)
        image = make_texture(kind, role_rng, palette, size)
        image.flags.writeable = False
        by_role[role] = (kind, image)
    return ShapeTextures(
        style=style,
        palette=palette,
        materials={part: by_role[role][0] for part, role in roles.items()},
        images={part: by_role[role][1] for part, role in roles.items()},
    )
