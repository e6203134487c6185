"""The colour of each part name in renders that show part labels (galleries, viewers, import reviews)."""

from __future__ import annotations

# One color per part name (RGBA in [0, 1]); the legend of label renders.
LABEL_COLORS = {
    "back": (0.85, 0.15, 0.15, 1),
    "seat": (0.95, 0.80, 0.10, 1),
    "leg_ver_1": (0.15, 0.35, 0.90, 1),
    "leg_ver_2": (0.10, 0.70, 0.30, 1),
    "leg_ver_3": (0.10, 0.75, 0.85, 1),
    "leg_ver_4": (0.60, 0.25, 0.80, 1),
    "hand_1": (0.95, 0.50, 0.10, 1),
    "hand_2": (0.95, 0.55, 0.80, 1),
    "surface": (0.95, 0.80, 0.10, 1),
    "left_leg1": (0.15, 0.35, 0.90, 1),
    "left_leg2": (0.10, 0.75, 0.85, 1),
    "left_leg3": (0.35, 0.45, 0.65, 1),
    "left_leg4": (0.05, 0.15, 0.45, 1),
    "right_leg1": (0.10, 0.70, 0.30, 1),
    "right_leg2": (0.60, 0.25, 0.80, 1),
    "right_leg3": (0.50, 0.65, 0.20, 1),
    "right_leg4": (0.85, 0.35, 0.60, 1),
    # cars and planes ("body" is both)
    "body": (0.85, 0.15, 0.15, 1),
    "left_front_wheel": (0.15, 0.35, 0.90, 1),
    "right_front_wheel": (0.10, 0.70, 0.30, 1),
    "left_back_wheel": (0.10, 0.75, 0.85, 1),
    "right_back_wheel": (0.60, 0.25, 0.80, 1),
    "left_mirror": (0.95, 0.50, 0.10, 1),
    "right_mirror": (0.95, 0.80, 0.10, 1),
    "left_wing": (0.15, 0.35, 0.90, 1),
    "right_wing": (0.10, 0.70, 0.30, 1),
    "left_tail": (0.10, 0.75, 0.85, 1),
    "right_tail": (0.60, 0.25, 0.80, 1),
    "up_tail": (0.95, 0.80, 0.10, 1),
    "down_tail": (0.55, 0.35, 0.15, 1),
    "front_gear": (0.30, 0.30, 0.30, 1),
    "left_gear": (0.45, 0.45, 0.45, 1),
    "right_gear": (0.20, 0.20, 0.20, 1),
    "left_engine1": (0.95, 0.50, 0.10, 1),
    "right_engine1": (0.85, 0.35, 0.60, 1),
    "left_engine2": (0.50, 0.65, 0.20, 1),
    "right_engine2": (0.05, 0.15, 0.45, 1),
}
UNLABELLED = (0.6, 0.6, 0.6, 1)


def label_color(name: str) -> tuple[float, float, float, float]:
    """The label colour (RGBA in [0, 1]) of a part name; grey for a name without one."""
    return LABEL_COLORS.get(name, UNLABELLED)
