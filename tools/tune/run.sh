#!/usr/bin/env bash
# The Optuna driver (driver.py) in its own pinned venv, made on first use and remade when
# requirements.txt changes. Every argument goes to driver.py (see docs/tuning.md).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="${LUNAR_TUNE_VENV:-$HOME/.cache/lunar-lab/venv-tune}"
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$here/requirements.txt" | cut -d' ' -f1)"
mkdir -p "$(dirname "$venv")"
# Several processes started together set the venv up once: the others wait on the lock.
exec 9>"$venv.lock"
flock 9
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "setting up $venv (optuna, pinned in tools/tune/requirements.txt)" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$here/requirements.txt"
    echo "$want" > "$stamp"
fi
flock -u 9
exec 9>&-
exec "$venv/bin/python" "$here/driver.py" "$@"
