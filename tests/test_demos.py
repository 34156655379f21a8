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


def _demo(name, *args):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(DEMOS.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, str(DEMOS / f"{name}.py"), "--tiny", "--quiet",
                           *map(str, args)], capture_output=True, text=True, env=env,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_archived_members_are_plotted_without_running(work):
    """Fig. 3 from an archive alone: no member runs, the same averaged curves to the byte.

    The members of the shared ensemble (made by the tiny demos above, or here) are archived
    by demos/archive_members.py; Fig. 3 then runs with an empty ensemble directory and that
    archive. Its curves come from the archived steps.csv, so they equal the original's.
    """
    _demo("fig03_stress_strain", "--out", work / "fig03_stress_strain", "--ensemble",
          work / "ensemble")
    proc = _demo("archive_members", "--ensemble", work / "ensemble", "--archive",
                 work / "archive")
    assert "member(s) archived now" in proc.stdout, proc.stdout
    completed = {d.name for d in (work / "ensemble").iterdir()
                 if '"completed"' in (d / "summary.json").read_text()}
    assert len(completed) >= 4 and completed == {d.name for d in (work / "archive").iterdir()}
    empty = work / "empty_ensemble"
    _demo("fig03_stress_strain", "--out", work / "fig03_archived", "--ensemble", empty,
          "--archive", work / "archive")
    assert list(empty.iterdir()) == []  # nothing ran
    a = (work / "fig03_stress_strain" / "fig03_stress_strain.csv").read_text()
    b = (work / "fig03_archived" / "fig03_stress_strain.csv").read_text()
    assert a == b
    # --status reports them archived and runs nothing
    proc = _demo("fig03_stress_strain", "--status", "--out", work / "fig03_status",
                 "--ensemble", empty, "--archive", work / "archive")
    rows = [ln.split()[0] for ln in proc.stdout.splitlines() if "completed (archived)" in ln]
    fig03 = {f"{s}_B0,0,0_s1" for s in ("free", "cov-aligned", "cov-alternating", "unmag")}
    assert sorted(rows) == sorted(fig03) and fig03 <= completed, proc.stdout
    assert "4 of 4 members completed" in proc.stdout
    assert list(empty.iterdir()) == [] and not (work / "fig03_status" / "checks.json").exists()
