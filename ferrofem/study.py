"""The speed–accuracy study: ``ferrofem study SCENE.toml --out DIR`` (issue 6).

A stretch scene is run in several discretisation *variants*, each as its own process (so
its peak memory is its own), and quantities of interest (QoIs) from each `steps.csv` are
compared against a reference:

- the grid: element size at the particles (``--sizes``, default 0.7, 0.5, 0.35, 0.25 R) ×
  element (``--elements``: ``P1``, ``P2`` and ``P2-mixed``, the locking-free formulation;
  default from ``--degrees``, 1, 2) × gap size (``--gap-sizes``: none, and each value not
  above the size; group "gap");
- per element of the grid at the scene's size: the matrix energy (``--energies``, e.g.
  ``log``; group "energy");
- one factor at a time around the scene's own mesh: the far size (``--far-sizes``, the
  grading), the Newton tolerance (``--atols``) and the load step (``--steps``).

QoIs (from the first cycle; NaN where the run did not get there):

- ``modulus``: the initial secant modulus F(ε₁)/ε₁ in F0 (ε₁ the first load step);
- ``F10, F30, F50, F100``: the clamp force at 10, 30, 50, 100 % strain on loading (linear
  interpolation between accepted steps);
- ``plateau``: the mean loading force over 10–50 % strain (needs 50 % reached);
- ``hysteresis``: ∫F dε on loading minus ∫F dε on unloading (trapezoidal rule per branch).

Reference: for every QoI, Richardson extrapolation in the element size over the three finest
sizes (without gap refinement) of the most accurate element that reached it (P2-mixed, then
P2, then P1) (a stopped run counts up to where it got),
Q(h) = Q* + C h^p, when the differences are monotone and the fitted order p lies in
[0.5, 6]; otherwise the finest such variant's value. Each
variant's error is |Q − Q_ref| / |Q_ref|, and its summary error is the largest error over
the loading curve's QoIs it has (modulus, F10 … F100, plateau).

Outputs in DIR: one sub-directory per variant (its scene and run, reused when the study is
run again: finished variants are not recomputed), ``study.csv``, ``study.md`` (the table and
how the reference was formed) and ``pareto.png`` (summary error against wall time).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import io
from .ensemble import branches
from .rundir import lock_holder
from .scene import Scene, SceneError

log = logging.getLogger(__name__)

QOIS = ("modulus", "F10", "F30", "F50", "F100", "plateau", "hysteresis")
#: The QoIs that make a variant's summary error (the loading curve; the hysteresis area can
#: be ~0, where a relative error means nothing).
FORCE_QOIS = ("modulus", "F10", "F30", "F50", "F100", "plateau")
STRAINS = {"F10": 0.1, "F30": 0.3, "F50": 0.5, "F100": 1.0}
PLATEAU = (0.1, 0.5)
DEFAULT_SIZES = (0.7, 0.5, 0.35, 0.25)
DEFAULT_DEGREES = (1, 2)
RICHARDSON_ORDERS = (0.5, 6.0)
#: The elements a study knows: label → (degree, formulation), least accurate first.
ELEMENTS = {"P1": (1, "displacement"), "P2": (2, "displacement"), "P2-mixed": (2, "mixed")}


def element_label(degree: int, formulation: str) -> str:
    """The label of `ELEMENTS` for a degree and formulation."""
    return f"P{degree}" + ("-mixed" if formulation == "mixed" else "")


def element_rank(label: str) -> int:
    """The accuracy rank of an element label (higher: more accurate; `ELEMENTS` order)."""
    return list(ELEMENTS).index(label)


@dataclass(frozen=True)
class Variant:
    """One discretisation of the scene."""

    size: float
    far_size: float
    degree: int
    atol: float
    step: float
    group: str  # "grid" or the factor varied ("gap", "energy", "far_size", "atol", "step")
    formulation: str = "displacement"
    energy: str = "paper"
    gap_size: float | None = None
    geometry_order: int | None = None  # None: the degree's (curved tets for P2)

    @property
    def element(self) -> str:
        """The element label, e.g. ``P2-mixed``."""
        return element_label(self.degree, self.formulation)

    @property
    def name(self) -> str:
        """The variant's directory name, e.g. ``P1_h0.35_far1_atol1e-10_step0.02``.

        Mixed elements, gap sizes and the log energy add ``mixed``, ``_gap<g>`` and ``_log``;
        the names of displacement variants are those of earlier studies (their runs reused).
        """
        mixed = "mixed" if self.formulation == "mixed" else ""
        gap = f"_gap{self.gap_size:g}" if self.gap_size is not None else ""
        energy = f"_{self.energy}" if self.energy != "paper" else ""
        flat = "_flat" if self.geometry_order == 1 and self.degree == 2 else ""
        return (f"P{self.degree}{mixed}_h{self.size:g}_far{self.far_size:g}{gap}{energy}{flat}"
                f"_atol{self.atol:g}_step{self.step:g}")

    def scene(self, base: Scene) -> Scene:
        """The base scene with this variant's mesh, tolerance and load step (validated)."""
        mesh = {**base.to_dict()["mesh"], "size": self.size, "far_size": self.far_size,
                "degree": self.degree,
                "geometry_order": self.geometry_order or self.degree,
                "formulation": self.formulation}
        mesh.pop("gap_size", None)
        if self.gap_size is not None:
            mesh["gap_size"] = self.gap_size
        matrix = {**base.to_dict()["matrix"], "energy": self.energy}
        solver = {**base.to_dict()["solver"], "atol": self.atol}
        load = {**base.to_dict()["load"], "step": self.step}
        return base.replace(mesh=mesh, matrix=matrix, solver=solver, load=load)


