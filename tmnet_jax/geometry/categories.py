"""Shape categories: semantic part lists (seed part first), box grids, channels.

Numbers from docs/representation.md#categories-and-parts (the authors' part order).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from tmnet_jax.errors import UnknownCategoryError, UnknownPartError


@dataclass(frozen=True)
class Category:
    """A shape category.

    name: category name. parts: semantic part names, the seed part first.
    grid: template box vertices per box edge along (x, y, z); y is up, +z is front.
    channels: texture channels (4 = RGBA, 3 = RGB for cars, which have no holes).
    """

    name: str
    parts: tuple[str, ...]
    grid: tuple[int, int, int]
    channels: int = 4

    @property
    def seed(self) -> str:
        """The seed part: its texture is sampled first and conditions the others."""
        return self.parts[0]

    @property
    def num_parts(self) -> int:
        return len(self.parts)

    @property
    def structure_size(self) -> int:
        """Length of one part's structure code: 2n + 9."""
        return 2 * self.num_parts + 9

    def part_index(self, part: str) -> int:
        try:
            return self.parts.index(part)
        except ValueError:
            raise UnknownPartError(part, self.name, self.parts) from None


CATEGORIES: dict[str, Category] = {
    "chair": Category(
        "chair",
        ("back", "seat", "leg_ver_1", "leg_ver_2", "leg_ver_3", "leg_ver_4", "hand_1", "hand_2"),
        (20, 20, 20),
    ),
    "table": Category(
        "table",
        ("surface",) + tuple(f"left_leg{i}" for i in range(1, 5)) + tuple(f"right_leg{i}" for i in range(1, 5)),
        (20, 20, 20),
    ),
    "car": Category(
        "car",
        (
            "body",
            "left_front_wheel",
            "right_front_wheel",
            "left_back_wheel",
            "right_back_wheel",
            "left_mirror",
            "right_mirror",
        ),
        (41, 41, 41),
        channels=3,
    ),
    "plane": Category(
        "plane",
        (
            "body",
            "left_wing",
            "right_wing",
            "left_tail",
            "right_tail",
            "up_tail",
            "down_tail",
            "front_gear",
            "left_gear",
            "right_gear",
            "left_engine1",
            "right_engine1",
            "left_engine2",
            "right_engine2",
        ),
        (20, 14, 50),
    ),
}


def get_category(name: str | Category) -> Category:
    """Look up a category by name; raises UnknownCategoryError for an unknown name."""
    if isinstance(name, Category):
        return name
    try:
        return CATEGORIES[name]
    except (KeyError, TypeError):
        raise UnknownCategoryError(str(name), tuple(CATEGORIES)) from None


def _family(part: str) -> str:
    """A part's name without left / right prefixes and copy numbers: leg_ver_3 -> leg_ver, right_leg2 -> leg."""
    name = re.sub(r"^(left|right)_", "", part)
    return re.sub(r"_?\d+$", "", name)


def part_groups(category: str | Category, share: bool = True) -> dict[str, tuple[str, ...]]:
    """Which parts one PartVAE models: {group name: part names} in part order.

    share=True: left / right and numbered copies of a part share one model (chair:
    back, seat, leg_ver (4 legs), hand (2 arms)); share=False: one model per part.
    """
    cat = get_category(category)
    if not share:
        return {p: (p,) for p in cat.parts}
    groups: dict[str, tuple[str, ...]] = {}
    for part in cat.parts:
        groups[_family(part)] = groups.get(_family(part), ()) + (part,)
    return groups


# Chair parts are numbered, not named by side: leg_ver_1 / 2 front-left / front-right, 3 / 4 back-left / back-right.
_CHAIR_MIRROR = {"hand_1": "hand_2", "leg_ver_1": "leg_ver_2", "leg_ver_3": "leg_ver_4"}


def mirror_part(category: str, part: str) -> str:
    """The name a part takes when its shape is mirrored left to right (x -> -x): left_* and right_* swap, and
    so do a chair's arms and left / right legs; the others keep their names."""
    get_category(category).part_index(part)  # UnknownPartError for a name the category lacks
    pairs = _CHAIR_MIRROR | {v: k for k, v in _CHAIR_MIRROR.items()}
    if part in pairs:
        return pairs[part]
    if part.startswith("left_"):
        return "right_" + part[len("left_") :]
    if part.startswith("right_"):
        return "left_" + part[len("right_") :]
    return part
