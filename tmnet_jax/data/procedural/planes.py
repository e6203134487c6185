"""Procedural textured aeroplanes (the "plane" category of the procedural data set).

`plane_shape(seed, index)` builds one plane: a fuselage lofted along z, wings and tails lofted from airfoil
sections (swept, straight or delta; with or without dihedral), optional engine nacelles (none, two or four;
under the wings or beside the rear fuselage), optional landing gear (all three legs or none), and a livery
painted into one texture per part (white or grey body, coloured fin, cheatline stripes, window row,
cockpit windows, registration letters drawn from block glyphs). Every part is one closed, outward-wound,
genus-0 loft, so a single deformed template box wraps it well.

Frame: y up, +z the nose direction, left = -x, metres; the wheels (or, without gear, the lowest point) touch
y = 0. Every loft's texture is u along the loft axis, v around it: the painters compute each texel's place on
the part (station, angle) and paint in those terms, so features land where the geometry puts them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tmnet_jax.data.procedural.meshing import RGB, grid_faces, to_rgba
from tmnet_jax.data.procedural.shape import ProceduralShape
from tmnet_jax.data.procedural.uv_primitives import MeshUV

STYLES = ("airliner", "jet", "prop", "delta")
_STYLE_P = (0.4, 0.2, 0.25, 0.15)
_ACCENTS: tuple[RGB, ...] = (
    (0.80, 0.10, 0.12),
    (0.10, 0.25, 0.62),
    (0.05, 0.12, 0.30),
    (0.10, 0.55, 0.30),
    (0.95, 0.50, 0.08),
    (0.95, 0.78, 0.10),
    (0.45, 0.15, 0.55),
    (0.05, 0.55, 0.60),
)
_DARK: RGB = (0.08, 0.09, 0.11)
_GLASS: RGB = (0.12, 0.16, 0.22)
_METAL: RGB = (0.62, 0.63, 0.66)

# 3 x 5 block glyphs for registration marks, five rows top to bottom ("#" = ink).
_GLYPHS = {
    "A": ".#. #.# ### #.# #.#",
    "B": "##. #.# ##. #.# ##.",
    "C": "### #.. #.. #.. ###",
    "D": "##. #.# #.# #.# ##.",
    "E": "### #.. ##. #.. ###",
    "F": "### #.. ##. #.. #..",
    "G": "### #.. #.# #.# ###",
    "H": "#.# #.# ### #.# #.#",
    "J": "..# ..# ..# #.# ###",
    "K": "#.# #.# ##. #.# #.#",
    "L": "#.. #.. #.. #.. ###",
    "M": "#.# ### ### #.# #.#",
    "N": "##. #.# #.# #.# #.#",
    "P": "##. #.# ##. #.. #..",
    "R": "##. #.# ##. #.# #.#",
    "S": "### #.. ### ..# ###",
    "T": "### .#. .#. .#. .#.",
    "U": "#.# #.# #.# #.# ###",
    "V": "#.# #.# #.# #.# .#.",
    "X": "#.# #.# .#. #.# #.#",
    "Y": "#.# #.# .#. .#. .#.",
    "Z": "### ..# .#. #.. ###",
    "-": "... ... ### ... ...",
    "0": "### #.# #.# #.# ###",
    "1": ".#. ##. .#. .#. ###",
    "2": "### ..# ### #.. ###",
    "3": "### ..# ### ..# ###",
    "4": "#.# #.# ### ..# ..#",
    "5": "### #.. ### ..# ###",
    "6": "### #.. ### #.# ###",
    "7": "### ..# ..# ..# ..#",
    "8": "### #.# ### #.# ###",
    "9": "### #.# ### ..# ###",
}
_LETTERS = "ABCDEFGHKLMNPRSTUXYZ"


def _glyph(ch: str) -> np.ndarray:
    """The (5, 3) bool bitmap of a glyph."""
    return np.array([[c == "#" for c in row] for row in _GLYPHS[ch].split()])


@dataclass(frozen=True)
class PlaneParams:
    """Proportions (metres, degrees) and choices of one plane.

    Fuselage: length, radius (half-width), height_ratio (half-height / radius), nose and tail cone lengths,
    tail_end (radius left at the tail, fraction). Wing: half_span (from the centre line), root and tip chord,
    sweep (leading edge), dihedral, position ("low", "mid", "high"), root_z (leading edge at the root).
    Tail: kind ("conventional", "t_tail" or "none" for tailless deltas), span / chords / sweep of each
    horizontal stabiliser and of the fin (fin_height), ventral (a down_tail). Engines: count (0, 2, 4),
    mount ("wing", "tail" or "none"), radius and length. Gear: whether, wheel radius. Livery: colours (RGB in
    [0, 1]), cheatline ("none", "single", "double", "belly"), windows, registration.
    """

    style: str
    length: float
    radius: float
    height_ratio: float
    nose_length: float
    tail_length: float
    tail_end: float
    nose_exponent: float
    half_span: float
    root_chord: float
    tip_chord: float
    sweep: float
    dihedral: float
    thickness: float
    wing_position: str
    root_z: float
    tail_kind: str
    htail_span: float
    htail_root: float
    htail_tip: float
    htail_sweep: float
    fin_height: float
    fin_root: float
    fin_tip: float
    fin_sweep: float
    ventral: bool
    engines: int
    engine_mount: str
    engine_radius: float
    engine_length: float
    gear: bool
    wheel_radius: float
    body_color: RGB
    accent: RGB
    second: RGB
    wing_color: RGB
    cheatline: str
    windows: bool
    registration: str


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def _color(rng, colors, exclude=None) -> RGB:
    options = [c for c in colors if c != exclude]
    return tuple(float(x) for x in options[int(rng.integers(len(options)))])


def _registration(rng) -> str:
    prefix = str(rng.choice(["N", "G-", "D-", "F-", "C-", "VH-", "JA"]))
    if prefix == "N":
        return "N" + "".join(str(d) for d in rng.integers(1, 10, 3)) + "".join(rng.choice(list(_LETTERS), 2))
    return prefix + "".join(rng.choice(list(_LETTERS), 5 - len(prefix) + 1))


def _plane_params(rng: np.random.Generator) -> PlaneParams:
    style = str(rng.choice(STYLES, p=_STYLE_P))
    ventral = False
    if style == "airliner":
        length = _u(rng, 25, 60)
        radius = length / (2 * _u(rng, 9.0, 12.0))
        mount = str(rng.choice(["wing", "tail"], p=[0.85, 0.15]))
        engines = 2 if mount == "tail" else int(rng.choice([2, 4], p=[0.55, 0.45]))
        wing = dict(
            nose_length=_u(rng, 0.08, 0.11) * length,
            tail_length=_u(rng, 0.22, 0.28) * length,
            tail_end=_u(rng, 0.08, 0.14),
            nose_exponent=0.5,
            half_span=_u(rng, 0.42, 0.55) * length,
            root_chord=_u(rng, 0.15, 0.21) * length,
            tip_ratio=_u(rng, 0.22, 0.35),
            sweep=_u(rng, 25, 37),
            dihedral=_u(rng, 3, 7),
            wing_position="low",
            wing_at=_u(rng, 0.36, 0.44),
        )
        tail_kind = "t_tail" if mount == "tail" else str(rng.choice(["conventional", "t_tail"], p=[0.9, 0.1]))
        engine_radius = radius * (_u(rng, 0.42, 0.55) if engines == 2 else _u(rng, 0.32, 0.4))
        engine_length = engine_radius * _u(rng, 3.6, 4.6)
        gear = bool(rng.random() < 0.85)
    elif style == "jet":
        length = _u(rng, 14, 26)
        radius = length / (2 * _u(rng, 7.5, 9.5))
        engines = int(rng.choice([0, 2], p=[0.2, 0.8]))
        mount = "tail" if engines else "none"
        wing = dict(
            nose_length=_u(rng, 0.13, 0.18) * length,
            tail_length=_u(rng, 0.25, 0.32) * length,
            tail_end=_u(rng, 0.08, 0.14),
            nose_exponent=_u(rng, 0.6, 0.75),
            half_span=_u(rng, 0.38, 0.5) * length,
            root_chord=_u(rng, 0.16, 0.22) * length,
            tip_ratio=_u(rng, 0.3, 0.45),
            sweep=_u(rng, 20, 35),
            dihedral=_u(rng, 1, 5),
            wing_position="low",
            wing_at=_u(rng, 0.45, 0.55),
        )
        tail_kind = str(rng.choice(["conventional", "t_tail"], p=[0.35, 0.65]))
        engine_radius = radius * _u(rng, 0.4, 0.5)
        engine_length = engine_radius * _u(rng, 3.5, 4.5)
        gear = bool(rng.random() < 0.8)
    elif style == "prop":
        length = _u(rng, 7, 13)
        radius = length / (2 * _u(rng, 6.5, 8.0))
        engines = int(rng.choice([0, 2], p=[0.55, 0.45]))
        mount = "wing" if engines else "none"
        wing = dict(
            nose_length=_u(rng, 0.1, 0.14) * length,
            tail_length=_u(rng, 0.4, 0.5) * length,
            tail_end=_u(rng, 0.12, 0.2),
            nose_exponent=0.45,
            half_span=_u(rng, 0.5, 0.65) * length,
            root_chord=_u(rng, 0.12, 0.16) * length,
            tip_ratio=_u(rng, 0.55, 1.0),
            sweep=_u(rng, 0, 5),
            dihedral=_u(rng, 1, 6),
            wing_position=str(rng.choice(["low", "high"])),
            wing_at=_u(rng, 0.28, 0.36),
        )
        tail_kind = str(rng.choice(["conventional", "t_tail"], p=[0.75, 0.25]))
        engine_radius = radius * _u(rng, 0.35, 0.45)
        engine_length = wing["root_chord"] * _u(rng, 1.2, 1.5)
        gear = bool(rng.random() < 0.85)
    else:  # delta
        length = _u(rng, 14, 25)
        radius = length / (2 * _u(rng, 8.0, 11.0))
        engines, mount = 0, "none"
        root = _u(rng, 0.45, 0.6) * length
        sweep = _u(rng, 50, 62)
        tip = _u(rng, 0.05, 0.12) * root
        wing = dict(
            nose_length=_u(rng, 0.2, 0.28) * length,
            tail_length=_u(rng, 0.12, 0.18) * length,
            tail_end=_u(rng, 0.35, 0.5),
            nose_exponent=_u(rng, 0.7, 0.85),
            half_span=radius * 0.5 + (root - tip) / np.tan(np.deg2rad(sweep)) * _u(rng, 0.9, 1.05),
            root_chord=root,
            tip_ratio=tip / root,
            sweep=sweep,
            dihedral=_u(rng, -2, 1),
            wing_position="mid",
            wing_at=1.0 - root / length - 0.03,  # the trailing edge meets the tail
        )
        tail_kind = "none"
        ventral = bool(rng.random() < 0.35)
        engine_radius, engine_length = 0.0, 0.0
        gear = bool(rng.random() < 0.6)
    half_span = float(wing["half_span"])
    root_chord = float(wing["root_chord"])
    fin_root = root_chord * _u(rng, 0.7, 0.95) if style != "delta" else root_chord * _u(rng, 0.35, 0.45)
    grey_body = bool(rng.random() < (0.7 if style == "delta" else 0.25))
    body = (
        (_u(rng, 0.5, 0.62),) * 3
        if grey_body and style == "delta"
        else ((_u(rng, 0.74, 0.84),) * 3 if grey_body else (0.95, 0.95, 0.96))
    )
    accent = _color(rng, _ACCENTS)
    return PlaneParams(
        style=style,
        length=length,
        radius=radius,
        height_ratio=_u(rng, 1.0, 1.12),
        nose_length=float(wing["nose_length"]),
        tail_length=float(wing["tail_length"]),
        tail_end=float(wing["tail_end"]),
        nose_exponent=float(wing["nose_exponent"]),
        half_span=half_span,
        root_chord=root_chord,
        tip_chord=root_chord * float(wing["tip_ratio"]),
        sweep=float(wing["sweep"]),
        dihedral=float(wing["dihedral"]),
        thickness=_u(rng, 0.1, 0.14) if style != "delta" else _u(rng, 0.05, 0.07),
        wing_position=str(wing["wing_position"]),
        root_z=length * (0.5 - float(wing["wing_at"])),
        tail_kind=tail_kind,
        htail_span=half_span * _u(rng, 0.3, 0.4),
        htail_root=root_chord * _u(rng, 0.45, 0.6),
        htail_tip=root_chord * _u(rng, 0.2, 0.3),
        htail_sweep=float(wing["sweep"]) + _u(rng, 0, 6) if style != "prop" else _u(rng, 0, 10),
        fin_height=radius * (_u(rng, 1.6, 2.2) if style != "prop" else _u(rng, 1.8, 2.6)),
        fin_root=fin_root,
        fin_tip=fin_root * _u(rng, 0.35, 0.55),
        fin_sweep=_u(rng, 30, 45) if style != "prop" else _u(rng, 15, 35),
        ventral=ventral,
        engines=engines,
        engine_mount=mount,
        engine_radius=engine_radius,
        engine_length=engine_length,
        gear=gear,
        wheel_radius=radius * (_u(rng, 0.2, 0.26) if style != "prop" else _u(rng, 0.28, 0.36)),
        body_color=tuple(float(c) for c in body),
        accent=accent,
        second=_color(rng, _ACCENTS, exclude=accent),
        wing_color=body if rng.random() < 0.5 else ((_u(rng, 0.7, 0.8),) * 3),
        cheatline=str(rng.choice(["none", "single", "double", "belly"], p=[0.2, 0.35, 0.25, 0.2])),
        windows=style != "delta",
        registration=_registration(rng),
    )


# ----------------------------------------------------------------------------- lofts


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def _loft(rings: np.ndarray, u: np.ndarray, start: np.ndarray, end: np.ndarray) -> MeshUV:
    """A closed surface through closed rings (n, m, 3), capped by fans to the poles `start` and `end` (3,).

    uv: u (n,) per ring (the poles get u[0] and u[-1]), v = k / m around (the seam is duplicated, each pole
    once per segment). Faces are flipped where needed so that they wind outward.
    """
    n, m, _ = rings.shape
    closed = np.concatenate([rings, rings[:, :1]], 1)  # (n, m + 1, 3)
    vs = np.arange(m + 1) / m
    uv = np.stack(np.broadcast_arrays(u[:, None], vs[None, :]), -1).reshape(-1, 2)
    faces = [grid_faces(n, m + 1)]
    k = np.arange(m)
    p0, p1 = n * (m + 1), n * (m + 1) + m
    faces.append(np.stack([p0 + k, k + 1, k], 1))  # shares ring 0's edges backwards
    last = (n - 1) * (m + 1)
    faces.append(np.stack([p1 + k, last + k, last + k + 1], 1))
    pole_v = (k + 0.5) / m
    vertices = np.concatenate([closed.reshape(-1, 3), np.repeat([start], m, 0), np.repeat([end], m, 0)])
    uv = np.concatenate([uv, np.stack([np.full(m, u[0]), pole_v], 1), np.stack([np.full(m, u[-1]), pole_v], 1)])
    f = np.concatenate(faces)
    if _signed_volume(vertices, f) < 0:
        f = f[:, ::-1]
    return vertices, np.ascontiguousarray(f), uv


def _clustered(n: int, power: float = 1.0) -> np.ndarray:
    """n stations in [0, 1], denser towards both ends (cosine spacing blended with uniform by `power`)."""
    t = np.linspace(0.0, 1.0, n)
    return power * 0.5 * (1.0 - np.cos(np.pi * t)) + (1.0 - power) * t


def _airfoil(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Ring parameters of a symmetric NACA-like airfoil: chord position from the leading edge (m,) in [0, 1]
    and signed half-thickness per unit thickness ratio (m,); angle k / m * 2 pi, 0 = leading edge."""
    phi = 2.0 * np.pi * np.arange(m) / m
    x = 0.5 * (1.0 - np.cos(phi))
    yt = 5.0 * (0.2969 * np.sqrt(x) - 0.126 * x - 0.3516 * x**2 + 0.2843 * x**3 - 0.1036 * x**4)
    return x, np.sign(np.sin(phi)) * yt


