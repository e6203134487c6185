"""Procedural textured cars: a lofted body, four wheels and two mirrors, deterministic per (seed, index).

The body is a unit cube whose surface grid is mapped onto a car: the side silhouette (a smooth profile of
bonnet, windshield, roof, rear glass and boot heights along z) is extruded across the width, narrowed above
the belt line (the greenhouse), rounded at the edges and raised over shallow wheel arches. Each of the six
cube faces owns a rectangle of the body texture, and the texture is painted by evaluating the same mapping at
every texel, so windows, lights, grille, plates, stripes and two-tone paint land exactly where the geometry
puts them. Wheels are closed cylinders along x (tread on the round side, tyre wall and rim pattern painted
on the caps); mirrors are rounded boxes on a stalk near the base of the A-pillar.

Silhouettes (the shape's style): sedan, hatchback, suv, van, coupe. Frame: y up, +z front, ground at y = 0,
metres, left = -x.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from tmnet_jax.data.procedural import uv_primitives as U
from tmnet_jax.data.procedural.meshing import RGB, grid_faces, to_rgba
from tmnet_jax.data.procedural.shape import ProceduralShape

STYLES: tuple[str, ...] = ("sedan", "hatchback", "suv", "van", "coupe")
RIM_PATTERNS: tuple[str, ...] = ("spokes", "split", "holes", "mesh", "steel")

_PAINTS: tuple[RGB, ...] = (
    (0.92, 0.92, 0.90),  # white
    (0.06, 0.06, 0.07),  # black
    (0.62, 0.63, 0.65),  # silver
    (0.33, 0.34, 0.36),  # graphite
    (0.72, 0.08, 0.08),  # red
    (0.10, 0.22, 0.55),  # blue
    (0.07, 0.10, 0.25),  # navy
    (0.12, 0.35, 0.20),  # green
    (0.95, 0.75, 0.08),  # yellow
    (0.92, 0.42, 0.08),  # orange
    (0.45, 0.32, 0.20),  # brown
    (0.78, 0.72, 0.58),  # beige
    (0.20, 0.55, 0.70),  # teal
)
_TRIM = np.array([0.07, 0.07, 0.08])
_GLASS = np.array([0.12, 0.16, 0.22])
_RUBBER = np.array([0.09, 0.09, 0.10])

# Cube faces in order (-x, +x, -y, +y, -z, +z); a face's grid runs over the two other axes in increasing order.
_FACES = tuple((axis, sign) for axis in range(3) for sign in (-1.0, 1.0))
# Where each face lies in a part's texture: (u0, u1, v0, v1), and whether the face's second axis runs along u.
_BODY_LAYOUT = (
    ((0.0, 1.0, 0.5, 0.75), True),  # left side: u along z
    ((0.0, 1.0, 0.75, 1.0), True),  # right side
    ((2 / 3, 1.0, 0.0, 0.25), True),  # bottom
    ((0.0, 1.0, 0.25, 0.5), True),  # top: bonnet, windshield, roof, rear glass, boot
    ((0.0, 1 / 3, 0.0, 0.25), False),  # back: u along x
    ((1 / 3, 2 / 3, 0.0, 0.25), False),  # front
)
_MIRROR_LAYOUT = tuple((((f % 3) / 3, (f % 3 + 1) / 3, 0.5 * (f // 3), 0.5 * (f // 3 + 1)), False) for f in range(6))
_SHOULDER = 0.15  # the tyre shoulder's radius / the wheel's width
_MARGIN_PX = 2  # texels between a face's rectangle and its neighbour's, so bilinear lookups never mix faces


@dataclass(frozen=True)
class CarParams:
    """Proportions and paint of one car (metres; z positions along the car, +z front; colours RGB in [0, 1]).

    The side profile runs through (z, height) knots from the back: (-length/2, tail_height),
    (z_rear_glass, deck_height), (z_roof_back, roof_height), (z_roof_front, roof_height),
    (z_windshield, bonnet_height), (length/2, nose_height). Above belt_height the body narrows by `tumblehome`
    (each side) at the roof. `roundness` is the superellipse exponent of the cross-section (large = boxy).
    """

    style: str
    length: float
    width: float
    ride_height: float
    nose_height: float
    bonnet_height: float
    belt_height: float
    roof_height: float
    deck_height: float
    tail_height: float
    z_windshield: float
    z_roof_front: float
    z_roof_back: float
    z_rear_glass: float
    tumblehome: float
    roundness: float
    plan_roundness: float
    wheel_radius: float
    wheel_width: float
    front_axle: float
    back_axle: float
    arch_depth: float
    rim_pattern: str
    rim_fraction: float  # rim radius / tyre radius
    spokes: int
    paint: RGB
    metallic: bool
    two_tone: str  # "none", "roof" or "lower"
    second_colour: RGB
    stripes: str  # "none", "racing" or "side"
    stripe_colour: RGB
    rim_colour: RGB
    black_mirrors: bool
    plate_colour: RGB


# ----------------------------------------------------------------------------- parameters


def _car_params(rng: np.random.Generator, style: str) -> CarParams:
    u = rng.uniform
    length = {
        "sedan": u(4.4, 4.9),
        "hatchback": u(3.8, 4.3),
        "suv": u(4.4, 4.9),
        "van": u(4.6, 5.1),
        "coupe": u(4.2, 4.6),
    }[style]
    width = {"suv": u(1.85, 1.95), "van": u(1.9, 2.0)}.get(style, u(1.72, 1.85))
    ride = {"suv": u(0.22, 0.28), "van": u(0.18, 0.22), "coupe": u(0.11, 0.14)}.get(style, u(0.13, 0.17))
    radius = {"suv": u(0.36, 0.41), "van": u(0.33, 0.37), "coupe": u(0.31, 0.34)}.get(style, u(0.30, 0.34))
    roof = {
        "sedan": u(1.40, 1.48),
        "hatchback": u(1.42, 1.52),
        "suv": u(1.65, 1.80),
        "van": u(1.90, 2.05),
        "coupe": u(1.24, 1.34),
    }[style]
    belt = ride + {"suv": u(0.72, 0.80), "van": u(0.72, 0.80), "coupe": u(0.60, 0.66)}.get(style, u(0.64, 0.72))
    half = 0.5 * length
    bonnet_len = {"van": u(0.10, 0.16), "coupe": u(0.30, 0.36), "suv": u(0.20, 0.25)}.get(style, u(0.22, 0.28))
    z_ws = half - bonnet_len * length
    screen = {"van": u(0.55, 0.75), "coupe": u(0.85, 1.0), "suv": u(0.6, 0.75)}.get(style, u(0.7, 0.85))
    z_rf = z_ws - screen
    if style == "sedan":
        z_rg = -half + u(0.16, 0.22) * length
        z_rb = z_rg + u(0.45, 0.6)
        deck, tail = belt + u(0.02, 0.08), belt + u(0.0, 0.04)
    elif style == "coupe":
        z_rg = -half + u(0.08, 0.12) * length
        z_rb = z_rg + u(0.9, 1.2)
        deck, tail = belt + u(0.04, 0.08), belt + u(0.0, 0.03)
    elif style == "hatchback":
        z_rg = -half + u(0.04, 0.08)
        z_rb = z_rg + u(0.30, 0.45)
        deck, tail = belt + u(0.10, 0.18), belt + u(0.05, 0.10)
    else:  # suv, van: a near-vertical tailgate, the rear glass on the back face
        z_rg = -half + u(0.03, 0.06)
        z_rb = z_rg + u(0.12, 0.2)
        deck, tail = roof - u(0.05, 0.1), roof - u(0.14, 0.2)
    front_overhang = u(0.75, 0.95) if style != "van" else u(0.65, 0.8)
    back_overhang = u(0.65, 0.95)
    pattern = str(rng.choice(RIM_PATTERNS))
    paint = tuple(float(c) for c in np.clip(np.asarray(_PAINTS[rng.integers(len(_PAINTS))]) * u(0.9, 1.08), 0, 1))
    second = _contrast(rng, paint)
    return CarParams(
        style=style,
        length=length,
        width=width,
        ride_height=ride,
        nose_height=belt - u(0.08, 0.16),
        bonnet_height=belt + u(0.0, 0.05),
        belt_height=belt,
        roof_height=roof,
        deck_height=deck,
        tail_height=tail,
        z_windshield=z_ws,
        z_roof_front=z_rf,
        z_roof_back=min(z_rb, z_rf - 0.4),
        z_rear_glass=z_rg,
        tumblehome=u(0.08, 0.16) if style not in ("van",) else u(0.04, 0.08),
        roundness=float(rng.choice([u(3.0, 4.5), u(6.0, 10.0)])),
        plan_roundness=u(5.0, 9.0),
        wheel_radius=radius,
        wheel_width=u(0.19, 0.26),
        front_axle=half - front_overhang,
        back_axle=-half + back_overhang,
        arch_depth=u(0.25, 0.55),
        rim_pattern=pattern,
        rim_fraction={"steel": 0.62, "mesh": 0.70}.get(pattern, u(0.62, 0.74)),
        spokes=int(rng.integers(5, 11)) if pattern != "steel" else int(rng.integers(4, 9)),
        paint=paint,
        metallic=bool(rng.random() < 0.5),
        two_tone=str(rng.choice(["none", "roof", "lower"], p=[0.55, 0.3, 0.15])),
        second_colour=second,
        stripes=str(rng.choice(["none", "racing", "side"], p=[0.6, 0.2, 0.2])),
        stripe_colour=_contrast(rng, paint),
        rim_colour=tuple(
            float(c) for c in [(0.72, 0.73, 0.75), (0.45, 0.46, 0.48), (0.10, 0.10, 0.11), second][rng.integers(4)]
        ),
        black_mirrors=bool(rng.random() < 0.35),
        plate_colour=(0.95, 0.95, 0.93) if rng.random() < 0.7 else (0.96, 0.82, 0.15),
    )


def _contrast(rng: np.random.Generator, paint: RGB) -> RGB:
    """A colour far from `paint` (white, black or another paint colour)."""
    pool = [c for c in _PAINTS if np.linalg.norm(np.subtract(c, paint)) > 0.45]
    return tuple(float(v) for v in pool[rng.integers(len(pool))])


# ----------------------------------------------------------------------------- the cube-surface machinery


def _face_points(face: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit-cube points (..., 3) of face `face` at parameters s, t in [-1, 1] along its two other axes."""
    axis, sign = _FACES[face]
    a1, a2 = [k for k in range(3) if k != axis]
    p = np.zeros(s.shape + (3,))
    p[..., axis], p[..., a1], p[..., a2] = sign, s, t
    return p


