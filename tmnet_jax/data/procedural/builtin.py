"""A few built-in shapes made of analytic primitives (fixtures of the geometry and import tests).

Coordinates: y up, +z front, floor at y = 0, sizes in metres. Chair legs are
numbered leg_ver_1 front-left, leg_ver_2 front-right, leg_ver_3 back-left,
leg_ver_4 back-right (left = -x); arms hand_1 left, hand_2 right. Table legs:
left_leg1 front-left, left_leg2 back-left, right_leg1 front-right, right_leg2 back-right.
"""

from __future__ import annotations

from typing import Callable

from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.mesh_io import Mesh


def _chair_legs(half_x: float, half_z: float, height: float, leg) -> dict[str, Mesh]:
    spots = {
        "leg_ver_1": (-half_x, half_z),
        "leg_ver_2": (half_x, half_z),
        "leg_ver_3": (-half_x, -half_z),
        "leg_ver_4": (half_x, -half_z),
    }
    return {name: leg((x, 0.5 * height, z), name) for name, (x, z) in spots.items()}


def simple_chair() -> tuple[str, dict[str, Mesh]]:
    """Square seat, curved solid back, four round legs."""
    parts = {
        "seat": P.translated(P.box((0.46, 0.05, 0.44)), (0, 0.445, 0), "seat"),
        "back": P.translated(P.curved_slab(0.44, 0.42, 0.04, 0.08), (0, 0.69, -0.2), "back"),
    }
    parts.update(_chair_legs(0.19, 0.18, 0.42, lambda c, n: P.translated(P.cylinder(0.02, 0.42), c, n)))
    return "simple_chair", parts


def slatted_armchair() -> tuple[str, dict[str, Mesh]]:
    """Seat, a back of five vertical slats between two rails, square legs, two arms on posts."""
    rails = [P.box((0.5, 0.05, 0.04), center=(0, y, 0)) for y in (-0.2, 0.2)]
    slats = [P.box((0.04, 0.36, 0.03), center=(x, 0, 0)) for x in (-0.2, -0.1, 0.0, 0.1, 0.2)]
    back = P.translated(P.combine(rails + slats, "back"), (0, 0.72, -0.21), "back")

    def arm(x: float, name: str) -> Mesh:
        rest = P.box((0.05, 0.05, 0.42), center=(0, 0.19, 0))
        post = P.box((0.04, 0.18, 0.04), center=(0, 0.09, 0.17))  # stands on the seat
        return P.translated(P.combine([rest, post], name), (x, 0.49, 0.0), name)

    parts = {
        "back": back,
        "seat": P.translated(P.box((0.5, 0.06, 0.46)), (0, 0.46, 0), "seat"),
        "hand_1": arm(-0.23, "hand_1"),
        "hand_2": arm(0.23, "hand_2"),
    }
    parts.update(_chair_legs(0.21, 0.19, 0.43, lambda c, n: P.translated(P.box((0.045, 0.43, 0.045)), c, n)))
    return "slatted_armchair", parts


def round_table() -> tuple[str, dict[str, Mesh]]:
    """A round top on four tapered, slightly splayed legs."""
    parts = {"surface": P.cylinder(0.45, 0.04, center=(0, 0.72, 0), sections=64)}
    spots = {
        "left_leg1": (-0.22, 0.22),
        "left_leg2": (-0.22, -0.22),
        "right_leg1": (0.22, 0.22),
        "right_leg2": (0.22, -0.22),
    }
    for name, (x, z) in spots.items():
        leg = P.tapered_bent_box((0.05, 0.7, 0.05), taper=0.4, bend=0.0)
        parts[name] = P.translated(leg, (x, 0.35, z), name)
    return "round_table", parts


# Material colors (RGBA in [0, 1]) of the built-in shapes' parts, by part-name prefix.
PART_COLORS = {
    "back": (0.62, 0.16, 0.12, 1.0),
    "seat": (0.85, 0.62, 0.25, 1.0),
    "leg": (0.28, 0.18, 0.10, 1.0),
    "hand": (0.45, 0.30, 0.18, 1.0),
    "surface": (0.70, 0.52, 0.32, 1.0),
    "left_leg": (0.25, 0.25, 0.28, 1.0),
    "right_leg": (0.25, 0.25, 0.28, 1.0),
}


def part_color(part: str) -> tuple[float, float, float, float]:
    """The built-in material color of a part (longest matching name prefix)."""
    matches = [k for k in PART_COLORS if part.startswith(k)]
    return PART_COLORS[max(matches, key=len)] if matches else (0.7, 0.7, 0.7, 1.0)


BUILTIN_SHAPES: dict[str, tuple[str, Callable[[], tuple[str, dict[str, Mesh]]]]] = {
    "simple_chair": ("chair", simple_chair),
    "slatted_armchair": ("chair", slatted_armchair),
    "round_table": ("table", round_table),
}