@dataclass(frozen=True)
class _Surface:
    """A lifting surface: root leading edge (3,), unit span direction (3,), thickness direction (3,), span (m),
    chords (m), leading-edge sweep (degrees) and thickness ratio. Chord runs to -z."""

    root: np.ndarray
    span_dir: np.ndarray
    normal: np.ndarray
    span: float
    root_chord: float
    tip_chord: float
    sweep: float
    thickness: float

    def chord(self, s):
        return self.root_chord + (self.tip_chord - self.root_chord) * s

    def setback(self, s):
        """How far the leading edge at span fraction s lies behind the root's (m, along -z)."""
        return s * self.span * np.tan(np.deg2rad(self.sweep))

    def leading_edge(self, s) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)[..., None]
        return self.root + s * self.span * self.span_dir - self.setback(s) * np.array([0.0, 0.0, 1.0])


def _surface_mesh(w: _Surface, n: int = 24, m: int = 40) -> MeshUV:
    """The closed loft of a lifting surface: uv u = span fraction, v around the airfoil (0 = leading edge)."""
    s = _clustered(n, 0.5)
    x, yt = _airfoil(m)
    chord = w.chord(s)[:, None, None]
    # The outermost section shrinks a little so that the tip is rounded rather than cut off.
    tip = np.where(np.arange(n) == n - 1, 0.55, 1.0)[:, None, None]
    le = w.leading_edge(s)[:, None, :] + (1 - tip) * 0.25 * chord * np.array([0, 0, -1.0])
    rings = le + chord * tip * (x[None, :, None] * np.array([0, 0, -1.0]))
    rings = rings + chord * tip * w.thickness * yt[None, :, None] * w.normal
    start = rings[0].mean(0)
    end = rings[-1].mean(0) + 0.3 * w.thickness * w.chord(1.0) * w.span_dir
    return _loft(rings, s, start, end)


