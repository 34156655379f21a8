"""The load step's size control (protocol item 3) and the record of failed attempts."""

import csv

import numpy as np
import pytest
from test_stretch import column, read_steps, run, small_stretch

from ferrofem import protocol
from ferrofem.continuation import StepController
from ferrofem.errors import SolveError
from ferrofem.ferrogel import Ferrogel
from ferrofem.options import SolverOptions
from ferrofem.protocol import Progress

OPTS = SolverOptions()
EASY_ITS, GROW_AFTER, HARD_ITS = OPTS.easy_its, OPTS.grow_after, OPTS.hard_its


def sizes(events, grow=True):
    """The step size after each event: "f" a failure, an int an accepted step's iterations."""
    prog = Progress(h=0.01)
    c = StepController(prog, 0.01, EASY_ITS, HARD_ITS, GROW_AFTER, grow=grow)
    out = []
    for e in events:
        c.failed() if e == "f" else c.accepted(e)
        out.append(prog.h)
    return out


def test_halved_step_grows_back_after_grow_after_easy_steps():
    assert GROW_AFTER == 2
    easy, middling, hard = EASY_ITS, EASY_ITS + 1, HARD_ITS + 1
    # a failure halves; one easy step keeps the half, the second doubles
    assert sizes(["f", easy, easy, easy]) == pytest.approx([0.005, 0.005, 0.01, 0.01])
    # two failures: two easy steps per doubling
    assert sizes(["f", "f", 0, 0, 0, 0]) == pytest.approx(
        [0.005, 0.0025, 0.0025, 0.005, 0.005, 0.01])
    # a middling step (neither easy nor hard) breaks the run of easy steps
    assert sizes(["f", easy, middling, easy, easy]) == pytest.approx(
        [0.005, 0.005, 0.005, 0.005, 0.01])
    # a hard accepted step halves, as a failure does; never above the nominal size
    assert sizes([hard, 0, 0, 0, 0, 0]) == pytest.approx(
        [0.005, 0.005, 0.01, 0.01, 0.01, 0.01])
    # FIRE: cut on failure only
    assert sizes(["f", 0, 0, hard, 0], grow=False) == pytest.approx([0.005] * 5)


def attempts(out):
    with open(out / "attempts.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_failed_attempt_is_recorded_and_the_half_step_held(tmp_path, monkeypatch):
    """The second load step fails once (injected): attempts.csv says so, steps follow the rule.

    Strains 0.01, [0.02 fails], 0.015, 0.02 (the second easy half step), then full steps of
    0.01 again; the failed attempt's row names the step, its target and the reason, and
    summary.json counts it. On a resume from a checkpoint before the failure, attempts.csv
    keeps only the rows up to the checkpoint, and the rerun records the failure again, once.
    """
    state = {"target": None, "fail": True}  # target: (from, to) of the load step attempted
    original_step, original_clamps = Ferrogel.step_load, protocol.StretchRun.clamp_values

    def clamps(self, fg, prog, strain):
        state["target"] = (prog.strain, strain) if prog.phase == "load" else None
        return original_clamps(self, fg, prog, strain)

    def flaky(self, *args, **kw):
        if state["fail"] and np.allclose(state["target"] or (0, 0), (0.01, 0.02)):
            state["fail"] = False
            raise SolveError("injected failure")
        return original_step(self, *args, **kw)

    monkeypatch.setattr(protocol.StretchRun, "clamp_values", clamps)
    monkeypatch.setattr(Ferrogel, "step_load", flaky)
    sc = small_stretch(max_strain=0.04, step=0.01)
    s, out = run(tmp_path, "f", sc)
    assert s["status"] == "completed"
    rows = read_steps(out / "steps.csv")
    eps = column(rows, "strain")
    easy = [int(r["newton_its"]) <= EASY_ITS for r in rows[1:]]
    assert all(easy), "the rule under test needs easy steps"
    assert np.allclose(eps, [0, 0.01, 0.015, 0.02, 0.03, 0.04, 0.03, 0.02, 0.01, 0.0])
    att = attempts(out)
    assert list(att[0]) == list(protocol.ATTEMPT_COLUMNS)
    assert len(att) == 1 and att[0]["step"] == "2" and att[0]["phase"] == "load"
    assert float(att[0]["strain_from"]) == pytest.approx(0.01)
    assert float(att[0]["target"]) == pytest.approx(0.02)
    assert att[0]["reason"] == "injected failure" and float(att[0]["wall_s_lost"]) >= 0
    assert s["failed_attempts"] == 1

    # stopped after step 3: with checkpoints every 2 steps it resumes from step 2, after the
    # failure, whose row is kept; every 5 steps from step 0, before it: its row is dropped,
    # the failure recomputed and recorded again, once
    for every in (2, 5):
        state["fail"] = True
        name = f"r{every}"
        run(tmp_path, name, sc, stop_after=3, checkpoint_every=every)
        assert len(attempts(tmp_path / name)) == 1
        state["fail"] = True  # armed again: fires only if the resume recomputes step 2
        s2, out2 = run(tmp_path, name, sc, resume=True, checkpoint_every=every)
        assert s2["status"] == "completed" and s2["failed_attempts"] == 1, every
        assert len(attempts(out2)) == 1
        assert state["fail"] == (every == 2)  # fired (recomputed) only from step 0
        # from step 0 the resume set the first run's failure aside: summary counts it there
        assert s2["superseded_attempts"] == (every == 5), every
        assert s2["superseded_steps"] == (3 if every == 5 else 1), every
        assert np.allclose(column(read_steps(out2 / "steps.csv"), "strain"), eps)
