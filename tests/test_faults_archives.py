"""Fault injection on the importers: zip bombs, lying headers, colliding or missing entries and malformed catalog
values in .sh3f libraries (built here, on disk); hostile PNG headers and .mat arrays in the TM-NET layout. A bad
model or shape is skipped with a reason naming it, the rest is imported, and nothing is written past the caps."""

import io
import json
import struct
import zipfile
import zlib

import numpy as np
import pytest
import scipy.io
import scipy.sparse

from tmnet_jax.cli import main
from tmnet_jax.data.importers.sh3f import (
    CATALOG,
    ArchiveError,
    ArchiveLimits,
    MiB,
    _copy_capped,
    extract_folder,
    extract_models,
    parse_properties,
    read_catalog,
)
from tmnet_jax.data.importers.sh3f_import import import_sh3f
from tmnet_jax.data.importers.tmnet_layout import MAX_MAT_BYTES, LayoutError, export_tmnet, import_tmnet, read_features
from tmnet_jax.data.procedural.builtin import simple_chair
from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.png import ImageFileError, encode_png, png_size, read_png_rgba
from tmnet_jax.geometry.textured import TexturedMesh

# ----------------------------------------------------------------------------- building libraries


@pytest.fixture(scope="module")
def chair(tmp_path_factory) -> dict[str, bytes]:
    """The files (OBJ + MTL) of a chair in centimetres, as Sweet Home 3D models are."""
    _, parts = simple_chair()
    parts = {k: type(m)(m.vertices * 100 + [30, 0, -20], m.faces, k) for k, m in parts.items()}
    folder = tmp_path_factory.mktemp("chair")
    export_obj({k: TexturedMesh.plain(m, (0.5, 0.3, 0.2, 1)) for k, m in parts.items()}, folder, "chair")
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def zeros(megabytes: int):
    """An entry writer: `megabytes` MiB of zeros, deflated (about 1 KiB per MiB), streamed in 1 MiB chunks."""

    def write(z: zipfile.ZipFile, name: str) -> None:
        with z.open(name, "w", force_zip64=True) as fh:
            chunk = bytes(MiB)
            for _ in range(megabytes):
                fh.write(chunk)

    return write


def noise(megabytes: float, seed: int = 0) -> bytes:
    """Incompressible bytes (a compression ratio of 1)."""
    return np.random.default_rng(seed).integers(0, 256, int(megabytes * MiB), dtype=np.uint8).tobytes()


def library(path, chair, models, extra=()) -> str:
    """A .sh3f at `path`: for each (folder, catalog values) of `models` the chair's files under models/<folder>/
    and the catalog lines name#k (default "Chair k"), model#k (default /models/<folder>/chair.obj) and any other
    values given; then the `extra` (name, bytes or writer) entries."""
    catalog = ["id=Test", "license=CC-BY 4.0"]
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for k, (folder, values) in enumerate(models, start=1):
            if folder is not None:
                for name, data in chair.items():
                    z.writestr(f"models/{folder}/{name}", data)
            values = {"name": f"Chair {k}", "model": f"/models/{folder}/chair.obj", **values}
            catalog += [f"{key}#{k}={value}" for key, value in values.items()]
        for name, data in extra:
            if callable(data):
                data(z, name)
            else:
                z.writestr(name, data)
        z.writestr(CATALOG, "\n".join(catalog) + "\n")
    return str(path)


def skipped(report) -> dict[str, str]:
    return {item["name"]: item["reason"] for item in report["skipped"]}


def folder_bytes(folder) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def bomb_library(chair, tmp_path_factory) -> str:
    """A good chair and a chair whose folder holds 200 MiB of zeros deflated to about 200 KiB."""
    path = tmp_path_factory.mktemp("bomb") / "bomb.sh3f"
    return library(path, chair, [("good", {}), ("bomb", {})], extra=[("models/bomb/texture.png", zeros(200))])


# ----------------------------------------------------------------------------- caps


