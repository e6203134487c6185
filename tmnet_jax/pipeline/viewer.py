"""The 3-D viewer of a gallery: one page per textured result, Google's <model-viewer> on its shape.glb.

OUT/_viewer/ holds the vendored viewer (`model-viewer-umd.min.js`, the licences of it and of what it bundles,
VENDORED.json with its version and sha256), copied from the package once per gallery. Each textured result
folder gets a `viewer.html`: its shape.glb, inlined as a data: URI (a browser refuses to fetch files from a
page opened from file://, so this is what makes the gallery work offline; `tmnet view --serve` shows the same
pages over HTTP), orbiting under the mouse, alpha-masked holes see-through, a turntable toggle, a toggle that
colours every part by its name (the label colours of the renders, with a legend) and the 12 views beside it.

A page reports on itself, for tests and scripts: <body data-state="loading | loaded | error">, and
<pre id="log"> collects console errors and uncaught exceptions. `#parts` in the URL starts in part colours,
`#still` without the turntable (a fixed view, for screenshots), `#alone` with the viewer filling the window
(nothing else shown); they combine: `#parts,still,alone`.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import os
from pathlib import Path

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_bytes, atomic_write_text
from tmnet_jax.pipeline.labels import label_color

ASSETS = Path(__file__).with_name("viewer_assets")
SCRIPT = "model-viewer-umd.min.js"
VIEWER_DIR = "_viewer"  # OUT/_viewer/: the vendored viewer, once per gallery
PAGE = "viewer.html"
GLB = "shape.glb"


def vendored() -> dict:
    """The vendored viewer's record (VENDORED.json: package, version, sha256, licences); TmnetError when the
    package's copy is missing or its script does not match its sha256 (a broken installation)."""
    record_path = ASSETS / "VENDORED.json"
    try:
        record = json.loads(record_path.read_text())
        digest = hashlib.sha256((ASSETS / SCRIPT).read_bytes()).hexdigest()
    except (OSError, ValueError) as exc:
        raise TmnetError(
            f"{ASSETS}: the vendored 3-D viewer is missing or damaged ({exc}); reinstall tmnet-jax"
        ) from None
    if digest != record.get("sha256"):
        raise TmnetError(f"{ASSETS / SCRIPT}: sha256 {digest} differs from VENDORED.json's; reinstall tmnet-jax")
    return record


def install_assets(out: str | Path) -> Path:
    """Copy the vendored viewer into OUT/_viewer/ (skipped when an identical copy is there); returns that folder."""
    record = vendored()
    folder = Path(out) / VIEWER_DIR
    folder.mkdir(parents=True, exist_ok=True)
    names = [SCRIPT, "VENDORED.json", *sorted(p.name for p in ASSETS.glob("LICENSE-*"))]
    script = folder / SCRIPT
    if script.is_file() and hashlib.sha256(script.read_bytes()).hexdigest() == record["sha256"]:
        names = names[1:]
    for name in names:
        atomic_write_bytes(folder / name, (ASSETS / name).read_bytes())
    return folder


def part_names_of(glb: Path) -> list[str]:
    """The part names of a result's shape.glb: its materials' names, one per part (see geometry/export.py)."""
    import trimesh

    scene = trimesh.load(glb, force="scene")
    return sorted({g.visual.material.name for g in scene.geometry.values() if g.visual.material.name})


def write_viewer(folder: str | Path, gallery_root: str | Path, title: str = "") -> Path:
    """FOLDER/viewer.html for the result FOLDER (it must hold shape.glb; views.png is shown when there), with the
    viewer script at GALLERY_ROOT/_viewer/ (see `install_assets`). Returns the page's path."""
    folder = Path(folder)
    glb = folder / GLB
    if not glb.is_file():
        raise TmnetError(f"{folder}: no {GLB} to view")
    script = os.path.relpath(Path(gallery_root) / VIEWER_DIR / SCRIPT, folder)
    colours = {name: _hex(label_color(name)) for name in part_names_of(glb)}
    data = "data:model/gltf-binary;base64," + base64.b64encode(glb.read_bytes()).decode("ascii")
    views = '<img id="views" src="views.png" alt="12 views">' if (folder / "views.png").is_file() else ""
    legend = "".join(
        f'<span class="swatch" style="background:{c}"></span>{html.escape(n)} ' for n, c in colours.items()
    )
    page = (
        _PAGE.replace("$TITLE", html.escape(title or folder.name))
        .replace("$SCRIPT", html.escape(script))
        .replace("$SRC", data)
        .replace("$VIEWS", views)
        .replace("$LEGEND", legend)
        .replace("$COLOURS", json.dumps(colours))
    )
    path = folder / PAGE
    atomic_write_text(path, page)
    return path


def write_viewers(out: str | Path, folders: list[Path]) -> list[Path]:
    """Install the viewer into OUT/_viewer/ and write the page of every result folder (each holding shape.glb)."""
    install_assets(out)
    return [write_viewer(folder, out) for folder in folders]


