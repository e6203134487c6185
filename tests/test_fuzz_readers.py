"""Property-based fuzzing of every reader of untrusted files: mesh files (OBJ, PLY, OFF, STL, GLB), OBJ + MTL,
.sh3f archives and their catalogs, .mat files, PNGs, data set manifests (with their report.json) and stage
config.json files. Inputs are random bytes and, mostly, valid files mutated
(bytes flipped, set, inserted, deleted, duplicated, truncated; header integers set to edge values; numbers in text
replaced by nan / inf / huge ones). Each property: the reader returns a clean result or raises the module's
TmnetError subclass, nothing else. `pytest tests/test_fuzz_readers.py --hypothesis-show-statistics` prints how
many inputs each property tried; TMNET_FUZZ_SCALE=10 runs ten times as many (a deeper search, minutes)."""

import io
import json
import os
import re
import shutil
import warnings
import zipfile

import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.importers.sh3f import (
    CATALOG,
    ArchiveError,
    ArchiveLimits,
    extract_models,
    parse_properties,
    read_catalog,
)
from tmnet_jax.data.importers.sh3f_import import import_sh3f
from tmnet_jax.data.importers.tmnet_layout import LayoutError, _load_mat, import_shape, read_features, vertex_map
from tmnet_jax.data.procedural.builtin import simple_chair
from tmnet_jax.errors import InvalidMeshError, TmnetError
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.mesh_io import load_mesh
from tmnet_jax.geometry.png import ImageFileError, encode_png, png_size, read_png_rgba
from tmnet_jax.geometry.textured import Material, TexturedMesh
from tmnet_jax.geometry.textured_io import load_textured, unusable_obj_textures
from tmnet_jax.runs.config import RunConfig, from_dict, to_dict

SCALE = float(os.environ.get("TMNET_FUZZ_SCALE", "1"))


