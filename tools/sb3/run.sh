#!/usr/bin/env bash
# Makes the pinned venv for the SB3 fixtures (under the user's cache) and runs make_fixtures.py.
#   tools/sb3/run.sh small | trained | check-export      (see make_fixtures.py)
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
VENV="${LUNAR_TOOLS:-$HOME/.cache/lunar-lab}/sb3-venv"
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import stable_baselines3, Box2D' 2>/dev/null; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet -r "$HERE/requirements.txt"
fi
exec "$VENV/bin/python" "$HERE/make_fixtures.py" "$@"