def _ellipse_rings(z, cx, cy, rx, ry, m: int) -> np.ndarray:
    """Rings (n, m, 3) of ellipses across z; angle 0 at the top, pi / 2 at +x."""
    theta = 2.0 * np.pi * np.arange(m) / m
    x = cx[:, None] + rx[:, None] * np.sin(theta)
    y = cy[:, None] + ry[:, None] * np.cos(theta)
    return np.stack([x, y, np.broadcast_to(z[:, None], x.shape)], -1)


@dataclass(frozen=True)
class _Body:
    """The fuselage profile: stations z (n,), centre height cy (n,), half-width rx (n,), half-height ry (n,)."""

    z: np.ndarray
    cy: np.ndarray
    rx: np.ndarray
    ry: np.ndarray

    def at(self, z: float) -> tuple[float, float, float]:
        """(cy, rx, ry) at station z."""
        return tuple(float(np.interp(z, self.z, a)) for a in (self.cy, self.rx, self.ry))


def _body_profile(p: PlaneParams, n: int = 72) -> _Body:
    half = 0.5 * p.length
    z = -half + p.length * _clustered(n, 0.6)
    r, h = p.radius, p.height_ratio
    s_nose = np.clip((half - z) / p.nose_length, 0.0, 1.0)
    nose = (1.0 - (1.0 - s_nose) ** 2) ** p.nose_exponent
    s_tail = np.clip((z + half) / p.tail_length, 0.0, 1.0)
    tail = p.tail_end + (1.0 - p.tail_end) * (1.0 - (1.0 - s_tail) ** 2) ** 0.7
    scale = nose * tail
    # The tail cone sweeps up (its top stays nearly level); the nose droops a little.
    cy = 0.8 * r * h * (1.0 - tail) - 0.15 * r * h * (1.0 - s_nose) ** 2
    return _Body(z, cy, r * scale, r * h * scale)


