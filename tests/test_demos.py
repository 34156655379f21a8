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
import warnings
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



def _field_checks(monkeypatch, name, **demo):
    """Demo `name`'s `checks` with a recorder: run(table, fields) -> [(passed, detail)].

    `demo`: further attributes of the demo the checks use (`curves`, `state`).
    """
    import importlib
    from types import SimpleNamespace

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module(name)

    def run(table, fields):
        results = []
        # as `field_figure` gives them: the paper's fields are the ones run, no state unless
        # given, and the fields without a branch have none with data
        like = next(iter(table.values()))[0]
        nan = np.full(len(like.strain), np.nan)
        attrs = {"paper_fields": tuple(fields), "state": lambda system, strain, field: None,
                 "curves": lambda *args, **kwargs: _cycle(like.strain, nan, nan), **demo}
        full = dict(table)
        for b in attrs["paper_fields"]:
            for c in ("force", "S_m", "S_r", "S_m_tilde", "S_r_tilde"):
                nan = np.full(len(like.strain), np.nan)
                full.setdefault((b, c), _cycle(like.strain, nan, nan))
        module.checks(SimpleNamespace(check=lambda statement, passed, detail:
                                      results.append((passed, detail)), **attrs), full, fields)
        return results

    return run


def _branch(strain, values):
    """One averaged branch as `Demo.curves` gives it (the strain grid and the mean)."""
    from types import SimpleNamespace

    return [SimpleNamespace(strain=strain, mean=values)]


def _cycle(strain, loading, unloading):
    """Averaged loading and unloading branches of one member (count 1 where finite)."""
    from types import SimpleNamespace

    return [SimpleNamespace(strain=strain, mean=v, count=np.isfinite(v).astype(int))
            for v in (loading, unloading)]


def _plateau(strain):
    """A force with a superelastic plateau: slope 1000 F0 up to 10 %, then 10 (ratio 0.01)."""
    return np.where(strain < 0.1, 1000 * strain, 100 + 10 * (strain - 0.1))


def test_a_field_check_judges_the_fields_it_has(monkeypatch):
    """Fields without members are named apart, not as nan (which would make a SKIP).

    Fig. 12's plateau check needs the zero and the largest field only: with a field between
    them missing it must still give a verdict, and with the largest missing none. Its S_r
    check (panel d): the minimum earlier and S_r higher beyond it under the field.
    """
    run = _field_checks(monkeypatch, "fig12_cov_alternating_By")
    from figures_common import by_field

    nan = float("nan")
    assert by_field({0.0: 0.0564, 2.0: nan, 10.0: 0.4391}) == \
        "0: 0.056, 10: 0.439 (2 B0 not computed)"
    assert by_field({0.0: 0.1, 6.0: 0.2}) == "0: 0.100, 6: 0.200"

    strain = np.linspace(0.0, 0.6, 61)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (2.0, "force"): _branch(strain, np.full(61, nan)),
             (10.0, "force"): _branch(strain, 500 * strain),
             (10.0, "S_m"): _branch(strain, 0.3 + strain),
             (0.0, "S_r"): _branch(strain, 0.2 + (strain - 0.33) ** 2),
             (10.0, "S_r"): _branch(strain, 0.3 + (strain - 0.06) ** 2)}
    results = run(table, (0.0, 2.0, 10.0))
    assert results[0] == (True, "0: 0.010, 10: 1.000 (2 B0 not computed)")
    assert [r[0] for r in results][:4] == [True, True, True, None], results  # no state: SKIP
    table[(0.0, "S_r")], table[(10.0, "S_r")] = table[(10.0, "S_r")], table[(0.0, "S_r")]
    results = run(table, (0.0, 2.0, 10.0))
    assert results[2] == (False, "minimum at 33 % against 6 %; mean S_r from 6 % on "
                          "0.225 against 0.398"), results[2]
    table[(10.0, "force")] = _branch(strain, np.full(61, nan))
    assert run(table, (0.0, 2.0, 10.0))[0][0] is None


def test_fig12_unstretched_order_and_stiffening_follow_the_paper(monkeypatch):
    """Fig. 12: stronger fields lower the unstretched S_m; no significant stiffening beyond.

    S_m at 0 %: the largest field's below zero field's and no field's above a weaker one's,
    each by more than 2σ (σ at least 0.01 without a seed spread); fields missing: SKIP
    unless a computed one contradicts. The slope from 50 % on: 50 % stiffer FAILs, 10 %
    passes (within the one-seed margins).
    """
    run = _field_checks(monkeypatch, "fig12_cov_alternating_By")
    strain = np.linspace(0.0, 1.5, 151)
    fields = (0.0, 4.0, 10.0)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (4.0, "force"): _branch(strain, _plateau(strain)),
             (10.0, "force"): _branch(strain, 1.1 * _plateau(strain)),
             (0.0, "S_m"): _branch(strain, 0.9 - 0.1 * strain),
             (4.0, "S_m"): _branch(strain, 0.7 - 0.1 * strain),
             (10.0, "S_m"): _branch(strain, 0.3 + 0.1 * strain)}
    results = run(table, fields)
    assert results[5] == (True, "S_m at 0 % 0: 0.900, 4: 0.700, 10: 0.300; σ = 0.010")
    assert results[6] == (True, "11 against 10 F0 per unit strain over 50%–150%")
    table[(4.0, "S_m")] = _branch(strain, 0.95 - 0.1 * strain)  # 4 B0 above zero field's
    assert run(table, fields)[5][0] is False
    table[(4.0, "S_m")] = _branch(strain, 0.905 - 0.1 * strain)  # within 2σ: no verdict
    assert run(table, fields)[5][0] is None
    del table[(4.0, "S_m")]  # 4 B0 not computed: no verdict on "stronger fields"
    assert run(table, fields)[5] == (None, "S_m at 0 % 0: 0.900, 10: 0.300 (4 B0 not "
                                            "computed); σ = 0.010")
    table[(10.0, "force")] = _branch(strain, _plateau(strain) + 5 * (strain > 0.5)
                                     * (strain - 0.5))  # slope 15 against 10
    assert run(table, fields)[6] == (False, "15 against 10 F0 per unit strain over "
                                             "50%–150%")
    short = {k: _branch(strain[:61], v[0].mean[:61]) for k, v in table.items()}
    assert run(short, fields)[6] == (None, "the protocol ends at 60%")
    # "gradually removes": the slope ratio larger at each stronger field (0.01, 0.12, 1.0)
    def ratio(k):  # slope 1000 to 10 %, then k: a slope ratio of k / 1000
        return _branch(strain, np.where(strain < 0.1, 1000 * strain, 100 + k * (strain - 0.1)))
    table.update({(0.0, "force"): ratio(10), (4.0, "force"): ratio(120),
                  (10.0, "force"): ratio(1000)})
    assert run(table, fields)[7] == (True, "0: 0.010, 4: 0.120, 10: 1.000")
    table[(4.0, "force")] = ratio(1000)  # 4 B0 as 10 B0: no verdict on "at each"
    assert run(table, fields)[7][0] is None
    table[(4.0, "force")] = ratio(5)  # 4 B0 flatter than zero field: FAIL
    assert run(table, fields)[7][0] is False
    assert run(table, (0.0, 4.0, 6.0, 10.0))[7][0] is False  # (6 B0 missing: still FAIL)
    table[(4.0, "force")] = ratio(120)
    assert run(table, (0.0, 4.0, 6.0, 10.0))[7] == (None, "0: 0.010, 4: 0.120, 10: 1.000 "
                                                        "(6 B0 not computed)")


def test_fig12_responds_like_cov_aligned(monkeypatch):
    """Fig. 12a: cov⇆'s slope ratio within 25 % of cov⇉'s mean at every field.

    Alike at 0 and 10 B0: PASS; cov⇆ keeping its plateau at 10 B0 where cov⇉ loses it:
    FAIL; a field lacking cov⇉'s curve: SKIP.
    """
    strain = np.linspace(0.0, 1.5, 151)
    plateau, straight = _plateau(strain), 500 * strain
    aligned = {0.0: plateau, 10.0: straight}

    def verdict(cov):
        run = _field_checks(monkeypatch, "fig12_cov_alternating_By",
                            curves=lambda system, column, field, grid=None: _cycle(
                                strain, *[aligned.get(field[1], np.nan * strain)] * 2))
        table = {(b, "force"): _branch(strain, f) for b, f in cov.items()}
        return run(table, tuple(cov))[-1]

    assert verdict({0.0: plateau, 10.0: straight}) == (
        True, "slope ratios cov⇆ against cov⇉ at 0 B0: 0.010 against 0.010, 10 B0: 1.000 "
              "against 1.000")
    assert verdict({0.0: plateau, 10.0: plateau})[0] is False
    assert verdict({0.0: plateau, 6.0: straight, 10.0: straight})[0] is None


def test_fig11_deactivated_only_at_higher_fields_than_free(monkeypatch):
    """Fig. 11a: cov⇉'s plateau kept at a field stronger than the weakest removing free's.

    Free's plateau removed at 3 B0 (kept at 1, 2): cov⇉ kept at 4 B0 PASSes; removed at
    2 B0 FAILs; kept only at 2 B0 and removed from 6 B0 on, or free's never removed, is a
    SKIP (nothing above 3 B0 decides).
    """
    strain = np.linspace(0.0, 1.5, 151)
    plateau, straight = _plateau(strain), 500 * strain
    free = {1.0: plateau, 2.0: plateau, 3.0: straight}

    def verdict(cov):
        run = _field_checks(monkeypatch, "fig11_cov_aligned_By", curves=lambda system, column,
                            field, grid=None: _cycle(strain, *[free.get(field[1], np.nan *
                                                                        strain)] * 2))
        table = {(b, "force"): _branch(strain, plateau if kept else straight)
                 for b, kept in cov.items()}
        return run(table, tuple(cov))[6]

    passed, detail = verdict({0.0: True, 4.0: True, 10.0: False})
    assert passed is True and detail.startswith("cov⇉'s kept at 4 B0, free's removed at 3"), \
        detail
    assert verdict({0.0: True, 2.0: False, 10.0: False})[0] is False
    assert verdict({0.0: True, 2.0: True, 6.0: False, 10.0: False})[0] is None
    free[3.0] = plateau
    assert verdict({0.0: True, 4.0: True, 10.0: False})[0] is None


def test_fig11_stronger_fields_do_not_raise_the_order_further(monkeypatch):
    """Fig. 11c: "stronger fields do not significantly increase the effect" of 2–4 B0.

    Smallest S_m 0.5 at zero field, 0.96 at 4 B0 (a gain of 0.46, a quarter of it 0.115):
    10 B0 at 0.97 PASSes, and so do the fields not computed (S_m ≤ 1: at most 0.04 more);
    4 B0 at 0.7 with 10 B0 at 0.95 FAILs (0.25 above, a quarter of the gain 0.05); 4 B0 at
    0.7 with 10 B0 at 0.72 and 6, 8 B0 missing is a SKIP (they could rise 0.3); no moderate
    field, or a 4 B0 member short of zero field's 150 %, is a SKIP; with zero field short
    too, every minimum is taken up to its end.
    """
    run = _field_checks(monkeypatch, "fig11_cov_aligned_By")
    strain = np.linspace(0.0, 1.5, 151)

    def verdict(lowest, n=151, short=(4.0,)):
        """The verdict with S_m falling linearly from 1 to `lowest[field]` at 150 %.

        The fields `short` end after `n` strains.
        """
        table = {(0.0, "force"): _branch(strain, _plateau(strain))}
        for b, m in lowest.items():
            v = 1.0 - (1.0 - m) * strain / 1.5
            table[(b, "S_m")] = _branch(strain, v if b not in short else
                                        np.where(np.arange(151) < n, v, np.nan))
        return run(table, (0.0, 2.0, 4.0, 6.0, 8.0, 10.0))[7]

    passed, detail = verdict({0.0: 0.5, 4.0: 0.96, 10.0: 0.97})
    assert passed is True and detail.endswith("bounds the others' rise by 0.040)"), detail
    assert verdict({0.0: 0.5, 4.0: 0.7, 10.0: 0.95})[0] is False
    assert verdict({0.0: 0.5, 4.0: 0.7, 10.0: 0.72})[0] is None
    assert verdict({0.0: 0.5, 4.0: 0.7, 6.0: 0.7, 8.0: 0.72, 10.0: 0.72})[0] is True
    assert verdict({0.0: 0.5, 10.0: 0.97})[0] is None
    assert verdict({0.0: 0.5, 4.0: 0.96, 10.0: 0.97}, n=100)[0] is None
    # zero field and 10 B0 ended at 75 %: all compared up to 75 % (0.65, 0.85, … 0.86), PASS;
    # 4 B0's minimum over its whole 150 % (0.7) would make 10 B0 rise by 0.16, a FAIL
    assert verdict({0.0: 0.3, 4.0: 0.7, 6.0: 0.7, 8.0: 0.71, 10.0: 0.72}, n=76,
                   short=(0.0, 10.0))[0] is True


