#!/usr/bin/env bash
# Runs make_fixtures.py in its pinned venv (tools/venv.sh); it writes
# tests/fixtures/gymnasium_lunar.json.
#   tools/fidelity/run.sh [--episodes 1000]
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PYTHON="$("$HERE/../venv.sh" fidelity-venv "$HERE/requirements.txt")"
exec "$PYTHON" "$HERE/make_fixtures.py" "$@"