def _body_mesh(b: _Body, m: int = 48) -> MeshUV:
    """The closed fuselage: uv u = (z - tail) / length, v = angle / 2 pi from the crown towards +x."""
    rings = _ellipse_rings(b.z[:-1], np.zeros(len(b.z) - 1), b.cy[:-1], b.rx[:-1], b.ry[:-1], m)
    u = (b.z[:-1] - b.z[0]) / (b.z[-1] - b.z[0])
    tail = np.array([0.0, b.cy[0], b.z[0] - 0.4 * b.rx[0]])
    nose = np.array([0.0, b.cy[-1], b.z[-1]])
    return _loft(rings, u, tail, nose)


def _nacelle(center, radius: float, length: float, m: int = 32) -> tuple[MeshUV, float]:
    """A closed engine nacelle along z centred at `center`: intake face at the front, exhaust cone behind.

    Returns the mesh (uv u = arc-length fraction from the intake's centre) and the u where the intake lip is.
    """
    c = np.asarray(center, dtype=np.float64)
    front, back = 0.5 * length, -0.5 * length
    lip = np.linspace(0.45, 1.0, 4)  # the intake face, from the fan to the lip
    t = np.linspace(0.0, 1.0, 14)
    zs = np.concatenate([np.full(4, front - 0.04 * length), front - 0.04 * length - t * 0.8 * length])
    rs = np.concatenate([lip * radius * 0.92, radius * (1.0 - 0.25 * t**2) * (1.0 + 0.06 * np.sin(np.pi * t))])
    zs = np.concatenate([zs, [back + 0.1 * length]])
    rs = np.concatenate([rs, [0.45 * radius]])
    rings = _ellipse_rings(zs, np.zeros_like(zs), np.zeros_like(zs), rs, rs, m) + c
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(zs), np.diff(rs)))]) + lip[0] * radius
    u = arc / (arc[-1] + 0.4 * radius)
    start = c + [0.0, 0.0, front - 0.1 * length]
    end = c + [0.0, 0.0, back]
    return _loft(rings, u, start, end), float(u[3])


