# %% [markdown]
# # Fig. 3 converged — the stress–strain curves in the paper's and in a converged discretisation
#
# The quick sample (`scenes/quick_sample.toml`: P1 tetrahedra of 0.35 R, the paper's own
# discretisation, inverted cells tolerated) against the same sample in the locking-free
# discretisation (`scenes/quick_sample_converged.toml`: P2 with a condensed cell pressure,
# 0.5 R at the particles, 0.15 R in the gaps; inverted cells refused), and in its cheaper
# variant without gap refinement (`scenes/quick_sample_mixed.toml`: the same formulation at
# 0.35 R; within a few per cent of the gap-resolved forces where both were run). For every
# system it
# prints the clamp force at 2, 10, 30 and 50 % strain, the initial slope (over the first
# 2 %), the plateau ratio (the mean slope over 10–50 % over the initial one; the paper's
# superelastic plateau is a ratio well below 1, the figure demo's check takes < 1/3) and the
# hysteresis area of the first cycle, and draws both sets of curves side by side.
#
# Run: `python demos/converged_fig03.py [--systems unmag,cov-aligned] [--kinds
# paper,mixed]`; runs go to
# `out/fig03_converged/<discretisation>/<system>` and are reused when complete (a stopped
# run is shown up to where it got). `--plot-only` draws what exists.

"""Fig. 3 converged — the paper's discretisation against a converged one."""

# %%
import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from figures_common import COLOURS, LABELS

TOP = Path(__file__).resolve().parents[1]
SCENES = {"paper": TOP / "scenes" / "quick_sample.toml",
          "converged": TOP / "scenes" / "quick_sample_converged.toml",
          "mixed": TOP / "scenes" / "quick_sample_mixed.toml"}
NAMES = {"paper": "paper's discretisation (P1, 0.35 R)",
         "converged": "converged (P2 mixed, gaps 0.15 R)",
         "mixed": "P2 mixed, 0.35 R, no gap refinement"}
SYSTEMS = ("free", "cov-aligned", "cov-alternating", "unmag")


def run_member(kind: str, system: str, out: Path, allow_inverted: bool = True) -> Path:
    """Run (or reuse) one member: the scene of `kind` with the coupling `system`.

    The locking-free scenes refuse inverted cells; with `allow_inverted` their runs tolerate
    them as the paper's discretisation does (`solver.allow_inverted`), so that they go on
    past the strain where the first gap cell degenerates (docs/accuracy.md, "The
    locking-free end").
    """
    d = out / kind / system
    summary = d / "summary.json"
    if summary.exists() and json.loads(summary.read_text()).get("status"):
        return d
    d.parent.mkdir(parents=True, exist_ok=True)
    text = SCENES[kind].read_text().replace('coupling = "free"', f'coupling = "{system}"')
    if kind != "paper" and allow_inverted:
        text += "\n[solver]\nallow_inverted = true\n"
    scene = d.parent / f"{system}.toml"
    scene.write_text(text)
    cmd = [sys.executable, "-m", "ferrofem", "run", str(scene), "--out", str(d), "--quiet",
           "--matrix-every", "5", "--log", str(d.parent / f"{system}.log")]
    if d.exists():  # continue from its checkpoint, else start again
        cmd.append("--resume" if (d / "checkpoint").exists() else "--overwrite")
    print("running", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=False)
    return d


def read_branches(d: Path):
    """Loading and unloading (strain, force) of the first cycle, and the run's status."""
    rows = []
    if (d / "steps.csv").exists():
        with open(d / "steps.csv") as f:
            rows = [r for r in csv.DictReader(f) if r["cycle"] == "1"]
    load = np.array([(float(r["strain"]), float(r["force"])) for r in rows
                     if r["phase"] in ("equilibrate", "load")]).reshape(-1, 2)
    unload = np.array([(float(r["strain"]), float(r["force"])) for r in rows
                       if r["phase"] == "unload"]).reshape(-1, 2)
    if len(load) and len(unload):
        unload = np.vstack([load[-1:], unload])
    status = "unfinished" if rows else "not run"  # running, or stopped without a summary
    if (d / "summary.json").exists():
        status = json.loads((d / "summary.json").read_text()).get("status", "running")
    return load, unload, status


