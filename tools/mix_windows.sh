#!/usr/bin/env bash
# mix_windows.sh OUT SRC[:EVERY[:MATCH]]...: a dataset folder OUT of hard
# links to harvested window folders (AV2 layout, one folder per window):
# every EVERY-th window (default 1: all) of each SRC, in sorted order, of
# those whose name contains MATCH (default: any; several with `|`, as grep
# -E reads them). Costs no disk: the files are hard links. OUT must not exist.
#
#   tools/mix_windows.sh runs/ds/mix runs/ds/new runs/ds/train:3 'runs/ds/train:1:p33|p34'
set -euo pipefail
out=$1
shift
if [[ -e $out ]]; then
    echo "mix_windows.sh: $out exists; remove it first" >&2
    exit 2
fi
mkdir -p "$out"
for spec in "$@"; do
    IFS=: read -r src every match <<<"$spec"
    every=${every:-1}
    n=0
    kept=0
    while read -r w; do
        n=$((n + 1))
        if (( (n - 1) % every != 0 )) || [[ -e $out/$w ]]; then continue; fi
        mkdir "$out/$w"
        ln "$src/$w"/* "$out/$w/"
        kept=$((kept + 1))
    done < <(find "$src" -mindepth 1 -maxdepth 1 -type d ! -name '.*' -printf '%f\n' | sort |
        { if [[ -n ${match:-} ]]; then grep -E -- "$match" || true; else cat; fi; })
    echo "mix_windows.sh: $kept of $n windows from $src${match:+ matching $match}" >&2
done
