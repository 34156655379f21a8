#!/usr/bin/env bash
# Idempotent set-up on Debian 12 (as root or with sudo): the FEniCSx stack from Debian's
# packages, OpenBLAS (MUMPS is ~10x slower with the reference BLAS), and a virtual environment
# .venv (with the system site packages, where dolfinx lives) holding ferrofem in editable mode
# and the linter ruff (from PyPI, pinned).
set -euo pipefail
top=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
pkgs="python3-dolfinx-real python3-gmsh python3-petsc4py python3-mpi4py
      python3-numpy python3-scipy python3-matplotlib python3-pytest python3-venv
      python3-setuptools python3-dev gcc libopenblas0-serial openmpi-bin python3-h5py"
missing=""
for p in $pkgs; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  echo "ferrofem set-up: installing Debian packages:$missing" >&2
  sudo=""; [ "$(id -u)" -ne 0 ] && sudo=sudo
  $sudo apt-get update -q
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -q $missing
fi
if [ ! -x "$top/.venv/bin/python" ]; then
  /usr/bin/python3 -m venv --system-site-packages "$top/.venv"
fi
# the console script marks an installed ferrofem (an `import` test would succeed from the
# repository root without any install)
if [ ! -x "$top/.venv/bin/ferrofem" ]; then
  "$top/.venv/bin/python" -m pip install -q --no-deps --no-build-isolation -e "$top"
fi
ruff_version=0.17.8
if [ "$("$top/.venv/bin/ruff" --version 2>/dev/null)" != "ruff $ruff_version" ]; then
  "$top/.venv/bin/python" -m pip install -q "ruff==$ruff_version"
fi
