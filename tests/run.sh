#!/usr/bin/env bash
# The test command of README.md: installs what is missing (Debian packages, .venv), then runs
# the default test tier serially and the MPI tier under `mpirun -n 2`.
# Extra arguments go to the serial pytest run (e.g. `-m slow` for the accuracy tier).
set -euo pipefail
top=$(cd "$(dirname "$0")/.." && pwd)
"$top/.ci/install.sh"
py="$top/.venv/bin/python"
cd "$top"
export OMP_NUM_THREADS=1
mpiflags="-n 2"
[ "$(id -u)" -eq 0 ] && mpiflags="$mpiflags --allow-run-as-root"
mpiflags="$mpiflags --oversubscribe"
echo "== serial tests" >&2
[ $# -eq 0 ] && set -- -m "not slow"
"$py" -m pytest -q "$@"
echo "== MPI tests (mpirun -n 2)" >&2
mpirun $mpiflags "$py" -m mpi4py -m pytest -q -m mpi -p no:cacheprovider tests