def fuzz(n: int):
    """Hypothesis settings of one property: n examples (times TMNET_FUZZ_SCALE), no deadline (file I/O), and
    module-scoped scratch folders reused by every example."""
    return settings(
        max_examples=max(1, round(n * SCALE)),
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


# ----------------------------------------------------------------------------- mutations

EDGE_INTS = [0, 1, 2, 3, 0x7F, 0x80, 0xFF, 0x7FFF, 0xFFFF, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF]
EDGE_TOKENS = [
    "nan",
    "-nan",
    "inf",
    "-inf",
    "1e309",
    "-1e309",
    "1e-320",
    "0",
    "-0",
    "-1",
    "99999999999999999999",
    "2147483648",
    "-2147483649",
    "1.5",
    "0x10",
    "",
    "a",
    "1/2/3",
    "//",
    "\\",
    "\x00",
    "é",
    "#",
]


@st.composite
def mutated(draw, seed: bytes, max_ops: int = 6) -> bytes:
    """`seed` with 1..max_ops random edits; positions uniform over the data."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, max_ops))):
        op = draw(st.sampled_from(["flip", "byte", "int", "insert", "delete", "duplicate", "truncate"]))
        if not data:
            data = bytearray(draw(st.binary(min_size=1, max_size=16)))
            continue
        pos = draw(st.integers(0, len(data) - 1))
        if op == "flip":
            data[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == "byte":
            data[pos] = draw(st.integers(0, 255))
        elif op == "int":  # an integer field (size, count, offset) set to an edge value
            width, order = draw(st.sampled_from([(2, "<"), (4, "<"), (2, ">"), (4, ">")]))
            value = draw(st.sampled_from(EDGE_INTS)) & ((1 << (8 * width)) - 1)
            if pos + width <= len(data):
                data[pos : pos + width] = value.to_bytes(width, "little" if order == "<" else "big")
        elif op == "insert":
            data[pos:pos] = draw(st.binary(min_size=1, max_size=64))
        elif op == "delete":
            del data[pos : pos + draw(st.integers(1, 64))]
        elif op == "duplicate":
            end = min(len(data), pos + draw(st.integers(1, 256)))
            data[pos:pos] = data[pos:end]
        else:
            del data[pos:]
    return bytes(data)


@st.composite
def mutated_text(draw, seed: str, max_ops: int = 4) -> bytes:
    """A text file with some whitespace-separated tokens replaced by edge values, then byte-mutated or not."""
    tokens = re.split(r"(\s+)", seed)
    for _ in range(draw(st.integers(1, max_ops))):
        k = draw(st.integers(0, len(tokens) - 1))
        tokens[k] = draw(st.sampled_from(EDGE_TOKENS) | st.text(max_size=12))
    data = "".join(tokens).encode("utf-8", "surrogatepass")
    return draw(st.one_of(st.just(data), mutated(data, 3)))


def inputs(seed: bytes, text: str | None = None):
    """Random bytes, mutated seed bytes, and (for text formats) token-mutated seed text."""
    choices = [st.binary(max_size=512), mutated(seed), mutated(seed, 20)]
    if text is not None:
        choices += [mutated_text(text), mutated_text(text)]
    return st.one_of(*choices)


def only_tmnet_errors(read, *args, expected: type = TmnetError):
    """Call a reader; return its result or None when it raised `expected`. Any other exception fails the test.
    The outcome is a hypothesis event, so --hypothesis-show-statistics shows how many inputs were read or refused."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            result = read(*args)
        except expected as exc:
            message = str(exc)
            assert message and "\n" not in message.strip(), f"a multi-line error: {message!r}"
            event(f"{read.__name__}: refused")
            return None
    event(f"{read.__name__}: read")
    return result


# ----------------------------------------------------------------------------- seeds


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """One folder reused by every example of the module (each example overwrites its files)."""
    return tmp_path_factory.mktemp("fuzz")


def _cube() -> TexturedMesh:
    mesh = P.box((1.0, 0.5, 0.8))
    return TexturedMesh.plain(mesh, (0.5, 0.3, 0.2, 1))


def _seed_files(folder) -> dict[str, bytes]:
    import trimesh

    mesh = P.box((1.0, 0.5, 0.8))
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    out = {}
    for kind in ("ply", "stl", "off", "glb"):
        data = tm.export(file_type=kind)
        out[kind] = data if isinstance(data, bytes) else data.encode()
    out["ply_ascii"] = trimesh.exchange.ply.export_ply(tm, encoding="ascii")
    out["stl_ascii"] = trimesh.exchange.stl.export_stl_ascii(tm).encode()
    image = np.zeros((4, 4, 4), np.uint8)
    image[..., 0], image[..., 3] = 200, 255
    uv = np.stack([mesh.vertices[:, 0], mesh.vertices[:, 2]], 1) - mesh.vertices[:, [0, 2]].min(0)
    textured = TexturedMesh(
        mesh.vertices, mesh.faces, (Material("wood", np.ones(4), image),), np.zeros(len(mesh.faces), np.int64), uv=uv
    )
    obj = export_obj({"seat": textured, "leg": _cube()}, folder / "seed", "shape")
    for path in obj.parent.iterdir():
        out[path.name] = path.read_bytes()
    return out


@pytest.fixture(scope="module")
def seeds(scratch) -> dict[str, bytes]:
    return _seed_files(scratch)


# ----------------------------------------------------------------------------- mesh readers


MESH_KINDS = ["obj", "ply", "ply_ascii", "stl", "stl_ascii", "off", "glb"]


def _mesh_seed(seeds, kind: str) -> bytes:
    return seeds["shape.obj"] if kind == "obj" else seeds[kind]


@pytest.mark.parametrize("kind", MESH_KINDS)
@fuzz(150)
@given(data=st.data())
def test_mesh_readers(seeds, scratch, kind, data):
    seed = _mesh_seed(seeds, kind)
    text = seed.decode() if kind in ("obj", "ply_ascii", "stl_ascii", "off") else None
    path = scratch / f"mesh.{kind.split('_')[0]}"
    path.write_bytes(data.draw(inputs(seed, text), label="file"))
    mesh = only_tmnet_errors(load_mesh, path, expected=InvalidMeshError)
    if mesh is not None:
        assert np.isfinite(mesh.vertices).all() and mesh.faces.min() >= 0
        assert mesh.faces.max() < len(mesh.vertices)
    parts = only_tmnet_errors(load_textured, path, expected=InvalidMeshError)
    for _, part in parts or ():
        assert np.isfinite(part.vertices).all() and len(part.faces) == len(part.face_material)


@fuzz(300)
@given(data=st.data(), split=st.booleans())
def test_obj_with_mtl_and_texture(seeds, scratch, data, split):
    folder = scratch / "textured"
    folder.mkdir(exist_ok=True)
    mtl, obj = seeds["shape.mtl"], seeds["shape.obj"]
    png_name = next(n for n in seeds if n.endswith(".png"))
    (folder / "shape.mtl").write_bytes(data.draw(st.one_of(inputs(mtl, mtl.decode()), st.just(mtl)), label="mtl"))
    (folder / "shape.obj").write_bytes(data.draw(st.one_of(st.just(obj), mutated_text(obj.decode())), label="obj"))
    png = seeds[png_name]
    (folder / png_name).write_bytes(data.draw(st.one_of(st.just(png), mutated(png)), label="png"))
    only_tmnet_errors(unusable_obj_textures, folder / "shape.obj")
    parts = only_tmnet_errors(load_textured, folder / "shape.obj", split, expected=InvalidMeshError)
    for _, part in parts or ():
        for material in part.materials:
            assert np.asarray(material.color).shape == (4,) and np.isfinite(material.color).all()


# ----------------------------------------------------------------------------- PNG

_IMAGE = np.random.default_rng(0).integers(0, 256, (6, 5, 4), dtype=np.uint8)
PNG_SEEDS = [encode_png(_IMAGE), encode_png(_IMAGE[..., :3])]


@fuzz(600)
@given(data=st.one_of(inputs(PNG_SEEDS[0]), inputs(PNG_SEEDS[1])))
def test_png_reader(scratch, data):
    path = scratch / "fuzz.png"
    path.write_bytes(data)
    size = only_tmnet_errors(png_size, path, expected=ImageFileError)
    decoded = only_tmnet_errors(read_png_rgba, path, expected=ImageFileError)
    if decoded is not None:
        assert decoded.dtype == np.uint8 and decoded.shape == (size[1], size[0], 4)


# ----------------------------------------------------------------------------- archives and catalogs

CATALOG_TEXT = (
    "# catalog\nid=Test\nlicense=CC-BY 4.0\n"
    "id#1=Test#chair1\nname#1=Caf\\u00e9 chair\ncategory#1=Living room\nmodel#1=/models/chair1/chair.obj\n"
    "creator#1=Someone\ntags#1=Seat, \\\n  Wood\nheight#1=85\nmodelRotation#1=1 0 0 0 1 0 0 0 1\n"
    "id#2=Test#table\nname#2=Table\nmodel#2=/models/table/chair.obj\ncreator#2=Other\n"
)


@pytest.fixture(scope="module")
def chair_files(scratch) -> dict[str, bytes]:
    _, parts = simple_chair()
    folder = scratch / "chair"
    export_obj({k: TexturedMesh.plain(m, (0.5, 0.3, 0.2, 1)) for k, m in parts.items()}, folder, "chair")
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def _library_bytes(files: dict[str, bytes], catalog: str, compression: int) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as z:
        z.writestr(CATALOG, catalog)
        for folder in ("chair1", "table"):
            for name, data in files.items():
                z.writestr(f"models/{folder}/{name}", data)
    return buffer.getvalue()


@fuzz(1000)
@given(text=st.text(max_size=300) | mutated_text(CATALOG_TEXT, 8).map(lambda b: b.decode("utf-8", "replace")))
def test_parse_properties_never_raises(text):
    props = parse_properties(text)
    assert all(isinstance(k, str) and isinstance(v, str) for k, v in props.items())


@fuzz(500)
@given(text=st.text(max_size=300) | mutated_text(CATALOG_TEXT, 8).map(lambda b: b.decode("utf-8", "replace")))
def test_catalog_entries_from_random_text(scratch, text):
    path = scratch / "catalog.sh3f"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(CATALOG, text.encode("utf-8", "surrogatepass"))
    entries = only_tmnet_errors(read_catalog, path, expected=ArchiveError)
    for entry in entries or ():
        if entry.height is not None:
            assert 0 < entry.height < float("inf")
        if not entry.problems and entry.model_rotation.strip():
            assert len(entry.model_rotation.split()) == 9


LIMITS = ArchiveLimits(max_entry_bytes=1 << 20, max_model_bytes=2 << 20, max_library_bytes=4 << 20)


@pytest.mark.parametrize("compression", [zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED])
@fuzz(300)
@given(data=st.data())
def test_archive_reader_on_mutated_zips(chair_files, scratch, compression, data):
    path = scratch / f"lib{compression}.sh3f"
    path.write_bytes(data.draw(inputs(_library_bytes(chair_files, CATALOG_TEXT, compression)), label="library"))
    only_tmnet_errors(read_catalog, path, expected=ArchiveError)
    out = scratch / f"extract{compression}"
    shutil.rmtree(out, ignore_errors=True)
    made = only_tmnet_errors(extract_models, path, out, lambda e: True, LIMITS, expected=ArchiveError)
    if out.exists():  # atomic folders: no half-extracted model is left behind
        assert not [p for p in out.iterdir() if p.name.startswith(".")]
    for _, folder in made or ():
        assert folder.is_dir() and (folder / "source.json").exists()


NAME_EDITS = ["upper", "backslash", "absolute", "below", "parent", "folder", "swap", "random"]


def _renamed(name: str, how: str, draw) -> str:
    return {
        "upper": lambda: name.upper(),
        "backslash": lambda: name.replace("/", "\\"),
        "absolute": lambda: "/" + name,
        "below": lambda: name + "/x.obj",  # the entry's path is also a folder
        "parent": lambda: "models/../" + name,
        "folder": lambda: name.rsplit("/", 1)[0] + "/",
        "swap": lambda: name.replace("chair1", "table"),
        "random": lambda: draw(st.text(min_size=1, max_size=30)),
    }[how]()


@st.composite
def library_entries(draw, files: dict[str, bytes]) -> dict[str, bytes]:
    """The entries of a valid library with 1..3 edits of their contents (text or bytes) or names; built into a
    zip with valid CRCs, so the edits reach the catalog, OBJ and MTL parsers instead of failing the CRC check."""
    entries = {CATALOG: CATALOG_TEXT.encode()}
    entries.update({f"models/{folder}/{n}": d for folder in ("chair1", "table") for n, d in files.items()})
    for _ in range(draw(st.integers(1, 3))):
        name = draw(st.sampled_from(sorted(entries)))
        op = draw(st.sampled_from(["text", "text", "bytes", "rename", "add", "drop"]))
        if op == "text":
            entries[name] = draw(mutated_text(entries[name].decode("utf-8", "replace"), 4))
        elif op == "bytes":
            entries[name] = draw(mutated(entries[name], 4))
        elif op == "rename":
            entries[_renamed(name, draw(st.sampled_from(NAME_EDITS)), draw)] = entries.pop(name)
        elif op == "add":
            entries[_renamed(name, draw(st.sampled_from(NAME_EDITS)), draw)] = draw(st.binary(max_size=64))
        else:
            del entries[name]
    return entries


def _write_library(path, entries: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in entries.items():
            try:
                z.writestr(name, data)
            except Exception:  # a name zipfile cannot store (empty after its NUL cut): leave it out
                pass


@fuzz(100)
@given(data=st.data())
def test_import_sh3f_on_edited_libraries(chair_files, scratch, data):
    path = scratch / "edited.sh3f"
    _write_library(path, data.draw(library_entries(chair_files), label="entries"))
    out = scratch / "edited"
    shutil.rmtree(out, ignore_errors=True)
    report = only_tmnet_errors(import_sh3f, path, "chair", out, expected=ArchiveError)
    assert (out / "import_edited_chair.json").exists()
    for item in (report or {}).get("skipped", ()):  # the catch-all of one model must not be what saved us
        assert not item["reason"].startswith(("IndexError", "KeyError", "TypeError", "AttributeError")), item
    shutil.rmtree(scratch / "edited_models", ignore_errors=True)
    only_tmnet_errors(extract_models, path, scratch / "edited_models", lambda e: True, LIMITS, expected=ArchiveError)


@fuzz(60)
@given(data=st.data())
def test_import_sh3f_on_mutated_zips(chair_files, scratch, data):
    path = scratch / "import.sh3f"
    path.write_bytes(data.draw(mutated(_library_bytes(chair_files, CATALOG_TEXT, zipfile.ZIP_STORED), 4)))
    out = scratch / "imported"
    shutil.rmtree(out, ignore_errors=True)
    report = only_tmnet_errors(import_sh3f, path, "chair", out, expected=ArchiveError)
    assert (out / "import_import_chair.json").exists()  # written whatever happened
    for item in (report or {}).get("skipped", ()):  # the catch-all of one model must not be what saved us
        assert not item["reason"].startswith(("IndexError", "KeyError", "TypeError", "AttributeError")), item


# ----------------------------------------------------------------------------- .mat files


def _mat_seeds() -> dict[str, bytes]:
    rng = np.random.default_rng(1)
    arrays = {"fmlogdr": rng.normal(size=(8, 3)), "fms": rng.normal(size=(8, 6))}
    out = {}
    for name, kwargs in {"v5": {}, "v5z": {"do_compression": True}, "v4": {"format": "4"}}.items():
        buffer = io.BytesIO()
        scipy.io.savemat(buffer, arrays, **kwargs)
        out[name] = buffer.getvalue()
    return out


MAT_SEEDS = _mat_seeds()


@pytest.mark.parametrize("kind", ["v5", "v5z", "v4"])
@fuzz(400)
@given(data=st.data())
def test_mat_reader_on_mutated_bytes(scratch, kind, data):
    path = scratch / f"fuzz_{kind}.mat"
    path.write_bytes(data.draw(inputs(MAT_SEEDS[kind]), label="mat"))
    only_tmnet_errors(_load_mat, path, ["fmlogdr", "fms", "other"], expected=LayoutError)
    features = only_tmnet_errors(read_features, path, 8, expected=LayoutError)
    if features is not None:
        assert features.shape == (8, 9) and features.dtype == np.float64 and np.isfinite(features).all()


ARRAY_DTYPES = st.sampled_from(["f8", "f4", "i4", "u1", "i8", "c16", "U3", "?"])


@st.composite
def mat_variables(draw):
    """fmlogdr / fms as random arrays: mostly the right shape (8, 3) / (8, 6), any values; or any shape and type."""
    out = {}
    for name, width in (("fmlogdr", 3), ("fms", 6)):
        if draw(st.booleans()):
            shape = (8, width)
            dtype = "f8"
        else:
            shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, max_side=9))
            dtype = draw(ARRAY_DTYPES)
        if draw(st.integers(0, 9)) == 0:
            continue  # a missing variable
        elements = None if dtype != "f8" else st.floats(allow_nan=True, allow_infinity=True, width=64)
        out[name] = draw(hnp.arrays(dtype, shape, elements=elements))
    return out