def _uv_rect(layout, face: int, size: int) -> tuple[float, float, float, float]:
    (u0, u1, v0, v1), _ = layout[face]
    m = _MARGIN_PX / size
    return u0 + m, u1 - m, v0 + m, v1 - m


def _cube_mesh(counts, mapping: Callable[[np.ndarray], np.ndarray], layout, size: int) -> U.MeshUV:
    """The surface of the unit cube [-1, 1]^3 with `counts` grid points per axis, mapped to the world by
    `mapping` ((N, 3) -> (N, 3), orientation-preserving); uv after `layout`."""
    vertices, faces, uvs, offset = [], [], [], 0
    for face, (axis, sign) in enumerate(_FACES):
        a1, a2 = [k for k in range(3) if k != axis]
        s, t = np.meshgrid(np.linspace(-1, 1, counts[a1]), np.linspace(-1, 1, counts[a2]))
        vertices.append(mapping(_face_points(face, s, t).reshape(-1, 3)))
        outward = np.cross(np.eye(3)[a1], np.eye(3)[a2])[axis] * sign > 0
        faces.append(grid_faces(counts[a2], counts[a1], offset, flip=not outward))
        u0, u1, v0, v1 = _uv_rect(layout, face, size)
        along_u, along_v = (t, s) if layout[face][1] else (s, t)
        uvs.append(
            np.stack([u0 + (along_u.ravel() + 1) / 2 * (u1 - u0), v0 + (along_v.ravel() + 1) / 2 * (v1 - v0)], 1)
        )
        offset += s.size
    return np.concatenate(vertices), np.concatenate(faces), np.concatenate(uvs)


