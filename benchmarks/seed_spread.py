"""The spread between the seeds of the figure measures (benchmarks/RESULTS.md, "Seed spread").

Per member of the archived full sample at zero field: the initial slope (0–2 %), the slopes
over 10–50 %, 60–100 % and 100–150 %, the loop's area over the loading work and the
deepest fall of the loading force in 10–60 %; then per system their mean and relative
standard deviation. These numbers set the margins of the figure checks
(`ferrofem.curves.ONE_SEED_TOLERANCE`, `CONSIDERABLE_HYSTERESIS`).

Run: `.venv/bin/python benchmarks/seed_spread.py [ARCHIVE]` (default docs/data/ensemble_full).
"""

import sys
from pathlib import Path

import numpy as np

from ferrofem import ensemble
from ferrofem.curves import drawdown, mean_slope, relative_hysteresis, window

MEASURES = {
    "k0": lambda lo, un: mean_slope(lo, 0.0, 0.02),
    "k10-50": lambda lo, un: mean_slope(lo, 0.1, 0.5),
    "k60-100": lambda lo, un: mean_slope(lo, 0.6, 1.0),
    "k100-150": lambda lo, un: mean_slope(lo, 1.0, 1.5),
    "loop/work": relative_hysteresis,
    "fall 10-60": lambda lo, un: drawdown(window(lo, 0.1, 0.6)),
}


def main() -> None:
    archive = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/data/ensemble_full")
    grid = np.linspace(0.0, 1.5, 151)
    for system in ("free", "cov-aligned", "cov-alternating", "unmag"):
        dirs = sorted(archive.glob(f"{system}_B0,0,0_s*"))
        if not dirs:
            continue
        values = {k: [] for k in MEASURES}
        for d in dirs:
            lo, un = ensemble.average([d], "force", grid)
            for k, f in MEASURES.items():
                values[k].append(f(lo, un))
        print(f"{system} ({len(dirs)} seeds)")
        for k, v in values.items():
            v = np.array(v)
            rel = v.std(ddof=1) / abs(v.mean()) if len(v) > 1 and v.mean() else float("nan")
            print(f"  {k:11s} " + " ".join(f"{x:9.4g}" for x in v)
                  + f"   mean {v.mean():.4g}, rel. std {rel:.3f}")


if __name__ == "__main__":
    main()
