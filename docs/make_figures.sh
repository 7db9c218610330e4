#!/usr/bin/env bash
# Regenerate docs/example1.png and docs/example2.png from fresh solves.
#
#   docs/make_figures.sh            # from the repository root or anywhere
#   KINEGRASP=kinegrasp WORKERS=2 EX1_RESTARTS=64 EX2_RESTARTS=16 docs/make_figures.sh
#   HTML=1 docs/make_figures.sh     # also docs/example{1,2}.html, interactive (~5 MB each:
#                                   # plotly.js inline; not meant to be committed)
#
# Example 1: configs/example1.yaml as shipped (τ^l = 0.006 N·m).  If that solve keeps no
#   verified grasp, the figure is drawn from a temporary copy with τ^l = 0.005 N·m instead, and
#   the script says so (the caption's torques show which bound was active).
# Example 2: configs/example2.yaml as shipped (μ = 0.45).  If that keeps no verified grasp, from
#   a temporary copy with contacts.friction = 1.0 (the development variant), said likewise.
# Temporary copies live in a scratch directory; their urdf: paths are made absolute because
# paths in a problem file are relative to the file.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(dirname "$here")"
kg="${KINEGRASP:-$repo/.venv/bin/kinegrasp}"
py="${PYTHON:-$repo/.venv/bin/python}"
workers="${WORKERS:-1}"
ex1_restarts="${EX1_RESTARTS:-32}"
ex2_restarts="${EX2_RESTARTS:-8}"
scratch="$(mktemp -d)"
trap 'rm -rf "$scratch"' EXIT

n_solutions() {  # number of stored solutions in a results file
    "$py" -c 'import sys; from kinegrasp_cli.store import read_results; print(read_results(sys.argv[1]).n_solutions)' "$1"
}

variant() {  # variant SRC DST SED-EXPR: a copy with absolute urdf path and one value changed
    sed -e "s#urdf: \.\./hands/#urdf: $repo/hands/#" -e "$3" "$1" > "$2"
    grep -q "urdf: $repo/hands/" "$2"
}

solve() {  # solve CONFIG OUT RESTARTS
    "$kg" solve "$1" --restarts "$3" --workers "$workers" --quiet -o "$2" | sed -n 1,5p
}

# ---- Example 1 (planar two-finger hand, ellipse; paper Fig. 4)
solve "$repo/configs/example1.yaml" "$scratch/example1.h5" "$ex1_restarts"
if [ "$(n_solutions "$scratch/example1.h5")" -eq 0 ]; then
    echo "example1: no verified grasp with the shipped τ^l = 0.006 N·m; drawing the τ^l = 0.005 N·m variant"
    variant "$repo/configs/example1.yaml" "$scratch/example1_tau005.yaml" \
        's#^\(    lower: \)0\.006\( *\)#\10.005\2#'
    grep -q "lower: 0.005" "$scratch/example1_tau005.yaml"
    solve "$scratch/example1_tau005.yaml" "$scratch/example1.h5" "$ex1_restarts"
fi
"$kg" show "$scratch/example1.h5" -o "$here/example1.png" ${HTML:+--html "$here/example1.html"}

# ---- Example 2 (SAH thumb, index, middle; ellipsoid; paper Fig. 5)
solve "$repo/configs/example2.yaml" "$scratch/example2.h5" "$ex2_restarts"
if [ "$(n_solutions "$scratch/example2.h5")" -eq 0 ]; then
    echo "example2: no verified grasp with the shipped μ = 0.45; drawing the μ = 1.0 variant"
    variant "$repo/configs/example2.yaml" "$scratch/example2_mu1.yaml" \
        's#^\(  friction: \)0\.45\( *\)#\11.0\2#'
    grep -q "friction: 1.0" "$scratch/example2_mu1.yaml"
    solve "$scratch/example2_mu1.yaml" "$scratch/example2.h5" "$ex2_restarts"
fi
"$kg" show "$scratch/example2.h5" -o "$here/example2.png" ${HTML:+--html "$here/example2.html"}