def _paint_cube(mapping, layout, paint: Callable, size: int) -> np.ndarray:
    """A (size, size, 4) uint8 texture for a `_cube_mesh`: paint(face, s, t, world (..., 3)) -> RGB (..., 3)
    evaluated at every texel, texels in the margins repeating their face's edge."""
    image = np.zeros((size, size, 3))
    centers = (np.arange(size) + 0.5) / size
    for face in range(6):
        (u0, u1, v0, v1), swap = layout[face]
        cols = np.arange(int(round(u0 * size)), int(round(u1 * size)))
        rows = np.arange(int(round((1 - v1) * size)), int(round((1 - v0) * size)))
        uu, vv = np.meshgrid(centers[cols], 1.0 - centers[rows])
        r0, r1, q0, q1 = _uv_rect(layout, face, size)
        pu = np.clip(2 * (uu - r0) / (r1 - r0) - 1, -1, 1)
        pv = np.clip(2 * (vv - q0) / (q1 - q0) - 1, -1, 1)
        s, t = (pv, pu) if swap else (pu, pv)
        world = mapping(_face_points(face, s, t).reshape(-1, 3)).reshape(s.shape + (3,))
        image[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1] = paint(face, s, t, world)
    return to_rgba(image)


def _round_square(a: np.ndarray, b: np.ndarray, exponent: float) -> tuple[np.ndarray, np.ndarray]:
    """Map the square [-1, 1]^2 onto the superellipse |a|^n + |b|^n <= 1, radially (a homeomorphism)."""
    inf = np.maximum(np.abs(a), np.abs(b))
    norm = (np.abs(a) ** exponent + np.abs(b) ** exponent) ** (1.0 / exponent)
    scale = np.where(norm > 0, inf / np.maximum(norm, 1e-12), 1.0)
    return a * scale, b * scale