def result_folders(out: str | Path) -> list[Path]:
    """Every textured result folder under OUT (any depth): the folders holding a shape.glb, in path order."""
    return sorted(p.parent for p in Path(out).rglob(GLB) if VIEWER_DIR not in p.parts)


def _hex(rgba) -> str:
    return "#" + "".join(f"{round(float(c) * 255):02x}" for c in rgba[:3])


_PAGE = """<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>$TITLE</title>
<script>
  // collect what goes wrong, for people and for tests (before the viewer script runs)
  window.tmnetLog = [];
  const note = (text) => { window.tmnetLog.push(String(text)); };
  window.addEventListener('error', (e) => note('uncaught: ' + e.message));
  window.addEventListener('unhandledrejection', (e) => note('unhandled rejection: ' + e.reason));
  const consoleError = console.error.bind(console);
  console.error = (...args) => { note(args.join(' ')); consoleError(...args); };
</script>
<script src="$SCRIPT"></script>
<style>
body { font-family: sans-serif; margin: 1em; color: #222; }
.row { display: flex; flex-wrap: wrap; gap: 16px; align-items: flex-start; }
model-viewer { width: 560px; height: 560px; background: #fff; border: 1px solid #ccc; }
#views { max-width: 720px; border: 1px solid #ccc; }
button { margin-right: 0.5em; }
.swatch { display: inline-block; width: 0.9em; height: 0.9em; margin: 0 0.2em 0 0.6em; vertical-align: -0.1em; }
#log { color: #b00; }
body.alone { margin: 0; overflow: hidden; }
body.alone h1, body.alone p, body.alone #views, body.alone #log { display: none; }
body.alone model-viewer { width: 100vw; height: 100vh; border: 0; }
body.alone model-viewer::part(default-progress-bar) { display: none; }
</style></head>
<body data-state="loading">
<h1>$TITLE</h1>
<p><button id="turntable">turntable: on</button><button id="parts">colour parts</button>
<a href="shape.glb">GLB</a> <a href="shape.obj">OBJ</a></p>
<div class="row">
<div><model-viewer id="viewer" src="$SRC" camera-controls auto-rotate interaction-prompt="none"
  shadow-intensity="0" exposure="1" tone-mapping="neutral" alt="$TITLE"></model-viewer>
<p id="legend">$LEGEND</p></div>
$VIEWS
</div>
<pre id="log"></pre>
<script>
const viewer = document.getElementById('viewer');
const colours = $COLOURS;
const hash = new Set(location.hash.slice(1).split(',').filter(Boolean));
if (hash.has('alone')) document.body.classList.add('alone');
const saved = new Map();
let coloured = false;
// a label colour (sRGB hex) as a glTF base colour factor, which is linear
const linear = (c) => (c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4));
function rgb(hex) { return [1, 3, 5].map((i) => linear(parseInt(hex.slice(i, i + 2), 16) / 255)).concat([1]); }
function showParts(on) {
  for (const material of viewer.model.materials) {
    const pbr = material.pbrMetallicRoughness;
    if (!saved.has(material)) {
      saved.set(material, [pbr.baseColorTexture.texture, pbr.baseColorFactor.slice(), material.getAlphaMode()]);
    }
    const [texture, factor, mode] = saved.get(material);
    if (on) {
      pbr.baseColorTexture.setTexture(null);
      pbr.setBaseColorFactor(rgb(colours[material.name] || '#999999'));
      material.setAlphaMode('OPAQUE');
    } else {
      pbr.baseColorTexture.setTexture(texture);
      pbr.setBaseColorFactor(factor);
      material.setAlphaMode(mode);
    }
  }
  // the label colours as they are: no tone mapping (which pales bright colours towards white) while shown
  viewer.toneMapping = on ? 'none' : 'neutral';
  coloured = on;
  document.getElementById('parts').textContent = on ? 'show textures' : 'colour parts';
  document.body.dataset.parts = on ? 'on' : 'off';
}
function setTurntable(on) {
  viewer.autoRotate = on;
  document.getElementById('turntable').textContent = 'turntable: ' + (on ? 'on' : 'off');
}
document.getElementById('parts').addEventListener('click', () => showParts(!coloured));
document.getElementById('turntable').addEventListener('click', () => setTurntable(!viewer.autoRotate));
viewer.addEventListener('load', () => {
  if (hash.has('parts')) showParts(true);
  if (hash.has('still')) setTurntable(false);
  document.body.dataset.materials = String(viewer.model.materials.length);
  document.body.dataset.state = 'loaded';
});
viewer.addEventListener('error', (e) => {
  note('viewer: ' + JSON.stringify(e.detail && e.detail.type));
  document.body.dataset.state = 'error';
});
setInterval(() => { document.getElementById('log').textContent = window.tmnetLog.join('\\n'); }, 200);
</script>
</body></html>
"""
