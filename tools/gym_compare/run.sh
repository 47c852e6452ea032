#!/usr/bin/env bash
# Runs compare.py in its pinned venv (tools/venv.sh) with the given arguments.
#   tools/gym_compare/run.sh [--episodes 100] [--first-seed 0] [--lunar target/release/lunar] [--json f.json]
#   tools/gym_compare/run.sh --check-flag-rule [--episodes 100] [--first-seed 0]
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
PYTHON="$("$HERE/../venv.sh" venv-gym-compare "$HERE/requirements.txt")"
exec "$PYTHON" "$HERE/compare.py" "$@"