def measures(load: np.ndarray, unload: np.ndarray) -> dict:
    """Forces at 2/10/30/50 %, initial slope, plateau ratio, hysteresis (NaN where missing)."""
    out = {}
    eps_max = load[-1, 0] if len(load) else 0.0

    def F(e):
        return float(np.interp(e, load[:, 0], load[:, 1])) if eps_max >= e - 1e-12 else np.nan

    for e in (0.02, 0.1, 0.3, 0.5):
        out[f"F{round(100 * e)}"] = F(e)
    out["initial slope"] = F(0.02) / 0.02
    out["plateau ratio"] = ((F(0.5) - F(0.1)) / 0.4) / out["initial slope"]
    complete = len(unload) and unload[-1, 0] <= 1e-12
    if complete:
        lo, un = load[np.argsort(load[:, 0])], unload[np.argsort(unload[:, 0])]
        out["hysteresis"] = float(np.trapz(lo[:, 1], lo[:, 0]) - np.trapz(un[:, 1], un[:, 0]))
    else:
        out["hysteresis"] = np.nan
    return out


def main(argv=None) -> int:
    """Run (or reuse) the members, print the measures, draw the figure."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    ap.add_argument("--kinds", default=",".join(SCENES),
                    help=f"discretisations, one panel each (of {', '.join(SCENES)})")
    ap.add_argument("--out", type=Path, default=TOP / "out" / "fig03_converged")
    ap.add_argument("--figure", type=Path, default=None,
                    help="image written (default OUT/fig03_converged.png)")
    ap.add_argument("--plot-only", action="store_true", help="draw what exists, run nothing")
    ap.add_argument("--strict", action="store_true",
                    help="converged runs refuse inverted cells (they stop where one appears)")
    args = ap.parse_args(argv)
    systems = [s for s in args.systems.split(",") if s]
    kinds = [k for k in args.kinds.split(",") if k]
    unknown = [k for k in kinds if k not in SCENES]
    if unknown:
        ap.error(f"--kinds: unknown {', '.join(unknown)} (known: {', '.join(SCENES)})")
    table = {}
    for kind in kinds:
        for s in systems:
            d = args.out / kind / s
            if not args.plot_only:
                run_member(kind, s, args.out, allow_inverted=not args.strict)
            table[kind, s] = read_branches(d)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(kinds), figsize=(4.75 * len(kinds), 3.8), sharey=True,
                             squeeze=False)
    axes = axes[0]
    print(f"{'discretisation':14s} {'system':16s} {'status':12s} {'F2':>7s} {'F10':>7s} "
          f"{'F30':>7s} {'F50':>7s} {'slope0':>8s} {'plateau':>8s} {'hyst':>8s}")
    for ax, kind in zip(axes, kinds, strict=True):
        for s in systems:
            load, unload, status = table[kind, s]
            if len(load):
                ax.plot(load[:, 0], load[:, 1], "-", color=COLOURS[s], label=LABELS[s])
            if len(unload):
                ax.plot(unload[:, 0], unload[:, 1], ":", color=COLOURS[s])
            m = measures(load, unload) if len(load) > 1 else {}
            short = "completed" if status == "completed" else status.split(":")[0]
            print(f"{kind:14s} {s:16s} {short:12s} " + " ".join(
                f"{m.get(k, np.nan):7.3f}" for k in ("F2", "F10", "F30", "F50")) +
                f" {m.get('initial slope', np.nan):8.2f} {m.get('plateau ratio', np.nan):8.3f}"
                f" {m.get('hysteresis', np.nan):8.4f}")
        ax.set_title(NAMES[kind], fontsize=10)
        ax.set_xlabel("strain ΔL/L0")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("clamp force F (F0)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = args.figure or args.out / "fig03_converged.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    print("figure:", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
