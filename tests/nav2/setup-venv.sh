#!/usr/bin/env bash
# setup-venv.sh VENV_DIR: create (if needed) a Python venv for fake_route_server.py and
# install requirements.txt into it. Idempotent: does nothing when the venv already
# satisfies the pins. Works offline when pip's cache already holds the wheels.
set -euo pipefail
if [ $# -ne 1 ]; then
  echo "usage: $0 VENV_DIR" >&2
  exit 2
fi
VENV="$1"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REQ="$HERE/requirements.txt"
PY="${PYTHON:-python3}"

if [ -x "$VENV/bin/python" ]; then
  echo "setup-venv: venv $VENV exists"
else
  echo "setup-venv: creating venv $VENV with $("$PY" --version 2>&1)"
  "$PY" -m venv "$VENV"
fi

satisfied() {
  "$VENV/bin/python" - "$REQ" <<'PYEOF'
import sys
from importlib import metadata
ok = True
for line in open(sys.argv[1]):
    line = line.split("#", 1)[0].strip()
    if not line:
        continue
    name, _, want = line.partition("==")
    try:
        have = metadata.version(name)
    except metadata.PackageNotFoundError:
        have = None
    if have != want:
        print(f"setup-venv: {name}: have {have}, want {want}")
        ok = False
sys.exit(0 if ok else 1)
PYEOF
}

if satisfied; then
  echo "setup-venv: requirements already satisfied, nothing to do"
  exit 0
fi

CACHE="$("$VENV/bin/pip" cache dir 2>/dev/null || echo "$HOME/.cache/pip")"
WHEELS="$CACHE/fake-route-server-wheels"
PIPQ=("$VENV/bin/pip" install --disable-pip-version-check -q)
if [ -d "$WHEELS" ] && "${PIPQ[@]}" --no-index --find-links "$WHEELS" -r "$REQ" 2>/dev/null; then
  echo "setup-venv: installed offline from $WHEELS"
else
  echo "setup-venv: installing requirements from the package index"
  "${PIPQ[@]}" -r "$REQ"
  # keep the wheels in pip's cache directory so that a later run works offline
  if "$VENV/bin/pip" download --disable-pip-version-check -q -d "$WHEELS" -r "$REQ" >/dev/null 2>&1; then
    echo "setup-venv: wheels kept in $WHEELS for offline use"
  fi
fi
satisfied
echo "setup-venv: done"
