"""Every figure demo's quick path, at the test size (``--tiny``): data, figure, checks.

The demos share one ensemble directory, so the runs of Figs. 3–6 are made once. Each demo
must exit 0 and leave its figure (PNG and PDF), its data (CSV with finite loading curves
from zero strain to the turning point) and checks.json with a verdict per statement.
"""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

DEMOS = Path(__file__).resolve().parents[1] / "demos"
FIGURES = sorted(p.stem for p in DEMOS.glob("fig[0-9][0-9]_*.py"))

pytestmark = pytest.mark.skipif(MPI.COMM_WORLD.size > 1, reason="serial tier")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("demos")


def test_every_figure_has_a_demo():
    numbers = sorted(int(f[3:5]) for f in FIGURES)
    assert numbers == list(range(2, 13)), FIGURES


@pytest.mark.parametrize("name", FIGURES)
def test_demo_tiny(name, work):
    out = work / name
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(DEMOS.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, str(DEMOS / f"{name}.py"), "--tiny", "--quiet",
                           "--out", str(out), "--ensemble", str(work / "ensemble")],
                          capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "member" not in proc.stdout, proc.stdout  # no member failed at the test size
    pngs, pdfs = list(out.glob("*.png")), list(out.glob("*.pdf"))
    assert len(pngs) == 1 and len(pdfs) == 1
    assert pngs[0].stat().st_size > 5000
    checks = json.loads((out / "checks.json").read_text())
    assert checks["mode"] == "tiny" and checks["checks"]
    assert all(c["result"] in ("PASS", "FAIL", "SKIP") for c in checks["checks"])
    data = list(out.glob("*.csv"))
    assert data
    for path in data:
        with open(path) as f:
            rows = list(csv.DictReader(f))
        assert rows
        if "strain" in rows[0]:  # averaged curves: finite on loading over the whole grid
            for key in (k for k in rows[0] if k.endswith("_load_mean")):
                vals = np.array([float(r[key]) for r in rows])
                assert np.all(np.isfinite(vals)), (path.name, key)
        else:  # particle states
            assert all(np.isfinite(float(v)) for r in rows for v in r.values())
