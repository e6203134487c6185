"""Where MTL textures are looked for: relative (`../`, sub-folders), absolute and Windows paths, the file-name
fallback, truly missing ones; and Sweet Home 3D libraries whose textures lie in another folder of the archive."""

import io
import os
import warnings
import zipfile

import numpy as np
import pytest
from PIL import Image

from tmnet_jax.data.importers.sh3f import ArchiveError, ArchiveLimits, ExtractionBudget, extract_folder, extract_models
from tmnet_jax.geometry.textured_io import TextureWarning, load_textured

QUAD_OBJ = (
    "mtllib {mtl}\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
    "usemtl wood\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
)
KD = (0.2, 0.4, 0.6)
RED, GREEN = (255, 0, 0), (0, 255, 0)


def _png_bytes(color) -> bytes:
    buffer = io.BytesIO()
    Image.new("RGB", (4, 4), color).save(buffer, "PNG")
    return buffer.getvalue()


def _png(path, color=RED):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(_png_bytes(color))
    return path


def _model(folder, reference, mtl="quad.mtl"):
    """folder/quad.obj whose MTL (`mtl`, relative to the OBJ) has one material textured by `reference`."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / mtl).parent.mkdir(parents=True, exist_ok=True)
    (folder / mtl).write_text(f"newmtl wood\nKd {KD[0]} {KD[1]} {KD[2]}\nmap_Kd {reference}\n")
    (folder / "quad.obj").write_text(QUAD_OBJ.format(mtl=mtl))
    return folder / "quad.obj"


def _load(path):
    """(the one loaded mesh, the TextureWarning messages)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        [(_, mesh)] = load_textured(path)
    return mesh, [str(w.message) for w in caught if issubclass(w.category, TextureWarning)]


def _texture_color(mesh):
    image = mesh.materials[0].image
    assert image is not None, "the texture was not loaded"
    return tuple(int(c) for c in image[0, 0, :3])


def test_a_texture_in_a_sibling_folder_wins_over_a_same_named_file_next_to_the_model(tmp_path):
    path = _model(tmp_path / "chair", "../textures/wood.png")
    _png(tmp_path / "textures" / "wood.png", RED)
    _png(tmp_path / "chair" / "wood.png", GREEN)  # the file-name fallback comes second
    mesh, warned = _load(path)
    assert _texture_color(mesh) == RED and warned == []


def test_a_texture_in_a_subfolder_of_an_mtl_in_a_subfolder(tmp_path):
    path = _model(tmp_path / "chair", "textures/sub/wood.png", mtl="materials/quad.mtl")
    _png(tmp_path / "chair" / "materials" / "textures" / "sub" / "wood.png")
    mesh, warned = _load(path)
    assert _texture_color(mesh) == RED and warned == []


def test_an_mtl_outside_the_obj_folder_is_not_read_and_says_so(tmp_path):
    # as in trimesh: an OBJ extracted from an archive must not pull in an MTL (and its images) from the user's disk
    path = _model(tmp_path / "chair", "wood.png", mtl="../materials/quad.mtl")
    _png(tmp_path / "materials" / "wood.png")
    mesh, warned = _load(path)
    assert len(warned) == 1 and "'../materials/quad.mtl' is outside the OBJ's folder" in warned[0]
    assert mesh.materials[0].image is None or tuple(mesh.materials[0].image[0, 0, :3]) != RED


def test_an_absolute_texture_path(tmp_path):
    image = _png(tmp_path / "elsewhere" / "tex" / "wood.png")
    mesh, warned = _load(_model(tmp_path / "chair", str(image.resolve())))
    assert _texture_color(mesh) == RED and warned == []


@pytest.mark.parametrize("reference", ["..\\tex\\wood.png", "tex2\\sub\\wood.png"])
def test_windows_separators(tmp_path, reference):
    _png(tmp_path / "tex" / "wood.png")
    _png(tmp_path / "chair" / "tex2" / "sub" / "wood.png")
    mesh, warned = _load(_model(tmp_path / "chair", reference))
    assert _texture_color(mesh) == RED and warned == []


def test_options_before_the_file_name(tmp_path):
    _png(tmp_path / "chair" / "wood.png")
    mesh, warned = _load(_model(tmp_path / "chair", "-s 1 1 1 -o 0 0 0 wood.png"))
    assert _texture_color(mesh) == RED and warned == []


@pytest.mark.parametrize("reference", ["C:\\Users\\author\\tex\\wood.png", "{gone}/wood.png", "../gone/wood.png"])
def test_file_name_fallback_in_the_model_folder(tmp_path, reference):
    # the author's path does not exist here; the image ships next to the model
    _png(tmp_path / "chair" / "wood.png")
    mesh, warned = _load(_model(tmp_path / "chair", reference.format(gone=tmp_path / "author" / "tex")))
    assert _texture_color(mesh) == RED and warned == []