def test_fig11_plateau_removed_gradually(monkeypatch):
    """Fig. 11a: "again a gradual removal": the slope ratio larger at each stronger field.

    Ratios 0.01 … 0.8 rising at every one of the paper's fields PASS; 6 B0 flatter than
    4 B0 FAILs; 8 B0 not computed is a SKIP; 6 B0 within the one-seed margins of 4 B0 too.
    """
    run = _field_checks(monkeypatch, "fig11_cov_aligned_By")
    strain = np.linspace(0.0, 1.5, 151)

    def ratio(k):  # slope 1000 to 10 %, then k: a slope ratio of k / 1000
        return _branch(strain, np.where(strain < 0.1, 1000 * strain, 100 + k * (strain - 0.1)))

    fields = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
    slopes = dict(zip(fields, (10, 50, 100, 200, 400, 800), strict=True))

    def verdict(changes=(), without=None):
        table = {(b, "force"): ratio(k) for b, k in {**slopes, **dict(changes)}.items()
                 if b != without}
        return run(table, fields)[5][0]

    assert verdict() is True
    assert verdict({6.0: 50}) is False  # 6 B0 at 0.05, below 4 B0's 0.1
    assert verdict(without=8.0) is None
    assert verdict({6.0: 105}) is None  # 0.105 against 0.1: within the margins


def test_fig11_order_checks_follow_the_paper(monkeypatch):
    """Fig. 11c, d: S_m kept above 0.9 by a moderate field, S_r's drop halved by a strong one.

    Each can fail; without a moderate field (2 or 4 B0) the S_m statement is a SKIP that
    shows the largest field's value, and where zero field's S_m does not fall either; the
    S_r statement is a SKIP without S_r at the largest field. Panel a: the plateau at zero
    field FAILs on a straight curve, "removed" where the largest field keeps it; both need
    the largest field's curve, and "removed" is a SKIP where the slope ratio there lies
    within the one-seed margin (15 %) of 1/3.
    """
    run = _field_checks(monkeypatch, "fig11_cov_aligned_By")
    strain = np.linspace(0.0, 1.5, 151)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (10.0, "force"): _branch(strain, 500 * strain),
             (0.0, "S_m"): _branch(strain, 0.98 - 0.3 * strain),
             (2.0, "S_m"): _branch(strain, 0.96 + 0 * strain),
             (10.0, "S_m"): _branch(strain, 0.99 + 0 * strain),
             (0.0, "S_r"): _branch(strain, np.where(strain < 0.3, 1.0, 0.25)),
             (10.0, "S_r"): _branch(strain, 0.65 - 0.2 * strain)}
    fields = (0.0, 2.0, 10.0)
    results = run(table, fields)
    assert [r[0] for r in results][:4] == [True, True, True, True], results
    assert results[2][1] == "smallest S_m 0.960 at 2 B0 against 0.530 at 0, to 150 %"
    # "a stiffening … beyond the superelastic plateau … cannot be observed": 500 against 10
    # F0 per unit strain is one; 20 % stiffer lies within the one-seed margins (15 % each)
    assert results[4] == (False, "500 against 10 F0 per unit strain over 50%–150%")
    soft = {**table, (10.0, "force"): _branch(strain, 1.2 * _plateau(strain))}
    assert run(soft, fields)[4] == (True, "12 against 10 F0 per unit strain over 50%–150%")
    short = {k: _branch(strain[:61], v[0].mean[:61]) for k, v in table.items()}
    assert run(short, fields)[4] == (None, "the protocol ends at 60%")
    assert results[3][1] == "largest minus smallest S_r 0.300 against 0.750"
    table[(2.0, "S_m")] = _branch(strain, 0.96 - 0.1 * strain)  # below 0.9 from 60 %
    table[(10.0, "S_r")] = _branch(strain, 0.65 - 0.3 * strain)  # falls by 0.45 > 0.75 / 2
    results = run(table, fields)
    assert [r[0] for r in results][:4] == [True, True, False, False], results
    table[(2.0, "S_m")] = _branch(strain, 0.96 + 0 * strain)
    table[(0.0, "S_m")] = _branch(strain, 0.98 - 0.01 * strain)  # zero field's kept too
    assert run(table, fields)[2][0] is None  # so no verdict
    del table[(2.0, "S_m")]
    results = run(table, (0.0, 10.0))  # no moderate field: SKIP, the largest field's shown
    assert results[2] == (None, "2 and 4 B0 not computed (smallest S_m at 10 B0: 0.990)")
    fields = (0.0, 10.0)
    nan = np.full(151, np.nan)
    assert run({**table, (10.0, "S_r"): _branch(strain, nan)}, fields)[3] == (None, "no data")
    assert run({**table, (0.0, "force"): _branch(strain, 500 * strain)}, fields)[0][0] is False
    kept = {**table, (10.0, "force"): _branch(strain, _plateau(strain))}
    assert [r[0] for r in run(kept, fields)][:2] == [True, False]
    near = np.where(strain < 0.1, 1000 * strain, 100 + 350 * (strain - 0.1))  # ratio 0.35
    near = {**table, (10.0, "force"): _branch(strain, near)}
    assert [r[0] for r in run(near, fields)][:2] == [True, None]
    gone = {**table, (10.0, "force"): _branch(strain, nan)}
    assert [r[0] for r in run(gone, fields)][:2] == [None, None]


def test_fig08_force_checks_follow_the_paper(monkeypatch):
    """Fig. 8a, d: the curves agree over the plateau, stiffer beyond it; S_r barely sensitive.

    A statement about every field needs every field.
    """
    run = _field_checks(monkeypatch, "fig08_cov_aligned_Bx")
    strain = np.linspace(0.0, 1.5, 151)
    plateau = _plateau(strain)
    stiff = plateau + np.where(strain > 0.5, 200 * (strain - 0.5), 0.0)
    nan = np.full(151, np.nan)
    fields = (0.0, 6.0, 10.0)
    s_r = 1.0 - 0.5 * strain
    table = {(0.0, "force"): _branch(strain, plateau), (6.0, "force"): _branch(strain, nan),
             (10.0, "force"): _branch(strain, stiff * (1 + 0.05 * (strain > 0.2))),
             (0.0, "S_r"): _branch(strain, s_r), (6.0, "S_r"): _branch(strain, nan),
             (10.0, "S_r"): _branch(strain, s_r + 0.03)}
    results = run(table, fields)  # 6 B0 missing: no verdict on "every field" ...
    assert [r[0] for r in results][:4] == [None, None, None, True], results
    assert results[1][1] == "largest relative difference 10: 0.050 (6 B0 not computed)"
    table[(6.0, "force")] = _branch(strain, plateau * 1.02)  # ... until it is computed
    table[(6.0, "S_r")] = _branch(strain, s_r - 0.01)
    assert [r[0] for r in run(table, fields)][:4] == [True, True, True, True]
    table[(10.0, "S_r")] = _branch(strain, s_r - 0.3 * strain)  # 0.225 apart on average: > 3σ
    assert [r[0] for r in run(table, fields)][2] is False
    table[(6.0, "force")] = _branch(strain, nan)
    table[(10.0, "force")] = _branch(strain, stiff * (1 + 0.2 * (strain > 0.2)))  # 20 % apart
    assert [r[0] for r in run(table, fields)][:2] == [None, False]  # one field FAILs "every"
    table[(10.0, "force")] = _branch(strain, 400 * strain)  # no plateau at 10 B0
    assert [r[0] for r in run(table, fields)][0] is False
    table[(10.0, "force")] = _branch(strain, plateau - 10 * (strain > 0.5))  # softer beyond
    assert [r[0] for r in run(table, fields)][3] is False
    table[(10.0, "force")] = _branch(strain, nan)  # zero field alone: no verdict on "every"
    table[(10.0, "S_r")] = _branch(strain, nan)
    assert [r[0] for r in run(table, fields)][:4] == [None, None, None, None]
    short = strain[:61]  # the quick protocol's 60 %: too little beyond the plateau
    quick = {(b, c): _branch(short, v[:61]) for (b, c), v in
             {(0.0, "force"): plateau, (10.0, "force"): stiff, (0.0, "S_r"): s_r,
              (10.0, "S_r"): s_r - 0.12}.items()}
    results = run(quick, (0.0, 10.0))
    assert results[3] == (None, "the protocol ends at 60%"), results
    assert results[2][0] is None  # S_r 0.12 apart: between 2σ and 3σ (σ = 0.05)
    # (c) S_m's decline: its onset later at each stronger field, and at every field before
    # 150 %; on the quick 60 % the second cannot be judged
    def decline(at):  # 0.95 until `at`, then falling by 0.5 per unit strain
        return _branch(strain, 0.95 - 0.5 * np.maximum(strain - at, 0))

    order = {(0.0, "S_m"): decline(0.5), (6.0, "S_m"): decline(0.9),
             (10.0, "S_m"): decline(1.1)}
    assert [r[0] for r in run({**table, **order}, fields)][4:6] == [True, True]
    order[(6.0, "S_m")] = decline(1.2)  # 6 B0 later than 10 B0
    assert [r[0] for r in run({**table, **order}, fields)][4:6] == [False, True]
    two = {k: v for k, v in order.items() if k[0] != 6.0}  # 6 B0 not computed: no verdict
    assert run({**table, **two}, fields)[4] == (None, "onset at 0 B0: 61 %, 10 B0: 121 % "
                                                      "(6 B0 not computed)")
    order[(6.0, "S_m")] = _branch(strain, np.full(151, 0.95))  # never declines
    assert [r[0] for r in run({**table, **order}, fields)][4:6] == [False, False]
    order[(10.0, "S_m")] = _branch(strain, np.full(151, 0.95))  # neither 6 nor 10 B0
    assert [r[0] for r in run({**table, **order}, fields)][4:6] == [None, False]
    order[(6.0, "S_m")], order[(10.0, "S_m")] = decline(0.9), _branch(strain, np.full(151, 0.95))
    assert [r[0] for r in run({**table, **order}, fields)][4:6] == [True, False]
    # 6 B0 still running without a decline, 10 B0 declining at 110 %: a 6 B0 curve ending at
    # 80 % cannot tell; one ending at 130 % without a decline contradicts "the stronger,
    # the longer"
    order[(10.0, "S_m")] = decline(1.1)
    for end, verdict in ((0.8, None), (1.3, False)):
        order[(6.0, "S_m")] = _branch(strain, np.where(strain <= end, 0.95, np.nan))
        assert run({**table, **order}, fields)[4][0] is verdict, end
    quick_order = {k: _branch(short, v[0].mean[:61]) for k, v in order.items()}
    assert run({**quick, **quick_order}, fields)[5] == (None, "the protocol ends at 60%")


def test_fig08_strong_field_prevents_the_rotations(monkeypatch):
    """Fig. 8b: the axes' mean tilt at 100 % under half of zero field's at the largest field.

    Tilted 5° against 30°: PASS; 25° against 30°, or 20° against 60° (under half, but
    above 10°): FAIL; 9.5° (within its one-seed margin of 10°): SKIP; a state missing: SKIP.
    """
    strain = np.linspace(0.0, 1.5, 151)
    table = {(b, c): _branch(strain, _plateau(strain) if c == "force" else 1.0 - 0.3 * strain)
             for b in (0.0, 10.0) for c in ("force", "S_m", "S_r")}

    def state(deg):
        a = np.radians(deg)
        return {"moments": np.tile([np.cos(a), np.sin(a), 0.0], (8, 1))}

    def verdict(zero, strong):
        tilts = {0.0: zero, 10.0: strong}
        run = _field_checks(monkeypatch, "fig08_cov_aligned_Bx",
                            state=lambda system, strain, field: (
                                None if tilts[field[0]] is None else state(tilts[field[0]])))
        return run(table, (0.0, 10.0))[6]

    assert verdict(30.0, 5.0)[0] is True
    assert verdict(30.0, 25.0)[0] is False
    assert verdict(30.0, 9.5)[0] is None
    assert verdict(60.0, 20.0)[0] is False  # a third of zero field's, but 20° is no "prevented"
    passed, detail = verdict(30.0, None)
    assert passed is None and detail == "no state at 100 %: 10 B0"


