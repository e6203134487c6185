#!/usr/bin/env bash
# Fetch Debian's sweethome3d-furniture package (CC-0 / CC-BY furniture libraries,
# *.sh3f) and unpack it under third_party/sweethome3d/ (no system install).
set -euo pipefail
cd "$(dirname "$0")/.."
dest=third_party/sweethome3d
if compgen -G "$dest/usr/share/sweethome3d/furniture/*.sh3f" > /dev/null; then
  echo "already there: $dest/usr/share/sweethome3d/furniture"; exit 0
fi
mkdir -p "$dest"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && { apt-get download sweethome3d-furniture 2>/dev/null || { apt-get update -qq && apt-get download sweethome3d-furniture; }; })
dpkg -x "$tmp"/sweethome3d-furniture_*.deb "$dest"
echo "unpacked to $dest/usr/share/sweethome3d/furniture"