def test_the_bomb_is_small_on_disk(bomb_library):
    info = zipfile.ZipFile(bomb_library).getinfo("models/bomb/texture.png")
    assert info.file_size == 200 * MiB and info.compress_size < 300 * 1024


def test_ratio_cap_refuses_a_bomb_before_writing(bomb_library, tmp_path):
    report = import_sh3f(bomb_library, "chair", tmp_path / "raw")
    assert [i["name"] for i in report["imported"]] == ["Chair 1"]  # the good model still imports
    reason = skipped(report)["Chair 2"]
    assert "bomb.sh3f" in reason and "models/bomb/texture.png" in reason and "200.0 MiB" in reason
    assert "--max-ratio" in reason and "\n" not in reason
    assert folder_bytes(tmp_path / "raw") < 5 * MiB


@pytest.mark.parametrize(
    "limits, flag",
    [
        (ArchiveLimits(max_entry_bytes=100 * MiB, max_ratio=1e6), "--max-entry-mb"),
        (ArchiveLimits(max_model_bytes=150 * MiB, max_ratio=1e6), "--max-model-mb"),
        (ArchiveLimits(max_library_bytes=150 * MiB, max_ratio=1e6), "--max-total-mb"),
    ],
)
def test_size_caps_name_their_flag(bomb_library, tmp_path, limits, flag):
    report = import_sh3f(bomb_library, "chair", tmp_path / "raw", limits=limits)
    assert [i["name"] for i in report["imported"]] == ["Chair 1"]
    assert flag in skipped(report)["Chair 2"] and "texture.png" in skipped(report)["Chair 2"]
    assert folder_bytes(tmp_path / "raw") < 5 * MiB


def test_library_cap_is_shared_by_its_models(chair, tmp_path):
    lib = library(
        tmp_path / "two.sh3f",
        chair,
        [("a", {}), ("b", {})],
        extra=[("models/a/wood.jpg", noise(3, 1)), ("models/b/wood.jpg", noise(3, 2))],
    )
    report = import_sh3f(lib, "chair", tmp_path / "raw", limits=ArchiveLimits(max_library_bytes=5 * MiB))
    assert [i["name"] for i in report["imported"]] == ["Chair 1"]
    assert "--max-total-mb" in skipped(report)["Chair 2"] and "written so far" in skipped(report)["Chair 2"]
    made = extract_models(lib, tmp_path / "models", limits=ArchiveLimits(max_library_bytes=8 * MiB))
    assert len(made) == 2 and all((p / "wood.jpg").stat().st_size == 3 * MiB for _, p in made)


def _lie_about_size(path, name: str, claimed: int) -> None:
    """Patch an entry's uncompressed size in the local header and the central directory."""
    data = bytearray(open(path, "rb").read())
    encoded = name.encode()
    # (signature, offset of the name length, of the name, of the uncompressed size): local header, central entry
    for signature, len_at, name_at, size_at in ((b"PK\x03\x04", 26, 30, 22), (b"PK\x01\x02", 28, 46, 24)):
        pos = data.find(signature)
        while pos != -1:
            (name_len,) = struct.unpack_from("<H", data, pos + len_at)
            if data[pos + name_at : pos + name_at + name_len] == encoded:
                struct.pack_into("<I", data, pos + size_at, claimed)
            pos = data.find(signature, pos + 4)
    open(path, "wb").write(bytes(data))


def test_a_header_that_lies_is_caught_while_streaming(chair, tmp_path):
    # 8 MiB of zeros whose headers claim 1000 bytes: the header checks pass (under the 1 MiB ratio exemption);
    # CPython's zipfile stops at the claimed size and the CRC check then fails, so the entry is refused
    lib = library(tmp_path / "liar.sh3f", chair, [("good", {}), ("liar", {})], extra=[("models/liar/x.png", zeros(8))])
    _lie_about_size(lib, "models/liar/x.png", 1000)
    assert zipfile.ZipFile(lib).getinfo("models/liar/x.png").file_size == 1000
    report = import_sh3f(lib, "chair", tmp_path / "raw")
    assert [i["name"] for i in report["imported"]] == ["Chair 1"]
    assert "cannot extract entry 'models/liar/x.png'" in skipped(report)["Chair 2"]
    target = tmp_path / "direct"
    with zipfile.ZipFile(lib) as z, pytest.raises(ArchiveError, match="CRC"):
        extract_folder(z, "models/liar", target)
    assert not [p for p in target.rglob("*") if p.is_file()]  # what the call wrote before the refusal is gone


