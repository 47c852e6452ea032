#!/usr/bin/env bash
# Runs make_fixtures.py (the SB3 fixtures) in its pinned venv (tools/venv.sh).
#   tools/sb3/run.sh small | trained | check-export      (see make_fixtures.py)
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PYTHON="$("$HERE/../venv.sh" sb3-venv "$HERE/requirements.txt")"
exec "$PYTHON" "$HERE/make_fixtures.py" "$@"