def test_fig08_slopes_similar_again_at_very_high_strains(monkeypatch):
    """Fig. 8a: the slopes over 100–150 % of every field within 25 % of their mean.

    Slopes 150, 160, 170 (6 % apart): PASS; 150, 160, 300 (300 is 48 % from their mean,
    more than its one-seed margin beyond 25 %): FAIL; 200 instead of 300 (within the
    margins): SKIP; with a field missing, alike or not: SKIP; on a protocol that ends at
    60 %: SKIP.
    """
    run = _field_checks(monkeypatch, "fig08_cov_aligned_Bx")
    strain = np.linspace(0.0, 1.5, 151)

    def late(k):  # the plateau, then slope k from 100 % on
        return _branch(strain, _plateau(strain) + (k - 10) * np.maximum(strain - 1.0, 0))

    fields = (0.0, 6.0, 10.0)
    table = {(0.0, "force"): late(150), (6.0, "force"): late(160), (10.0, "force"): late(170)}
    result = run(table, fields)[7]
    assert result[0] is True and "largest deviation 6.2% from the mean 160" in result[1], result
    table[(10.0, "force")] = late(300)
    assert run(table, fields)[7][0] is False
    table[(10.0, "force")] = late(200)
    assert run(table, fields)[7][0] is None
    table[(10.0, "force")] = late(500)
    del table[(6.0, "force")]
    assert run(table, fields)[7][0] is None  # differ, but a missing field moves the mean
    table[(10.0, "force")] = late(150)
    assert "6 B0 not computed" in run(table, fields)[7][1]
    assert run(table, fields)[7][0] is None
    short = {k: [type(v[0])(strain=strain[:61], mean=v[0].mean[:61])] for k, v in table.items()}
    assert run(short, fields)[7] == (None, "no field reaches 150 %")


def test_fig07_checks_follow_the_paper(monkeypatch):
    """Fig. 7: the dip, the loop and S̃_m's minimum go; the curve comes near cov⇉'s.

    At the largest parallel field, where the plateau remains. Each check can fail; without
    cov⇉ members the comparison is a SKIP, without an unloading branch the loop, without
    S̃_m at the largest field its minimum, and the plateau where that field's curve ends
    before 30 %.
    """
    strain = np.linspace(0.0, 0.6, 61)
    cov = _plateau(strain) + 100 * strain  # rising: no dip
    dip = cov - 30 * np.exp(-((strain - 0.4) / 0.05) ** 2)  # 30 F0 below it around 40 %
    reference = {"cov": _cycle(strain, cov, cov)}
    run = _field_checks(monkeypatch, "fig07_free_Bx",
                        curves=lambda system, column, grid=None: reference["cov"])
    table = {(0.0, "force"): _cycle(strain, dip, dip - 5),
             (3.0, "force"): _cycle(strain, cov + 1, cov + 1),
             (0.0, "S_m_tilde"): _branch(strain, 0.9 - 0.7 * np.sin(np.pi * strain / 0.6)),
             (3.0, "S_m_tilde"): _branch(strain, 0.95 - 0.1 * strain)}
    results = run(table, (0.0, 3.0))
    # (1 B0 is not among the fields: its two statements are SKIPs naming it)
    assert [r[0] for r in results][:7] == [True, True, True, True, True, None, None], results
    assert results[5][1] == "1 B0 not computed"
    softer = cov + 1 - 40 * np.maximum(strain - 0.5, 0) / 0.1  # beyond the plateau: no matter
    table[(3.0, "force")] = _cycle(strain, softer, softer)
    assert run(table, (0.0, 3.0))[3][0] is True
    table[(1.0, "force")] = _cycle(strain, cov, cov - 0.5)  # no dip, a narrow loop
    table[(1.0, "S_m_tilde")] = table[(3.0, "S_m_tilde")]
    assert [r[0] for r in run(table, (0.0, 1.0, 3.0))][5:7] == [True, True]
    table[(1.0, "force")] = _cycle(strain, dip, dip - 5)  # the zero field's dip and loop
    assert [r[0] for r in run(table, (0.0, 1.0, 3.0))][5:7] == [False, False]
    table[(3.0, "force")] = _cycle(strain, dip + 1, dip - 5)  # the dip and a wider loop
    table[(3.0, "S_m_tilde")] = table[(0.0, "S_m_tilde")]
    results = run(table, (0.0, 3.0))
    assert [r[0] for r in results][:5] == [True, False, False, False, False], results
    table[(0.0, "force")] = _cycle(strain, cov, cov)  # zero field without a dip: no verdict
    assert run(table, (0.0, 3.0))[2][0] is None
    table[(3.0, "force")] = _cycle(strain, cov, np.full(61, np.nan))  # no unloading branch
    assert run(table, (0.0, 3.0))[1][0] is None
    reference["cov"] = _cycle(strain, np.full(61, np.nan), np.full(61, np.nan))
    assert run(table, (0.0, 3.0))[3] == (None, "cov⇉ at zero field not computed "
                                               "(Figs. 2–6 run it)")
    table[(3.0, "S_m_tilde")] = _branch(strain, np.full(61, np.nan))  # not computed
    assert run(table, (0.0, 3.0))[4][0] is None
    table[(3.0, "force")] = _cycle(strain, 300 * strain, 300 * strain)  # no plateau
    assert run(table, (0.0, 3.0))[0][0] is False
    ended = np.where(strain <= 0.2, 300 * strain, np.nan)  # ends at 20 %: no plateau ratio
    table[(3.0, "force")] = _cycle(strain, ended, ended)
    assert run(table, (0.0, 3.0))[0][0] is None


def test_fig07_alignment_and_order_checks_follow_the_paper(monkeypatch):
    """Fig. 7 (7)–(9): moments along the field, S̃_m smoothened at 1 B0, S̃_r beyond lower.

    S̃_r's minimum shifted slightly, and S̃_r beyond it lower at stronger fields. Each
    PASSes, FAILs and is a SKIP where fields (or states) are missing; σ is 0.01 without a
    seed spread.
    """
    strain = np.linspace(0.0, 1.5, 151)
    turned = {1.0: 1.0, 3.0: 1.0}  # the share of moments with n_x > 0, unstretched

    def state(system, e, field):
        share = turned.get(field[0])
        if share is None or e != 0.0:
            return None
        n = 20
        m = np.tile([1.0, 0.0, 0.0], (n, 1))
        m[: int(round((1 - share) * n)), 0] = -1.0
        return {"moments": m}

    nan = np.full(151, np.nan)
    cov = _cycle(strain, nan, nan)
    run = _field_checks(monkeypatch, "fig07_free_Bx", state=state,
                        curves=lambda system, column, grid=None: cov)

    def valley(at, depth, beyond):  # an order parameter with its minimum at `at`
        return np.where(strain < at, 0.9 - (0.9 - depth) * strain / at,
                        depth + (beyond - depth) * np.minimum((strain - at) / 0.2, 1))

    force = _cycle(strain, _plateau(strain), _plateau(strain))
    table = {(b, "force"): force for b in (0.0, 1.0, 2.0, 3.0)}
    table.update({(0.0, "S_m_tilde"): _branch(strain, valley(0.35, 0.05, 0.8)),
                  (1.0, "S_m_tilde"): _branch(strain, valley(0.35, 0.5, 0.8)),
                  (0.0, "S_r_tilde"): _branch(strain, valley(0.3, 0.05, 0.8)),
                  (1.0, "S_r_tilde"): _branch(strain, valley(0.32, 0.05, 0.7)),
                  (2.0, "S_r_tilde"): _branch(strain, valley(0.28, 0.05, 0.6)),
                  (3.0, "S_r_tilde"): _branch(strain, valley(0.3, 0.05, 0.5))})
    fields = (0.0, 1.0, 2.0, 3.0)
    turned[2.0] = 1.0
    results = run(table, fields)
    assert [r[0] for r in results][8:] == [True, True, True], results[8:]
    turned[1.0] = 0.5  # half the moments left against the field at 1 B0
    assert run(table, fields)[8] == (False, "share with n_x > 0: 1: 0.500, 2: 1.000, "
                                            "3: 1.000")
    del turned[2.0]  # 2 B0's state missing: SKIP where the others agree, FAIL where not
    assert run(table, fields)[8][0] is False
    turned[1.0] = 1.0
    assert run(table, fields)[8][0] is None
    table[(1.0, "S_m_tilde")] = _branch(strain, valley(0.35, 0.055, 0.8))  # as deep: SKIP
    assert run(table, fields)[9][0] is None
    table[(1.0, "S_m_tilde")] = _branch(strain, valley(0.35, 0.0, 0.8))  # deeper: FAIL
    assert run(table, fields)[9][0] is False
    table[(3.0, "S_r_tilde")] = _branch(strain, valley(0.3, 0.05, 0.75))  # above 2 B0's
    assert run(table, fields)[10][0] is False
    table[(3.0, "S_r_tilde")] = _branch(strain, valley(0.5, 0.05, 0.5))  # minimum shifted
    assert run(table, fields)[10][0] is False
    table[(3.0, "S_r_tilde")] = _branch(strain, valley(0.3, 0.05, 0.5))
    del table[(2.0, "S_r_tilde")]  # 2 B0 missing: no verdict on "each stronger field"
    assert run(table, fields)[10][0] is None
    # 2 B0 still running, its curve ending at 25 % (before zero field's minimum) or at 40 %:
    # a field not computed that far: no verdict, not a FAIL
    for end in (0.25, 0.4):
        table[(2.0, "S_r_tilde")] = _branch(strain, np.where(strain <= end, valley(
            0.28, 0.05, 0.6), np.nan))
        assert run(table, fields)[10][0] is None, end


def test_fig07_oblique_moments_instead_of_flips_at_1_b0(monkeypatch):
    """Fig. 7b: at 1 B0 and 100 % the moments oblique, not flipped as at zero field.

    Twenty moments: at zero field half perpendicular to x (|n_x| = 0.1), half along it; at
    1 B0 all at 55° (|n_x| = 0.57, oblique): PASS. At 1 B0 as many perpendicular as at zero
    field: FAIL; without the states at 100 % (the quick mode's 60 %): SKIP.
    """
    def moments(perpendicular, oblique):
        m = np.tile([1.0, 0.0, 0.0], (20, 1))
        m[:perpendicular] = [0.1, 0.995, 0.0]
        m[perpendicular:perpendicular + oblique] = [0.57, 0.82, 0.0]
        return {"moments": m}

    states = {0.0: moments(10, 0), 1.0: moments(0, 20)}
    strain = np.linspace(0.0, 1.5, 151)
    cov = _plateau(strain) + 100 * strain
    run = _field_checks(monkeypatch, "fig07_free_Bx",
                        curves=lambda system, column, grid=None: _cycle(strain, cov, cov),
                        state=lambda system, strain, field: states.get(field[0]))
    table = {(0.0, "force"): _cycle(strain, cov, cov), (3.0, "force"): _cycle(strain, cov, cov)}
    result = run(table, (0.0, 1.0, 3.0))[7]
    assert result == (True, "near perpendicular 0% against 50% at zero field; oblique 100%")
    states[1.0] = moments(10, 5)
    assert run(table, (0.0, 1.0, 3.0))[7][0] is False
    states.clear()
    assert run(table, (0.0, 1.0, 3.0))[7] == (None, "no states at 100 % (of 1 B0 and zero "
                                                     "field)")


