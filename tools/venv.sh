#!/usr/bin/env bash
# The pinned Python venv a tool runs in, under the user's cache; prints its python's path.
#   tools/venv.sh NAME|/absolute/venv/path REQUIREMENTS.txt
# Made on first use and made again when the requirements file changes (its hash is kept in the
# venv). Several processes started together set it up once: the others wait on a lock.
set -euo pipefail
name="$1"
requirements="$2"
case "$name" in
    /*) venv="$name" ;;
    *) venv="${LUNAR_TOOLS:-$HOME/.cache/lunar-lab}/$name" ;;
esac
stamp="$venv/.requirements.sha256"
want="$(sha256sum "$requirements" | cut -d' ' -f1)"
mkdir -p "$(dirname "$venv")"
exec 9>"$venv.lock"
flock 9
if [ ! -x "$venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "setting up $venv (pinned in $requirements)" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$requirements" >&2
    echo "$want" > "$stamp"
fi
echo "$venv/bin/python"