def variants(base: Scene, sizes=DEFAULT_SIZES, degrees=DEFAULT_DEGREES, far_sizes=(),
             atols=(), steps=(), elements=None, gap_sizes=(), energies=(), flat=False
             ) -> tuple[list[Variant], list[tuple[str, str]]]:
    """The grid (sizes × elements × gap sizes) and the one-factor variations.

    Args:
        base: the stretch scene studied.
        sizes: the element sizes at the particles of the grid, in R.
        degrees: the element degrees of the grid (displacement formulation), when `elements`
            is not given; the geometry order follows the degree.
        far_sizes: far sizes varied alone, in R.
        atols: Newton absolute tolerances varied alone, in F0.
        steps: load steps varied alone (strain).
        elements: labels of `ELEMENTS` (e.g. ``("P1", "P2", "P2-mixed")``).
        gap_sizes: gap element sizes added to every grid point whose size is not smaller.
        energies: matrix energies other than the scene's, tried per element at its size.
        flat: P2 variants on flat (order-1) tetrahedra instead of curved ones (gmsh 4.8 can
            fail to place curved nodes on a sphere next to fine gap elements).

    Returns:
        The valid variants and the skipped ones as (name, why): a variant that is no valid
        scene (e.g. a size larger than the particle gaps) is skipped before any run.

    Raises:
        SceneError: when `base` is not a stretch scene, or no variant is valid.
    """
    m, sv, ld = base.mesh, base.solver, base.load
    if ld.kind != "stretch":
        raise SceneError(f"study: load.kind = {ld.kind!r}: the study needs a stretch scene")
    if elements is None:
        elements = [element_label(int(d), "displacement") for d in degrees]
    for e in elements:
        if e not in ELEMENTS:
            raise SceneError(f"study: unknown element {e!r} (known: {', '.join(ELEMENTS)})")
    own = {"formulation": m.formulation, "energy": base.matrix.energy, "gap_size": m.gap_size}
    out: list[Variant] = []
    for e in elements:
        d, form = ELEMENTS[e]
        for h in sizes:
            out.append(Variant(h, max(m.far_size, h), d, sv.atol, ld.step, "grid", form,
                               base.matrix.energy))
            for g in gap_sizes:
                if g < h:
                    out.append(Variant(h, max(m.far_size, h), d, sv.atol, ld.step, "gap",
                                       form, base.matrix.energy, g))
        for en in energies:
            out.append(Variant(m.size, m.far_size, d, sv.atol, ld.step, "energy", form, en))
    for f in far_sizes:
        out.append(Variant(m.size, f, m.degree, sv.atol, ld.step, "far_size", **own))
    for a in atols:
        out.append(Variant(m.size, m.far_size, m.degree, a, ld.step, "atol", **own))
    for s in steps:
        out.append(Variant(m.size, m.far_size, m.degree, sv.atol, s, "step", **own))
    if flat:
        out = [dataclasses.replace(v, geometry_order=1) for v in out]
    seen, unique = set(), []
    for v in out:
        key = (v.size, v.far_size, v.degree, v.atol, v.step, v.formulation, v.energy,
               v.gap_size)
        if key not in seen:
            seen.add(key)
            unique.append(v)
    valid, skipped = [], []
    for v in unique:
        try:
            v.scene(base)  # validates (mesh.size < R and < the gaps, step <= max_strain, ...)
        except SceneError as err:
            skipped.append((v.name, str(err)))
            continue
        valid.append(v)
    if not valid:
        raise SceneError("study: no valid variant: " + "; ".join(f"{n}: {e}" for n, e in skipped))
    return valid, skipped