def _smooth_profile(z: np.ndarray, knots_z: np.ndarray, knots_y: np.ndarray) -> np.ndarray:
    """Heights through (knots_z increasing, knots_y) with a smoothstep between knots (flat at each knot)."""
    k = np.clip(np.searchsorted(knots_z, z, side="right") - 1, 0, len(knots_z) - 2)
    t = np.clip((z - knots_z[k]) / (knots_z[k + 1] - knots_z[k]), 0.0, 1.0)
    return knots_y[k] + (knots_y[k + 1] - knots_y[k]) * t * t * (3 - 2 * t)


# ----------------------------------------------------------------------------- the body


class _Body:
    """The body's cube-to-world mapping and its paint."""

    def __init__(self, p: CarParams, rng: np.random.Generator):
        self.p = p
        half = 0.5 * p.length
        self.knots_z = np.array([-half, p.z_rear_glass, p.z_roof_back, p.z_roof_front, p.z_windshield, half])
        self.knots_y = np.array(
            [p.tail_height, p.deck_height, p.roof_height, p.roof_height, p.bonnet_height, p.nose_height]
        )
        self.axles = (p.front_axle, p.back_axle)
        cabin = np.linspace(p.z_rear_glass if p.style in ("suv", "van") else p.z_roof_back, p.z_roof_front, 4)
        self.b_pillar = float(cabin[2] if p.style in ("suv", "van") else 0.5 * (p.z_roof_back + p.z_roof_front))
        self.d_pillar = float(cabin[1]) if p.style in ("suv", "van") else None
        self.doors = [p.z_windshield - 0.05, self.b_pillar - 0.02] + (
            [p.z_roof_back + 0.05] if p.style != "coupe" else []
        )
        self.sparkle = rng.normal(0.0, 1.0, (64, 64)) if p.metallic else None
        self.plate_marks = rng.random((2, 7)) < 0.6

    def top(self, z: np.ndarray) -> np.ndarray:
        return _smooth_profile(z, self.knots_z, self.knots_y)

    def bottom(self, z: np.ndarray) -> np.ndarray:
        p = self.p
        y = np.full_like(z, p.ride_height)
        span = p.wheel_radius + 0.06
        for za in self.axles:
            s = np.clip((z - za) / span, -1, 1)
            arch = p.ride_height + (p.wheel_radius * (1 + p.arch_depth) - p.ride_height) * np.sqrt(1 - s * s)
            y = np.maximum(y, arch)
        return y

    def half_width(self, y: np.ndarray) -> np.ndarray:
        p = self.p
        rise = np.clip((y - p.belt_height) / (p.roof_height - p.belt_height), 0.0, 1.0)
        return 0.5 * p.width - p.tumblehome * rise**1.5

    def __call__(self, q: np.ndarray) -> np.ndarray:
        p = self.p
        px, py = _round_square(q[:, 0], q[:, 1], p.roundness)
        px, pz = _round_square(px, q[:, 2], p.plan_roundness)
        z = 0.5 * p.length * pz
        lo, hi = self.bottom(z), self.top(z)
        y = lo + 0.5 * (py + 1) * (hi - lo)
        return np.stack([px * self.half_width(y), y, z], 1)

    # paint -------------------------------------------------------------------

    def paint(self, face: int, s: np.ndarray, t: np.ndarray, w: np.ndarray) -> np.ndarray:
        p = self.p
        x, y, z = w[..., 0], w[..., 1], w[..., 2]
        out = self._paintwork(x, y, z)
        axis = _FACES[face][0]
        if axis == 0:  # sides: s along y, t along z
            self._side(out, s, y, z)
        elif axis == 1 and face == 3:  # top: s along x, t along z
            self._top(out, s, y, z)
        elif axis == 1:
            out[:] = _TRIM * 0.8
        else:  # back / front: s along x, t along y
            self._end(out, face == 5, s, x, y)
        # bumpers: dark plastic along the bottom of every face
        low = (y < p.ride_height + 0.07) & (axis != 1)
        out[low] = _TRIM * 1.6
        return np.clip(out, 0, 1)

    def _paintwork(self, x, y, z) -> np.ndarray:
        p = self.p
        out = np.broadcast_to(np.asarray(p.paint, float), x.shape + (3,)).copy()
        if p.two_tone == "roof":
            out[y > p.belt_height + 0.04] = p.second_colour
        elif p.two_tone == "lower":
            out[y < p.ride_height + 0.28] = p.second_colour
        if p.metallic:
            # a gentle top-lit gradient plus fine flake, so metallic reads differently from solid paint
            shade = 0.85 + 0.25 * np.clip((y - p.ride_height) / (p.roof_height - p.ride_height), 0, 1)
            ix = (np.abs(z) * 60).astype(int) % 64
            iy = (np.abs(y + x) * 60).astype(int) % 64
            out *= (shade + 0.04 * self.sparkle[ix, iy])[..., None]
        return out

    def _glass(self, out, mask, y) -> None:
        p = self.p
        rise = np.clip((y - p.belt_height) / (p.roof_height - p.belt_height), 0, 1)
        out[mask] = (_GLASS + 0.10 * rise[..., None])[mask]

    def _side(self, out, s, y, z) -> None:
        p = self.p
        r = p.wheel_radius
        for za in self.axles:  # the dark wheel well around each wheel
            well = (z - za) ** 2 + (y - r) ** 2 < (r + 0.05) ** 2
            out[well] = _TRIM * 0.5
        if p.stripes == "side":
            band = np.abs(y - (p.belt_height - 0.18)) < 0.035
            out[band & (y > self.bottom(z) + 0.1)] = p.stripe_colour
        body = (y > self.bottom(z) + 0.12) & (y < p.belt_height)
        for zd in self.doors:  # door seams and handles
            out[body & (np.abs(z - zd) < 0.008)] = np.asarray(p.paint) * 0.35
            handle = (np.abs(z - (zd - 0.22)) < 0.07) & (np.abs(y - (p.belt_height - 0.09)) < 0.018)
            out[handle & (zd - 0.22 > p.z_rear_glass)] = np.asarray(p.paint) * 0.6 + 0.15
        out[np.abs(y - p.belt_height) < 0.012] = _TRIM  # belt moulding
        # the side windows: above the belt, below the roof edge, pillars left standing
        glass = (y > p.belt_height + 0.03) & (s < 0.93) & (y < self.top(z) - 0.06)
        glass &= z > p.z_rear_glass + (0.12 if p.style in ("suv", "van") else 0.3)
        glass &= np.abs(z - self.b_pillar) > 0.05
        if self.d_pillar is not None:
            glass &= np.abs(z - self.d_pillar) > 0.06
        frame = (y > p.belt_height) & (y < self.top(z) - 0.03) & (z > p.z_rear_glass) & (z < p.z_windshield)
        frame &= s < 0.98
        out[frame & ~glass] = p.second_colour if p.two_tone == "roof" else _TRIM
        self._glass(out, glass, y)
        # side indicator behind the front wheel arch
        lamp = (np.abs(z - (p.front_axle + p.wheel_radius + 0.2)) < 0.04) & (np.abs(y - (p.belt_height - 0.12)) < 0.015)
        out[lamp] = (0.95, 0.55, 0.1)

    def _top(self, out, s, y, z) -> None:
        p = self.p
        if p.stripes == "racing":
            band = (np.abs(s) > 0.06) & (np.abs(s) < 0.2)
            out[band] = p.stripe_colour
        inside = np.abs(s) < 0.86
        windshield = inside & (z < p.z_windshield - 0.06) & (z > p.z_roof_front + 0.04)
        rear = inside & (z > p.z_rear_glass + 0.05) & (z < p.z_roof_back - 0.04) & (p.style not in ("suv", "van"))
        self._glass(out, windshield | rear, y)
        wiper = (np.abs(z - (p.z_windshield - 0.09)) < 0.008) & (np.abs(s) < 0.7)
        out[wiper] = _TRIM
        # bonnet shut line
        out[(np.abs(z - p.z_windshield) < 0.008) & inside] = np.asarray(p.paint) * 0.35

    def _end(self, out, front: bool, s, x, y) -> None:
        p = self.p
        hw = 0.5 * p.width
        top = float(self.top(np.array(0.5 * p.length if front else -0.5 * p.length)))
        if p.stripes == "racing":
            out[(np.abs(s) > 0.06) & (np.abs(s) < 0.2) & (y > top - 0.25)] = p.stripe_colour
        lamp_y = top - 0.09 if front or p.style not in ("suv", "van") else p.belt_height - 0.05
        lamp = (np.abs(y - lamp_y) < 0.045) & (np.abs(x) > hw - 0.38) & (np.abs(s) < 0.95)
        if front:
            out[lamp] = (0.80, 0.82, 0.85)
            out[lamp & (np.abs(np.abs(x) - (hw - 0.24)) < 0.05)] = (1.0, 1.0, 0.95)
            grille = (np.abs(x) < hw - 0.46) & (np.abs(y - (top - 0.13)) < 0.09)
            out[grille] = _TRIM
            bars = grille & ((((top - y) / 0.03).astype(int) % 2) == 1)
            out[bars] = _TRIM + 0.25
            out[(np.abs(x) < 0.045) & (np.abs(y - (top - 0.13)) < 0.04)] = (0.8, 0.8, 0.82)  # badge
        else:
            out[lamp] = (0.70, 0.05, 0.05)
            out[lamp & (np.abs(np.abs(x) - (hw - 0.3)) < 0.05)] = (0.95, 0.5, 0.1)
            if p.style in ("suv", "van", "hatchback"):
                glass = (y > p.belt_height + 0.06) & (y < top - 0.06) & (np.abs(s) < 0.82)
                self._glass(out, glass, y)
        self._plate(out, x, y - (p.ride_height + 0.16), 1 if front else 0)

    def _plate(self, out, x, dy, which: int) -> None:
        p = self.p
        plate = (np.abs(x) < 0.26) & (np.abs(dy) < 0.06)
        out[plate] = p.plate_colour
        out[plate & ((np.abs(x) > 0.245) | (np.abs(dy) > 0.048))] = _TRIM
        for k in range(7):  # characters as dark blocks
            cx = -0.18 + 0.06 * k
            glyph = (np.abs(x - cx) < 0.02) & (np.abs(dy) < 0.032) & self.plate_marks[which, k]
            out[glyph] = _TRIM


