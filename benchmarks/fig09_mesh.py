"""Does the mesh decide Fig. 9's verdict? The quick cov⇆ member at B_x = 6 B0 over mesh sizes.

Usage (from the repository root):

    .venv/bin/python benchmarks/fig09_mesh.py [--sizes 0.35,0.25,0.2] [--field 6,0,0]
        [--out out/fig09_mesh]

The paper says that from B_x = 6 B0 on "the superelastic features vanish altogether" for
cov⇆; the figure demo checks that as a slope ratio ≥ 1/3 (`ferrofem.curves.plateau_ratio`:
the mean slope over 10–50 % over the initial one, 0–2 %) and FAILs on both samples. Here the
quick sample's member (`scenes/quick_sample.toml`, cov⇆, seed 1, B = `--field`) runs in
the paper's discretisation (P1, inverted cells tolerated) at each size in `--sizes` (the
element size at the particles; the far size stays the scene's unless smaller), and for each
it prints the cells, unknowns, wall time, S_m unstretched, the forces at 2, 10, 30 and
60 % and the slope ratio. Finished runs in `--out` are reused.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from ferrofem import ensemble
from ferrofem.curves import plateau_ratio
from ferrofem.ensemble import Member
from ferrofem.scene import load_scene

TOP = Path(__file__).resolve().parents[1]


def tag(size: float, field) -> str:
    """The name of the member at element size `size` in `field` (B0)."""
    return "B" + ",".join(f"{b:g}" for b in field) + f"_h{size:g}"


def run(size: float, out: Path, field) -> Path:
    """Run (or reuse) the member at element size `size` in `field`; its run directory."""
    base = load_scene(TOP / "scenes" / "quick_sample.toml")
    sc = Member("cov-alternating", field).scene(base)
    mesh = sc.to_dict()["mesh"]
    sc = sc.replace(mesh={**mesh, "size": size, "far_size": max(size, mesh["far_size"])})
    d = out / tag(size, field)
    summary = d / "summary.json"
    if summary.exists() and json.loads(summary.read_text()).get("status") == "completed":
        return d
    out.mkdir(parents=True, exist_ok=True)
    scene = out / f"{tag(size, field)}.toml"
    scene.write_text(sc.to_toml())
    cmd = [sys.executable, "-m", "ferrofem", "run", str(scene), "--out", str(d), "--quiet",
           "--log", str(out / f"{tag(size, field)}.log")]
    cmd.append("--resume" if (d / "checkpoint").exists() else "--overwrite")
    print("running", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=False)
    return d


def row(size: float, d: Path) -> str:
    """The table row of the run in `d`."""
    summary = json.loads((d / "summary.json").read_text())
    steps = ensemble.read_steps(d)
    grid = np.round(np.arange(0.0, 0.6 + 1e-9, 0.01), 10)
    loading = ensemble.average([d], "force", grid)[0]
    force = dict(zip(np.round(loading.strain, 10), loading.mean, strict=True))
    f = " / ".join(f"{force.get(e, np.nan):.1f}" for e in (0.02, 0.1, 0.3, 0.6))
    first = steps[0]
    return (f"| {size:g} | {summary['mesh']['cells']} | {summary['dofs']['reduced']} | "
            f"{float(steps[-1]['wall_s']):.0f} | {float(first['S_m']):.3f} | {f} | "
            f"{plateau_ratio(loading):.3f} | {summary.get('status')} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="0.35,0.25,0.2")
    ap.add_argument("--field", default="6,0,0", help="B in B0, as x,y,z")
    ap.add_argument("--out", type=Path, default=TOP / "out" / "fig09_mesh")
    args = ap.parse_args()
    sizes = [float(s) for s in args.sizes.split(",")]
    field = tuple(float(b) for b in args.field.split(","))
    dirs = [run(h, args.out, field) for h in sizes]
    print(f"\ncov⇆, B = {field} B0")
    print("\n| size (R) | cells | unknowns | wall s | S_m at 0 % "
          "| force at 2 / 10 / 30 / 60 % (F0) | slope ratio | status |")
    print("|---|---|---|---|---|---|---|---|")
    for h, d in zip(sizes, dirs, strict=True):
        print(row(h, d))


if __name__ == "__main__":
    main()