# ------------------------------------------------------------------ QoIs of one run
def qois(rows: list[dict]) -> dict[str, float]:
    """The QoIs of one run's steps.csv rows (NaN where the run did not get there)."""
    out = {k: math.nan for k in QOIS}
    el, Fl, eu, Fu, complete = branches(rows, "force")
    if len(el) < 2:
        return out
    out["modulus"] = float(Fl[1] / el[1])
    for k, e in STRAINS.items():
        if el[-1] >= e - 1e-12:
            out[k] = float(np.interp(e, el, Fl))
    a, b = PLATEAU
    if el[-1] >= b - 1e-12:
        grid = np.linspace(a, b, 201)
        out["plateau"] = float(np.trapz(np.interp(grid, el, Fl), grid) / (b - a))
    if complete:
        out["hysteresis"] = float(np.trapz(Fl, el) - np.trapz(Fu, eu))
    return out


# ------------------------------------------------------------------ reference
def richardson(h: np.ndarray, q: np.ndarray) -> tuple[float, float] | None:
    """Extrapolate Q(h) = Q* + C h^p from three sizes h (any ratios); (Q*, p) or None.

    Args:
        h: three element sizes.
        q: the QoI at each size.

    Returns:
        (Q*, p); None when the differences are not monotone (no asymptotic range) or p falls
        outside `RICHARDSON_ORDERS`.
    """
    order = np.argsort(h)[::-1]
    (h1, h2, h3), (q1, q2, q3) = h[order], q[order]
    d12, d23 = q1 - q2, q2 - q3
    if d23 == 0 or d12 * d23 <= 0:
        return None
    target = d12 / d23

    def ratio(p):  # (h1^p − h2^p) / (h2^p − h3^p), increasing in p for h1 > h2 > h3
        return (h1**p - h2**p) / (h2**p - h3**p)

    lo, hi = RICHARDSON_ORDERS
    if not ratio(lo) <= target <= ratio(hi):
        return None
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ratio(mid) < target else (lo, mid)
    p = 0.5 * (lo + hi)
    C = d23 / (h2**p - h3**p)
    return float(q3 - C * h3**p), float(p)


def reference(results: list[dict]) -> dict[str, dict[str, Any]]:
    """Per QoI: {"value", "how"} from the grid variants (see the module docstring)."""
    # a run that stopped or timed out still has its QoIs up to where it got (NaN beyond)
    grid = [r for r in results if r["group"] == "grid"]
    ref: dict[str, dict[str, Any]] = {}
    if not grid:
        return {k: {"value": math.nan, "how": "no grid variant"} for k in QOIS}
    top = max((r["element"] for r in grid), key=element_rank)
    series = sorted((r for r in grid if r["element"] == top), key=lambda r: -r["size"])
    for k in QOIS:
        have = [r for r in series if np.isfinite(r[k])]
        if not have:
            have_any = [r for r in grid if np.isfinite(r[k])]
            if not have_any:
                ref[k] = {"value": math.nan, "how": "not reached"}
                continue
            best = min(have_any, key=lambda r: (-element_rank(r["element"]), r["size"]))
            ref[k] = {"value": best[k], "how": f"finest: {best['name']}"}
            continue
        if len(have) >= 3:
            last = have[-3:]
            ex = richardson(np.array([r["size"] for r in last]), np.array([r[k] for r in last]))
            if ex is not None:
                sizes = ", ".join(f"{r['size']:g}" for r in last)
                ref[k] = {"value": ex[0],
                          "how": f"Richardson, {top} h = {sizes}, order {ex[1]:.2f}"}
                continue
        ref[k] = {"value": have[-1][k], "how": f"finest: {have[-1]['name']}"}
    return ref


def add_errors(results: list[dict], ref: dict[str, dict[str, Any]]) -> None:
    """Add ``err_<qoi>`` and the summary ``error`` to every result.

    ``err_<qoi>`` is |Q − Q_ref| / |Q_ref| (NaN where either is missing or Q_ref = 0);
    ``error`` is the largest over `FORCE_QOIS`.

    Args:
        results: the variants' results (`run_variant`), changed in place.
        ref: the reference per QoI (`reference`).
    """
    for r in results:
        errs = []
        for k in QOIS:
            q, qr = r[k], ref[k]["value"]
            e = abs(q - qr) / abs(qr) if np.isfinite(q) and np.isfinite(qr) and qr else math.nan
            r[f"err_{k}"] = e
            if k in FORCE_QOIS and np.isfinite(e):
                errs.append(e)
        r["error"] = max(errs) if errs else math.nan