# ----------------------------------------------------------------------------- wheels and mirrors


def _revolve(profile_x: np.ndarray, profile_r: np.ndarray, sections: int, flip: bool) -> tuple[np.ndarray, np.ndarray]:
    """A band of revolution about x: vertices (rows * (sections + 1), 3) at angles 0..2 pi (seam duplicated)."""
    angles = np.linspace(0.0, 2 * np.pi, sections + 1)
    aa, xx = np.meshgrid(angles, profile_x)
    rr = np.broadcast_to(profile_r[:, None], aa.shape)
    v = np.stack([xx, rr * np.cos(aa), rr * np.sin(aa)], -1).reshape(-1, 3)
    return v, grid_faces(len(profile_x), sections + 1, 0, flip)


def _disc(x: float, radius: float, rings: int, sections: int, outward_plus: bool):
    """A flat disc at x of `rings` rings around a centre vertex, facing +x or -x; returns vertices, faces,
    (rho in [0, 1], angle) per vertex."""
    rho = np.repeat(np.linspace(0, 1, rings + 1)[1:], sections)
    ang = np.tile(np.linspace(0, 2 * np.pi, sections, endpoint=False), rings)
    rho, ang = np.concatenate([[0.0], rho]), np.concatenate([[0.0], ang])
    v = np.stack([np.full_like(rho, x), radius * rho * np.cos(ang), radius * rho * np.sin(ang)], 1)
    k = np.arange(sections)
    tris = [np.stack([np.zeros(sections, int), 1 + k, 1 + (k + 1) % sections], 1)]
    for ring in range(rings - 1):
        a = 1 + ring * sections + k
        b = 1 + ring * sections + (k + 1) % sections
        tris += [np.stack([a, a + sections, b + sections], 1), np.stack([a, b + sections, b], 1)]
    f = np.concatenate(tris)
    return v, (f if outward_plus else f[:, ::-1]), rho, ang