def _gear_leg(x: float, z: float, top: float, wheel: float, width: float, m: int = 32) -> MeshUV:
    """A landing-gear leg: a wheel (radius `wheel`, side view round) touching y = 0 under a strut to y = `top`.

    uv u = height / top."""
    alpha = np.linspace(0.12, 0.85 * np.pi, 10)
    ys = np.concatenate([wheel * (1.0 - np.cos(alpha)), np.linspace(1.8 * wheel, top, 6)])
    hz = np.concatenate([wheel * np.sin(alpha), np.full(6, 0.22 * wheel)])
    hx = np.concatenate([np.full(10, width), np.full(6, 0.22 * wheel)])
    theta = 2.0 * np.pi * np.arange(m) / m
    # rounded-rectangle sections in the x-z plane (superellipse)
    sx = np.sign(np.sin(theta)) * np.abs(np.sin(theta)) ** 0.5
    sz = np.sign(np.cos(theta)) * np.abs(np.cos(theta)) ** 0.5
    rings = np.stack(np.broadcast_arrays(x + hx[:, None] * sx, ys[:, None], z + hz[:, None] * sz), -1).astype(
        np.float64
    )
    return _loft(rings, ys / top, np.array([x, 0.0, z]), np.array([x, top + 0.1 * wheel, z]))


# ----------------------------------------------------------------------------- textures


def _texels(size: int) -> tuple[np.ndarray, np.ndarray]:
    """u, v (size, size) of every texel centre, as `sample_bilinear` reads them (row 0 is v = 1)."""
    c = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(c, 1.0 - c)
    return u, v