def test_file_name_fallback_from_an_mtl_in_a_subfolder_to_the_model_folder(tmp_path):
    _png(tmp_path / "chair" / "wood.png")
    mesh, warned = _load(_model(tmp_path / "chair", "C:\\tex\\wood.png", mtl="materials/quad.mtl"))
    assert _texture_color(mesh) == RED and warned == []


def test_a_missing_texture_warns_where_it_was_looked_for_and_the_mesh_loads(tmp_path):
    path = _model(tmp_path / "chair", "..\\textures\\gone.png")
    mesh, warned = _load(path)
    assert len(warned) == 1
    message = warned[0]
    assert str(tmp_path / "chair" / "quad.mtl") in message and "'..\\\\textures\\\\gone.png'" in message
    assert str(tmp_path / "chair" / ".." / "textures" / "gone.png") in message
    assert str(tmp_path / "chair" / "gone.png") in message
    assert mesh.materials[0].image is None and len(mesh.faces) == 2
    np.testing.assert_allclose(mesh.materials[0].color[:3], KD)


def test_a_missing_mtl_warns(tmp_path):
    path = _model(tmp_path / "chair", "wood.png")
    (tmp_path / "chair" / "quad.mtl").unlink()
    mesh, warned = _load(path)
    assert len(warned) == 1 and str(path) in warned[0] and "'quad.mtl' not found" in warned[0]


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="needs /dev/zero")
def test_a_texture_that_is_no_regular_file_is_never_read(tmp_path):
    # an absolute reference is followed, but only to a regular file: a device is never read to its end
    mesh, warned = _load(_model(tmp_path / "chair", "/dev/zero"))
    assert len(warned) == 1 and "/dev/zero" in warned[0] and mesh.materials[0].image is None


def test_a_symlinked_texture_is_followed(tmp_path):
    image = _png(tmp_path / "store" / "wood.png")
    (tmp_path / "chair").mkdir()
    (tmp_path / "chair" / "link.png").symlink_to(image)
    mesh, warned = _load(_model(tmp_path / "chair", "link.png"))
    assert _texture_color(mesh) == RED and warned == []


# ----------------------------------------------------------------------------- Sweet Home 3D libraries


def _library(path, reference, extra=()):
    """A library of one chair (models/chair/quad.obj + quad.mtl naming `reference`) and the entries `extra`."""
    catalog = "id=Test\nid#1=Test#chair\nname#1=Chair\ncategory#1=Chairs\nmodel#1=/models/chair/quad.obj\n"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("PluginFurnitureCatalog.properties", catalog)
        z.writestr("models/chair/quad.obj", QUAD_OBJ.format(mtl="quad.mtl"))
        z.writestr("models/chair/quad.mtl", f"newmtl wood\nKd {KD[0]} {KD[1]} {KD[2]}\nmap_Kd {reference}\n")
        for name, data in extra:
            z.writestr(name, data)
    return path


def _extract(library):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        [(_, folder)] = extract_models(library, library.parent / "out")
    return folder, [str(w.message) for w in caught if issubclass(w.category, TextureWarning)]


@pytest.mark.parametrize(
    "reference, entry",
    [
        ("../common/wood.png", "models/common/wood.png"),
        ("..\\common\\wood.png", "models/common/wood.png"),
        ("/textures/wood.png", "textures/wood.png"),  # from the archive root
        ("C:\\Users\\author\\wood.png", "textures/wood.png"),  # by its file name
        ("wood.png", "models/common/wood.png"),  # not next to the MTL: the archive's only entry of that name
    ],
)
def test_a_library_texture_in_another_folder_is_extracted_and_loaded(tmp_path, reference, entry):
    library = _library(tmp_path / "lib.sh3f", reference, [(entry, _png_bytes(RED))])
    folder, warned = _extract(library)
    assert warned == [] and (folder / "wood.png").read_bytes() == _png_bytes(RED)
    mesh, warned = _load(folder / "quad.obj")
    assert _texture_color(mesh) == RED and warned == []


