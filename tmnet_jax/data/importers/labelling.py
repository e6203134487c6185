"""Naming the parts of an imported chair or table: geometric rules over its pieces, after cutting the pieces that
hold several parts.

A model arrives as pieces (connected components, or the groups of its file) in the metric frame of
`to_metric_frame`: y up, +z front, standing on y = 0. Two steps name its parts:

1. **Segmentation** (`segment_chair`, `segment_table`). The model's horizontal surfaces give its levels: for a
   chair the seat's top (the highest upward-facing surface near mid-height with at least half the area of the
   largest, so that a cushion wins over the frame it hides; measured in the middle of the model so that arm
   rests do not count) and underside; for a table the underside of its top. Every face falls
   in a zone: for chairs above the seat (the back at the rear, an arm at each side in front of the back), the
   seat's band, or below it (the legs); for tables the top or below it. A piece with more than
   MIXED_FRACTION of its area in a second zone holds several parts and is cut along the zones (whole triangles,
   see geometry/segmentation.py). A piece below the seat or top that spans all four quadrants with an empty
   middle (legs joined by stretchers or rails) is cut into quadrants; one with a solid middle (a pedestal, a
   star base) stays whole.
2. **Naming** (`label_chair`, `label_table`), the rules of the module docstring of sh3f_import: seat, back,
   arms and legs by position relative to the seat; surface and legs relative to the top. Pieces no rule
   claims (stretchers, aprons, screws) join the nearest named part.

`label_parts` runs both and, when the rules cannot name the segmented pieces, tries the pieces as they came;
the result says which worked. When neither does, the LabelError carries both reasons.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.segmentation import face_frames, horizontal_level, quadrant_labels, split_by_labels
from tmnet_jax.geometry.textured import TexturedMesh, concatenate

# A piece is cut when its second largest zone holds more than this share of its area, or more than
# MIXED_MODEL_FRACTION of the whole model's area (the small legs of a big table top).
MIXED_FRACTION = 0.1
MIXED_MODEL_FRACTION = 0.02
# A leg frame is cut into quadrants when less than this share of its area lies in its middle.
HOLLOW_FRACTION = 0.1


class LabelError(TmnetError, ValueError):
    """The parts of a model could not be named by the rules."""


@dataclass(frozen=True)
class Piece:
    """Bounding-box descriptors of one piece, or of several taken together (world units, y up)."""

    indices: tuple[int, ...]
    lo: np.ndarray
    hi: np.ndarray
    area: float

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def extent(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def side_fill(self) -> float:
        """Surface area over twice the area of its bounding box's side (y-z) face: ~1 for a
        solid side panel, much less for an open frame of legs and rails."""
        return self.area / max(2.0 * self.extent[1] * self.extent[2], 1e-12)

    def union(self, other: "Piece") -> "Piece":
        """This piece and `other` as one."""
        return Piece(
            self.indices + other.indices,
            np.minimum(self.lo, other.lo),
            np.maximum(self.hi, other.hi),
            self.area + other.area,
        )


@dataclass(frozen=True)
class Labelling:
    """The named parts of a model: `pieces` (the meshes that were named), `parts` {part name: piece indices},
    `segmented` (True when the pieces are the cut ones) and `notes` (why the other way did not work, if tried)."""

    pieces: list[TexturedMesh]
    parts: dict[str, list[int]]
    segmented: bool
    notes: tuple[str, ...] = ()


def describe_pieces(meshes: list[TexturedMesh]) -> list[Piece]:
    """The bounding-box descriptors of meshes, piece k for meshes[k]."""
    out = []
    for k, m in enumerate(meshes):
        _, _, areas = face_frames(m)
        out.append(Piece((k,), m.vertices.min(0), m.vertices.max(0), float(areas.sum())))
    return out


def _gap(p: Piece, q: Piece, axes=slice(None)) -> float:
    """Distance between two bounding boxes over the given axes (0 when they overlap)."""
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(p.lo - q.hi, q.lo - p.hi))[axes]))


def _nearest_named(piece: Piece, named: dict[str, list[Piece]]) -> str:
    return min(named, key=lambda name: min(_gap(piece, q) for q in named[name]))


def name_remaining(named: dict[str, list[Piece]], rest: list[Piece]) -> dict[str, list[int]]:
    """{part: piece indices} of the named pieces, each piece of `rest` not yet named joining the nearest part."""
    taken = {id(p) for group in named.values() for p in group}
    for p in rest:
        if id(p) not in taken:
            named[_nearest_named(p, named)].append(p)
    return {name: sorted(i for p in group for i in p.indices) for name, group in named.items()}


def _seat(pieces: list[Piece], lo: np.ndarray, hi: np.ndarray, seat_top: float | None) -> Piece:
    """The seat: the largest roughly horizontal slab near mid-height (of those whose top is at seat_top, when
    known and one is), with the slabs beside it at its height (the slats of a slatted seat)."""
    height = hi[1] - lo[1]
    slabs = [
        p
        for p in pieces
        if p.extent[1] < 0.6 * max(p.extent[0], p.extent[2]) and 0.15 * height < p.center[1] - lo[1] < 0.7 * height
    ]
    if not slabs:
        raise LabelError("no seat: no roughly horizontal slab near mid-height")
    slabs = [p for p in slabs if p.lo[1] > lo[1] + 0.05 * height] or slabs  # a base on the floor is no seat
    if seat_top is not None:
        slabs = [p for p in slabs if abs(p.hi[1] - seat_top) < 0.08 * height] or slabs
    seat = max(slabs, key=lambda p: p.extent[0] * p.extent[2])
    level = seat.center[1]  # of the largest slab: a growing seat must not drift down onto a base
    others = [p for p in slabs if p is not seat]
    grown = True
    while grown:
        grown = False
        for p in list(others):
            reach = 0.15 * max(seat.extent[0], seat.extent[2])
            if abs(p.center[1] - level) < 0.05 * height and _gap(p, seat, [0, 2]) < reach:
                seat, grown = seat.union(p), True
                others.remove(p)
    # compared with what stands above the floor: a wide star base or sled frame does not make the seat small
    upper = [p for p in pieces if p.center[1] > lo[1] + 0.25 * height] or pieces
    width = max(p.hi[0] for p in upper) - min(p.lo[0] for p in upper)
    depth = max(p.hi[2] for p in upper) - min(p.lo[2] for p in upper)
    if seat.extent[0] < 0.4 * width or seat.extent[2] < 0.3 * depth:
        raise LabelError(
            "no seat: the largest horizontal slab is too small to be the seat (seat and back may be one piece)"
        )
    return seat


def label_chair(pieces: list[Piece], seat_top: float | None = None) -> dict[str, list[int]]:
    """{part name: piece indices} of a chair; LabelError when there is no seat, no back, or no legs under a seat
    that does not reach the floor. seat_top: the height of the seat's surface when known (segment_chair)."""
    lo = np.min([p.lo for p in pieces], 0)
    hi = np.max([p.hi for p in pieces], 0)
    height = hi[1] - lo[1]
    length = max(hi[0] - lo[0], hi[2] - lo[2])
    if height < 0.4 * length:
        raise LabelError(f"too flat for a chair: {height:.2f} high and {length:.2f} long (a car, a bench?)")
    seat = _seat(pieces, lo, hi, seat_top)
    in_seat = set(seat.indices)
    named: dict[str, list[Piece]] = {"seat": [seat]}
    sc, s_hi = seat.center, seat.hi
    half_w = 0.5 * max(seat.extent[0], 1e-9)
    rest = [p for p in pieces if not in_seat.intersection(p.indices)]
    back = [
        p
        for p in rest
        if p.center[1] > s_hi[1] and p.center[2] < sc[2] - 0.1 * seat.extent[2] and p.extent[1] > 0.45 * p.extent[2]
    ]
    if not back:
        raise LabelError("no back: nothing stands above the rear of the seat")
    if max(p.hi[0] for p in back) - min(p.lo[0] for p in back) < 0.4 * seat.extent[0]:
        raise LabelError("no back: what stands behind the seat is too narrow to be a back")
    # a piece at a side of the back reaching well in front of the back's largest piece is an arm rest
    main = max(back, key=lambda p: p.area)
    back = [
        p
        for p in back
        if p is main or abs(p.center[0] - sc[0]) < 0.55 * half_w or p.center[2] < main.hi[2] + 0.1 * seat.extent[2]
    ]
    named["back"] = back
    back_front = max(p.hi[2] for p in back)
    floor = lo[1] + 0.1 * height
    # arms rise above the seat at its sides and reach forward; one that reaches the floor must be a solid side panel
    # (as deep as half the seat), else it is a leg frame that continues up into an arm rest
    arms = [
        p
        for p in rest
        if p not in back
        and p.hi[1] > s_hi[1] + 0.02 * height
        and p.hi[2] > sc[2]  # reaches past the seat's middle (a back post leaning forward does not)
        and abs(p.center[0] - sc[0]) > 0.55 * half_w
        and (
            p.lo[1] > floor
            and p.center[2] > back_front - 0.05 * seat.extent[2]
            or p.extent[2] > 0.5 * seat.extent[2]
            and p.side_fill > 0.6
        )
    ]
    for name, side in (("hand_1", -1.0), ("hand_2", 1.0)):
        chosen = [p for p in arms if np.sign(p.center[0] - sc[0]) == side]
        if chosen:
            named[name] = chosen
    taken = {id(p) for group in named.values() for p in group}
    # legs: what stands below the seat and reaches down towards the floor (a pedestal or star base too)
    legs = [p for p in rest if id(p) not in taken and p.center[1] < s_hi[1] and p.lo[1] < floor]
    quadrant = {(-1.0, 1.0): "leg_ver_1", (1.0, 1.0): "leg_ver_2", (-1.0, -1.0): "leg_ver_3", (1.0, -1.0): "leg_ver_4"}
    for p in legs:
        offset = p.center - sc
        if abs(offset[0]) < 0.25 * half_w and abs(offset[2]) < 0.25 * half_w:
            named.setdefault("leg_ver_1", []).append(p)  # a central pedestal
            continue
        key = (np.sign(offset[0]) or -1.0, np.sign(offset[2]) or 1.0)
        named.setdefault(quadrant[key], []).append(p)
    ahead = [p for p in legs if p.lo[2] > seat.hi[2] + 0.1 * seat.extent[2] and p.area > 0.1 * seat.area]
    if ahead:
        raise LabelError("a separate object stands on the floor in front of the seat (a footstool?)")
    if not any(name.startswith("leg") for name in named) and seat.lo[1] > floor:
        raise LabelError("no legs: nothing below the seat reaches the floor as a separate piece")
    return name_remaining(named, rest)