def _text_mask(a: np.ndarray, b: np.ndarray, text: str, height: float) -> np.ndarray:
    """Where block-glyph `text` inks, at text coordinates a (along the line) and b (down from the top), metres."""
    cell = height / 5.0
    pitch = 4.0 * cell  # 3 cells of glyph, 1 of spacing
    glyphs = np.stack([_glyph(ch) for ch in text])  # (k, 5, 3)
    ci = np.floor(a / pitch).astype(np.int64)
    col = np.floor((a - ci * pitch) / cell).astype(np.int64)
    row = np.floor(b / cell).astype(np.int64)
    inside = (ci >= 0) & (ci < len(text)) & (col < 3) & (row >= 0) & (row < 5)
    out = np.zeros(a.shape, bool)
    out[inside] = glyphs[ci[inside], row[inside], col[inside]]
    return out


def _body_texture(b: _Body, p: PlaneParams, size: int) -> np.ndarray:
    u, v = _texels(size)
    z = b.z[0] + u * (b.z[-1] - b.z[0])
    theta = 2.0 * np.pi * v
    ry = np.interp(z, b.z, b.ry)
    h = np.cos(theta)  # height on the section, -1 (belly) to 1 (crown)
    y = ry * h  # metres above the local centre line
    img = np.empty((size, size, 3))
    img[:] = p.body_color
    r = p.radius
    nose_z, tail_z = b.z[-1], b.z[0]
    if p.cheatline == "belly":
        img[h < -0.35] = p.accent
        img[np.abs(h + 0.35) < 0.05] = p.second
    elif p.cheatline in ("single", "double"):
        img[(y > -0.12 * r) & (y < 0.08 * r) & (z < nose_z - 0.3 * p.nose_length)] = p.accent
        if p.cheatline == "double":
            img[(y > -0.26 * r) & (y < -0.18 * r) & (z < nose_z - 0.3 * p.nose_length)] = p.second
    # The rear crown under the fin takes the tail colour (a sweep that rises towards the tail).
    if p.style != "delta":
        sweep = min(1.2 * p.tail_length, 0.3 * p.length)
        start = tail_z + sweep
        rise = np.clip((start - z) / sweep, 0.0, 1.0)
        img[(h > 0.95 - 1.1 * rise) & (z < start)] = p.accent
    if p.windows:
        w_lo, w_hi = 0.16 * r, 0.34 * r
        # at least 3 texels per window pitch, so that windows stay separate
        pitch_m = max(3.0 * p.length / size, {"airliner": 0.55, "jet": 0.9, "prop": 0.9}[p.style])
        cabin = (z > tail_z + 0.9 * p.tail_length) & (z < nose_z - 1.3 * p.nose_length)
        if p.style == "prop":
            cabin = (z > nose_z - 2.6 * p.nose_length) & (z < nose_z - 1.2 * p.nose_length)
            w_lo, w_hi = 0.1 * r, 0.55 * r
            pitch_m = 0.45 * p.nose_length
        window = cabin & (y > w_lo) & (y < w_hi) & (np.mod(z, pitch_m) < 0.55 * pitch_m)
        img[window] = _GLASS
    cockpit = (z > nose_z - 0.85 * p.nose_length) & (z < nose_z - 0.45 * p.nose_length)
    cockpit &= (y > 0.22 * r) & (y < 0.55 * r) if p.style != "delta" else (y > 0.35 * r)
    posts = np.mod(theta, 0.4) < 0.05 if p.style != "delta" else np.zeros_like(cockpit)
    img[cockpit & ~posts] = _GLASS
    if p.style == "prop" and p.engines == 0:  # a spinner on the nose
        img[z > nose_z - 0.12 * p.nose_length] = p.second
    # Registration on both sides, reading from the nose side to the tail side as seen from outside.
    height = 0.32 * r if p.style != "airliner" else 0.28 * r
    width = 4.0 * height / 5.0 * len(p.registration)
    zc = tail_z + 1.05 * p.tail_length + 0.5 * width if p.style != "delta" else nose_z - 1.4 * p.nose_length
    side = np.sin(theta)
    a = np.where(side < 0, z - (zc - 0.5 * width), (zc + 0.5 * width) - z)
    top = -0.02 * r if p.style != "delta" else 0.0
    ink = _text_mask(a, top - y, p.registration, height) & (np.abs(side) > 0.5)
    img[ink] = _DARK if p.cheatline == "none" or p.style == "delta" else p.second
    return to_rgba(img)


