#!/usr/bin/env bash
# Fetch Sweet Home 3D furniture from Debian (no system install) into third_party/sweethome3d/:
#  - the sweethome3d-furniture package: five libraries (*.sh3f) of CC-0 / CC-BY models;
#  - the default catalog of the sweethome3d package itself (models by eTeks, "GNU GPL / CC-BY 3.0" in its
#    catalog; the package's copyright file: GPL-2+), repackaged from sweethome3d.jar as
#    third_party/sweethome3d/DefaultCatalog.sh3f so that `tmnet data import-sh3f` reads it like the others.
set -euo pipefail
cd "$(dirname "$0")/.."
dest=third_party/sweethome3d
furniture="$dest/usr/share/sweethome3d/furniture"
default="$dest/DefaultCatalog.sh3f"
mkdir -p "$dest"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
download() {  # apt-get download PACKAGE into $tmp (refreshing the package lists once if needed)
  (cd "$tmp" && { apt-get download "$1" 2>/dev/null || { apt-get update -qq && apt-get download "$1"; }; })
}
if compgen -G "$furniture/*.sh3f" > /dev/null; then
  echo "already there: $furniture"
else
  download sweethome3d-furniture
  dpkg -x "$tmp"/sweethome3d-furniture_*.deb "$dest"
  echo "unpacked to $furniture"
fi
if [ -f "$default" ]; then
  echo "already there: $default"
else
  download sweethome3d
  dpkg -x "$tmp"/sweethome3d_*.deb "$tmp/sweethome3d"
  python3 - "$tmp/sweethome3d/usr/share/sweethome3d/sweethome3d.jar" "$default" <<'PY'
import sys, zipfile
jar, out = sys.argv[1], sys.argv[2]
catalog = "com/eteks/sweethome3d/io/DefaultFurnitureCatalog.properties"
resources = "com/eteks/sweethome3d/io/resources/"
with zipfile.ZipFile(jar) as src, zipfile.ZipFile(out + ".part", "w", zipfile.ZIP_DEFLATED) as dst:
    dst.writestr("PluginFurnitureCatalog.properties", src.read(catalog))
    for info in src.infolist():
        if info.filename.startswith(resources) and not info.is_dir():
            dst.writestr(info.filename, src.read(info))
import os
os.replace(out + ".part", out)
PY
  cp "$tmp/sweethome3d/usr/share/doc/sweethome3d/copyright" "$dest/DefaultCatalog.copyright"
  echo "repackaged the default catalog as $default"
fi