def label_table(pieces: list[Piece]) -> dict[str, list[int]]:
    """{part name: piece indices} of a table; LabelError when there is no top or nothing under it."""
    lo = np.min([p.lo for p in pieces], 0)
    hi = np.max([p.hi for p in pieces], 0)
    height = hi[1] - lo[1]
    tops = [
        p
        for p in pieces
        if p.hi[1] > hi[1] - 0.15 * height
        and p.extent[1] < 0.5 * max(p.extent[0], p.extent[2])
        and p.extent[1] < 0.5 * height  # a frame of legs under the top is as low as it is wide, but tall
    ]
    if not tops:
        raise LabelError("no surface: no horizontal slab at the top")
    top = max(tops, key=lambda p: p.extent[0] * p.extent[2])
    surface = [top] + [p for p in tops if p is not top and p.lo[1] > top.lo[1] - 0.05 * height]
    named: dict[str, list[Piece]] = {"surface": surface}
    tc = top.center
    rest = [p for p in pieces if p not in surface]
    legs = [p for p in rest if p.center[1] < top.lo[1] and p.extent[1] > 0.4 * (top.lo[1] - lo[1])]
    for side, prefix in ((-1.0, "left_leg"), (1.0, "right_leg")):
        group = sorted([p for p in legs if (np.sign(p.center[0] - tc[0]) or -1.0) == side], key=lambda p: -p.center[2])
        if len(group) > 4:  # more than four pieces on a side: keep the four largest as legs
            group = sorted(sorted(group, key=lambda p: -p.area)[:4], key=lambda p: -p.center[2])
        for k, p in enumerate(group, start=1):
            named[f"{prefix}{k}"] = [p]
    if len(named) == 1:
        raise LabelError("no legs: nothing below the top is a separate piece (top and legs may be one piece)")
    return name_remaining(named, rest)


