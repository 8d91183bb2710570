#!/usr/bin/env bash
# Install covblur's dependencies (into ./.venv) and render a sample scene to out/ (EXR + PNG).
# Usage: bash scripts/render.sh [scene.blend] [--out DIR] [--scale PERCENT] [--frame N] [--samples N]
set -e
source "$(dirname "${BASH_SOURCE[0]}")/venv.sh"
exec python "$ROOT/scripts/render_sample.py" "$@"
