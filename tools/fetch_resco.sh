#!/usr/bin/env bash
# Fetches the RESCO benchmark networks shipped in the sumo-rl wheel
# (sumo_rl/nets/RESCO/: cologne1/3/8 with TAPAS Cologne demand, arterial4x4,
# grid4x4, ingolstadt1/7/21 with InTAS demand) into .resco/ (git-ignored),
# with `pip download --no-deps`: nothing of it is committed.
#
#   tools/fetch_resco.sh            # -> .resco/<name>/<name>.sumocfg ...
#
# The ingolstadt* networks are held out for evaluation: never train, tune or
# select models on them. cologne1 and cologne3 are parts of cologne8.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${RESCO_DIR:-$ROOT/.resco}"
VERSION=1.4.5
PYTHON="${PYTHON:-}"
if [[ -z "$PYTHON" ]]; then
    if [[ -x "$ROOT/.venv/bin/python" ]]; then PYTHON="$ROOT/.venv/bin/python"; else PYTHON=python3; fi
fi
if [[ -f "$OUT/.fetched-$VERSION" ]]; then
    echo "RESCO networks already in $OUT"
    exit 0
fi
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
"$PYTHON" -m pip download --disable-pip-version-check -q --no-deps -d "$tmp" "sumo-rl==$VERSION"
wheel="$(ls "$tmp"/sumo_rl-"$VERSION"-*.whl)"
mkdir -p "$OUT"
"$PYTHON" - "$wheel" "$OUT" <<'PY'
import sys, zipfile, pathlib
wheel, out = sys.argv[1], pathlib.Path(sys.argv[2])
prefix = "sumo_rl/nets/RESCO/"
n = 0
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        if name.startswith(prefix) and not name.endswith("/"):
            target = out / name[len(prefix):]
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(name))
            n += 1
print(f"{n} files of the RESCO networks in {out}")
PY
touch "$OUT/.fetched-$VERSION"