def _surface_texture(w: _Surface, p: PlaneParams, size: int, kind: str) -> np.ndarray:
    """A wing, stabiliser or fin texture; kind "wing", "htail", "fin"."""
    u, v = _texels(size)
    x = _chord_position(v)
    chord = w.chord(u)
    along = w.setback(u) + chord * x  # metres behind the root leading edge
    out = u * w.span  # metres from the root along the span
    img = np.empty((size, size, 3))
    if kind == "fin":
        img[:] = p.accent if p.style != "delta" else p.body_color
        centre = (w.setback(0.55) + 0.5 * w.chord(0.55), 0.55 * w.span)
        radius = 0.3 * w.chord(0.55)
        d = np.hypot(along - centre[0], out - centre[1])
        if p.style == "delta":
            img[(d < radius) & (d > 0.6 * radius)] = p.accent
        else:
            img[d < radius] = p.second if p.cheatline != "none" else p.body_color
            img[(d < 0.5 * radius)] = p.accent
    else:
        img[:] = p.wing_color if kind == "wing" else p.body_color
        img[u > 0.9] = p.accent
        if kind == "wing":
            img[(x < 0.06) & (u <= 0.9)] = _METAL  # leading edge
    return to_rgba(img)


def _chord_position(v: np.ndarray) -> np.ndarray:
    """Chord position from the leading edge (0) to the trailing edge (1) at airfoil ring parameter v."""
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * v))


def _engine_texture(p: PlaneParams, lip_u: float, size: int) -> np.ndarray:
    u, v = _texels(size)
    img = np.empty((size, size, 3))
    img[:] = p.body_color if p.style != "prop" else p.wing_color
    img[u < lip_u] = _DARK
    img[(u >= lip_u) & (u < lip_u + 0.06)] = _METAL
    img[(u > lip_u + 0.25) & (u < lip_u + 0.33)] = p.accent
    img[u > 0.88] = (0.3, 0.3, 0.32)
    return to_rgba(img)


def _gear_texture(wheel: float, top: float, size: int) -> np.ndarray:
    u, _ = _texels(size)
    img = np.empty((size, size, 3))
    img[:] = (0.7, 0.71, 0.73)
    img[u * top < 1.85 * wheel] = (0.1, 0.1, 0.11)
    return to_rgba(img)


# ----------------------------------------------------------------------------- assembly


def _side_surface(base: _Surface, sign: float) -> _Surface:
    """The left (sign -1) or right (+1) copy of a lifting surface laid out for the right side."""
    mirror = np.array([sign, 1.0, 1.0])
    return _Surface(
        base.root * mirror,
        base.span_dir * mirror,
        base.normal,
        base.span,
        base.root_chord,
        base.tip_chord,
        base.sweep,
        base.thickness,
    )


def _wing(p: PlaneParams, b: _Body) -> _Surface:
    cy, rx, ry = b.at(p.root_z - 0.5 * p.root_chord)
    y = {"low": cy - 0.55 * ry, "mid": cy - 0.1 * ry, "high": cy + 0.75 * ry}[p.wing_position]
    x0 = 0.45 * rx
    dih = np.deg2rad(p.dihedral if p.wing_position != "high" else 0.3 * p.dihedral)
    return _Surface(
        np.array([x0, y, p.root_z]),
        np.array([np.cos(dih), np.sin(dih), 0.0]),
        np.array([-np.sin(dih), np.cos(dih), 0.0]),
        p.half_span - x0,
        p.root_chord,
        p.tip_chord,
        p.sweep,
        p.thickness,
    )


def _fin(p: PlaneParams, b: _Body, down: bool = False) -> _Surface:
    tail_z = b.z[0]
    root_le = tail_z + 0.15 * p.radius + p.fin_root
    cy, _, ry = b.at(root_le - 0.5 * p.fin_root)
    if down:
        return _Surface(
            np.array([0.0, cy - 0.5 * ry, root_le - 0.2 * p.fin_root]),
            np.array([0.0, -1.0, 0.0]),
            np.array([1.0, 0.0, 0.0]),
            0.35 * p.fin_height,
            0.7 * p.fin_root,
            0.4 * p.fin_root,
            p.fin_sweep,
            0.1,
        )
    return _Surface(
        np.array([0.0, cy + 0.5 * ry, root_le]),
        np.array([0.0, 1.0, 0.0]),
        np.array([1.0, 0.0, 0.0]),
        p.fin_height + 0.5 * ry,
        p.fin_root,
        p.fin_tip,
        p.fin_sweep,
        0.11,
    )


def _htail(p: PlaneParams, b: _Body, fin: _Surface) -> _Surface:
    dih = np.deg2rad(3.0)
    if p.tail_kind == "t_tail":
        top = fin.leading_edge(0.96)
        root = np.array([0.0, top[1] - 0.05 * fin.chord(0.96), top[2] + 0.1 * fin.chord(0.96)])
        span, dih = p.htail_span, np.deg2rad(-2.0)
    else:
        root_le = b.z[0] + 0.2 * p.radius + p.htail_root
        cy, rx, _ = b.at(root_le - 0.5 * p.htail_root)
        root = np.array([0.3 * rx, cy, root_le])
        span = p.htail_span - 0.3 * rx
    return _Surface(
        root,
        np.array([np.cos(dih), np.sin(dih), 0.0]),
        np.array([-np.sin(dih), np.cos(dih), 0.0]),
        span,
        p.htail_root,
        p.htail_tip,
        p.htail_sweep,
        0.1,
    )


