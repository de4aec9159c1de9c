#!/usr/bin/env bash
# Re-build the viewer's vendored three.js (src/cadless/view/static/three.bundle.js) from the
# npm registry: the names listed in three-entry.js, tree-shaken and minified by esbuild.
# Only needed when three-entry.js changes; the bundle is committed, so users need no npm.
set -euo pipefail
THREE_VERSION=0.187.0
ESBUILD_VERSION=0.28.2
repo=$(cd "$(dirname "$0")/.." && pwd)
static="$repo/src/cadless/view/static"
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cd "$work"
npm init -y >/dev/null
npm install --silent --no-audit --no-fund "three@$THREE_VERSION" "esbuild@$ESBUILD_VERSION"
cp "$static/three-entry.js" .
npx esbuild three-entry.js --bundle --minify --format=esm --legal-comments=inline \
  --banner:js="/* three.js $THREE_VERSION (MIT, see three.LICENSE), bundled by scripts/vendor_three.sh */" \
  --outfile="$static/three.bundle.js"
cp node_modules/three/LICENSE "$static/three.LICENSE"
echo "vendored three.js $THREE_VERSION -> $static/three.bundle.js"
