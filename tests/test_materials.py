"""Procedural materials: format, determinism, seamless tiling, per-kind structure, style/role correlations."""

from collections import Counter

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from tmnet_jax.data.procedural import materials as M

KINDS = tuple(M.MATERIALS)
CHAIR_ROLES = {"back": "back", "seat": "seat", "hand_1": "arm", "hand_2": "arm"} | {
    f"leg_ver_{i}": "leg" for i in range(1, 5)
}
TABLE_ROLES = {"surface": "surface"} | {f"{side}_leg{i}": "table_leg" for side in ("left", "right") for i in (1, 2)}


def palette(style="upholstered", seed=0):
    return M.Palette.random(np.random.default_rng(seed), style)


def texture(kind, seed=0, style="upholstered", size=256):
    return M.make_texture(kind, np.random.default_rng(seed), palette(style, seed), size)


def luminance(img):
    return img[..., :3].astype(float) @ np.array([0.2126, 0.7152, 0.0722])


def seam_ratio(img, axis):
    """Mean |last - first| line difference over the mean adjacent interior difference along `axis` (1: columns)."""
    a = np.moveaxis(img[..., :3].astype(float), axis, 0)
    interior = np.abs(np.diff(a, axis=0)).mean()
    seam = np.abs(a[-1] - a[0]).mean()
    return seam / interior if interior > 0 else (0.0 if seam == 0 else np.inf)


# "~2x the typical interior difference": 2.5, because for a periodic texture the seam is just
# one more column pair, and for wood, whose rings make column differences uneven, about 1-2% of
# seeds put a ring flank at the seam (ratios up to ~2.3). Non-tiling textures score far higher
# (see test_seam_check_catches_non_periodic_textures).
SEAM_LIMIT = 2.5


# ----------------------------------------------------------------------------- every kind


def test_materials_are_the_six_kinds():
    assert set(KINDS) == {"wood_grain", "fabric_weave", "painted_metal", "stripes", "checks", "noise"}


@pytest.mark.parametrize("kind", KINDS)
def test_format_and_determinism(kind):
    img = texture(kind, seed=1)
    assert img.shape == (256, 256, 4) and img.dtype == np.uint8
    assert (img[..., 3] == 255).all()
    assert np.array_equal(img, texture(kind, seed=1))
    assert not np.array_equal(img, texture(kind, seed=2))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("style", M.STYLES)
def test_not_constant(kind, style):
    for seed in range(3):
        lum = luminance(texture(kind, seed, style))
        if kind == "painted_metal":
            assert 0.5 < lum.std() < 6.0, "painted metal: fine variation, but nearly uniform"
            assert len(np.unique(lum)) > 20
        else:
            assert lum.std() > 2.0


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("size", [256, 100])
def test_tiles_seamlessly(kind, size):
    for style in M.STYLES:
        for seed in range(3):
            img = texture(kind, seed, style, size)
            assert img.shape == (size, size, 4)
            assert seam_ratio(img, axis=1) <= SEAM_LIMIT, f"{kind} {style} seed {seed}: column seam"
            assert seam_ratio(img, axis=0) <= SEAM_LIMIT, f"{kind} {style} seed {seed}: row seam"


def test_seam_check_catches_non_periodic_textures():
    ramp = np.broadcast_to(np.linspace(0, 255, 256).astype(np.uint8)[None, :, None], (256, 256, 4))
    assert seam_ratio(ramp, axis=1) > 100
    # Smooth noise filtered without wrap-around: the edges do not continue into each other.
    field = gaussian_filter(np.random.default_rng(0).standard_normal((256, 256)), 1.5, mode="reflect")
    grey = np.rint(np.interp(field, (field.min(), field.max()), (0, 255))).astype(np.uint8)
    assert seam_ratio(np.repeat(grey[..., None], 4, axis=-1), axis=1) > 1.5 * SEAM_LIMIT


# ----------------------------------------------------------------------------- structure per kind


@pytest.mark.parametrize("seed", range(4))
def test_wood_grain_runs_along_the_rows(seed):
    lum = luminance(texture("wood_grain", seed, "wooden"))
    across = np.abs(np.diff(lum, axis=1)).mean()
    along = np.abs(np.diff(lum, axis=0)).mean()
    assert across > 4.0 * along
    # Ring bands: the column means vary (not just fibre noise that averages out along the board).
    assert lum.mean(axis=0).std() > 3.0