def test_streaming_counts_the_real_bytes(tmp_path):
    # a decompressor that yields more than the header gives, or more than a cap, is stopped mid-copy
    info = zipfile.ZipInfo("models/x/big.obj")
    info.file_size, info.compress_size = 2 * MiB, 2 * MiB
    limits = ArchiveLimits()
    with pytest.raises(ArchiveError, match="holds more than the 2.0 MiB its header gives"):
        _copy_capped(io.BytesIO(bytes(5 * MiB)), io.BytesIO(), "lib.sh3f", info, limits, 1 << 40, 1 << 40)
    with pytest.raises(ArchiveError, match="--max-model-mb"):
        _copy_capped(io.BytesIO(bytes(2 * MiB)), io.BytesIO(), "lib.sh3f", info, limits, MiB, 1 << 40)
    info.compress_size = 1000
    with pytest.raises(ArchiveError, match="--max-ratio"):
        _copy_capped(io.BytesIO(bytes(2 * MiB)), io.BytesIO(), "lib.sh3f", info, limits, 1 << 40, 1 << 40)
    out = io.BytesIO()
    info.compress_size = 2 * MiB
    assert _copy_capped(io.BytesIO(bytes(2 * MiB)), out, "lib.sh3f", info, limits, 1 << 40, 1 << 40) == 2 * MiB


def test_limits_must_be_positive():
    with pytest.raises(TmnetError, match="max_ratio must be a positive number"):
        ArchiveLimits(max_ratio=float("nan"))


# ----------------------------------------------------------------------------- bad entries and catalog values


@pytest.mark.parametrize(
    "extra, values, why",
    [
        ([("models/bad/Chair.mtl", b"newmtl x\n")], {}, "both extract to"),  # differs from chair.mtl by case only
        ([("models/bad\\chair.mtl", b"newmtl x\n")], {}, "both extract to"),  # a backslash path of the same file
        ([("models/bad/chair.obj/x", b"")], {}, "both a file and the folder"),
        ([], {"model": "/models/elsewhere/chair.obj"}, "is not in the archive"),
        ([], {"model": ""}, "model#2 is empty"),
        ([], {"modelRotation": "1 0 0 0 1 0"}, "modelRotation#2 must be 9 finite numbers"),
        ([], {"modelRotation": "1 0 0 0 1 0 0 0 nan"}, "modelRotation#2 must be 9 finite numbers"),
        ([], {"modelRotation": "1 0 0 0 x 0 0 0 1"}, "modelRotation#2 must be 9 finite numbers"),
        ([], {"height": "tall"}, "height#2 'tall' is not a height"),
        ([], {"height": "-85"}, "height#2 '-85' is not a height"),
        ([], {"height": "nan"}, "height#2 'nan' is not a height"),
        ([], {"height": "inf"}, "height#2 'inf' is not a height"),
        ([], {"height": "1e300"}, "height#2 '1e300' is not a height"),
        ([], {"name": "Chair \\uZZZZ"}, "malformed unicode escape '\\\\uZZZZ'"),
        ([], {"creator": "Maker \\uD800"}, "unpaired UTF-16 surrogate"),
    ],
)
def test_a_bad_model_is_skipped_and_the_rest_imported(chair, tmp_path, extra, values, why):
    lib = library(tmp_path / "lib.sh3f", chair, [("good", {}), ("bad", values)], extra)
    report = import_sh3f(lib, "chair", tmp_path / "raw")
    assert [i["name"] for i in report["imported"]] == ["Chair 1"]
    (item,) = report["skipped"]
    assert item["index"] == 2 and why in item["reason"] and "\n" not in item["reason"]
    saved = json.loads((tmp_path / "raw" / "import_lib_chair.json").read_text())
    assert saved["skipped"] == report["skipped"] and saved["error"] is None


