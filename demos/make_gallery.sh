#!/bin/sh
# Run every figure demo in quick mode (the runs are shared and reused: a second call only
# replots) and copy the figures to docs/gallery/ for the README. About 15 min on one core
# from scratch; with mpirun the members of an ensemble run two at a
# time:
#   MPIRUN="mpirun -n 2 --allow-run-as-root" ./demos/make_gallery.sh
set -eu
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || ./.ci/install.sh
OUT=${OUT:-out}
mkdir -p docs/gallery
for demo in demos/fig[0-9][0-9]_*.py; do
    name=$(basename "$demo" .py)
    ${MPIRUN:-} env PYTHONPATH=. .venv/bin/python "$demo" --out "$OUT/$name" --quiet
    cp "$OUT/$name"/*.png docs/gallery/
    cp "$OUT/$name"/checks.json "docs/gallery/$name.checks.json"
done
echo "figures in docs/gallery/, data in $OUT/"