def _engine_centres(p: PlaneParams, b: _Body, wing: _Surface) -> list[np.ndarray]:
    """Centres of the right-side nacelles (inboard first)."""
    if p.engine_mount == "tail":
        z = b.z[0] + 1.05 * p.tail_length
        cy, rx, ry = b.at(z)
        return [np.array([rx + 0.85 * p.engine_radius, cy + 0.3 * ry, z])]
    fractions = [0.32] if p.engines == 2 else [0.28, 0.58]
    if p.style == "prop":
        fractions = [0.25]
    centres = []
    for s in fractions:
        le = wing.leading_edge(s)
        half_t = 0.5 * wing.thickness * wing.chord(s) * 0.6
        if p.style == "prop":
            y = le[1] - 0.25 * p.engine_radius
            z = le[2] - 0.5 * wing.chord(s) + 0.1 * p.engine_length
        else:
            y = le[1] - half_t - 0.8 * p.engine_radius
            z = le[2] + 0.2 * p.engine_length
        centres.append(np.array([le[0], y, z]))
    return centres


def _assemble(p: PlaneParams, size: int) -> tuple[dict[str, MeshUV], dict[str, np.ndarray], dict[str, str]]:
    b = _body_profile(p)
    geometry = {"body": _body_mesh(b)}
    images = {"body": _body_texture(b, p, size)}
    materials = {"body": "livery"}
    wing = _wing(p, b)
    fin = _fin(p, b)
    surfaces = {"up_tail": (fin, "fin")}
    for name, sign in (("left", -1.0), ("right", 1.0)):
        surfaces[f"{name}_wing"] = (_side_surface(wing, sign), "wing")
        if p.tail_kind != "none":
            surfaces[f"{name}_tail"] = (_side_surface(_htail(p, b, fin), sign), "htail")
    if p.ventral:
        surfaces["down_tail"] = (_fin(p, b, down=True), "fin")
    for name, (w, kind) in surfaces.items():
        geometry[name] = _surface_mesh(w)
        images[name] = _surface_texture(w, p, size, kind)
        materials[name] = "livery" if kind == "fin" else "paint"
    if p.engines:
        for k, c in enumerate(_engine_centres(p, b, wing), start=1):
            for name, sign in (("left", -1.0), ("right", 1.0)):
                mesh, lip_u = _nacelle(c * [sign, 1.0, 1.0], p.engine_radius, p.engine_length)
                geometry[f"{name}_engine{k}"] = mesh
                images[f"{name}_engine{k}"] = _engine_texture(p, lip_u, size)
                materials[f"{name}_engine{k}"] = "metal"
    lowest = min(float(v[:, 1].min()) for v, _, _ in geometry.values())
    if p.gear:
        ground = lowest - 2.0 * p.wheel_radius - 0.35 * p.radius
        geometry = {k: (v - [0.0, ground, 0.0], f, uv) for k, (v, f, uv) in geometry.items()}
        nose_z = b.z[-1] - 1.1 * p.nose_length
        main_z = wing.leading_edge(0.0)[2] - 0.6 * p.root_chord
        legs = {
            "front_gear": (0.0, nose_z),
            "left_gear": (-0.6 * p.radius, main_z),
            "right_gear": (0.6 * p.radius, main_z),
        }
        for name, (x, z) in legs.items():
            cy, rx, ry = b.at(z)
            bottom = cy - ry * np.sqrt(max(1.0 - (x / rx) ** 2, 0.0)) - ground
            top = bottom + 0.3 * ry
            width = p.wheel_radius * (0.5 if name == "front_gear" else 0.7)
            geometry[name] = _gear_leg(x, z, top, p.wheel_radius, width)
            images[name] = _gear_texture(p.wheel_radius, top, size)
            materials[name] = "tyre"
    else:
        geometry = {k: (v - [0.0, lowest, 0.0], f, uv) for k, (v, f, uv) in geometry.items()}
    return geometry, images, materials


def plane_shape(seed: int, index: int, texture_size: int = 256) -> ProceduralShape:
    """A procedural aeroplane: number `index` of the data set with base `seed` (a pure function of both).

    Returns geometry {part: (vertices (N, 3) metres, faces (F, 3), uv (N, 2))} in the plane category's part
    names (y up, +z nose, left = -x, wheels or lowest point at y = 0), images {part: (S, S, 4) uint8} with
    S = `texture_size`, materials, the style ("airliner", "jet", "prop", "delta") and params
    (asdict(PlaneParams)).
    """
    p = _plane_params(np.random.default_rng([seed, index, 7]))
    geometry, images, materials = _assemble(p, texture_size)
    return ProceduralShape(geometry=geometry, images=images, materials=materials, style=p.style, params=asdict(p))