def test_fig10_checks_follow_the_paper(monkeypatch):
    """Fig. 10: the S̃ minima gone at 3 B0, earlier between; the moments turned to y.

    At B_y = 3 B0 the minima of S̃_m and S̃_r are gone, the moments turned to y
    unstretched and the loop under 1 % of the loading work; at the fields between, S̃_m's
    minimum comes earlier, and at 2 B0 plateau and loop are reduced. Each check can fail;
    without a state, or without the field it needs, it is a SKIP; the initial slope and the
    slope ratio at 3 B0 are SKIPs within the one-seed margins (15 %) too.
    """
    moments = {"m": np.tile([0.1, 0.99, 0.0], (20, 1))}
    line = np.column_stack([2.0 * np.arange(20), np.zeros(20), np.zeros(20)])  # one chain
    run = _field_checks(monkeypatch, "fig10_free_By",
                        state=lambda system, strain, field: (
                            None if moments["m"] is None else
                            {"moments": moments["m"], "centers": line, "U": 0 * line}))
    strain = np.linspace(0.0, 0.6, 61)

    def dip(at):  # falls from 0.9 to 0.2 at strain `at`, back to 0.9 at 60 %
        phase = np.where(strain < at, strain / (2 * at), 0.5 + (strain - at) / (2 * (0.6 - at)))
        return 0.9 - 0.7 * np.sin(np.pi * phase)

    plateau = _plateau(strain)
    table = {(0.0, "force"): _cycle(strain, plateau, plateau - 5),  # a loop of 3 % of the work
             (1.0, "S_m_tilde"): _branch(strain, dip(0.25)),
             (3.0, "force"): _cycle(strain, 300 * strain, 300 * strain - 0.1),
             (0.0, "S_m_tilde"): _branch(strain, dip(0.35)),
             (0.0, "S_r_tilde"): _branch(strain, dip(0.35)),
             (3.0, "S_m_tilde"): _branch(strain, 0.8 + 0.1 * strain),
             (3.0, "S_r_tilde"): _branch(strain, 0.6 - 0.2 * strain)}
    fields = (0.0, 1.0, 3.0)
    results = run(table, fields)
    assert [r[0] for r in results][:8] == [True, True, True, True, True, True, True, None], \
        results
    assert results[10] == (None, "r at 0: 1.000 (1 B0 not computed)"), results[10]
    table[(1.0, "S_r_tilde")] = _branch(strain, dip(0.25))  # correlated at both fields
    assert run(table, fields)[10][0] is True
    table[(1.0, "S_r_tilde")] = _branch(strain, 1.1 - dip(0.25))  # anticorrelated at 1 B0
    assert run(table, fields)[10][0] is False
    del table[(1.0, "S_r_tilde")]
    # (10) at 2 B0 unstretched: the moments turned (100 %), but every neighbour on the
    # chain's axis: not detached, FAIL; a fifth of them off the axis: PASS
    assert results[8] == (False, "moments nearer to y 100%, neighbours off the axis 0% of 20")
    line[:4] = [[0.0, 50.0, 0.0], [0.0, 52.0, 0.0], [9.0, 50.0, 0.0], [9.0, 52.0, 0.0]]
    assert run(table, fields)[8][0] is True
    # (11) the initial slope: 1000 F0 at 0, 300 at 3 B0, none at 1 B0 (no force there): a
    # SKIP while one is missing; 1 B0 steeper than zero field's: FAIL
    assert results[9][0] is None and "1 B0 not computed" in results[9][1], results[9]
    table[(1.0, "force")] = _cycle(strain, 0.6 * plateau, 0.6 * plateau)
    assert run(table, fields)[9][0] is True
    table[(1.0, "force")] = _cycle(strain, 0.9 * plateau, 0.9 * plateau)  # within margins
    assert run(table, fields)[9][0] is None
    table[(1.0, "force")] = _cycle(strain, 1.5 * plateau, 1.5 * plateau)
    assert run(table, fields)[9][0] is False
    del table[(1.0, "force")]
    assert results[4][1] == "minimum at 0 B0: 35 %, 1 B0: 25 %"
    assert results[5][1] == "100 % of 20 nearer to y than to x"
    assert results[7][1] == "2 B0 not computed"
    two = (0.0, 1.0, 2.0, 3.0)
    table[(2.0, "force")] = _cycle(strain, 0.5 * (plateau + 300 * strain),
                                   0.5 * (plateau + 300 * strain) - 1)  # flatter, narrower
    table[(2.0, "S_m_tilde")] = _branch(strain, dip(0.2))
    assert run(table, two)[7][0] is True
    table[(2.0, "force")] = _cycle(strain, plateau, plateau - 5)  # as zero field: undecided
    assert run(table, two)[7][0] is None
    table[(2.0, "force")] = _cycle(strain, plateau, plateau - 12)  # a wider loop: FAIL
    assert run(table, two)[7][0] is False
    del table[(2.0, "force")], table[(2.0, "S_m_tilde")]
    assert run(table, two)[4] == (None, "minimum at 0 B0: 35 %, 1 B0: 25 % (2 B0 not "
                                        "computed)")  # a field between missing: SKIP
    table[(3.0, "force")] = _cycle(strain, 300 * strain, 300 * strain - 8)  # a loop of 3 %
    assert run(table, fields)[6][0] is False
    table[(3.0, "force")] = _cycle(strain, 300 * strain, np.full(61, np.nan))  # no unloading
    assert run(table, fields)[6][0] is None
    table[(3.0, "force")] = _cycle(strain, 300 * strain, 300 * strain - 0.1)
    table[(3.0, "S_r_tilde")] = _branch(strain, dip(0.3))
    table[(1.0, "S_m_tilde")] = _branch(strain, dip(0.45))  # later, not earlier
    moments["m"][:3] = [1.0, 0.2, 0.0]  # 3 of 20 still along x: 85 %
    results = run(table, fields)
    assert [r[0] for r in results][:6] == [True, True, True, False, False, False], results
    moments["m"] = None
    results = run(table, (0.0, 3.0))
    assert results[4] == (None, "no field between 0 and 3 B0 computed")
    assert results[5] == (None, "no unstretched state")
    assert results[8] == (None, "no unstretched state at 2 B0")
    # at 3 B0 twice as steep as at zero field, a plateau and S̃_m's minimum: FAIL
    table[(3.0, "force")] = _cycle(strain, 2 * plateau, 2 * plateau)
    table[(3.0, "S_m_tilde")] = _branch(strain, dip(0.35))
    results = run(table, (0.0, 3.0))
    assert [r[0] for r in results][:3] == [False, False, False], results
    # initial slope 900 against 1000 F0 and slope ratio 0.35 against 1/3: within the
    # margins; S̃_m and S̃_r at 3 B0 not computed
    near = np.where(strain < 0.1, 900 * strain, 90 + 315 * (strain - 0.1))
    table[(3.0, "force")] = _cycle(strain, near, near)
    for name in ("S_m_tilde", "S_r_tilde"):
        table[(3.0, name)] = _branch(strain, np.full(61, np.nan))
    results = run(table, (0.0, 3.0))
    assert [r[0] for r in results][:4] == [None] * 4, results


def test_fig03_converged_measures_a_constructed_curve(monkeypatch):
    """converged_fig03 measures on a constructed loop.

    Loading F = 100 ε up to 2 %, then a slope of 10; unloading ε below it (0.6 F0 at 60 %, 0
    at 0): F2 = 2, F10 = 2.8, initial slope 100, plateau ratio 10/100 and the area between
    the branches ½ · 0.6 · 0.6 (exact for the trapezoidal rule on linear pieces).
    """
    import importlib

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module("converged_fig03")
    e = np.linspace(0.0, 0.6, 31)
    F_load = np.where(e <= 0.02, 100 * e, 2.0 + 10 * (e - 0.02))
    F_un = F_load - 0.6 * e / 0.6  # 0 at ε = 0, 0.6 below loading at 60 %
    load = np.stack([e, F_load], axis=1)
    unload = np.stack([e[::-1], F_un[::-1]], axis=1)
    m = module.measures(load, unload)
    assert m["F2"] == pytest.approx(2.0) and m["F10"] == pytest.approx(2.8)
    assert m["initial slope"] == pytest.approx(100.0)
    assert m["plateau ratio"] == pytest.approx(0.1)
    assert m["hysteresis"] == pytest.approx(0.5 * 0.6 * 0.6, rel=1e-12)
    # a run that stopped at 30 %: no F50, no plateau ratio, no loop
    m = module.measures(load[e <= 0.3 + 1e-12], unload[:0])
    assert np.isnan(m["F50"]) and np.isnan(m["plateau ratio"]) and np.isnan(m["hysteresis"])


def _fig03_checks(monkeypatch):
    """fig03's `checks` with a recorder: run(members, top) -> [(passed, detail)]."""
    import importlib
    from types import SimpleNamespace

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module("fig03_stress_strain")

    def run(members, top):
        results = []
        demo = SimpleNamespace(check=lambda statement, passed, detail:
                               results.append((passed, detail)),
                               say=lambda text: None, dirs=lambda system: [])
        module.checks(demo, {}, members, top)
        return results

    return run


def _fig03_member(strain, kind, seed=0):
    """One member's (loading, unloading) shaped as the paper describes kind's curve.

    Magnetised: slope 3000 F0 to 10 %, a plateau of slope 150 to 50 %, then 250 (a partial
    recovery), 200 beyond 100 % (relatively constant); free with a dip of 8 % around 40 % and
    a loop of 5 % of the loading work; unmag: 900 then 500, 200 beyond 50 %, 180 beyond
    100 %. Seeds differ by 2 %.
    """
    def piecewise(k0, kp, ka, ke):
        F = np.where(strain < 0.1, k0 * strain, k0 * 0.1 + kp * (strain - 0.1))
        F = np.where(strain < 0.5, F, k0 * 0.1 + kp * 0.4 + ka * (strain - 0.5))
        return np.where(strain < 1.0, F, k0 * 0.1 + kp * 0.4 + ka * 0.5 + ke * (strain - 1.0))

    scale = 1 + 0.02 * seed
    if kind == "unmag":
        F = scale * piecewise(900, 500, 200, 180)
        return _cycle(strain, F, F)
    F = scale * piecewise(3000, 150, 250, 200)
    if kind != "free":
        return _cycle(strain, F, F)
    dip = F - 0.08 * F.max() * np.exp(-((strain - 0.4) / 0.05) ** 2)
    loop = 0.05 * np.trapz(dip, strain) / np.trapz(np.sin(np.pi * strain / 1.5), strain)
    return _cycle(strain, dip, dip - loop * np.sin(np.pi * strain / 1.5))


def test_fig03_checks_follow_the_paper(monkeypatch):
    """Fig. 3: each statement PASSes on curves shaped as the paper says, FAILs against them.

    And it is a SKIP where the data cannot decide: the protocol too short (20 % for the
    plateau and the dip, 60 % for the recovery and the end slopes), a member not unloaded,
    one seed within its tolerance (initial slopes 20 % apart, loops of 1.05 % against the
    1 % rule).
    """
    run = _fig03_checks(monkeypatch)
    strain = np.linspace(0.0, 1.5, 151)
    systems = ("free", "cov-aligned", "cov-alternating", "unmag")
    members = {s: [_fig03_member(strain, s, k) for k in range(4)] for s in systems}
    results = run(members, 1.5)
    assert len(results) == 16
    assert [r[0] for r in results] == [True] * 16, results
    # against the paper: cov⇉ steeper at the start, without a plateau and with a loop;
    # cov⇆ not recovering; free without a dip; unmag much stiffer at the end
    bad = dict(members)
    bad["cov-aligned"] = [_cycle(strain, 5000 * strain, 4900 * strain) for _ in range(4)]
    flat = np.where(strain < 0.1, 3000 * strain, 300 + 150 * (strain - 0.1))
    bad["cov-alternating"] = [_cycle(strain, flat, flat)] * 4
    F = _fig03_member(strain, "free")[0].mean
    bad["free"] = [_cycle(strain, np.maximum.accumulate(F), np.maximum.accumulate(F))] * 4
    stiff = 1000 * strain
    bad["unmag"] = [_cycle(strain, stiff, stiff)] * 4
    verdicts = [r[0] for r in run(bad, 1.5)]
    assert verdicts == [False, True, False, True, True, False, True, False, False, False,
                        True, False, False, False, True, True], verdicts
    # free without a plateau, unmag with one, cov⇆'s plateau not flat (slope ratio 0.2)
    worse = dict(members)
    worse["free"] = [_cycle(strain, 1000 * strain, 1000 * strain)] * 4
    worse["unmag"] = [_cycle(strain, _plateau(strain), _plateau(strain))] * 4
    tilted = np.where(strain < 0.1, 3000 * strain, 300 + 600 * (strain - 0.1))
    worse["cov-alternating"] = [_cycle(strain, tilted, tilted)] * 4
    verdicts = [r[0] for r in run(worse, 1.5)]
    assert verdicts[1] is False and verdicts[3:7] == [True, False, True, False], verdicts
    # free's plateau continuing to 150 %: its slope does not recover; cov⇆ without a plateau
    worse["free"] = [_cycle(strain, flat, flat)] * 4
    worse["cov-alternating"] = [_cycle(strain, 1000 * strain, 1000 * strain)] * 4
    verdicts = [r[0] for r in run(worse, 1.5)]
    assert verdicts[1] is True and verdicts[3] is False and verdicts[10] is False, verdicts
    # to 20 % only: no plateau (10–50 %) to measure, nor the dip in it
    early = {s: [_cycle(strain[:21], lo.mean[:21], un.mean[:21]) for lo, un in ms]
             for s, ms in members.items()}
    verdicts = [r[0] for r in run(early, 0.2)]
    assert verdicts[0] is True and verdicts[1:8] == [None] * 7, verdicts
    # to 60 % only: the statements about 100–150 % cannot be judged
    short = {s: [_cycle(strain[:61], lo.mean[:61], un.mean[:61]) for lo, un in ms]
             for s, ms in members.items()}
    verdicts = [r[0] for r in run(short, 0.6)]
    assert verdicts[-6:-1] == [None] * 5 and verdicts[:-6] == [True] * 10, verdicts
    assert verdicts[-1] is True  # (back at 0 % after 60 % too)
    # free's members left 5 % of their largest force away from the start: not reversible;
    # members that did not unload: no verdict
    away = dict(members)
    away["free"] = [_cycle(strain, lo.mean, un.mean + 0.05 * np.nanmax(lo.mean)
                           * (1 - strain / 1.5)) for lo, un in members["free"]]
    assert run(away, 1.5)[-1][0] is False
    away["free"] = [_cycle(strain, lo.mean, np.full(151, np.nan)) for lo, _ in members["free"]]
    results = run(away, 1.5)
    assert results[-1][0] is None
    assert results[8][0] is None  # (nor a loop: free's considerable hysteresis)
    # one seed whose initial slopes differ by 20 %: within the 15 % tolerance of one seed,
    # not a verdict either way
    one = {s: ms[:1] for s, ms in members.items()}
    one["cov-aligned"] = [_cycle(strain, 1.25 * ms.mean, 1.25 * ms.mean)
                          for ms in (members["cov-aligned"][0][0],)]
    results = run(one, 1.5)
    assert results[0][0] is None and "within the margins" in results[0][1], results[0]
    # one seed with loops of 1.05 % of the loading work, free's and unmag's: within the
    # 15 % tolerance of the 1 % rule, so neither "considerable" nor "no considerable"

    def looped(loading, share):  # an unloading branch enclosing `share` of the work
        bump = np.sin(np.pi * strain / 1.5)
        return _cycle(strain, loading, loading - share * np.trapz(loading, strain)
                      / np.trapz(bump, strain) * bump)

    close = {**one, "free": [looped(members["free"][0][0].mean, 0.0105)],
             "unmag": [looped(members["unmag"][0][0].mean, 0.0105)]}
    results = run(close, 1.5)
    assert results[8][0] is None and results[9][0] is None, results[8:10]
    # "becomes relatively constant": unmag's slope 400 over 60–100 %, 150 beyond (45 % from
    # their mean) FAILs (on the 60 % protocol it is a SKIP, above)
    def bent(after):
        F = np.where(strain < 0.5, 900 * np.minimum(strain, 0.1) + 500 * np.clip(
            strain - 0.1, 0, 0.4), 290 + after * (strain - 0.5))
        return [_cycle(strain, *(2 * [np.where(strain < 1.0, F, 290 + after * 0.5 + 150
                                               * (strain - 1.0))]))] * 4
    assert run({**members, "unmag": bent(400)}, 1.5)[14][0] is False
    assert run({**members, "unmag": bent(180)}, 1.5)[14][0] is True


