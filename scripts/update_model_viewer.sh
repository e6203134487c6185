#!/usr/bin/env bash
# Refresh the vendored 3-D viewer: Google's <model-viewer> web component (Apache-2.0). Its single-file UMD
# build bundles three.js (MIT), lit (BSD-3-Clause) and gainmap-js (MIT); their licences are vendored beside it.
# Usage: scripts/update_model_viewer.sh [VERSION] (default: the pinned one). Needs node, npm and the registry;
# nothing at run time does. Writes tmnet_jax/pipeline/viewer_assets/: model-viewer-umd.min.js, LICENSE-<package> for
# it and every bundled package, and VENDORED.json (versions, sha256, the registry's integrity hash).
set -euo pipefail
cd "$(dirname "$0")/.."
version="${1:-4.4.0}"
dest=tmnet_jax/pipeline/viewer_assets
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
(cd "$work" && npm pack --silent "@google/model-viewer@${version}" > /dev/null && tar xzf google-model-viewer-*.tgz)
mkdir -p "$dest"
rm -f "$dest"/LICENSE-*
cp "$work/package/dist/model-viewer-umd.min.js" "$dest/"
cp "$work/package/LICENSE" "$dest/LICENSE-model-viewer"
# the packages the bundle contains: three (a peer dependency) and the runtime dependencies, as "name@range"
bundled="$(node -e '
  const p = require(process.argv[1]);
  const all = Object.assign({}, p.peerDependencies || {}, p.dependencies || {});
  console.log(Object.entries(all).map(([n, r]) => n + "@" + r).join("\n"));' "$work/package/package.json")"
entries=""
while read -r spec; do
  name="${spec%@*}"
  range="${spec##*@}"
  short="${name##*/}"
  mkdir -p "$work/dep-$short"
  (cd "$work/dep-$short" && npm pack --silent "$spec" > /dev/null && tar xzf ./*.tgz)
  licence_file="$(ls "$work/dep-$short/package/" | grep -i -m1 '^licen[cs]e' || true)"
  if [ -z "$licence_file" ]; then
    echo "no licence file in $spec" >&2
    exit 1
  fi
  cp "$work/dep-$short/package/$licence_file" "$dest/LICENSE-$short"
  licence="$(node -e 'console.log(require(process.argv[1]).license)' "$work/dep-$short/package/package.json")"
  entries="${entries:+$entries,
}    {\"package\": \"${name}\", \"range\": \"${range}\", \"licence\": \"${licence}\", \"file\": \"LICENSE-${short}\"}"
done <<< "$bundled"
integrity="$(npm view "@google/model-viewer@${version}" dist.integrity)"
sha="$(sha256sum "$dest/model-viewer-umd.min.js" | cut -d' ' -f1)"
cat > "$dest/VENDORED.json" <<JSON
{
  "package": "@google/model-viewer",
  "version": "${version}",
  "licence": "Apache-2.0",
  "licence_file": "LICENSE-model-viewer",
  "file": "dist/model-viewer-umd.min.js",
  "sha256": "${sha}",
  "npm_integrity": "${integrity}",
  "bundles": [
${entries}
  ],
  "update": "scripts/update_model_viewer.sh VERSION"
}
JSON
echo "vendored @google/model-viewer ${version} into ${dest}/"
