"""The accuracy study: its QoIs, its Richardson reference, and the command on a tiny scene."""

from pathlib import Path

import numpy as np
import pytest

from ferrofem import study
from ferrofem.cli import main
from ferrofem.scene import SceneError, load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _rows(eps_load, F_load, eps_unload, F_unload):
    rows = [{"cycle": "1", "phase": "equilibrate" if i == 0 else "load", "strain": e,
             "force": f} for i, (e, f) in enumerate(zip(eps_load, F_load, strict=True))]
    rows += [{"cycle": "1", "phase": "unload", "strain": e, "force": f}
             for e, f in zip(eps_unload, F_unload, strict=True)]
    return rows


def test_qois_of_a_known_curve():
    """Loading F = 10ε + 2ε², unloading F = 10ε + 2ε³: every QoI has a closed form.

    Steps of 0.01 to 100 %: the interpolated forces are exact at grid strains, the plateau
    mean (10–50 %) and the hysteresis area ∫(2ε² − 2ε³) dε = 1/6 are off by the
    trapezoidal error only (h² |f'(b) − f'(a)|/12: < 1e-4 here).
    """
    e = np.round(np.arange(0, 1.0 + 1e-9, 0.01), 10)
    rows = _rows(e, 10 * e + 2 * e**2, e[-2::-1], 10 * e[-2::-1] + 2 * e[-2::-1] ** 3)
    q = study.qois(rows)
    assert q["modulus"] == pytest.approx(10 + 2 * 0.01)
    for k, x in (("F10", 0.1), ("F30", 0.3), ("F50", 0.5), ("F100", 1.0)):
        assert q[k] == pytest.approx(10 * x + 2 * x**2, rel=1e-12)
    plateau = (5 * (0.25 - 0.01) + 2 / 3 * (0.125 - 0.001)) / 0.4
    assert q["plateau"] == pytest.approx(plateau, abs=1e-4)
    assert q["hysteresis"] == pytest.approx(1 / 6, abs=1e-4)


def test_qois_not_reached_are_nan():
    """A run that stopped at 20 % and never unloaded has F10 only (and the modulus)."""
    e = np.array([0.0, 0.05, 0.1, 0.15, 0.2])
    q = study.qois(_rows(e, 3 * e, [], []))
    assert q["F10"] == pytest.approx(0.3)
    assert all(np.isnan(q[k]) for k in ("F30", "F50", "F100", "plateau", "hysteresis"))


def test_richardson_recovers_order_and_limit():
    """Q = 2 + 3 h^1.5 at h = 0.5, 0.35, 0.25: Q* = 2 and p = 1.5 exactly; no fit for noise."""
    h = np.array([0.5, 0.35, 0.25])
    Qs, p = study.richardson(h, 2 + 3 * h**1.5)
    assert Qs == pytest.approx(2.0, abs=1e-9) and p == pytest.approx(1.5, abs=1e-8)
    assert study.richardson(h, np.array([1.0, 1.2, 1.1])) is None  # not monotone


@pytest.mark.parametrize("elements", [("P1", "P2"), ("P1", "P2", "P2-mixed")])
def test_reference_uses_richardson_on_the_most_accurate_element(elements):
    """The reference series is P2-mixed when the study has it, else P2 (then P1)."""
    res = [{"name": f"{e}_{h}", "group": "grid", "status": "completed", "element": e,
            "size": h, **{k: np.nan for k in study.QOIS}} for e in elements
           for h in (0.5, 0.35, 0.25)]
    # gap variants never enter the reference series
    res.append({**res[-1], "name": "gap", "group": "gap", "F10": 0.0})
    limit = {"P1": 7.0, "P2": 5.0, "P2-mixed": 4.0}
    for r in res[:-1]:
        r["F10"] = limit[r["element"]] + r["size"] ** 2
    top = elements[-1]
    ref = study.reference(res)
    assert ref["F10"]["value"] == pytest.approx(limit[top], abs=1e-9)
    assert f"Richardson, {top} h" in ref["F10"]["how"]
    study.add_errors(res, ref)
    r = next(r for r in res if r["element"] == top and r["size"] == 0.25)
    assert r["error"] == pytest.approx(0.0625 / limit[top])