def _wheel(p: CarParams, centre) -> U.MeshUV:
    """A closed tyre-and-rim cylinder along x at `centre`. uv: the caps in the top half of the image (-x cap
    left, +x cap right, polar), the tread in the bottom half (u around, v across)."""
    r, half = p.wheel_radius, 0.5 * p.wheel_width
    shoulder = _SHOULDER * p.wheel_width
    arc = np.linspace(0, 0.5 * np.pi, 7)
    # the profile from the -x cap's edge over a rounded shoulder, along the tread, to the +x cap's edge
    px = np.concatenate([-half + shoulder * (1 - np.cos(arc)), half - shoulder * (1 - np.cos(arc[::-1]))])
    pr = np.concatenate([r - shoulder * (1 - np.sin(arc)), r - shoulder * (1 - np.sin(arc[::-1]))])
    sections = 64
    tread_v, tread_f = _revolve(px, pr, sections, flip=False)
    aa = np.tile(np.linspace(0, 1, sections + 1), len(px))
    tread_uv = np.stack([aa, 0.02 + 0.46 * np.repeat((px + half) / (2 * half), sections + 1)], 1)
    meshes = [(tread_v, tread_f, tread_uv)]
    for sign in (-1.0, 1.0):
        v, f, rho, ang = _disc(sign * half, r - shoulder, 8, sections, outward_plus=sign > 0)
        cu = 0.25 if sign < 0 else 0.75
        uv = np.stack([cu + 0.23 * rho * np.cos(ang), 0.75 + 0.23 * rho * np.sin(ang)], 1)
        meshes.append((v, f, uv))
    v, f, uv = U.merge(*meshes)
    return v + np.asarray(centre), f, uv


