"""The galleries' 3-D viewer pages: the vendored viewer, `tmnet view` and its local server.

The page's behaviour in a real browser is tested on a generated gallery in test_end_to_end.py.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
import urllib.request

import numpy as np
import pytest

from tmnet_jax.cli import main
from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.export import box_part_mesh, export_glb
from tmnet_jax.pipeline.results import gallery_item, write_gallery
from tmnet_jax.pipeline.serve import make_server
from tmnet_jax.pipeline.viewer import ASSETS, SCRIPT, VIEWER_DIR, install_assets, vendored


def _result(folder, parts=("back", "seat")):
    """A result folder holding a shape.glb of textured boxes (one material per part)."""
    box = template_box("chair", l=8)
    atlas = np.full((24, 32, 4), 200, np.uint8)
    meshes = {name: box_part_mesh(box.vertices + [k, 0, 0], atlas, box, name) for k, name in enumerate(parts)}
    folder.mkdir(parents=True)
    export_glb(meshes, folder / "shape.glb")
    return folder


def test_the_vendored_viewer_is_intact_and_licensed():
    record = vendored()
    assert record["package"] == "@google/model-viewer" and record["licence"] == "Apache-2.0"
    assert hashlib.sha256((ASSETS / SCRIPT).read_bytes()).hexdigest() == record["sha256"]
    for bundled in record["bundles"]:  # three.js and the rest the single-file build contains
        assert (ASSETS / bundled["file"]).read_text().strip(), bundled
    assert {b["package"] for b in record["bundles"]} >= {"three", "lit"}


def test_gallery_cards_open_viewer_pages_with_the_shape_inlined(tmp_path):
    shape = _result(tmp_path / "out" / "generated" / "s0")
    (shape / "views.png").write_bytes(b"")
    write_gallery(tmp_path / "out", "t", [gallery_item("s0", "a shape", "generated")])
    index = (tmp_path / "out" / "index.html").read_text()
    assert 'href="generated/s0/viewer.html"' in index
    page = (shape / "viewer.html").read_text()
    assert f'src="../../{VIEWER_DIR}/{SCRIPT}"' in page and (tmp_path / "out" / VIEWER_DIR / SCRIPT).is_file()
    # the GLB itself, so that the page works from file:// (no fetch); the legend names every part
    inlined = re.search(r'src="data:model/gltf-binary;base64,([^"]+)"', page).group(1)
    assert base64.b64decode(inlined) == (shape / "shape.glb").read_bytes()
    colours = json.loads(re.search(r"const colours = (\{.*?\});", page).group(1))
    assert set(colours) == {"back", "seat"} and colours["back"] != colours["seat"]
    assert "http://" not in page and "https://" not in page


def test_a_damaged_vendored_copy_is_replaced(tmp_path):
    folder = install_assets(tmp_path)
    (folder / SCRIPT).write_text("broken")
    install_assets(tmp_path)
    assert hashlib.sha256((folder / SCRIPT).read_bytes()).hexdigest() == vendored()["sha256"]


def test_view_writes_every_page_and_names_a_folder_without_results(tmp_path, capsys):
    for name in ("a", "b/c"):
        _result(tmp_path / "out" / name)
    assert main(["view", str(tmp_path / "out")]) == 0
    assert "2 viewer pages" in capsys.readouterr().out
    assert (tmp_path / "out" / "a" / "viewer.html").is_file() and (
        tmp_path / "out" / "b" / "c" / "viewer.html"
    ).is_file()
    (tmp_path / "empty").mkdir()
    assert main(["view", str(tmp_path / "empty")]) == 2
    assert "no textured result" in capsys.readouterr().err


def test_the_server_serves_the_folder_on_localhost_only(tmp_path):
    shape = _result(tmp_path / "out" / "s")
    main(["view", str(tmp_path / "out")])
    server = make_server(tmp_path / "out", 0)
    host, port = server.server_address[:2]
    assert host == "127.0.0.1"
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/s/shape.glb") as reply:
            assert reply.headers["Content-Type"] == "model/gltf-binary"
            assert reply.read() == (shape / "shape.glb").read_bytes()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/s/viewer.html") as reply:
            assert b"<model-viewer" in reply.read()
    finally:
        server.shutdown()
        server.server_close()
    busy = make_server(tmp_path, 0)
    try:
        with pytest.raises(TmnetError, match="cannot serve there"):
            make_server(tmp_path, busy.server_address[1])
    finally:
        busy.server_close()
