#!/bin/sh
# Run every figure demo in quick mode (the runs are shared and reused: a second call only
# replots) and copy the figures to docs/gallery/ for the README. About 15 min on one core
# from scratch; with mpirun the members of an ensemble run two at a
# time:
#   MPIRUN="mpirun -n 2 --allow-run-as-root" ./demos/make_gallery.sh
# With ARCHIVE=DIR the demos reuse the archived members there and only plot, e.g. the
# gallery's own quick members: ARCHIVE=docs/data/quick_build_E ./demos/make_gallery.sh
# Afterwards demos/checks_table.py collects every checks.json into
# docs/gallery/quick_checks.md and full_checks.md.
set -eu
cd "$(dirname "$0")/.."
[ -x .venv/bin/python ] || ./.ci/install.sh
OUT=${OUT:-out}
mkdir -p docs/gallery
for demo in demos/fig[0-9][0-9]_*.py; do
    name=$(basename "$demo" .py)
    ${MPIRUN:-} env PYTHONPATH=. .venv/bin/python "$demo" --out "$OUT/$name" --quiet \
        ${ARCHIVE:+--archive "$ARCHIVE"}
    cp "$OUT/$name"/*.png docs/gallery/
    cp "$OUT/$name"/checks.json "docs/gallery/$name.checks.json"
done
.venv/bin/python demos/checks_table.py
echo "figures in docs/gallery/, data in $OUT/"