def _wheel_texture(p: CarParams, size: int) -> np.ndarray:
    cap_fraction = 1 - _SHOULDER * p.wheel_width / p.wheel_radius  # the flat cap's radius / the tyre's
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, 1.0 - c)
    image = np.broadcast_to(_RUBBER, (size, size, 3)).copy()
    # tread (v < 0.5): circumferential grooves and lateral sipes (integer counts: the seam wraps cleanly)
    across = (v - 0.02) / 0.46
    tread = v < 0.5
    grooves = (np.abs(((across * 4) % 1) - 0.5) < 0.06) & (across > 0.12) & (across < 0.88)
    sipes = (np.abs(((u * 48) % 1) - 0.5) < 0.12) & (np.abs(across - 0.5) > 0.12) & (across > 0.08) & (across < 0.92)
    image[tread & (grooves | sipes)] = _RUBBER * 0.4
    # caps (v > 0.5): tyre wall, then the rim
    du = np.where(u < 0.5, u - 0.25, u - 0.75)
    rho = np.hypot(du, v - 0.75) / 0.23 * cap_fraction  # in units of the tyre radius
    ang = np.arctan2(v - 0.75, du)
    cap = v >= 0.5
    rim_r = p.rim_fraction
    metal = np.asarray(p.rim_colour)
    wall = cap & (rho > rim_r)
    image[wall & (np.abs(rho - (rim_r + 0.5 * (1 - rim_r))) < 0.01)] = _RUBBER * 1.8
    rim = cap & (rho <= rim_r)
    image[rim] = metal
    image[rim & (rho > rim_r - 0.04)] = np.clip(metal * 1.25 + 0.05, 0, 1)  # lip
    n = p.spokes
    phase = (ang * n / (2 * np.pi)) % 1.0
    hub = 0.22 * rim_r / 0.68
    hole_zone = rim & (rho > hub) & (rho < rim_r - 0.06)
    if p.rim_pattern == "spokes":
        dark = hole_zone & (np.abs(phase - 0.5) < 0.32)
    elif p.rim_pattern == "split":
        dark = hole_zone & (np.abs(phase - 0.5) < 0.28) | (hole_zone & (np.abs(phase) < 0.04))
    elif p.rim_pattern == "holes":
        ring = 0.5 * (hub + rim_r - 0.06)
        dark = rim & (
            np.hypot(rho - ring, rho * (phase - 0.5) * 2 * np.pi / n) < 0.55 * (rim_r - 0.06 - hub) / 2 + 0.02
        )
    elif p.rim_pattern == "mesh":
        cells = ((ang * 2 * n / (2 * np.pi)) % 1.0 < 0.5) ^ (((rho - hub) / 0.07) % 1.0 < 0.5)
        dark = hole_zone & cells
    else:  # steel: a plain disc with small round vents
        ring = 0.5 * (hub + rim_r)
        dark = rim & (np.hypot(rho - ring, rho * (phase - 0.5) * 2 * np.pi / n) < 0.06)
    image[dark] = 0.15 * metal + 0.03
    image[rim & (rho < hub)] = np.clip(metal * 0.85, 0, 1)
    image[rim & (rho < 0.25 * hub)] = 0.2 * metal + 0.1  # centre cap
    for k in range(5):  # lug nuts
        a = 2 * np.pi * k / 5
        nut = rim & (
            np.hypot(rho * np.cos(ang) - 0.6 * hub * np.cos(a), rho * np.sin(ang) - 0.6 * hub * np.sin(a)) < 0.025
        )
        image[nut] = 0.3 * metal + 0.2
    return to_rgba(image)


