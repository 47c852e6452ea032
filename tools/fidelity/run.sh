#!/usr/bin/env bash
# Makes the pinned venv for the Gymnasium fidelity fixtures (under the user's cache) and runs
# make_fixtures.py, which writes tests/fixtures/gymnasium_lunar.json.
#   tools/fidelity/run.sh [--episodes 1000]
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="${LUNAR_TOOLS:-$HOME/.cache/lunar-lab}/fidelity-venv"
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import gymnasium, Box2D' 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet -r "$HERE/requirements.txt"
fi
exec "$VENV/bin/python" "$HERE/make_fixtures.py" "$@"