def _zone_areas(zones: np.ndarray, areas: np.ndarray) -> np.ndarray:
    return np.bincount(zones, weights=areas, minlength=int(zones.max()) + 1)


def _cut_mixed(
    meshes: list[TexturedMesh], zone_of, below_zone: int, center: np.ndarray, half: np.ndarray
) -> list[TexturedMesh]:
    """Cut each mesh along the zones zone_of(centroids) -> (F,) when it is mixed; then cut hollow leg frames (the
    pieces mostly in below_zone spanning all four quadrants around center (3,)) into quadrants. half: (2,) the
    x and z half sizes of the middle, in world units."""
    out = []
    model_area = sum(float(face_frames(m)[2].sum()) for m in meshes)
    for mesh in meshes:
        centroids, _, areas = face_frames(mesh)
        zones = zone_of(centroids)
        second = np.sort(_zone_areas(zones, areas))[::-1][1:2].sum()
        mixed = second > MIXED_FRACTION * areas.sum() or second > MIXED_MODEL_FRACTION * model_area
        pieces = split_by_labels(mesh, zones) if mixed else [mesh]
        for piece in pieces:
            c, _, a = face_frames(piece)
            z = zone_of(c)
            below = _zone_areas(z, a)[below_zone] / max(float(a.sum()), 1e-30) if below_zone <= z.max() else 0.0
            quadrants = quadrant_labels(c, center)
            middle = (np.abs(c[:, 0] - center[0]) < half[0]) & (np.abs(c[:, 2] - center[2]) < half[1])
            hollow = a[middle].sum() < HOLLOW_FRACTION * a.sum()
            if below > 0.5 and len(np.unique(quadrants)) == 4 and hollow:
                out.extend(split_by_labels(piece, quadrants))
            else:
                out.append(piece)
    return out