def test_valid_escapes_and_surrogate_pairs_decode():
    props = parse_properties("a=caf\\u00e9\nb=\\uD83D\\uDE00\nc=\\uZZZZ\n")
    assert props == {"a": "café", "b": "\U0001f600", "c": "\\uZZZZ"}  # a malformed escape is kept as written


def test_a_very_long_name_gets_a_short_folder(chair, tmp_path):
    long_name = "Chair " + "very " * 2000
    lib = library(tmp_path / "lib.sh3f", chair, [("a", {"name": long_name}), ("b", {"name": long_name + "x"})])
    report = import_sh3f(lib, "chair", tmp_path / "raw")
    folders = [i["folder"] for i in report["imported"]]
    assert len(folders) == 2 and len(set(folders)) == 2 and all(len(f) <= 96 for f in folders)
    assert json.loads((tmp_path / "raw" / folders[0] / "source.json").read_text())["name"] == long_name


def test_non_ascii_digits_in_catalog_keys_are_ignored(chair, tmp_path):
    # "²".isdigit() is True but int("²") fails
    text = "id=T\nmodel#\u00b2=/models/a/chair.obj\nname#1=Chair\nmodel#1=/models/a/chair.obj\n"
    path = tmp_path / "digits.sh3f"
    with zipfile.ZipFile(path, "w") as z:
        for name, data in chair.items():
            z.writestr(f"models/a/{name}", data)
        z.writestr(CATALOG, text)
    assert [e.index for e in read_catalog(path)] == [1]


# ----------------------------------------------------------------------------- unreadable libraries


def test_the_report_is_written_for_an_unreadable_library(tmp_path):
    bad = tmp_path / "broken.sh3f"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ArchiveError, match="not a zip archive"):
        import_sh3f(bad, "chair", tmp_path / "raw")
    report = json.loads((tmp_path / "raw" / "import_broken_chair.json").read_text())
    assert report["imported"] == [] and "not a zip archive" in report["error"]