def test_fig03_cycle_checks_and_the_branches_of_a_later_cycle(monkeypatch):
    """Loops 2 and 3 coinciding PASS, apart FAIL, one cycle SKIP; cycle 2 starts where 1 ended.

    The mean force difference of loops 2 and 3 against the seeds' spread σ of the first
    loading (PASS within σ, FAIL beyond 2σ, SKIP between), with one seed against 2 % of
    the peak; a third cycle still unloading is a SKIP.
    """
    import importlib
    from types import SimpleNamespace

    from ferrofem.ensemble import branches

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module("fig03_stress_strain")
    results = []
    demo = SimpleNamespace(check=lambda st, passed, detail: results.append(passed),
                           say=lambda text: None)
    strain = np.linspace(0.0, 0.6, 31)
    first = _cycle(strain, 100 * strain + 5, 100 * strain - 5)
    steady = _cycle(strain, 100 * strain + 1, 100 * strain - 1)
    moved = _cycle(strain, 100 * strain + 4, 100 * strain - 1)  # 4 F0 > 2 % of 64 F0
    module.cycle_checks(demo, {"free": [first, steady, steady], "unmag": [first, steady, moved],
                               "cov-aligned": [first]})
    assert results == [True, False, None]
    # `moved` differs by 3 F0 on loading, 0 on unloading: a mean difference of 1.5 F0
    for sigma, verdict in ((2.0, True), (1.0, None), (0.5, False)):
        results.clear()
        module.cycle_checks(demo, {"unmag": [first, steady, moved]}, {"unmag": sigma})
        assert results == [verdict], sigma
    results.clear()
    under_way = _cycle(strain, 100 * strain + 1, np.where(strain > 0.3, 100 * strain - 1,
                                                         np.nan))
    module.cycle_checks(demo, {"free": [first, steady, under_way]}, {"free": 2.0})
    assert results == [None]
    rows = [{"cycle": c, "phase": p, "strain": e, "force": f} for c, p, e, f in (
        (1, "equilibrate", 0.0, 0.0), (1, "load", 0.1, 1.0), (1, "unload", 0.0, -0.5),
        (2, "load", 0.1, 0.8), (2, "unload", 0.0, -0.4))]
    el, yl, eu, yu, complete = branches(rows, cycle=2)
    assert list(el) == [0.0, 0.1] and list(yl) == [-0.5, 0.8]
    assert list(eu) == [0.0, 0.1] and list(yu) == [-0.4, 0.8] and complete


def _recorded(passed, detail):
    """The verdict as `Demo.check` records it: True, False, or None (SKIP).

    A check whose detail shows a nan (members not computed) is a SKIP whatever it passed.
    """
    from types import SimpleNamespace

    from figures_common import Demo

    stub = SimpleNamespace(checks=[], say=lambda text: None)
    Demo.check(stub, "statement", passed, detail)
    return {"PASS": True, "FAIL": False, "SKIP": None}[stub.checks[0]["result"]]


def _module_checks(monkeypatch, name, recorded=False):
    """Demo `name`'s `checks(demo, *args)` with a recorder: run(*args) -> [passed, ...].

    With `recorded`, each verdict as `Demo.check` records it (`_recorded`).
    """
    import importlib
    from types import SimpleNamespace

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module(name)

    def run(*args):
        results = []

        def check(statement, passed, detail):
            results.append(_recorded(passed, detail) if recorded else passed)

        module.checks(SimpleNamespace(check=check, say=lambda text: None), *args)
        return results

    return run


def test_fig04_checks_follow_the_caption(monkeypatch):
    """About half flipped, significant rotations, unmag alike: PASS, FAIL, and SKIP at 60 %.

    "About half flipped" (at 35 %) is a SKIP on a protocol that ends before 35 %, without a
    free state, and where the seeds' interval straddles a bound of 30–70 %.
    """
    run = _module_checks(monkeypatch, "fig04_snapshots_stretched")

    def state(flipped, angle, seed, detached=None):
        m = np.tile([1.0, 0.0, 0.0], (10, 1))
        m[:flipped] = [0.1, 1.0, 0.0]
        rot = np.tile([0.0, 0.0, angle * (1 + 0.01 * seed)], (10, 1))
        # a chain along x 2 R apart; the first `detached` particles (an even number) in
        # pairs side by side across it, far from the chain
        k = flipped - flipped % 2 if detached is None else detached
        x = np.column_stack([2.0 * np.arange(10), np.zeros(10), np.zeros(10)])
        for i in range(k):
            x[i] = [100.0 + 10 * (i // 2), 2.0 * (i % 2), 0.0]
        return {"moments": m, "rot": rot, "centers": x, "U": np.zeros_like(x)}

    good = {"free": [state(5, 0.1, k) for k in range(3)],
            "cov-aligned": [state(0, 0.5, k) for k in range(3)],
            "cov-alternating": [state(0, 0.5, k) for k in range(3)],
            "unmag": [state(0, 0.6, k) for k in range(3)]}
    assert run(good, 1.5)[:5] == [True, True, True, True, True]  # (4 of 10 detached)
    bad = {"free": [state(9, 0.1, k) for k in range(3)],
           "cov-aligned": [state(0, 0.05, k) for k in range(3)],
           "cov-alternating": [state(0, 0.05, k) for k in range(3)],
           "unmag": [state(0, 0.6, k) for k in range(3)]}
    assert run(bad, 1.5)[:5] == [False, False, False, False, False]  # (8 of 10 detached)
    assert run(good, 0.6) == [True, True, None, None, None, None]
    assert run(good, 0.3)[:2] == [None, None]
    assert run({**good, "free": []}, 1.5)[:2] == [None, None]
    straddling = [state(2 + k, 0.1, k) for k in range(3)]  # 20, 30, 40 %: 30 % ± 25 %
    assert run({**good, "free": straddling}, 1.5)[0] is None
    # the moments flipped but the particles still in their chain: not detached
    attached = [state(5, 0.1, k, detached=0) for k in range(3)]
    assert run({**good, "free": attached}, 1.5)[:2] == [True, False]


def test_fig04_rotations_not_magnetic_against_the_unmagnetised_ones(monkeypatch):
    """The dipole energy the cov rotations gain, against the unmagnetised sample's rotations.

    Six moments in a row along x, unstretched side by side (along y, the costly order),
    turned about z towards the head-to-tail minimum. Turned fully (90°), they gain 3 |E|
    and all of the way to the minimum. The unmagnetised sample not rotating: the gain is
    the cov rotations' own, far above 0.1 |E| (FAIL); the unmagnetised sample rotating the
    same way: the stiffness explains it all (PASS); a slight turn (2°) of cov alone: PASS; a
    turn whose gain lies within the margins of 0.1: SKIP.
    """
    import importlib

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module("fig04_snapshots_stretched")
    run = _module_checks(monkeypatch, "fig04_snapshots_stretched")
    x = np.column_stack([2.5 * np.arange(6), np.zeros(6), np.zeros(6)])

    def state(deg):
        a = np.radians(deg)  # turned by a about -z: from +y towards +x
        return {"centers": x, "U": np.zeros_like(x),
                "moments": 10.0 * np.tile([np.sin(a), np.cos(a), 0.0], (6, 1)),
                "rot": np.tile([0.0, 0.0, -a], (6, 1))}

    full = module.magnetic_gains(state(0.0), state(90.0), state(0.0), state(0.0))
    assert full["own"] == pytest.approx(3.0, rel=1e-9) and full["matrix"] == 0.0
    assert full["share"] == pytest.approx(1.0, abs=1e-6)
    same = module.magnetic_gains(state(0.0), state(90.0), state(0.0), state(90.0))
    assert same["matrix"] == pytest.approx(3.0, rel=1e-9)
    states = {s: [state(30.0)] for s in ("free", "cov-aligned", "cov-alternating", "unmag")}

    def verdict(cov_deg, unmag_deg, top=1.5):
        g = [module.magnetic_gains(state(0.0), state(cov_deg), state(0.0), state(unmag_deg))
             for _ in range(3)]
        for k, gk in enumerate(g):  # three seeds, slightly apart
            gk["own"] += 0.002 * k
        return run(states, top, {"cov-aligned": g, "cov-alternating": g})[-1]

    assert verdict(90.0, 0.0) is False
    assert verdict(90.0, 90.0) is True
    assert verdict(2.0, 0.0) is True
    tenth = next(d for d in np.arange(1.0, 30.0, 0.05)
                 if module.magnetic_gains(state(0.0), state(d), state(0.0),
                                          state(0.0))["own"] > 0.1)
    assert verdict(tenth, 0.0) is None  # the seeds' spread straddles 0.1
    assert verdict(90.0, 0.0, top=0.6) is None  # the protocol ends before 100 %
    assert run(states, 1.5)[-1] is None  # not measured


def test_fig10_plateau_confined_to_a_smaller_strain_interval(monkeypatch):
    """Fig. 10 (12): the plateau's width at the fields between 0 and 3 B0 below zero field's.

    Curves to 150 %, flat from 10 % to `end`, then 400 F0 per unit strain to 80 % and 100
    (the late gel) beyond. Zero field flat to 50 % (width 0.4): at 1 and 2 B0 flat to 30
    and 20 % PASS; at 1 B0 wider (flat to 70 %) FAILs, as wide or slightly narrower (inside
    the one-seed margins) is a SKIP, and so is a field not computed; a protocol that ends
    at 60 % cannot tell.
    """
    run = _field_checks(monkeypatch, "fig10_free_By")
    strain = np.linspace(0.0, 1.5, 151)

    def force(end):
        knots = [0.0, 0.1, end, 0.8, 1.5]
        slopes = [1000.0, 0.0, 400.0, 100.0]
        F = np.zeros_like(strain)
        for (a, b), k in zip(zip(knots[:-1], knots[1:], strict=True), slopes, strict=True):
            F += k * (np.clip(strain, a, b) - a)
        return _cycle(strain, F, F)

    fields = (0.0, 1.0, 2.0, 3.0)
    table = {(0.0, "force"): force(0.5), (1.0, "force"): force(0.3),
             (2.0, "force"): force(0.2), (3.0, "force"): _cycle(strain, 300 * strain,
                                                                300 * strain)}
    result = run(table, fields)[11]
    assert result == (True, "width at 0: 0.400, 1: 0.200, 2: 0.100; spans 0 B0: 10–50 %, "
                            "1 B0: 10–30 %, 2 B0: 10–20 %"), result
    table[(1.0, "force")] = force(0.7)
    assert run(table, fields)[11][0] is False
    for end in (0.5, 0.45):
        table[(1.0, "force")] = force(end)
        assert run(table, fields)[11][0] is None, end
    del table[(1.0, "force")]
    assert run(table, fields)[11][0] is None
    short = {k: _cycle(strain[:61], v[0].mean[:61], v[1].mean[:61])
             for k, v in table.items()}
    assert run(short, fields)[11][0] is None


def test_fig05_checks_follow_the_paper(monkeypatch):
    """Fig. 5: axis preferred at 0, joint minimum near 35 %, both rising again, r > 0.5.

    The minimum almost vanishes too. Each check PASSes, FAILs, and is a SKIP where the data
    cannot decide.
    """
    run = _module_checks(monkeypatch, "fig05_order_free")
    strain = np.linspace(0.0, 1.5, 151)
    along = {"S_m_tilde": [0.8, 0.82, 0.79], "S_r_tilde": [0.6, 0.65, 0.62]}

    def dip(at, depth, end, seed=0, late=0.1):  # `late` taken off over 140–150 %
        v = np.where(strain < at, 0.9 - (0.9 - depth) * strain / at,
                     depth + (end - depth) * (strain - at) / (1.5 - at))
        return v + 0.005 * seed - late * np.clip((strain - 1.4) / 0.1, 0, 1)

    def plateau(a, b, n):  # steep to a, flat to b, 400 to 80 %, the late gel's 100 beyond
        knots, slopes = [0.0, a, b, 0.8, 1.5], [1000.0, 0.0, 400.0, 100.0]
        F = sum(k * (np.clip(strain, lo, hi) - lo)
                for (lo, hi), k in zip(zip(knots[:-1], knots[1:], strict=True), slopes,
                                       strict=True))
        return [_cycle(strain[:n], F[:n] + seed, F[:n] + seed) for seed in range(3)]

    def case(at, depth, end, top=1.5, at_r=None, end_r=None, starts=along, late=0.1,
             loop=0.06, unloaded=True, flat=(0.1, 0.5)):
        # `loop`: the unloading branch lies up to this far below the loading one (each
        # seed's, or one for all); `flat`: the force's plateau (None: no force curves)
        n = int(round(top / 0.01)) + 1
        bump = np.sin(np.pi * strain[:n] / top)  # mean 2/π
        loops = np.broadcast_to(loop, (3,))

        def members(a, e):
            los = [dip(a, depth, e, k, late)[:n] for k in range(3)]
            return [_cycle(strain[:n], lo, lo - w * bump if unloaded else np.nan * lo)
                    for lo, w in zip(los, loops, strict=True)]

        m = {"S_m_tilde": members(at, end),
             "S_r_tilde": members(at if at_r is None else at_r, end if end_r is None else end_r)}
        table = {c: m[c][0] for c in m}
        if flat is not None:
            m["force"] = plateau(*flat, n)
        return run(table, m, top, starts)

    assert case(0.35, 0.05, 0.6) == [True] * 9
    # the order's minima at 35 % and the plateau over 10–25 % (or 45–75 %): more than a 5 %
    # window apart, FAIL; minima at 33 % and the plateau over 10–30 %, within a window of
    # it: SKIP; soft only beyond 50 % (not the plateau the paper means): SKIP; no force
    # curves, or none to 150 %: SKIP
    assert case(0.35, 0.05, 0.6, flat=(0.1, 0.25))[8] is False
    assert case(0.35, 0.05, 0.6, flat=(0.45, 0.75))[8] is False
    assert case(0.33, 0.05, 0.6, flat=(0.1, 0.3))[8] is None
    assert case(0.35, 0.05, 0.6, flat=(0.55, 0.75))[8] is None
    assert case(0.35, 0.05, 0.6, flat=(0.1, 0.1))[8] is False  # no plateau at all
    assert case(0.35, 0.05, 0.6, flat=None)[8] is None
    assert case(0.35, 0.05, 0.6, top=1.2)[8] is None
    # (no rise, no late fall: "increase again" and "decrease slightly" FAIL)
    assert case(0.8, 0.4, 0.41, late=0.0)[:7] == [True, False, True, False, False, False,
                                                   True]
    assert case(0.35, 0.05, 0.6, top=0.5)[:7] == [True, None, None, None, None, None, True]
    assert case(0.35, 0.05, 0.6, top=0.2)[:7] == [True] + [None] * 6  # r needs 30 %
    # S̃_r's minimum 0.3 strain away and S̃_r not rising again: "together", "increase
    # again" and (so) the correlation FAIL
    assert case(0.35, 0.05, 0.6, at_r=0.65, end_r=0.06, late=0.0)[:7] == [
        True, True, False, True, False, False, False]
    # the hysteresis in the order parameters: a loop 0.038 apart on average PASSes, a
    # reversible one (0.006 apart) FAILs; one still unloading, or seeds straddling 0.02,
    # cannot tell
    assert case(0.35, 0.05, 0.6, loop=0.01)[7] is False
    assert case(0.35, 0.05, 0.6, unloaded=False)[7] is None
    assert case(0.35, 0.05, 0.6, loop=(0.0, 0.04, 0.08))[7] is None  # 0.025 ± 0.05
    # "at the highest strains, both … again decrease slightly" (by 0.052 over 140–150 % in
    # the case above): not at all, or by less than an order parameter's resolution (0.01:
    # 0.055 taken off a rise of 0.048), FAILs
    assert case(0.35, 0.05, 0.6, late=0.0)[5] is False
    assert case(0.35, 0.05, 0.6, late=0.055)[5] is False
    # a fall of most of the rise (0.5 off 0.55) is no "slight" decrease: FAIL
    assert case(0.35, 0.05, 0.6, late=0.5)[5] is False
    # the unstretched moments across x (Q̃_∥∥ < 0, while S̃ would still be high): FAIL
    across = {"S_m_tilde": [-0.7, -0.75, -0.72], "S_r_tilde": along["S_r_tilde"]}
    assert case(0.35, 0.05, 0.6, starts=across)[0] is False
    # no preference either way within the seeds' spread, or no saved state: SKIP
    unclear = {"S_m_tilde": [0.3, -0.3, 0.05], "S_r_tilde": along["S_r_tilde"]}
    assert case(0.35, 0.05, 0.6, starts=unclear)[0] is None
    assert case(0.35, 0.05, 0.6, starts=None)[0] is None


def test_fig06_switch_strain_is_the_first_state_with_neighbours_across(monkeypatch):
    """Q_∥∥ of the neighbour vectors read from the saved states: the first strain below 0.

    Pairs 2 R apart along x up to 20 %, then along y (from 25 %): the switch at 25 %; a
    missing state is passed over; never across: +inf; no state at all: NaN.
    """
    import importlib

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module("fig06_order_all")
    pairs = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 9.0, 0.0], [2.0, 9.0, 0.0]])
    across = pairs[:, [1, 0, 2]]

    def demo(turns_at, saved=lambda e: True):
        def state(system, strain, seed):
            if not saved(strain):
                return None
            x = across if strain >= turns_at - 1e-9 else pairs
            return {"centers": x, "U": np.zeros_like(x), "strain": strain}
        from types import SimpleNamespace
        return SimpleNamespace(state=state)

    assert module.switch_strain(demo(0.25), "free", 1, 1.5) == pytest.approx(0.25)
    assert module.switch_strain(demo(0.25, lambda e: abs(e - 0.25) > 1e-9), "free", 1,
                                1.5) == pytest.approx(0.3)
    assert module.switch_strain(demo(2.0), "free", 1, 1.5) == np.inf
    assert np.isnan(module.switch_strain(demo(0.25, lambda e: False), "free", 1, 1.5))
    # a run whose states end at 20 % without a switch cannot tell: NaN, not "beyond 150 %"
    assert np.isnan(module.switch_strain(demo(2.0, lambda e: e <= 0.2 + 1e-9), "free", 1,
                                         1.5))