def segment_chair(meshes: list[TexturedMesh]) -> tuple[list[TexturedMesh], float]:
    """(pieces, seat_top): the chair's pieces with every mixed piece cut into back, arms, seat and legs zones
    (module docstring), and the height of the seat's surface; LabelError when no seat level is found."""
    whole = concatenate(meshes)
    c, n, a = face_frames(whole)
    lo, hi = whole.vertices.min(0), whole.vertices.max(0)
    height, width = hi[1] - lo[1], hi[0] - lo[0]
    cx = 0.5 * (lo[0] + hi[0])
    middle = np.abs(c[:, 0] - cx) < 0.3 * width
    seat_range = (lo[1] + 0.15 * height, lo[1] + 0.75 * height)
    top = horizontal_level(c, n, a, "up", seat_range, middle, 0.01 * height, highest_share=0.5)
    if top is None:
        raise LabelError("no seat: no upward-facing surface near mid-height")
    seat_top = top[0]
    if seat_top < lo[1] + 0.3 * height:
        raise LabelError(f"a floor chair: its seat surface is at {(seat_top - lo[1]) / height:.0%} of its height")
    under = horizontal_level(c, n, a, "down", (seat_top - 0.3 * height, seat_top - 0.005 * height), middle)
    seat_bottom = under[0] if under is not None else seat_top - 0.05 * height
    above_y, below_y = seat_top + 0.03 * height, seat_bottom - 0.01 * height
    band = (c[:, 1] >= below_y) & (c[:, 1] <= above_y)
    if not band.any():
        raise LabelError("no seat: nothing at the height of the seat surface")
    x_lo, x_hi = np.percentile(c[band, 0], [2, 98])
    z_lo, z_hi = np.percentile(c[band, 2], [2, 98])
    center = np.array([0.5 * (x_lo + x_hi), seat_top, 0.5 * (z_lo + z_hi)])
    half_w, half_d = 0.5 * (x_hi - x_lo), 0.5 * (z_hi - z_lo)
    high = (c[:, 1] > seat_top + 0.25 * (hi[1] - seat_top)) & (np.abs(c[:, 0] - center[0]) < 0.4 * half_w)
    back_front = float(np.percentile(c[high, 2], 95)) if high.any() else None

    def zone_of(centroids: np.ndarray) -> np.ndarray:
        """0 back, 1 left arm, 2 right arm, 3 seat, 4 legs."""
        y, x, z = centroids[:, 1], centroids[:, 0], centroids[:, 2]
        zones = np.where(y > above_y, 0, np.where(y < below_y, 4, 3))
        if back_front is not None:
            arm = (y > above_y) & (np.abs(x - center[0]) > 0.6 * half_w) & (z > back_front + 0.1 * half_d)
            zones = np.where(arm, np.where(x < center[0], 1, 2), zones)
        return zones

    return _cut_mixed(meshes, zone_of, 4, center, np.array([0.3 * half_w, 0.3 * half_d])), seat_top