def _mirror(p: CarParams, body: _Body, side: float, size: int) -> tuple[U.MeshUV, np.ndarray]:
    """A rounded mirror housing on a stalk beside the A-pillar base, on the `side` (-1 left, +1 right)."""
    y = p.belt_height + 0.07
    z = p.z_windshield - 0.12
    surface = float(body.half_width(np.array(y)))
    ext = np.array([0.17, 0.10, 0.08])
    cx = side * (surface + 0.05 + 0.5 * ext[0])
    centre = np.array([cx, y, z])

    def housing(q: np.ndarray) -> np.ndarray:
        qx, qy = _round_square(q[:, 0], q[:, 1], 3.0)
        qx, qz = _round_square(qx, q[:, 2], 3.0)
        return centre + 0.5 * ext * np.stack([qx, qy, qz], 1)

    def paint(face, s, t, w):
        colour = _TRIM if p.black_mirrors else np.asarray(p.paint)
        out = np.broadcast_to(colour, s.shape + (3,)).copy()
        if face == 4:  # the glass faces backwards
            glass = (np.abs(s) < 0.8) & (np.abs(t) < 0.7)
            out[glass] = (0.55, 0.6, 0.68) + 0.15 * t[glass, None]
        return out

    v, f, uv = _cube_mesh((9, 7, 7), housing, _MIRROR_LAYOUT, size)
    # the stalk, from inside the body to the housing; its uv points at the housing's bottom (dark) face
    inner = side * (surface - 0.06)
    stalk_v, stalk_f, _ = U.box((abs(cx - inner), 0.035, 0.05), center=(0.5 * (cx + inner), y - 0.015, z + 0.01))
    stalk_uv = np.tile([[0.5, 0.25]], (len(stalk_v), 1))
    image = _paint_cube(housing, _MIRROR_LAYOUT, paint, size)
    return U.merge((v, f, uv), (stalk_v, stalk_f, stalk_uv)), image


# ----------------------------------------------------------------------------- the car


def car_shape(seed: int, index: int, texture_size: int = 256) -> ProceduralShape:
    """Procedural car number `index` of the data set with base `seed`, a pure function of (seed, index).

    Returns the 7 parts body, {left,right}_{front,back}_wheel, {left,right}_mirror: vertices (N, 3) in metres
    (y up, +z front, ground at y = 0, left = -x), faces (F, 3) wound outwards, uv (N, 2) in [0, 1]; one
    (texture_size, texture_size, 4) uint8 RGBA image per part; style = the silhouette (one of STYLES).
    """
    style = str(np.random.default_rng([seed, index, 0]).choice(STYLES))
    p = _car_params(np.random.default_rng([seed, index, 1]), style)
    body = _Body(p, np.random.default_rng([seed, index, 2]))
    counts = (17, 17, 61)
    geometry = {"body": _cube_mesh(counts, body, _BODY_LAYOUT, texture_size)}
    images = {"body": _paint_cube(body, _BODY_LAYOUT, body.paint, texture_size)}
    materials = {"body": "paint"}
    wheel_x = 0.5 * p.width - 0.5 * p.wheel_width + 0.01
    wheel = _wheel_texture(p, texture_size)
    for name, x, z in (
        ("left_front_wheel", -wheel_x, p.front_axle),
        ("right_front_wheel", wheel_x, p.front_axle),
        ("left_back_wheel", -wheel_x, p.back_axle),
        ("right_back_wheel", wheel_x, p.back_axle),
    ):
        geometry[name], images[name], materials[name] = _wheel(p, (x, p.wheel_radius, z)), wheel, "tyre"
    for name, side in (("left_mirror", -1.0), ("right_mirror", 1.0)):
        geometry[name], images[name] = _mirror(p, body, side, texture_size)
        materials[name] = "plastic" if p.black_mirrors else "paint"
    return ProceduralShape(geometry=geometry, images=images, materials=materials, style=style, params=asdict(p))
