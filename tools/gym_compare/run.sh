#!/usr/bin/env bash
# Makes the pinned venv (under the user's cache) and runs compare.py with the given arguments.
#   tools/gym_compare/run.sh [--episodes 100] [--first-seed 0] [--lunar target/release/lunar]
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="${LUNAR_TOOLS:-$HOME/.cache/lunar-lab}/venv-gym-compare"
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import gymnasium, Box2D' 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet -r "$HERE/requirements.txt"
fi
exec "$VENV/bin/python" "$HERE/compare.py" "$@"