@fuzz(400)
@given(variables=mat_variables(), compress=st.booleans())
def test_mat_reader_on_random_arrays(scratch, variables, compress):
    path = scratch / "arrays.mat"
    try:
        scipy.io.savemat(path, variables, do_compression=compress)
    except Exception:  # savemat cannot write this combination: nothing to read
        return
    features = only_tmnet_errors(read_features, path, 8, expected=LayoutError)
    if features is not None:
        assert features.shape == (8, 9) and np.isfinite(features).all()


@pytest.fixture(scope="module")
def table_box():
    box = template_box("table", l=8)
    return box, vertex_map(box.vertices, box)


FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)


@fuzz(50)
@given(
    scale=st.sampled_from([0.0, 1e-3, 1.0, 10.0, 1e3, 1e20, 1e38, 1e300]),
    bias=FINITE,
    code=st.none() | hnp.arrays("f8", st.integers(0, 200), elements=FINITE),
)
def test_import_shape_on_random_features(scratch, table_box, scale, bias, code):
    box, mapping = table_box
    folder = scratch / "shapes" / "s1"
    shutil.rmtree(folder.parent, ignore_errors=True)
    folder.mkdir(parents=True)
    with np.errstate(all="ignore"):
        f = np.random.default_rng(0).normal(size=(box.num_vertices, 9)) * scale + bias
    scipy.io.savemat(folder / "s1_surface.mat", {"fmlogdr": f[:, :3], "fms": f[:, 3:]})
    (folder / "s1_surface.png").write_bytes(encode_png(np.zeros((3 * 8, 4 * 8, 4), np.uint8)))
    if code is not None:
        scipy.io.savemat(folder / "code.mat", {"code": code})
    summary = only_tmnet_errors(import_shape, folder, "table", mapping, scratch / "imported", 8, expected=TmnetError)
    if summary is not None:
        assert np.isfinite(summary["rot_range"]).all() and np.isfinite(summary["scale_range"]).all()


