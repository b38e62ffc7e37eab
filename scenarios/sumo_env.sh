# Sourced by scenarios/build.sh and scenarios/procedural.sh (with ROOT set
# and SCRIPT naming the caller): finds SUMO ($SUMO_HOME, then the project
# virtualenv) and the Python to run its tools with, and sets SUMO_HOME,
# PYTHON, NETGENERATE, NETCONVERT, RANDOMTRIPS and PATH.
if [[ -z "${SUMO_HOME:-}" ]]; then
    for d in "$ROOT"/.venv/lib/python3*/site-packages/sumo; do
        if [[ -x "$d/bin/netgenerate" ]]; then SUMO_HOME="$d"; fi
    done
fi
if [[ -z "${SUMO_HOME:-}" || ! -x "$SUMO_HOME/bin/netgenerate" ]]; then
    echo "$SCRIPT: SUMO not found: set SUMO_HOME or run 'make setup' (installs eclipse-sumo into .venv)" >&2
    exit 1
fi
export SUMO_HOME
PYTHON="${PYTHON:-}"
if [[ -z "$PYTHON" ]]; then
    if [[ -x "$ROOT/.venv/bin/python" ]]; then PYTHON="$ROOT/.venv/bin/python"; else PYTHON=python3; fi
fi
NETGENERATE="$SUMO_HOME/bin/netgenerate"
NETCONVERT="$SUMO_HOME/bin/netconvert"
RANDOMTRIPS="$SUMO_HOME/tools/randomTrips.py"
# duarouter (called by randomTrips --validate / -r) is found through SUMO_HOME.
export PATH="$SUMO_HOME/bin:$PATH"