def test_fig06_checks_follow_the_paper(monkeypatch):
    """Fig. 6: the onsets of the decline (≈ 35 % unmag, ≈ 50 % cov), free's recovery.

    Each statement PASSes on curves shaped as the paper says and FAILs against them. It is
    a SKIP on a protocol too short for it (the onsets need their band's end, free's lowest
    S_m and S_r's minimum 30 %, free's recovery 60 %), where unmag's S_r minimum lies at
    the end of the strains (not reached), and without the members it needs (as `Demo.check`
    records it: a nan in the detail is a SKIP).
    """
    run = _module_checks(monkeypatch, "fig06_order_all")
    strain = np.linspace(0.0, 1.5, 151)

    def decline(start, at, seed=0):
        return start - 0.5 * np.maximum(strain - at, 0.0) + 0.002 * seed

    # falls to 0.1 at 40 %, recovers to 0.35 by 90 % and stays there
    free = np.where(strain < 0.4, 0.9 - 2 * strain,
                    np.minimum(0.1 + 0.5 * (strain - 0.4), 0.35))

    def tables(unmag_at, s_m=(), s_r_at=()):
        """The averaged table and S_m's members; `s_m`, `s_r_at`: changes per system."""
        s_m = {"unmag": decline(1.0, unmag_at), "cov-aligned": decline(0.98, 0.45),
               "cov-alternating": decline(0.88, 0.45), "free": free, **dict(s_m)}
        s_r_at = {"unmag": 0.1, "cov-aligned": 0.35, "cov-alternating": 0.35, "free": 0.35,
                  **dict(s_r_at)}
        table, members = {}, {}
        for s, v in s_m.items():
            table[(s, "S_m")] = _cycle(strain, v, v)
            members[(s, "S_m")] = [_cycle(strain, v + 0.002 * k, v + 0.002 * k)
                                   for k in range(3)]
            sr = 0.3 + (strain - s_r_at[s]) ** 2
            table[(s, "S_r")] = _cycle(strain, sr, sr)
        return table, members

    results = run(*tables(0.3), 1.5)
    assert results[:11] == [True] * 11 and results[11] is None, results  # no states: SKIP
    # (d) "the minimum, where nearest-neighbor directions predominantly switch": the seeds'
    # switch of Q_∥∥'s sign within 0.1 strain of the averaged S_r's minimum (10 % unmag,
    # 35 % the others); a system whose neighbours switch later, or never, FAILs
    near = {"unmag": [0.1, 0.1, 0.11], "cov-aligned": [0.35, 0.34, 0.35],
            "cov-alternating": [0.35] * 3, "free": [0.35, 0.35, 0.36]}
    assert run(*tables(0.3), 1.5, near)[:14] == [True] * 14
    assert run(*tables(0.3), 1.5, near)[14] is None  # (g) without force curves
    assert run(*tables(0.3), 1.5, {**near, "cov-aligned": [0.6, 0.65, 0.6]})[11] is False
    assert run(*tables(0.3), 1.5, {**near, "unmag": [np.inf] * 3})[11] is False
    assert run(*tables(0.3), 1.5, {**near, "free": [0.3, 0.45, 0.2]})[11] is None  # spread
    # a system without states: no verdict for it, while another system's FAIL stands
    results = run(*tables(0.3), 1.5, {**near, "free": [np.nan] * 3})
    assert results[11] is None
    assert run(*tables(0.3), 1.5, {**near, "free": [], "unmag": [0.6] * 3})[11] is False
    results = run(*tables(0.6), 1.5)  # unmag declines late: after cov
    assert results[4] is False and results[7] is False and results.count(False) == 2, results
    results = run(*tables(0.3), 0.5)  # the cov onsets need 60 %, free's recovery too
    assert results[5:7] == [None, None] and results[4] is True, results
    assert results[9] is None and results[8] is True, results
    results = run(*tables(0.3), 0.4)  # unmag's onset needs 45 %
    assert results[4] is None, results
    results = run(*tables(0.3), 0.2)  # free's lowest S_m and S_r's minimum need 30 %
    assert results[8] is None and results[10] is None, results
    # cov⇉ not declining at all up to 60 %: its onset lies beyond, outside ≈ 50 %, and after
    # unmag's (a member that has not declined counts, it is not "no data")
    table, members = tables(0.3)
    short = np.linspace(0.0, 0.6, 61)
    flat = [_cycle(short, 0.98 + 0 * short, 0.98 + 0 * short)] * 3
    members[("cov-aligned", "S_m")] = flat
    results = run(table, members, 0.6)
    assert results[5] is False and results[7] is True, results
    # (a) against the paper: unmag or cov⇉ starting below 0.9; cov⇆ falling 0.1 below its
    # start by 30 % (so its onset is early, before unmag's, too); cov⇆ above cov⇉
    results = run(*tables(0.3, s_m={"unmag": decline(0.85, 0.3)}), 1.5)
    assert results[:11] == [False] + [True] * 10, results
    results = run(*tables(0.3, s_m={"cov-aligned": decline(0.89, 0.45)}), 1.5)
    assert results[:11] == [True, False] + [True] * 9, results
    results = run(*tables(0.3, s_m={"cov-alternating": decline(0.88, 0.05)}), 1.5)
    assert results[:11] == [True, True, False, True, True, True, False, False, True,
                            True, True], results
    results = run(*tables(0.3, s_m={"cov-alternating": decline(0.99, 0.45)}), 1.5)
    assert results[:11] == [True] * 3 + [False] + [True] * 7, results
    # (b) cov⇆ declining from 80 % (below cov⇉ still): outside ≈ 50 %, later than unmag
    results = run(*tables(0.3, s_m={"cov-alternating": decline(0.7, 0.7)}), 1.5)
    assert results[:11] == [True] * 6 + [False] + [True] * 4, results
    # (c) free's S_m not the lowest (its minimum 0.5); free's S_m not recovering
    dip = np.where(strain < 0.4, 0.9 - strain, 0.5 + 0.2 * (strain - 0.4))
    results = run(*tables(0.3, s_m={"free": dip}), 1.5)
    assert results[:11] == [True] * 8 + [False] + [True] * 2, results
    results = run(*tables(0.3, s_m={"free": 0.9 - 0.5 * strain}), 1.5)
    assert results[:11] == [True] * 9 + [False, True], results
    # (d) unmag's S_r minimum later than the others'; or at the end (not reached): SKIP
    results = run(*tables(0.3, s_r_at={"unmag": 0.5}), 1.5)
    assert results[:11] == [True] * 10 + [False], results
    results = run(*tables(0.3, s_r_at={"unmag": 2.0}), 1.5)
    assert results[:11] == [True] * 10 + [None], results
    # (e) unmag's S_m decaying fast and then levelling off (exponentially, over 0.05
    # strain) is no linear decay: FAIL; with too little strain after the onsets: SKIP
    levelling = 1.0 - 0.5 * (1.0 - np.exp(-np.maximum(strain - 0.3, 0.0) / 0.05))
    assert run(*tables(0.3, s_m={"unmag": levelling}), 1.5)[12] is False
    # cov⇆'s S_m falling 0.06 and recovering after it: its fitted line rises, no decay
    dip = 0.88 - 0.06 * np.exp(-((strain - 0.55) / 0.1) ** 2) + 0.2 * np.maximum(strain - 0.7, 0)
    assert run(*tables(0.3, s_m={"cov-alternating": dip}), 1.5)[12] is False
    assert run(*tables(0.3), 0.5)[12] is None
    # (f) free recovering to 0.8 of 0.9 (not low), or still rising by 0.25 over 100–150 %
    # (not constant): FAIL; a protocol that ends before 150 %: SKIP
    high = np.where(strain < 0.4, 0.9 - 2 * strain, np.minimum(0.1 + 2 * (strain - 0.4), 0.8))
    assert run(*tables(0.3, s_m={"free": high}), 1.5)[13] is False
    # low (0.25–0.4 of 0.9) but rising by 0.15 over 100–150 %: FAILs "constant" alone
    rising = np.where(strain < 0.4, 0.9 - 2 * strain,
                      np.minimum(0.1 + 0.5 * (strain - 0.4), 0.25 + 0.3 * (strain - 1.0)))
    assert run(*tables(0.3, s_m={"free": rising}), 1.5)[13] is False
    assert run(*tables(0.3), 1.2)[13] is None
    # a system's members not computed: its own statements and those that compare it with
    # others ("later", "free lowest", cov⇆ below cov⇉) are SKIPs
    recorded = _module_checks(monkeypatch, "fig06_order_all", recorded=True)
    none = np.full(151, np.nan)
    with warnings.catch_warnings():  # (the minimum of no data: NaN, as the checks expect)
        warnings.filterwarnings("ignore", "All-NaN slice", RuntimeWarning)
        results = recorded(*tables(0.3, s_m={"unmag": none}), 1.5)
        assert results[:11] == [None, True, True, True, None, True, True, None, None,
                                True, True], results
        results = recorded(*tables(0.3, s_m={"cov-alternating": none}), 1.5)
        assert results[:11] == [True, True, None, None, True, True, None, None, None,
                                True, True], results
        results = recorded(*tables(0.3, s_m={"cov-aligned": none}), 1.5)
        assert results[:11] == [True, None, True, None, True, None, True, None, None,
                                True, True], results