def segment_table(meshes: list[TexturedMesh]) -> list[TexturedMesh]:
    """The table's pieces with every piece that holds top and legs cut at the top's underside, and hollow leg
    frames cut into quadrants (module docstring)."""
    whole = concatenate(meshes)
    c, n, a = face_frames(whole)
    lo, hi = whole.vertices.min(0), whole.vertices.max(0)
    height = hi[1] - lo[1]
    under = horizontal_level(c, n, a, "down", (lo[1] + 0.4 * height, hi[1] - 0.002 * height), None, 0.01 * height)
    underside = under[0] if under is not None else hi[1] - 0.06 * height
    cut_y = underside - 0.01 * height
    top = c[:, 1] >= cut_y
    x_lo, x_hi = np.percentile(c[top, 0], [2, 98])
    z_lo, z_hi = np.percentile(c[top, 2], [2, 98])
    center = np.array([0.5 * (x_lo + x_hi), underside, 0.5 * (z_lo + z_hi)])

    def zone_of(centroids: np.ndarray) -> np.ndarray:
        """0 top, 1 legs."""
        return (centroids[:, 1] < cut_y).astype(np.int64)

    return _cut_mixed(meshes, zone_of, 1, center, np.array([0.15 * (x_hi - x_lo), 0.15 * (z_hi - z_lo)]))


def label_parts(meshes: list[TexturedMesh], category: str) -> Labelling:
    """Segment and name the pieces of a chair or table (module docstring); LabelError with both reasons when
    neither the cut pieces nor the pieces as they came can be named."""
    label = label_chair if category == "chair" else label_table
    try:
        if category == "chair":
            cut, seat_top = segment_chair(meshes)
            return Labelling(cut, label_chair(describe_pieces(cut), seat_top), True)
        cut = segment_table(meshes)
        return Labelling(cut, label_table(describe_pieces(cut)), True)
    except LabelError as exc:
        segmented_reason = str(exc)
    try:
        parts = label(describe_pieces(meshes))
    except LabelError as exc:
        if str(exc) == segmented_reason:
            raise
        raise LabelError(f"{segmented_reason} (after segmentation); {exc} (as modelled)") from None
    return Labelling(list(meshes), parts, False, (f"segmented pieces: {segmented_reason}",))
