#!/usr/bin/env bash
# The main job of README.md: installs what is missing, then runs the quick default demo —
# two chains of four rigid particles, clamps pulled apart by 1 % (scenes/two_chains.toml) —
# and prints the clamp forces. Outputs (ParaView files, CSV, JSON) go to out/quick/.
set -euo pipefail
top=$(cd "$(dirname "$0")/.." && pwd)
"$top/.ci/install.sh"
cd "$top"
out=${1:-out/quick}
.venv/bin/ferrofem run scenes/two_chains.toml --out "$out" --overwrite
.venv/bin/python - "$out" <<'PY'
import sys
from ferrofem.io import read_particles_csv
from ferrofem.scene import load_scene
out = sys.argv[1]
sc = load_scene(f"{out}/scene.toml")
p = read_particles_csv(f"{out}/particles.csv")
cl = sc.clamps
fl, fr = p["fx"][cl["left"]].sum(), p["fx"][cl["right"]].sum()
print(f"clamp forces (F0 = E R^2): left {fl:+.5f}, right {fr:+.5f}  (balance {fl + fr:+.1e})")
print(f"outputs in {out}/: particles.csv, summary.json, matrix.xdmf + particles.vtk (ParaView)")
PY