def _fig06_plateau_verdict(monkeypatch):
    """Fig. 6's (g) and (h) on three seeds whose forces are flat from 10 % to 50 %.

    Returns ``verdict(s_r, flat, seeds, n, onset, index)``: S_r falling between the strains
    ``s_r[system]`` (shifted per seed by ``seeds``), the forces flat (True), straight
    (False) or soft only from 55 % ("late") per ``flat[system]``, the first ``n`` strains,
    S_m's onsets ``onset[system]`` per seed; the verdict of check ``index``.
    """
    run = _module_checks(monkeypatch, "fig06_order_all")
    strain = np.linspace(0.0, 1.5, 151)

    def force(flat=True):
        if not flat:
            return 300 * strain
        knots, slopes = [0.0, 0.1, 0.5, 0.8, 1.5], [1000.0, 0.0, 400.0, 100.0]
        if flat == "late":  # stiff to 55 %, flat to 80 %, then the late gel's 100
            knots, slopes = [0.0, 0.1, 0.55, 0.8, 1.5], [1000.0, 400.0, 0.0, 100.0]
        return sum(k * (np.clip(strain, a, b) - a)
                   for (a, b), k in zip(zip(knots[:-1], knots[1:], strict=True), slopes,
                                        strict=True))

    def fall(a, b):  # S_r from 1 to 0.2 between strains a and b
        return 1.0 - 0.8 * np.clip((strain - a) / (b - a), 0.0, 1.0)

    def verdict(s_r=(), flat=(), seeds=None, n=151, onset=None, index=14):
        s_r = {"free": (0.1, 0.3), "cov-aligned": (0.1, 0.3), "cov-alternating": (0.1, 0.3),
               "unmag": (0.0, 0.05), **dict(s_r)}
        onset = {"cov-aligned": (0.5,) * 3, "cov-alternating": (0.5,) * 3, **(onset or {})}
        members = {}
        for s, (a, b) in s_r.items():
            F = force(dict(flat).get(s, True))
            shifts = seeds or (0.0, 0.0, 0.0)
            members[(s, "S_r")] = [_cycle(strain[:n], *[fall(a + d, b + d)[:n]] * 2)
                                   for d in shifts]
            members[(s, "force")] = [_cycle(strain[:n], F[:n], F[:n])] * 3
            members[(s, "S_m")] = [  # 0.9, falling from its onset (0.06 below by 0.01 on)
                _cycle(strain[:n], *[0.9 - 6 * np.maximum(strain[:n] - at + 0.01, 0)] * 2)
                for at in onset.get(s, (np.inf,) * 3)]
        table = {k: v[0] for k, v in members.items()}
        return run(table, members, strain[n - 1])[index]

    return verdict


def test_fig06_s_r_changes_on_the_plateau(monkeypatch):
    """Fig. 6 (g): S_r's half-way fall inside the plateau's span in free, cov⇉ and cov⇆.

    Three seeds each: forces flat from 10 % to 50 %; S_r falling from 1 to 0.2 between 10 %
    and 30 %, its half-way point at 20 %: PASS. A cov⇆ whose S_r falls at 60–80 %, after
    its plateau: FAIL; a cov⇉ without a plateau (a straight curve): FAIL; one seed's fall
    within a 5 % window before the plateau's start: SKIP, more than a window before it:
    FAIL; a cov⇆ soft only beyond 55 %: SKIP; no force curves to 150 %: SKIP.
    """
    verdict = _fig06_plateau_verdict(monkeypatch)
    assert verdict() is True
    assert verdict(s_r={"cov-alternating": (0.6, 0.8)}) is False
    assert verdict(flat={"cov-aligned": False}) is False
    assert verdict(seeds=(-0.14, 0.0, 0.0)) is None  # one seed's half-way fall at 9 %
    assert verdict(seeds=(-0.25, 0.0, 0.0)) is False  # at 3 %, before the plateau
    # cov⇆ soft only from 55 % on (its plateau not where the paper's lies): SKIP
    assert verdict(flat={"cov-alternating": "late"}) is None
    assert verdict(n=121) is None


def test_fig06_decline_starts_at_the_plateau_end(monkeypatch):
    """Fig. 6 (h): cov⇉'s and cov⇆'s S_m onset within 0.1 strain of their plateau's end.

    The forces of (g)'s test, flat from 10 % to 50 %: onsets at 50 % PASS, at 45 and 58 %
    too; one seed's at 33 % FAILs (0.17 before it), one at 63 % (within a 5 % window of
    the tolerance) is undecided, S_m not falling up to 150 % (onset +inf) FAILs; cov⇆ soft
    only beyond 55 % or force curves short of 150 %: SKIP.
    """
    verdict = _fig06_plateau_verdict(monkeypatch)
    assert verdict(index=15) is True
    assert verdict(onset={"cov-aligned": (0.45, 0.5, 0.58)}, index=15) is True
    assert verdict(onset={"cov-aligned": (0.33, 0.5, 0.5)}, index=15) is False
    assert verdict(onset={"cov-alternating": (0.5, 0.63, 0.5)}, index=15) is None
    assert verdict(onset={"cov-alternating": (np.inf,) * 3}, index=15) is False
    assert verdict(flat={"cov-alternating": "late"}, index=15) is None
    assert verdict(n=121, index=15) is None


def test_fig12_order_changes_need_more_than_the_resolution(monkeypatch):
    """A change smaller than 0.01 (`ORDER_RESOLUTION`) is no verdict either way.

    Of S_m over the first 10 %, and of S_r beyond zero field's minimum (the minimum itself
    earlier under the field: only the height undecided).
    """
    run = _field_checks(monkeypatch, "fig12_cov_alternating_By")
    strain = np.linspace(0.0, 0.6, 61)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (10.0, "force"): _branch(strain, 500 * strain),
             (10.0, "S_m"): _branch(strain, 0.5018 + 0.007 * strain),
             (0.0, "S_r"): _branch(strain, 0.2 + (strain - 0.33) ** 2),
             (10.0, "S_r"): _branch(strain, 0.197 + (strain - 0.06) ** 2 * 0.05)}
    results = run(table, (0.0, 10.0))
    assert results[1][0] is None and results[1][1] == "S_m 0.5018 -> 0.5025 at 10 %"
    table[(10.0, "S_m")] = _branch(strain, 0.507 - 0.2 * strain)  # falls by 0.02
    assert run(table, (0.0, 10.0))[1][0] is False
    # minimum at 31 % against 33 %; from 33 % on higher by 0.006 on average
    table[(10.0, "S_r")] = _branch(strain, 0.2 + (strain - 0.31) ** 2)
    results = run(table, (0.0, 10.0))
    assert results[2] == (None, "minimum at 31 % against 33 %; mean S_r from 33 % on "
                          "0.231 against 0.225"), results[2]


def test_fig12_plateau_kept_fails_and_missing_data_skips(monkeypatch):
    """Fig. 12: the plateau kept at the largest field FAILs "removed"; no data is a SKIP.

    "Removed" is a SKIP where the largest field's slope ratio lies within the one-seed
    margin (15 %) of 1/3; "S_m grows" where S_m at the largest field ends before 10 %; the
    S_r minimum where the largest field has no S_r.
    """
    run = _field_checks(monkeypatch, "fig12_cov_alternating_By")
    strain = np.linspace(0.0, 0.6, 61)
    nan = np.full(61, np.nan)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (10.0, "force"): _branch(strain, _plateau(strain)),
             (10.0, "S_m"): _branch(strain, 0.3 + strain),
             (0.0, "S_r"): _branch(strain, 0.2 + (strain - 0.33) ** 2),
             (10.0, "S_r"): _branch(strain, 0.3 + (strain - 0.06) ** 2)}
    fields = (0.0, 10.0)
    assert [r[0] for r in run(table, fields)][:3] == [False, True, True]
    near = np.where(strain < 0.1, 1000 * strain, 100 + 350 * (strain - 0.1))  # ratio 0.35
    table[(10.0, "force")] = _branch(strain, near)
    assert run(table, fields)[0][0] is None
    table[(10.0, "S_m")] = _branch(strain, np.where(strain <= 0.05, 0.3 + strain, np.nan))
    table[(10.0, "S_r")] = _branch(strain, nan)
    results = run(table, fields)
    assert results[1:3] == [(None, "10 % not reached"), (None, "no data")], results


def test_fig12_s_m_monotone_at_the_strong_fields(monkeypatch):
    """Fig. 12c: at 8 and 10 B0 S_m never falls more than 0.01 below its running maximum.

    PASS with both fields rising; FAIL where one dips by 0.05 on the way; SKIP with 8 B0 not
    computed (the statement is about both).
    """
    run = _field_checks(monkeypatch, "fig12_cov_alternating_By")
    strain = np.linspace(0.0, 1.5, 151)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (8.0, "S_m"): _branch(strain, 0.3 + 0.1 * strain),
             (10.0, "S_m"): _branch(strain, 0.27 + 0.14 * strain)}
    fields = (0.0, 8.0, 10.0)
    assert run(table, fields)[4][0] is True
    table[(8.0, "S_m")] = _branch(strain, 0.3 + 0.1 * strain
                                  - 0.05 * np.exp(-((strain - 0.5) / 0.1) ** 2))
    assert run(table, fields)[4][0] is False
    del table[(8.0, "S_m")]
    assert run(table, (0.0, 10.0))[4] == (None, "largest fall 10: 0.000 (8 B0 not computed)")