# ----------------------------------------------------------------------------- manifests and run configs

JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4),
    max_leaves=12,
)
DELETE = object()
VALID_MANIFEST = {
    "format_version": 1,
    "category": "table",
    "parts": ["surface", "left_leg1"],
    "seed_part": "surface",
    "template": {"grid": [20, 20, 20], "vertices": 2168, "triangles": 4332},
    "l": 16,
    "channels": 4,
    "splits": {"train": ["a"], "test": []},
    "ranges": {"rot_min": -1.0, "rot_max": 1.0, "scale_min": 0.5, "scale_max": 2.0},
    "ranges_from": "train",
    "config": {},
}


def _key_paths(obj, prefix=()):
    """Every path of keys into nested dicts."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield (*prefix, key)
            yield from _key_paths(value, (*prefix, key))


def _edited(base: dict, path: tuple, value) -> dict:
    """A deep copy of `base` with the value at `path` replaced (or deleted, for DELETE)."""
    out = json.loads(json.dumps(base))
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


def _read_dataset(folder, manifest: bytes, report: bytes | None = None):
    (folder / "manifest.json").write_bytes(manifest)
    if report is not None:
        (folder / "report.json").write_bytes(report)
    return Dataset.open(folder).info()


def _dataset_folder(scratch):
    folder = scratch / "dataset"
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir()
    return folder


@fuzz(400)
@given(path=st.sampled_from(list(_key_paths(VALID_MANIFEST))), value=JSON | st.just(DELETE))
def test_manifest_reader_on_edited_fields(scratch, path, value):
    manifest = json.dumps(_edited(VALID_MANIFEST, path, value)).encode()
    only_tmnet_errors(_read_dataset, _dataset_folder(scratch), manifest)


@fuzz(300)
@given(manifest=JSON.map(lambda v: json.dumps(v).encode()) | inputs(json.dumps(VALID_MANIFEST).encode()))
def test_manifest_reader_on_any_json_and_bytes(scratch, manifest):
    only_tmnet_errors(_read_dataset, _dataset_folder(scratch), manifest)


@fuzz(200)
@given(report=JSON.map(lambda v: json.dumps(v).encode()) | st.binary(max_size=64))
def test_manifest_reader_with_a_damaged_report(scratch, report):
    manifest = json.dumps(_edited(VALID_MANIFEST, ("splits",), {"train": [], "test": []})).encode()
    only_tmnet_errors(_read_dataset, _dataset_folder(scratch), manifest, report)


RUN_CONFIG = to_dict(RunConfig())


@fuzz(400)
@given(path=st.sampled_from(list(_key_paths(RUN_CONFIG))), value=JSON | st.just(DELETE))
def test_stage_config_reader_on_edited_fields(path, value):
    only_tmnet_errors(from_dict, _edited(RUN_CONFIG, path, value))