def test_cli_skips_an_unreadable_library_and_goes_on(chair, tmp_path, capsys):
    good = library(tmp_path / "good.sh3f", chair, [("a", {})])
    broken = tmp_path / "broken.sh3f"
    broken.write_bytes(b"garbage")
    no_catalog = tmp_path / "plain.sh3f"
    with zipfile.ZipFile(no_catalog, "w") as z:
        z.writestr("readme.txt", "hi")
    out = tmp_path / "raw"
    code = main(["data", "import-sh3f", str(broken), good, str(no_catalog), "--category", "chair", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0
    assert f"tmnet: skipped {broken}: not a zip archive" in err and f"tmnet: skipped {no_catalog}: no {CATALOG}" in err
    assert "Traceback" not in err
    assert {p.name for p in out.glob("import_*.json")} == {
        "import_broken_chair.json",
        "import_good_chair.json",
        "import_plain_chair.json",
    }
    assert main(["data", "import-sh3f", str(broken), "--category", "chair", "--out", str(out)]) == 2


def test_cli_cap_flags(bomb_library, tmp_path, capsys):
    out = tmp_path / "raw"
    args = ["data", "import-sh3f", bomb_library, "--category", "chair", "--out", str(out)]
    assert main(args + ["--max-ratio", "100000", "--max-entry-mb", "64"]) == 0
    err = capsys.readouterr().err
    assert "texture.png" in err and "--max-entry-mb" in err and "64.0 MiB" in err
    with pytest.raises(SystemExit):  # argparse refuses a cap that is not a positive number
        main(args + ["--max-ratio", "nan"])


# ----------------------------------------------------------------------------- PNG headers


def _png_header(width: int, height: int) -> bytes:
    """A PNG signature and IHDR chunk (8-bit RGBA) and nothing else: decoding it would fail."""
    body = b"IHDR" + struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + body + struct.pack(">I", zlib.crc32(body))


def test_png_size_reads_the_header(tmp_path):
    good = tmp_path / "good.png"
    good.write_bytes(encode_png(np.zeros((3, 5, 4), np.uint8)))
    assert png_size(good) == (5, 3)
    for name, data, why in [
        ("jpeg.png", b"\xff\xd8\xff\xe0" + bytes(40), "not a PNG"),
        ("short.png", b"\x89PNG\r\n\x1a\n\x00\x00", "truncated"),
        ("zero.png", _png_header(0, 10), "invalid size"),
        ("noihdr.png", b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IDAT" + bytes(20), "IHDR"),
    ]:
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ImageFileError, match=why):
            png_size(tmp_path / name)
    with pytest.raises(ImageFileError, match="cannot read"):
        png_size(tmp_path / "missing.png")


def test_an_absurd_png_header_is_never_decoded(tmp_path):
    huge = tmp_path / "huge.png"
    huge.write_bytes(_png_header(100_000, 100_000) + bytes(100))
    with pytest.raises(ImageFileError, match=r"100000 x 100000, over the \d+ pixel decode limit"):
        read_png_rgba(huge)


# ----------------------------------------------------------------------------- the TM-NET layout


@pytest.fixture(scope="module")
def their_order():
    return np.random.default_rng(5).permutation(2168)


def _part_mat(src, shape, part="surface"):
    return src / shape / f"{shape}_{part}.mat"


def _save(path, **arrays):
    scipy.io.savemat(path, arrays)


def _features(path):
    data = scipy.io.loadmat(path)
    return data["fmlogdr"], data["fms"]


def _nan_fmlogdr(path):
    r, s = _features(path)
    r[3, 1] = np.nan
    _save(path, fmlogdr=r, fms=s)


def _inf_fms(path):
    r, s = _features(path)
    s[0, 0] = np.inf
    _save(path, fmlogdr=r, fms=s)


def _huge_fms(path):  # finite in float64, infinite once stored as float32
    r, s = _features(path)
    s[0, 0] = 1e300
    _save(path, fmlogdr=r, fms=s)


def _wide_fms(path):
    r, s = _features(path)
    _save(path, fmlogdr=r, fms=np.concatenate([s, s], 1))


def _cell_fmlogdr(path):
    r, s = _features(path)
    cells = np.empty((2168, 3), dtype=object)
    cells[:] = 1.0
    _save(path, fmlogdr=cells, fms=s)


def _text_fms(path):
    r, _ = _features(path)
    _save(path, fmlogdr=r, fms="not numbers")


def _complex_fms(path):
    r, s = _features(path)
    _save(path, fmlogdr=r, fms=s + 1j)


def _struct_fms(path):
    r, _ = _features(path)
    _save(path, fmlogdr=r, fms={"a": 1.0})


def _sparse_fms(path):
    r, s = _features(path)
    _save(path, fmlogdr=r, fms=scipy.sparse.csc_matrix(s))


def _garbage(path):
    path.write_bytes(b"MATLAB 5.0 MAT-file" + bytes(200))


def _crashing_type(path):
    # the data element of fmlogdr given type 184: scipy 1.17 indexes past its dtype table with it and segfaults
    r, s = _features(path)
    _save(path, fmlogdr=r, fms=s)
    data = bytearray(path.read_bytes())
    tag = struct.pack("<II", 9, r.size * 8)  # miDOUBLE, its byte count
    assert data.count(tag) == 1
    data[data.index(tag)] = 184
    path.write_bytes(bytes(data))


def _mat_bomb(path):  # about 70 KiB on disk, 72 MB once loaded
    scipy.io.savemat(path, {"fmlogdr": np.zeros((3_000_000, 3)), "fms": np.zeros((1, 6))}, do_compression=True)


@pytest.mark.parametrize(
    "corrupt, why",
    [
        (_nan_fmlogdr, "fmlogdr has 1 NaN, infinite or out-of-range values"),
        (_inf_fms, "fms has 1 NaN, infinite or out-of-range values"),
        (_huge_fms, "fms has 1 NaN, infinite or out-of-range values"),
        (_wide_fms, r"fms has shape (2168, 12), expected (2168, 6)"),
        (_cell_fmlogdr, "fmlogdr holds a cell array"),
        (_text_fms, "fms holds text"),
        (_complex_fms, "fms holds complex numbers"),
        (_struct_fms, "fms holds a struct"),
        (_sparse_fms, "fms holds a sparse matrix"),
        (_crashing_type, "fmlogdr has real data of element type 184, not a number type"),
        (_garbage, "cannot read .mat"),
        (_mat_bomb, f"over {MAX_MAT_BYTES >> 20} MiB uncompressed"),
    ],
)
def test_a_hostile_mat_skips_its_shape(prepared_tables, their_order, tmp_path, corrupt, why):
    src = tmp_path / "tmnet"
    export_tmnet(prepared_tables, src, their_order)
    victim = prepared_tables.shapes[0]
    corrupt(_part_mat(src, victim))
    with pytest.raises(LayoutError) as caught:
        read_features(_part_mat(src, victim), 2168)
    assert why in str(caught.value)
    result = import_tmnet(src, "table", template_box("table", l=32).vertices[their_order], tmp_path / "out", l=32)
    assert result["done"] == len(prepared_tables.shapes) - 1
    (failure,) = result["failed"]
    assert failure["name"] == victim and f"{victim}_surface.mat" in failure["reason"] and why in failure["reason"]


@pytest.mark.parametrize(
    "corrupt, why",
    [
        (lambda p: _save(p, code=np.zeros((3, 3))), "code has 9 values"),
        (lambda p: _save(p, code=np.full(scipy.io.loadmat(p)["code"].shape, np.inf)), "code has"),
        (lambda p: _save(p, code=np.array(["abc"])), "code holds text"),
        (lambda p: _save(p, other=np.zeros(3)), "no variable 'code'"),
        (lambda p: p.write_bytes(b"\x00" * 10), "cannot read .mat"),
    ],
)
def test_a_hostile_code_mat_skips_its_shape(prepared_tables, their_order, tmp_path, corrupt, why):
    src = tmp_path / "tmnet"
    export_tmnet(prepared_tables, src, their_order)
    victim = prepared_tables.shapes[1]
    corrupt(src / victim / "code.mat")
    result = import_tmnet(src, "table", template_box("table", l=32).vertices[their_order], tmp_path / "out", l=32)
    assert result["done"] == len(prepared_tables.shapes) - 1
    (failure,) = result["failed"]
    assert failure["name"] == victim and "code.mat" in failure["reason"] and why in failure["reason"]


@pytest.mark.parametrize("patches", [False, True])
def test_an_atlas_of_the_wrong_size_is_refused_by_its_header(prepared_tables, their_order, tmp_path, patches):
    src = tmp_path / "tmnet"
    export_tmnet(prepared_tables, src, their_order, patches=patches)
    victim = prepared_tables.shapes[2]
    # only a header, claiming 4096 x 3072: a decoder would fail on it, so the message shows nothing was decoded
    png = src / victim / (f"{victim}_surface_patch3.png" if patches else f"{victim}_surface.png")
    png.write_bytes(_png_header(4096, 3072))
    result = import_tmnet(src, "table", template_box("table", l=32).vertices[their_order], tmp_path / "out", l=32)
    assert result["done"] == len(prepared_tables.shapes) - 1
    (failure,) = result["failed"]
    expected = "patch is 4096 x 3072, expected 32 x 32" if patches else "atlas is 4096 x 3072, expected 128 x 96"
    assert failure["name"] == victim and png.name in failure["reason"] and expected in failure["reason"]