def test_fig12_two_polarities_unstretched(monkeypatch):
    """Panel b: n_y > 0 for all, half with n_x > 0 and half with n_x < 0; one polarity FAILs."""
    moments = {"m": np.array([[0.7, 0.7, 0.0], [-0.7, 0.7, 0.0]] * 8)}
    x = np.column_stack([2.0 * np.arange(16), np.zeros(16), np.zeros(16)])
    run = _field_checks(monkeypatch, "fig12_cov_alternating_By",
                        state=lambda system, strain, field: {
                            "moments": moments["m"], "centers": x, "U": 0 * x,
                            "rot": np.tile([0.0, 0.0, 0.8], (16, 1))})
    strain = np.linspace(0.0, 0.6, 61)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (10.0, "force"): _branch(strain, 500 * strain),
             (10.0, "S_m"): _branch(strain, 0.3 + strain),
             (0.0, "S_r"): _branch(strain, 0.2 + (strain - 0.33) ** 2),
             (10.0, "S_r"): _branch(strain, 0.3 + (strain - 0.06) ** 2)}
    assert run(table, (0.0, 10.0))[3] == (True, "n_y > 0: 100%, n_x > 0.1: 50%, "
                                                "n_x < −0.1: 50%")
    moments["m"] = np.array([[0.7, 0.7, 0.0]] * 16)  # one polarity only
    assert run(table, (0.0, 10.0))[3][0] is False


def test_fig12_particles_rotated_but_chains_along_the_axis(monkeypatch):
    """Panel b's text: rotated by > 10° on average, the neighbours still along x.

    Two chains along x (PASS); the same particles barely rotated (3°: FAIL); rotated but
    rearranged into chains across the axis, or with the chains turned by 34° (FAIL); 9.5°
    (within the one-seed margin of 10°): SKIP; no unstretched state: SKIP.
    """
    along = np.array([[2.0 * i, 6.0 * j, 0.0] for j in range(2) for i in range(8)])
    across = along[:, [1, 0, 2]]
    case = {"x": along, "deg": 40.0}

    def state(system, strain, field):
        if case["x"] is None:
            return None
        x = case["x"]
        return {"centers": x, "U": 0 * x, "moments": np.tile([0.7, 0.7, 0.0], (16, 1)),
                "rot": np.tile([0.0, 0.0, np.radians(case["deg"])], (16, 1))}

    run = _field_checks(monkeypatch, "fig12_cov_alternating_By", state=state)
    strain = np.linspace(0.0, 0.6, 61)
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (10.0, "force"): _branch(strain, 500 * strain),
             (10.0, "S_m"): _branch(strain, 0.3 + strain)}

    def verdict(**kw):
        case.update({"x": along, "deg": 40.0, **kw})
        return run(table, (0.0, 10.0))[-2][0]  # (check_chains_kept; the last compares cov⇉)

    assert verdict() is True
    assert verdict(deg=3.0) is False
    assert verdict(x=across) is False
    # the two chains turned as wholes by 34° about z: a clear axis, but off x: FAIL
    c, s_ = np.cos(np.radians(34.0)), np.sin(np.radians(34.0))
    assert verdict(x=along @ np.array([[c, s_, 0.0], [-s_, c, 0.0], [0.0, 0.0, 1.0]])) is False
    assert verdict(deg=9.5) is None
    assert verdict(x=None) is None


def test_fig09_checks_follow_the_paper(monkeypatch):
    """Fig. 9: 2 B0 barely changes, 4 B0 less pronounced, 6 B0 no plateau, S_r as stated.

    S_r's statements compare mean differences with the seeds' spread σ (at least 0.05).
    The zero field's plateau FAILs on a straight curve and is a SKIP on one that ends
    before 30 %; a statement about a field without members is a SKIP.
    """
    run = _field_checks(monkeypatch, "fig09_cov_alternating_Bx")
    strain = np.linspace(0.0, 1.5, 151)
    nan = np.full(151, np.nan)
    s_r = 1.0 - 0.4 * strain
    table = {(0.0, "force"): _branch(strain, _plateau(strain)),
             (2.0, "force"): _branch(strain, _plateau(strain) * 1.03),
             (4.0, "force"): _branch(strain, np.where(strain < 0.1, 600 * strain,
                                                      60 + 60 * (strain - 0.1))),
             (6.0, "force"): _branch(strain, 300 * strain),
             (0.0, "S_m"): _branch(strain, 0.9 - 0.2 * strain),
             (2.0, "S_m"): _branch(strain, 0.89 - 0.2 * strain),
             (0.0, "S_r"): _branch(strain, s_r), (2.0, "S_r"): _branch(strain, s_r - 0.02),
             (4.0, "S_r"): _branch(strain, s_r - 0.03), (6.0, "S_r"): _branch(strain, s_r - 0.2)}
    fields = (0.0, 2.0, 4.0, 6.0)
    assert [r[0] for r in run(table, fields)][:6] == [True] * 6
    table[(2.0, "force")] = _branch(strain, _plateau(strain) * 1.3)  # changes by 30 %
    table[(4.0, "force")] = table[(0.0, "force")]  # not less pronounced
    table[(6.0, "force")] = table[(0.0, "force")]  # the plateau remains
    table[(4.0, "S_r")] = _branch(strain, s_r - 0.2)
    table[(6.0, "S_r")] = table[(0.0, "S_r")]
    assert [r[0] for r in run(table, fields)][:6] == [True, False, False, False, False, False]
    table[(6.0, "S_r")] = _branch(strain, s_r - 0.07)  # a fall between σ and 2σ: undecided
    assert run(table, fields)[5][0] is None
    # the seeds' spread sets σ: with S_r's spread 0.11 at zero field, 4 B0's fall of 0.2 is
    # within 2σ (PASS), and 6 B0's 0.07 under σ (FAIL)
    from types import SimpleNamespace
    wide = SimpleNamespace(strain=strain, mean=s_r, std=np.full(151, 0.11))
    table[(0.0, "S_r")] = [wide]
    assert [r[0] for r in run(table, fields)][4:6] == [True, False]
    table[(0.0, "S_r")] = _branch(strain, s_r)
    for b in (2.0, 4.0):  # not computed: no verdict
        table[(b, "force")], table[(b, "S_r")] = _branch(strain, nan), _branch(strain, nan)
    table[(2.0, "S_m")] = _branch(strain, nan)
    assert [r[0] for r in run(table, fields)][1:3] == [None, None]
    for c in ("force", "S_r"):  # nor at 6 B0 (the tiny mode runs 0 and 2 only)
        table[(6.0, c)] = _branch(strain, nan)
    results = run(table, fields)
    assert [r[0] for r in results][3:6] == [None, None, None], results
    assert results[3][1] == "6 B0 not computed"
    table[(0.0, "force")] = _branch(strain, 300 * strain)  # no plateau at zero field
    assert run(table, fields)[0][0] is False
    ended = np.where(strain <= 0.2, _plateau(strain), np.nan)  # ends at 20 %: no ratio
    table[(0.0, "force")] = _branch(strain, ended)
    assert run(table, fields)[0][0] is None


def test_fig09_misaligned_particles_turned_towards_the_field(monkeypatch):
    """Fig. 9b: at 6 B0 and 30 % the particles anchored against the field turn strongly.

    Ten particles, four anchored against +x (a_x < 0). PASS where those turn by 60° about z
    (their moments towards +x) and the others by 5°; FAIL where all turn alike (the
    misaligned ones not more than three times the others); SKIP without the state.
    """
    from scipy.spatial.transform import Rotation

    states = {}
    run = _field_checks(monkeypatch, "fig09_cov_alternating_Bx",
                        state=lambda system, strain, field: states.get("st"))

    def state(turn_mis, turn_ok):
        a = np.tile([1.0, 0.0, 0.0], (10, 1))
        a[:4] = [-1.0, 0.0, 0.0]
        rot = np.zeros((10, 3))
        rot[:4, 2], rot[4:, 2] = np.radians(turn_mis), np.radians(turn_ok)
        m = np.array([Rotation.from_rotvec(r).apply(v) for r, v in zip(rot, a, strict=True)])
        return {"moments": m, "rot": rot}

    strain = np.linspace(0.0, 1.5, 151)
    table = {(0.0, "force"): _branch(strain, _plateau(strain))}
    fields = (0.0, 2.0, 4.0, 6.0)
    states["st"] = state(60.0, 5.0)  # a moment along −x turned by 60° about z: m_x −0.5
    result = run(table, fields)[-1]
    assert result[0] is True, result
    assert result[1].startswith("4 of 10 misaligned turned 60.0° on average, the others 5.0°")
    states["st"] = state(40.0, 20.0)  # all turn alike
    assert run(table, fields)[-1][0] is False
    states["st"] = None
    assert run(table, fields)[-1] == (None, "no state of 6 B0 at 30 %")


def test_fig02_free_checks_pass_fail_and_skip(monkeypatch):
    """Fig. 2 (free): a straight head-to-tail chain PASSes; a flipped or tilted moment FAILs.

    Two chains far apart (200 R: the other chain's field turns a moment by < 1e-4°) of
    opposite senses PASS "chains aligned oppositely occur", of one sense FAIL it; one chain
    alone is a SKIP there. Chains of two particles have no interior: "|n_x| > 0.9 inside
    the chains" is a SKIP. The local-field and head-to-tail checks always give a verdict.
    """
    import importlib

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module("fig02_snapshots_equilibrated")
    results = []

    from types import SimpleNamespace

    demo = SimpleNamespace(check=lambda st, passed, detail: results.append(passed))

    def state(moments, centers):
        c = np.asarray(centers, dtype=float)
        return {"centers": c, "U": np.zeros_like(c), "moments": np.asarray(moments, float)}

    chain = [[2.0 + 2.5 * k, 3.0, 3.0] for k in range(4)]
    module.free_checks(demo, state([[1.0, 0, 0]] * 4, chain))
    assert results == [True, True, True, None]
    results.clear()
    flipped = [[1.0, 0, 0], [-1.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]]
    module.free_checks(demo, state(flipped, chain))
    assert results[1:3] == [False, False]
    results.clear()
    tilted = [[1.0, 0, 0], [0.8, 0.6, 0], [1.0, 0, 0], [1.0, 0, 0]]
    module.free_checks(demo, state(tilted, chain))
    assert results[:2] == [False, False]
    results.clear()
    other = [[x, 203.0, 3.0] for x, _, _ in chain]
    module.free_checks(demo, state([[1.0, 0, 0]] * 4 + [[-1.0, 0, 0]] * 4, chain + other))
    assert results == [True, True, True, True]
    results.clear()
    module.free_checks(demo, state([[1.0, 0, 0]] * 8, chain + other))  # one sense only
    assert results == [True, True, True, False]
    results.clear()
    pairs = chain[:2] + other[:2]  # chain ends only
    module.free_checks(demo, state([[1.0, 0, 0]] * 2 + [[-1.0, 0, 0]] * 2, pairs))
    assert results == [None, True, True, True]
    results.clear()
    module.free_checks(demo, state([[1.0, 0, 0]], chain[:1]))  # alone: no local field
    assert results[1] is None
    # cov⇉: every moment along +x; one at 30° from it FAILs (n_x 0.866); zero moments SKIP
    results.clear()
    module.cov_checks(demo, state([[1.0, 0, 0]] * 4, chain))
    module.cov_checks(demo, state([[1.0, 0, 0]] * 3 + [[0.866, 0.5, 0]], chain))
    module.cov_checks(demo, state([[0.0, 0, 0]] * 4, chain))
    # one moment without a direction: the others still FAIL it, but cannot PASS it
    module.cov_checks(demo, state([[0.0, 0, 0], [0.5, 0.866, 0]] + [[1.0, 0, 0]] * 2, chain))
    module.cov_checks(demo, state([[0.0, 0, 0]] + [[1.0, 0, 0]] * 3, chain))
    assert results == [True, False, None, False, None]


def test_missing_states_fail_after_runs_and_skip_when_only_plotting():
    """`Demo.missing`: states not there FAIL once the members ran, SKIP with --plot-only."""
    from types import SimpleNamespace

    from figures_common import Demo

    for plot_only, verdict in ((False, "FAIL"), (True, "SKIP")):
        stub = SimpleNamespace(checks=[], say=lambda text: None,
                               args=SimpleNamespace(plot_only=plot_only))
        stub.check = lambda *a, stub=stub: Demo.check(stub, *a)
        Demo.missing(stub, "stretched states", ["free", "unmag"])
        assert [(c["result"], c["detail"]) for c in stub.checks] == [
            (verdict, "not computed: free, unmag")]


def test_the_checks_table_lists_every_check_once(monkeypatch, tmp_path):
    """`demos/checks_table.py`: one row per check, the counts in its header, `|` escaped."""
    import importlib
    import json

    monkeypatch.syspath_prepend(str(DEMOS))
    module = importlib.import_module("checks_table")
    checks = [{"statement": "a | b", "result": "PASS", "detail": "x"},
              {"statement": "c", "result": "SKIP", "detail": "no data"}]
    p = tmp_path / "fig99_x.checks.json"
    p.write_text(json.dumps({"figure": "fig99", "mode": "quick", "checks": checks}))
    text = module.table([p, p], "T", "here")
    rows = [line for line in text.splitlines() if line.startswith("| fig99 ")]
    assert rows == ["| fig99 | PASS | a \\| b | x |", "| fig99 | SKIP | c | no data |"] * 2
    assert "2 PASS, 0 FAIL, 2 SKIP." in text