# ------------------------------------------------------------------ running
def run_variant(v: Variant, base: Scene, out: Path, timeout: float | None,
                extra_args: tuple[str, ...] = ()) -> dict:
    """Run one variant in its own process (skipped when already completed); its result.

    A variant whose summary.json has its scene hash and a status is reused, whatever the
    status.

    Args:
        v: the variant.
        base: the stretch scene studied.
        out: the study directory; the variant runs in ``out / v.name``.
        timeout: the run's wall-time limit in seconds (None: none).
        extra_args: further arguments of ``ferrofem run``.

    Returns:
        The result row: the variant, its status, cost and QoIs.
    """
    d = out / v.name
    d.mkdir(parents=True, exist_ok=True)
    sc = v.scene(base)
    summary_path = d / "summary.json"
    done = False
    if summary_path.exists():
        s = json.loads(summary_path.read_text())
        done = s.get("scene_hash") == sc.scene_hash() and "status" in s
    holder = None if done else lock_holder(d)
    if holder is not None:  # another study runs it: nothing is written into its directory
        log.warning("study: %s is in use by %s: not run", v.name, holder)
        s = {"status": f"in use: {holder}"}
    elif not done:
        io.atomic_write_text(d / "variant.toml", sc.to_toml())
        cmd = [sys.executable, "-m", "ferrofem", "run", str(d / "variant.toml"), "--out",
               str(d), "--quiet", "--matrix-every", "1000000", "--log", str(d / "run.log"),
               *extra_args]
        log.info("study: running %s", v.name)
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
            code = proc.returncode
        except subprocess.TimeoutExpired:
            code = "timeout"
        raced = code == 2 and " in use by " in proc.stderr  # (another study took it first)
        if raced:
            holder = proc.stderr.strip().splitlines()[-1]
            s = {"status": f"in use: {holder}"}
        elif not summary_path.exists() or code == "timeout":
            status = (f"timed out after {timeout:g} s" if code == "timeout"
                      else f"failed (exit {code}): {proc.stderr.strip()[-300:]}")
            io.write_json(summary_path, {"scene_hash": sc.scene_hash(), "status": status,
                                         "wall_s": time.perf_counter() - t0})
        log.info("study: %s done in %.1f s", v.name, time.perf_counter() - t0)
    if holder is None:
        s = json.loads(summary_path.read_text())
    rows = []
    if holder is None and (d / "steps.csv").exists():
        with open(d / "steps.csv") as f:
            rows = list(csv.DictReader(f))
    status = s.get("status", "?")
    res = {"name": v.name, "group": v.group, "size": v.size, "far_size": v.far_size,
           "degree": v.degree, "element": v.element, "formulation": v.formulation,
           "energy": v.energy, "gap_size": v.gap_size if v.gap_size is not None else math.nan,
           "atol": v.atol, "step": v.step,
           "status": "completed" if status == "completed" else status.split(":")[0],
           "max_strain_reached": max((float(r["strain"]) for r in rows), default=math.nan),
           "dofs": s.get("dofs", {}).get("reduced", 0),
           "cells": s.get("mesh", {}).get("cells", 0),
           "wall_s": float(s.get("wall_s", math.nan)),
           "s_per_step": (float(s.get("wall_s", math.nan)) / max(len(rows) - 1, 1)),
           "newton_per_step": _per_step(rows, "newton_its"),
           "jacobians_per_step": _per_step(rows, "jacobians"),
           "chord_per_step": _per_step(rows, "chord_its"),
           "peak_gib": float(s.get("peak_rss_gib", math.nan)),
           "detail": status}
    res.update(qois(rows))
    return res


def _per_step(rows: list[dict], key: str) -> float:
    """Mean of a steps.csv column over the load steps (NaN without steps or column)."""
    vals = [float(r[key]) for r in rows[1:] if r.get(key) not in (None, "")]
    return float(np.mean(vals)) if vals else math.nan


def study(base: Scene, out: Path, vs: list[Variant], timeout: float | None = None,
          extra_args: tuple[str, ...] = (), skipped: list[tuple[str, str]] = ()) -> list[dict]:
    """Run (or reuse) every variant, then write study.csv, study.md and pareto.png.

    Args:
        base: the stretch scene studied.
        out: the study directory.
        vs: the variants to run (`variants`).
        timeout: each run's wall-time limit in seconds (None: none).
        extra_args: further arguments of ``ferrofem run``.
        skipped: the variants skipped as (name, why), listed in study.md.

    Returns:
        The result rows, with their errors.
    """
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for i, v in enumerate(vs):
        log.info("study: variant %d/%d %s", i + 1, len(vs), v.name)
        results.append(run_variant(v, base, out, timeout, extra_args))
    ref = reference(results)
    add_errors(results, ref)
    write_tables(results, ref, out, base, skipped)
    plot_pareto(results, out / "pareto.png")
    return results


