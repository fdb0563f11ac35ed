#!/usr/bin/env bash
# Rebuilds baker/io/viewer_assets/three.min.js (three.js + GLTFLoader + OrbitControls as one classic
# script defining the global THREE: the report's viewer runs from file://, where Chromium refuses ES
# module imports) and three.LICENSE, from the npm packages pinned in package-lock.json (npm ci checks
# each tarball against its sha512 integrity hash). The build is deterministic: the same pins give the
# same bytes, and the committed files' sha256 are in SHA256SUMS.
#   tools/three/vendor.sh           rebuild and write into the package, update SHA256SUMS
#   tools/three/vendor.sh --check   rebuild in a temporary folder; exit 1 unless it matches the committed files
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
assets="$here/../../baker/io/viewer_assets"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cp "$here/package.json" "$here/package-lock.json" "$here/entry.js" "$work/"
(cd "$work" && npm ci --silent --no-audit --no-fund --ignore-scripts)
version=$(node -p "require('$work/node_modules/three/package.json').version")
"$work/node_modules/.bin/esbuild" "$work/entry.js" --bundle --format=iife --global-name=THREE --minify \
  --target=es2020 --legal-comments=inline --log-level=warning \
  "--banner:js=/* three.js $version (npm three@$version, MIT: three.LICENSE) + GLTFLoader + OrbitControls, bundled by tools/three/vendor.sh */" \
  --outfile="$work/out/three.min.js"
cp "$work/node_modules/three/LICENSE" "$work/out/three.LICENSE"
if [ "${1:-}" = "--check" ]; then
  (cd "$assets" && sha256sum -c --quiet "$here/SHA256SUMS") || { echo "committed files differ from SHA256SUMS" >&2; exit 1; }
  (cd "$work/out" && sha256sum -c --quiet "$here/SHA256SUMS") || { echo "the rebuild differs from the committed files" >&2; exit 1; }
  echo "three.min.js and three.LICENSE rebuild byte for byte from three@$version"
else
  mkdir -p "$assets"
  cp "$work/out/three.min.js" "$work/out/three.LICENSE" "$assets/"
  (cd "$assets" && sha256sum three.min.js three.LICENSE) > "$here/SHA256SUMS"
  cat "$here/SHA256SUMS"
fi