def test_wood_grain_uses_the_palette_woods():
    pal = palette("wooden", 3)
    img = texture("wood_grain", 3, "wooden").reshape(-1, 4)[:, :3].astype(float) / 255
    light, dark = np.asarray(pal.wood), np.asarray(pal.wood_dark)
    # Every pixel lies near the segment from wood to wood_dark.
    t = np.clip((img - light) @ (dark - light) / np.sum((dark - light) ** 2), -0.2, 1.2)
    off = np.linalg.norm(img - (light + t[:, None] * (dark - light)), axis=1)
    assert np.percentile(off, 99) < 0.05


def spectral_peak(lum, axis, lowest, highest):
    """(period in px, prominence) of the strongest frequency in [lowest, highest) cycles per image of
    the mean 1-D power spectrum along `axis`; prominence: its power over the median power of the
    frequencies 2..8 away from it (a sharp periodicity scores far above a smooth spectrum)."""
    power = (np.abs(np.fft.rfft(lum - lum.mean(), axis=axis)) ** 2).mean(axis=1 - axis)
    f = lowest + int(np.argmax(power[lowest:highest]))
    near = np.r_[power[max(1, f - 8) : max(1, f - 1)], power[f + 2 : f + 9]]
    return lum.shape[axis] / f, power[f] / np.median(near)


