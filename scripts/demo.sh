#!/usr/bin/env bash
# One command: install what is missing, build the wasm package, serve the demo.
# Usage: scripts/demo.sh [PORT]   (default 8080, or $PORT)
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
scripts/build-web.sh
exec node www/serve.mjs "${1:-${PORT:-8080}}"