def test_variants_cover_elements_gaps_and_energies():
    """Grid = elements × sizes (+ gap sizes below each size); energies per element."""
    base = load_scene(SCENES / "two_chains.toml")
    base = base.replace(load={"kind": "stretch", "max_strain": 0.1, "step": 0.02})
    vs, skipped = study.variants(base, sizes=(0.35, 0.25), elements=["P1", "P2-mixed"],
                                 gap_sizes=(0.3, 0.1), energies=["log"])
    names = {v.name for v in vs}
    assert "P2mixed_h0.25_far0.7_gap0.1_atol1e-10_step0.02" in names
    assert "P1_h0.35_far0.7_gap0.3_atol1e-10_step0.02" in names
    assert not any("h0.25_far0.7_gap0.3" in n for n in names)  # gap ≥ size: no variant
    assert {v.group for v in vs} == {"grid", "gap", "energy"}
    assert sum(v.group == "energy" and v.energy == "log" for v in vs) == 2
    sc = next(v for v in vs if v.gap_size == 0.1 and v.formulation == "mixed").scene(base)
    assert sc.mesh.formulation == "mixed" and sc.mesh.gap_size == 0.1 and sc.mesh.degree == 2
    with pytest.raises(SceneError, match="unknown element 'P3'"):
        study.variants(base, elements=["P3"])
    # --flat: P2 on flat tets, named so; P1 unchanged
    flat, _ = study.variants(base, sizes=(0.35,), elements=["P1", "P2-mixed"], flat=True)
    assert {v.name for v in flat} == {"P1_h0.35_far0.7_atol1e-10_step0.02",
                                      "P2mixed_h0.35_far0.7_flat_atol1e-10_step0.02"}
    assert all(v.scene(base).mesh.geometry_order == 1 for v in flat)


def test_study_of_a_non_stretch_scene_is_refused():
    with pytest.raises(SceneError, match="stretch"):
        study.variants(load_scene(SCENES / "single_sphere.toml"))


def test_study_command_on_a_tiny_scene(tmp_path, capsys):
    """``ferrofem study`` on detachment.toml to 4 %: two sizes and a load-step variant.

    Checks the table's rows and the plot, that a size wider than the gaps is skipped with
    its reason, that the finest completed P1 run is the reference (error 0) and the others
    have finite errors, and that a second call reuses the runs (no summary rewritten).
    """
    out = tmp_path / "st"
    argv = ["study", str(SCENES / "detachment.toml"), "--out", str(out), "--sizes",
            "0.7,0.5,0.4", "--degrees", "1", "--steps", "0.04", "--max-strain", "0.04",
            "--quiet"]
    assert main(argv) == 0
    assert "skipping P1_h0.7" in capsys.readouterr().err
    import csv
    with open(out / "study.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["group"] for r in rows] == ["grid", "grid", "step"]
    assert all(r["status"] == "completed" for r in rows)
    assert all(np.isfinite(float(r["modulus"])) and float(r["modulus"]) > 0 for r in rows)
    err = {r["name"]: float(r["error"]) for r in rows}
    assert err["P1_h0.4_far1_atol1e-10_step0.02"] == 0.0
    assert 0 < err["P1_h0.5_far1_atol1e-10_step0.02"] < 1
    assert (out / "study.md").read_text().count("| P1_h") == 3
    assert (out / "pareto.png").stat().st_size > 1000
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/summary.json")}
    assert main(argv) == 0
    assert stamps == {p: p.stat().st_mtime_ns for p in out.glob("*/summary.json")}


def test_a_variant_another_study_runs_is_left_alone(tmp_path):
    """A variant whose directory another process holds is reported "in use", not run.

    Nothing is written into that directory (no variant.toml, no summary.json that a later
    pass would take for the variant's result).
    """
    import os
    import subprocess
    import sys

    from ferrofem.rundir import LOCK_NAME

    base = load_scene(SCENES / "detachment.toml").replace(
        load={"kind": "stretch", "max_strain": 0.04, "step": 0.04})
    v = study.variants(base, sizes=(0.5,), elements=["P1"])[0][0]
    d = tmp_path / v.name
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom ferrofem.rundir import RunLock\n"
         "assert RunLock(sys.argv[1]).acquire() is None\nprint('held', flush=True)\n"
         "time.sleep(600)", str(d)], stdout=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    try:
        assert holder.stdout.readline().strip() == "held"
        row = study.run_variant(v, base, tmp_path, timeout=60)
    finally:
        holder.kill()
        holder.wait()
    assert row["status"] == "in use" and f"pid {holder.pid} " in row["detail"], row
    assert [p.name for p in d.iterdir()] == [LOCK_NAME]