@pytest.mark.parametrize("seed", range(4))
def test_fabric_has_a_thread_periodicity(seed):
    lum = luminance(texture("fabric_weave", seed, M.STYLES[seed % 4]))
    for axis in (0, 1):
        # Threads are 4-8 px wide; the weave repeats every 2 (plain) or 4 (twill) threads.
        assert spectral_peak(lum, axis, 256 // 9, 256 * 2 // 7)[1] > 30.0, "sharp peak at the thread frequency"
        period, prominence = spectral_peak(lum, axis, 4, 129)
        assert 3.0 <= period <= 33.0 and prominence > 30.0, "the dominant periodicity is the weave"


def test_thread_periodicity_check_rejects_noise():
    lum = luminance(texture("noise", 0))
    assert spectral_peak(lum, 1, 256 // 9, 256 * 2 // 7)[1] < 30.0
    assert spectral_peak(lum, 1, 4, 129)[1] < 30.0


@pytest.mark.parametrize("seed", range(8))
def test_stripes_are_flat_bands(seed):
    img = texture("stripes", seed, M.STYLES[seed % 4])
    colors = np.unique(img.reshape(-1, 4), axis=0)
    assert 2 <= len(colors) <= 3
    rows_constant = (img == img[:, :1]).all()
    columns_constant = (img == img[:1, :]).all()
    assert rows_constant != columns_constant


def test_stripes_orientation_varies():
    orientations = {bool((texture("stripes", s) == texture("stripes", s)[:, :1]).all()) for s in range(12)}
    assert orientations == {True, False}


def cell_centers(line):
    """Midpoints of the runs of equal color in a (n, 4) pixel line that lie between two color changes."""
    changes = np.flatnonzero((line[1:] != line[:-1]).any(axis=1)) + 1
    return ((changes[:-1] + changes[1:]) // 2), np.diff(changes)


@pytest.mark.parametrize("seed", range(8))
def test_checks_alternate(seed):
    img = texture("checks", seed, M.STYLES[seed % 4])
    xs, widths_x = cell_centers(img[img.shape[0] // 2])
    ys, widths_y = cell_centers(img[:, img.shape[1] // 2])
    assert len(xs) >= 2 and len(ys) >= 2
    assert widths_x.max() - widths_x.min() <= 1 and abs(np.median(widths_x) - np.median(widths_y)) <= 1, "square cells"
    assert img.shape[1] % (2 * widths_x[0]) == 0, "256 px hold an even number of equal cells"
    grid = img[ys[:, None], xs[None, :], :3]  # (rows, cols, 3) colour at each cell centre
    assert len(np.unique(grid.reshape(-1, 3), axis=0)) == 2
    assert (grid[:, 1:] != grid[:, :-1]).any(axis=-1).all(), "neighbours across differ"
    assert (grid[1:] != grid[:-1]).any(axis=-1).all(), "neighbours down differ"
    assert (grid[1:, 1:] == grid[:-1, :-1]).all(), "diagonal neighbours agree"
    assert len(np.unique(img.reshape(-1, 4), axis=0)) == 2


def octave_energies(lum):
    """Fraction of the (non-DC) power in each octave band [2^k, 2^(k+1)) cycles per image, k = 1..5."""
    n = lum.shape[0]
    power = np.abs(np.fft.fft2(lum - lum.mean())) ** 2
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(n, 1 / n), np.fft.fftfreq(n, 1 / n)))
    return np.array([power[(f >= 2**k) & (f < 2 ** (k + 1))].sum() for k in range(1, 6)]) / power.sum()


@pytest.mark.parametrize("seed", range(4))
def test_noise_has_energy_at_several_scales(seed):
    bands = octave_energies(luminance(texture("noise", seed, M.STYLES[seed % 4])))
    assert (bands > 0.03).all(), bands


def test_octave_check_rejects_single_scale_noise():
    single = M._smooth_noise(np.random.default_rng(0), 256, 6.0, 6.0)
    assert not (octave_energies(single) > 0.03).all()


@pytest.mark.parametrize("style", M.STYLES)
def test_painted_metal_is_the_palette_metal(style):
    pal = palette(style, 5)
    img = texture("painted_metal", 5, style)
    mean = img[..., :3].reshape(-1, 3).mean(axis=0) / 255
    assert np.abs(mean - np.asarray(pal.metal)).max() < 0.01
    assert np.percentile(np.abs(img[..., :3] / 255 - np.asarray(pal.metal)), 99) < 0.05


# ----------------------------------------------------------------------------- dispatch and palettes


def test_make_texture_dispatches_and_rejects_unknown_kinds():
    pal = palette()
    for kind, fn in M.MATERIALS.items():
        assert np.array_equal(M.make_texture(kind, np.random.default_rng(4), pal), fn(np.random.default_rng(4), pal))
    with pytest.raises(ValueError, match="marble.*wood_grain.*noise"):
        M.make_texture("marble", np.random.default_rng(0), pal)
    with pytest.raises(ValueError, match="size"):
        M.make_texture("noise", np.random.default_rng(0), pal, size=8)


def test_palettes_fit_their_style():
    for seed in range(50):
        rng = np.random.default_rng(seed)
        wooden, kids = M.Palette.random(rng, "wooden"), M.Palette.random(rng, "kids")
        for pal in (wooden, kids, M.Palette.random(rng, "modern"), M.Palette.random(rng, "upholstered")):
            for name in ("base", "accent", "dark", "wood", "wood_dark", "metal"):
                c = getattr(pal, name)
                assert len(c) == 3 and all(0.0 <= v <= 1.0 for v in c)
            assert np.mean(pal.wood_dark) < np.mean(pal.wood)
        r, g, b = wooden.base
        assert r > g > b, "wood is warm"
        assert max(kids.base) - min(kids.base) > 0.4, "kids colours are saturated"
        assert np.linalg.norm(np.subtract(kids.base, kids.accent)) > 0.3
    with pytest.raises(ValueError, match="baroque"):
        M.Palette.random(np.random.default_rng(0), "baroque")
    with pytest.raises(ValueError, match="accent"):
        M.Palette((0.5,) * 3, (1.5, 0, 0), (0,) * 3, (0,) * 3, (0,) * 3, (0,) * 3)


# ----------------------------------------------------------------------------- material choice and styles


def draws(role, style, n=500, seed=0):
    rng = np.random.default_rng(seed)
    return Counter(M.choose_material(role, style, rng) for _ in range(n))


def test_material_table_rows_are_distributions():
    assert set(M.MATERIAL_TABLE) == set(M.STYLES)
    for rows in M.MATERIAL_TABLE.values():
        assert set(rows) == set(M.ROLES)
        for kinds in rows.values():
            assert all(kind in M.MATERIALS for kind, _ in kinds)
            assert sum(p for _, p in kinds) == pytest.approx(1.0)


def test_choose_material_correlates_with_style_and_role():
    for role in M.ROLES:
        assert draws(role, "wooden") == Counter({"wood_grain": 500})
    seats = draws("seat", "upholstered")
    assert seats["fabric_weave"] + seats["checks"] + seats["stripes"] >= 400
    assert seats.most_common(1)[0][0] == "fabric_weave"
    legs = draws("leg", "upholstered")
    assert set(legs) <= {"wood_grain", "painted_metal"}
    assert draws("leg", "modern")["painted_metal"] >= 400
    assert draws("table_leg", "modern")["painted_metal"] >= 400
    assert set(draws("back", "modern")) <= {"noise", "painted_metal", "wood_grain"}
    for role in M.ROLES:
        assert set(draws(role, "kids")) <= {"stripes", "checks", "painted_metal"}


def test_choose_material_rejects_unknown_names():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="cushion"):
        M.choose_material("cushion", "wooden", rng)
    with pytest.raises(ValueError, match="baroque"):
        M.choose_material("seat", "baroque", rng)


def test_random_style_per_category():
    rng = np.random.default_rng(0)
    chairs = Counter(M.random_style(rng, "chair") for _ in range(500))
    tables = Counter(M.random_style(rng, "table") for _ in range(500))
    assert set(chairs) == set(M.STYLES)
    assert set(tables) == {"wooden", "modern", "kids"}
    with pytest.raises(ValueError, match="car"):
        M.random_style(rng, "car")


# ----------------------------------------------------------------------------- whole shapes


def test_shape_textures_share_per_role():
    tex = M.shape_textures(CHAIR_ROLES, "chair", 7, size=64)
    assert tex.style in M.STYLES and isinstance(tex.palette, M.Palette)
    assert set(tex.materials) == set(tex.images) == set(CHAIR_ROLES)
    legs = [tex.images[f"leg_ver_{i}"] for i in range(1, 5)]
    assert all(img is legs[0] for img in legs)
    assert len({tex.materials[f"leg_ver_{i}"] for i in range(1, 5)}) == 1
    assert tex.images["hand_1"] is tex.images["hand_2"]
    assert tex.images["seat"] is not tex.images["back"]
    for part, role in CHAIR_ROLES.items():
        img = tex.images[part]
        assert img.shape == (64, 64, 4) and img.dtype == np.uint8 and not img.flags.writeable
        assert dict(M.MATERIAL_TABLE[tex.style][role])[tex.materials[part]] > 0


def test_shape_textures_deterministic_and_seed_dependent():
    a = M.shape_textures(CHAIR_ROLES, "chair", (3, 11), size=32)
    b = M.shape_textures(dict(reversed(CHAIR_ROLES.items())), "chair", (3, 11), size=32)
    assert (a.style, a.palette, a.materials) == (b.style, b.palette, b.materials)
    assert all(np.array_equal(a.images[p], b.images[p]) for p in CHAIR_ROLES)
    others = [M.shape_textures(CHAIR_ROLES, "chair", (3, k), size=32) for k in range(11)]
    assert len({t.style for t in others}) >= 2
    assert all(not np.array_equal(a.images["seat"], t.images["seat"]) for t in others)
    assert len({t.palette for t in others}) == len(others)


def test_shape_textures_role_streams_are_independent():
    full = M.shape_textures(CHAIR_ROLES, "chair", 5, size=32)
    seat_only = M.shape_textures({"seat": "seat"}, "chair", 5, size=32)
    assert seat_only.style == full.style and seat_only.materials["seat"] == full.materials["seat"]
    assert np.array_equal(seat_only.images["seat"], full.images["seat"])


def test_shape_textures_tables_and_errors():
    styles = {M.shape_textures(TABLE_ROLES, "table", s, size=16).style for s in range(30)}
    assert "upholstered" not in styles and len(styles) >= 2
    with pytest.raises(ValueError, match="cushion"):
        M.shape_textures({"seat": "cushion"}, "chair", 0, size=16)
    with pytest.raises(ValueError, match="seed"):
        M.shape_textures(CHAIR_ROLES, "chair", -1, size=16)