def test_library_textures_count_against_the_caps(tmp_path):
    library = _library(tmp_path / "lib.sh3f", "../common/wood.png", [("models/common/wood.png", _png_bytes(RED))])
    with zipfile.ZipFile(library) as z:
        sizes = {i.filename: i.file_size for i in z.infolist()}
        budget = ExtractionBudget()
        written = extract_folder(z, "models/chair", tmp_path / "a", budget=budget)
        model_only = sizes["models/chair/quad.obj"] + sizes["models/chair/quad.mtl"]
        assert (tmp_path / "a" / "wood.png").resolve() in written
        assert budget.used == sum(p.stat().st_size for p in written)  # the bytes written, the cut MTL's included
        assert (tmp_path / "a" / "wood.png").stat().st_size == sizes["models/common/wood.png"]
        with pytest.raises(ArchiveError, match="cap per model"):  # the model alone would fit
            extract_folder(z, "models/chair", tmp_path / "b", ArchiveLimits(max_model_bytes=model_only + 1))
    assert not [p for p in tmp_path.joinpath("b").rglob("*") if p.is_file()]


def test_a_library_texture_outside_the_archive_is_not_followed(tmp_path):
    _png(tmp_path / "secret.png")  # where the climbing reference lands on disk from OUT/<model>/
    library = _library(tmp_path / "lib.sh3f", "../../../secret.png", [("secret.png", _png_bytes(RED))])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        [(_, folder)] = extract_models(library, tmp_path / "a" / "out")
    warned = [str(w.message) for w in caught if issubclass(w.category, TextureWarning)]
    assert len(warned) == 1 and "'../../../secret.png'" in warned[0] and "outside the archive" in warned[0]
    assert sorted(p.name for p in folder.iterdir()) == ["quad.mtl", "quad.obj", "source.json"]
    assert sorted(p.name for p in (tmp_path / "a" / "out").iterdir()) == [folder.name]
    mesh, warned = _load(folder / "quad.obj")
    assert mesh.materials[0].image is None and len(warned) == 1


def test_a_library_never_makes_the_loader_read_the_users_files(tmp_path):
    secret = _png(tmp_path / "private" / "photo.png")
    folder, warned = _extract(_library(tmp_path / "lib.sh3f", str(secret)))
    assert len(warned) == 1 and "is not in the archive" in warned[0]
    mesh, warned = _load(folder / "quad.obj")
    assert mesh.materials[0].image is None and len(warned) == 1 and str(folder / "photo.png") in warned[0]


def test_the_extracted_mtl_names_the_placed_texture_and_keeps_the_rest(tmp_path):
    mtl = (
        b"# caf\xe9 \r\nnewmtl bois\xe9\r\nKd 0.2 0.4 0.6\r\nmap_Kd  -s 2 2 1 ..\\common\\wood.png\r\n"
        b"newmtl inner\r\nmap_Kd sub/in.png\r\n"
    )
    library = tmp_path / "lib.sh3f"
    with zipfile.ZipFile(library, "w") as z:
        z.writestr("models/chair/quad.mtl", mtl)
        z.writestr("models/chair/sub/in.png", _png_bytes(GREEN))
        z.writestr("models/common/wood.png", _png_bytes(RED))
    with zipfile.ZipFile(library) as z:
        extract_folder(z, "models/chair", tmp_path / "a")
    assert (tmp_path / "a" / "quad.mtl").read_bytes() == mtl.replace(
        b"map_Kd  -s 2 2 1 ..\\common\\wood.png", b"map_Kd  -s 2 2 1 wood.png"
    )
    assert sorted(str(p.relative_to(tmp_path / "a")) for p in (tmp_path / "a").rglob("*.png")) == [
        "sub/in.png",
        "wood.png",
    ]


def test_a_library_texture_named_by_several_entries_is_warned_about(tmp_path):
    entries = [("models/a/wood.png", _png_bytes(RED)), ("models/b/wood.png", _png_bytes(GREEN))]
    folder, warned = _extract(_library(tmp_path / "lib.sh3f", "C:\\tex\\wood.png", entries))
    assert len(warned) == 1 and "2 entries are named 'wood.png'" in warned[0]
    assert not (folder / "wood.png").exists()


def test_a_library_texture_does_not_replace_a_file_of_the_model(tmp_path):
    entries = [("models/common/wood.png", _png_bytes(RED)), ("models/chair/wood.png", _png_bytes(GREEN))]
    folder, warned = _extract(_library(tmp_path / "lib.sh3f", "../common/wood.png", entries))
    assert len(warned) == 1 and "has its own 'wood.png'" in warned[0]
    assert (folder / "wood.png").read_bytes() == _png_bytes(GREEN)


def test_an_mtl_too_big_to_check_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    import tmnet_jax.data.importers.sh3f as sh3f

    monkeypatch.setattr(sh3f, "MAX_MTL_SCAN_BYTES", 64)
    library = _library(tmp_path / "lib.sh3f", "../common/" + "w" * 80 + ".png")
    with zipfile.ZipFile(library) as z, pytest.raises(ArchiveError, match="quad.mtl.*refused"):
        extract_folder(z, "models/chair", tmp_path / "a")
    assert not tmp_path.joinpath("a").exists()
