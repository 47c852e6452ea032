#!/usr/bin/env bash
# The Optuna driver (driver.py) in its pinned venv (tools/venv.sh; several processes started
# together set it up once). Every argument goes to driver.py (see docs/tuning.md).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="$("$here/../venv.sh" "${LUNAR_TUNE_VENV:-venv-tune}" "$here/requirements.txt")"
exec "$python" "$here/driver.py" "$@"