# ------------------------------------------------------------------ outputs
COLUMNS = ("name", "group", "element", "degree", "formulation", "energy", "size", "far_size",
           "gap_size", "atol", "step", "status",
           "max_strain_reached", "dofs", "cells", "wall_s", "s_per_step", "newton_per_step",
           "jacobians_per_step", "chord_per_step", "peak_gib", *QOIS,
           *(f"err_{k}" for k in QOIS), "error", "detail")


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if not np.isfinite(v):
            return "—"
        return f"{v:.4g}"
    return str(v)


def write_tables(results: list[dict], ref: dict, out: Path, base: Scene,
                 skipped: list[tuple[str, str]] = ()) -> None:
    """study.csv (every column) and study.md (the table readers want, and the reference).

    Args:
        results: the result rows with their errors.
        ref: the reference per QoI (`reference`).
        out: the study directory.
        base: the stretch scene studied (named in study.md).
        skipped: the variants skipped as (name, why).
    """
    with open(out / "study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in results:
            w.writerow({k: r.get(k, "") for k in COLUMNS})
    lines = [f"# Accuracy and cost: {base.scene_hash()}", "",
             f"Scene: {len(base.particles)} particles, coupling {base.magnetics.coupling}, "
             f"ν = {base.matrix.poisson_ratio:g}, stretch to {base.load.max_strain:g}; "
             f"{time.strftime('%Y-%m-%d')}.", "",
             "| variant | group | unknowns | status (max ε) | wall s | s/step | Newton/step "
             "| Jacobians/step | chord/step | peak GiB | F10 | F30 | F50 | plateau | hysteresis "
             "| modulus | error |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(results, key=lambda r: (r["group"] != "grid", r["group"],
                                            element_rank(r["element"]), -r["size"])):
        lines.append(
            f"| {r['name']} | {r['group']} | {r['dofs']} | {r['status']} "
            f"({_fmt(r['max_strain_reached'])}) | {_fmt(r['wall_s'])} | {_fmt(r['s_per_step'])}"
            f" | {_fmt(r['newton_per_step'])} | {_fmt(r['jacobians_per_step'])} | "
            f"{_fmt(r['chord_per_step'])} | {_fmt(r['peak_gib'])} | {_fmt(r['F10'])} | "
            f"{_fmt(r['F30'])} | {_fmt(r['F50'])} | {_fmt(r['plateau'])} | "
            f"{_fmt(r['hysteresis'])} | {_fmt(r['modulus'])} | {_fmt(r['error'])} |")
    lines += ["", "Reference values:", ""]
    for k in QOIS:
        lines.append(f"- {k}: {_fmt(ref[k]['value'])} ({ref[k]['how']})")
    if skipped:
        lines += ["", "Skipped (not valid scenes):", ""]
        lines += [f"- {n}: {why}" for n, why in skipped]
    lines += ["", "error: the largest relative error of the modulus, F10, F30, F50, F100 and "
              "the plateau against the reference (forces in F0, on the loading branch).", ""]
    (out / "study.md").write_text("\n".join(lines))


def plot_pareto(results: list[dict], path: Path) -> None:
    """Summary error against wall time, one marker per element, labelled by size.

    Args:
        results: the result rows with their errors; those without a positive error are
            left out.
        path: the image file written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.2))
    markers = {"P1": "o", "P2": "s", "P2-mixed": "D"}
    for e in sorted({r["element"] for r in results}, key=element_rank):
        pts = [r for r in results if r["element"] == e and np.isfinite(r["error"])
               and r["error"] > 0]
        if not pts:
            continue
        ax.scatter([r["wall_s"] for r in pts], [r["error"] for r in pts],
                   marker=markers.get(e, "^"), label=e)
        for r in pts:
            label = (f"h {r['size']:g}" if r["group"] == "grid"
                     else f"h {r['size']:g} gap {r['gap_size']:g}" if r["group"] == "gap"
                     else r["group"] if r["group"] != "energy" else r["energy"])
            ax.annotate(label, (r["wall_s"], r["error"]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the run (s)")
    ax.set_ylabel("largest relative force error")
    ax.set_title("accuracy against cost")
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
