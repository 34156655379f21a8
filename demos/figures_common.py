"""Shared machinery of the figure demos (demos/figNN_*.py): modes, ensembles, plots, checks.

Every figure demo computes with `run` (an ensemble of stretch runs, resumable and shared
between demos through the ensemble directory), saves its data as CSV, plots from those data,
and checks the paper's statement for its figure in numbers (PASS / FAIL / SKIP when the
mode cannot decide it). Modes:

- ``quick`` (default): `scenes/quick_sample.toml`, 4 chains of 4, one sample, to 60 %;
- ``--full``: `scenes/paper_stretch.toml`, the paper's 96 particles, lc 0.35 R, 20 samples,
  to 150 % (a cluster job: ``mpirun -n N python demos/figNN_….py --full``, N members at once
  or a Slurm array, demos/cluster/);
- ``--tiny``: a 6-particle cut of the quick sample to 6 %, for the test suite only.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from mpi4py import MPI

import numpy as np

from ferrofem import ensemble, observables, rotations
from ferrofem.curves import (
    PLATEAU_WINDOW,
    Estimate,
    above,
    below,
    mean_slope,
    plateau_extent,
)
from ferrofem.scene import Scene, load_scene

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
#: Colours of the four systems, as in the paper's legends.
COLOURS = {"free": "tab:red", "cov-aligned": "tab:blue", "cov-alternating": "tab:green",
           "unmag": "black"}
LABELS = {"free": "free", "cov-aligned": "cov ⇉", "cov-alternating": "cov ⇆",
          "unmag": "unmag"}
#: Field strengths of Figs. 7–12 (in B0) as the paper's text gives them.
FIELDS_FREE = (0.0, 1.0, 2.0, 3.0)
FIELDS_COV = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
#: The quick mode's subset of those (zero, the values the paper's statements name, the top).
QUICK_FIELDS = (0.0, 1.0, 3.0, 6.0, 10.0)


@dataclass
class Mode:
    """One size of the demos."""

    name: str
    scene: Scene
    seeds: tuple[int, ...]
    note: str


def mode_of(args) -> Mode:
    """The mode the command line asks for."""
    if args.full:
        sc = load_scene(SCENES / "paper_stretch.toml")
        return Mode("full", sc, tuple(range(1, 21)), "paper sample, 20 seeds, 150 %")
    sc = load_scene(SCENES / "quick_sample.toml")
    if args.tiny:
        d = sc.to_dict()
        d["matrix"]["size"] = [10.0, 3.0, 6.0]
        d["chains"].update(count=2, length=3)
        d["mesh"].update(size=0.5, far_size=1.0)
        d["load"].update(max_strain=0.06, step=0.03)
        sc = sc.replace(matrix=d["matrix"], chains=d["chains"], mesh=d["mesh"],
                        load=d["load"])
        return Mode("tiny", sc, (1,), "test size: 2 chains of 3, to 6 %")
    return Mode("quick", sc, (1,), "quick sample: 4 chains of 4, one seed, to 60 %")


def parser(description: str) -> argparse.ArgumentParser:
    """The command line every figure demo shares."""
    ap = argparse.ArgumentParser(description=description,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--full", action="store_true", help="the paper's parameters (cluster)")
    size.add_argument("--tiny", action="store_true", help="test size (CI)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output folder (default out/<figure>); runs go to its parent's "
                         "ensemble_<mode>/ and are shared by all demos")
    ap.add_argument("--ensemble", type=Path, default=None,
                    help="ensemble directory (default <out>/../ensemble_<mode>)")
    ap.add_argument("--archive", type=Path, default=None,
                    help="archived members to reuse (default docs/data/ensemble_<mode>, "
                         "written by demos/archive_members.py)")
    ap.add_argument("--ranks-per-member", type=int, default=1,
                    help="MPI ranks per run; mpirun -n N runs N/this members at once")
    ap.add_argument("--task", type=int, default=0, help="Slurm array: this task's index")
    ap.add_argument("--tasks", type=int, default=1, help="Slurm array: number of tasks")
    ap.add_argument("--plot-only", action="store_true",
                    help="do not run members; plot what the ensemble has")
    ap.add_argument("--status", action="store_true",
                    help="print where each member of this figure stands and exit "
                         "(runs nothing)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    return ap


@dataclass
class Demo:
    """One figure demo's context: mode, folders, checks."""

    figure: str
    args: argparse.Namespace
    mode: Mode = None
    out: Path = None
    runs: Path = None
    archive: Path = None
    checks: list = field(default_factory=list)

    def __post_init__(self):
        self.mode = mode_of(self.args)
        self.out = self.args.out or (ROOT / "out" / self.figure)
        self.runs = self.args.ensemble or (self.out.parent / f"ensemble_{self.mode.name}")
        self.archive = self.args.archive or (ROOT / "docs" / "data"
                                             / f"ensemble_{self.mode.name}")
        self.comm = MPI.COMM_WORLD
        if self.comm.rank == 0:
            self.out.mkdir(parents=True, exist_ok=True)
            self.runs.mkdir(parents=True, exist_ok=True)
        level = logging.WARNING if (self.args.quiet or self.comm.rank) else logging.INFO
        logging.basicConfig(level=level, format="%(asctime)s %(name)s: %(message)s", force=True,
                            datefmt="%H:%M:%S", stream=sys.stderr)
        for noisy in ("UFL", "FFCX"):
            logging.getLogger(noisy).setLevel(logging.WARNING)
        self.say(f"{self.figure}: {self.mode.note}; data and figure in {self.out}, runs in "
                 f"{self.runs}" + (f", archived members in {self.archive}"
                                   if self.archive.is_dir() else ""))

    def with_cycles(self, n: int) -> None:
        """Members that load and unload `n` times, in their own ensemble and archive folders.

        (Their scene differs from the one-cycle members', so they never share a run.)
        """
        load = self.mode.scene.to_dict()["load"]
        load["cycles"] = n
        if not hasattr(self, "one_cycle"):  # (a second call keeps the one-cycle folders)
            self.one_cycle = (self.mode, self.runs, self.archive)
        self.mode = Mode(self.mode.name, self.mode.scene.replace(load=load), self.mode.seeds,
                         f"{self.mode.note}, {n} cycles")
        self.runs = self.runs.with_name(f"{self.runs.name}_cycles{n}")
        self.archive = self.archive.with_name(f"{self.archive.name}_cycles{n}")
        if self.comm.rank == 0:
            self.runs.mkdir(parents=True, exist_ok=True)
        self.say(f"{self.figure}: {n} cycles per member, runs in {self.runs}")

    def say(self, text: str) -> None:
        """Print on rank 0."""
        if self.comm.rank == 0:
            print(text, flush=True)

    # -------------------------------------------------------------- computing
    def members(self, systems, fields=((0.0, 0.0, 0.0),)) -> list[ensemble.Member]:
        """Members of this mode for the systems and fields (all seeds)."""
        return ensemble.members(systems, fields, self.mode.seeds)

    def run(self, ms: list[ensemble.Member]) -> dict[str, str]:
        """Run (or reuse) the members; report the ones that did not complete.

        With ``--status``: print each member's progress (`ensemble.progress`) and exit 0.
        """
        if self.args.status:
            rows = [ensemble.progress(m, self.mode.scene, [self.runs, self.archive])
                    for m in ms]
            self.say(ensemble.progress_table(rows))
            raise SystemExit(0)
        if self.args.plot_only:
            return {}
        status = ensemble.run_members(self.mode.scene, ms, self.runs, self.comm,
                                      ranks_per_member=self.args.ranks_per_member,
                                      task=self.args.task, tasks=self.args.tasks,
                                      archives=(self.archive,))
        for name, s in status.items():
            if not s.startswith("completed"):
                self.say(f"  member {name}: {s}")
        return status

    def dirs(self, system: str, field=(0.0, 0.0, 0.0)) -> list[Path]:
        """The run directories of one (system, field) over the seeds (runs, else archive)."""
        return [self.member_dir(m) for m in self.members([system], [field])]

    def member_dir(self, m: ensemble.Member) -> Path:
        """Where member m's results are: the ensemble directory, else the archive."""
        return ensemble.locate(m.name, [self.runs, self.archive])

    def curves(self, system: str, column: str, field=(0.0, 0.0, 0.0), grid=None):
        """Averaged (loading, unloading) of `column` for one system and field."""
        return ensemble.average(self.dirs(system, field), column, grid)

    def member_curves(self, system: str, column: str, field=(0.0, 0.0, 0.0), grid=None):
        """[(loading, unloading)] of `column`, one pair per member (seed) of the first cycle.

        For the checks' margins (`ferrofem.curves.Estimate`); members without steps give
        NaN branches.
        """
        grid = self.grid() if grid is None else grid
        none = ensemble.Averaged.none(grid)
        return [ensemble.average([d], column, grid) if (d / "steps.csv").exists()
                else (none, none) for d in self.dirs(system, field)]

    def cycle_curves(self, system: str, column: str, grid=None, field=(0.0, 0.0, 0.0)):
        """[(loading, unloading)] of `column` for each cycle of the first seed's member.

        The first seed with steps, a completed member before one under way: a cycles
        ensemble may hold another seed than the first (the full sample's three-cycle member
        is seed 3). [] where none has.
        """
        ms = [(m, self.member_dir(m)) for m in self.members([system], [field])]
        done = [(m, d) for m, d in ms if (d / "steps.csv").exists()]
        if not done:
            return []
        d = next((d for m, d in done if ensemble.is_done(d, m.scene(self.mode.scene))),
                 done[0][1])
        n = max(int(r["cycle"]) for r in ensemble.read_steps(d))
        return [ensemble.average([d], column, grid, cycle=k) for k in range(1, n + 1)]

    def first_cycle_curves(self, system: str, column: str, field=(0.0, 0.0, 0.0), grid=None):
        """Averaged (loading, unloading) of `column` over the one-cycle members.

        After `with_cycles` those of the one-cycle folders (the seeds' spread of the first
        loading); without it the same as `curves`.
        """
        mode, runs, archive = getattr(self, "one_cycle", (self.mode, self.runs, self.archive))
        dirs = [ensemble.locate(m.name, [runs, archive])
                for m in ensemble.members([system], [field], mode.seeds)]
        return ensemble.average(dirs, column, grid)

    def grid(self) -> np.ndarray:
        """The common strain grid: the load step up to the mode's maximum strain."""
        ld = self.mode.scene.load
        n = int(round(ld.max_strain / ld.step))
        return np.linspace(0.0, ld.max_strain, n + 1)

    def state(self, system: str, strain: float, field=(0.0, 0.0, 0.0), seed=None,
              phase: str = "load"):
        """The saved particle state nearest to `strain` on the first loading (seed 1).

        None if the run has no state within half a load step of `strain` (not computed, or
        not that far yet; an archive keeps the states every 5 % only).
        """
        d = self.member_dir(ensemble.Member(system, tuple(field), seed or self.mode.seeds[0]))
        rows = [r for r in ensemble.read_steps(d)
                if int(r["cycle"]) == 1 and r["phase"] in ("equilibrate", phase)
                and (d / "states" / f"step_{int(r['step']):05d}.npz").exists()]
        if not rows:
            return None
        r = min(rows, key=lambda r: abs(float(r["strain"]) - strain))
        if abs(float(r["strain"]) - strain) > 0.5 * self.mode.scene.load.step + 1e-9:
            return None
        return np.load(d / "states" / f"step_{int(r['step']):05d}.npz")

    def missing(self, what: str, names) -> None:
        """Report states not available: FAIL after running the members, SKIP with --plot-only."""
        self.check(f"{what} exist", None if self.args.plot_only else False,
                   "not computed: " + ", ".join(names))

    # -------------------------------------------------------------- outputs
    def save_curves(self, name: str, table: dict[str, tuple]) -> Path:
        """Write {label: (loading, unloading)} of averaged curves to <out>/<name>.csv."""
        path = self.out / f"{name}.csv"
        if self.comm.rank:
            return path
        labels = list(table)
        grid = table[labels[0]][0].strain
        cols = ["strain"]
        for lab in labels:
            cols += [f"{lab}_load_mean", f"{lab}_load_std", f"{lab}_unload_mean",
                     f"{lab}_unload_std", f"{lab}_members"]
        with open(path, "w") as f:
            f.write(",".join(cols) + "\n")
            for i, e in enumerate(grid):
                vals = [f"{e:.6g}"]
                for lab in labels:
                    lo, un = table[lab]
                    vals += [f"{lo.mean[i]:.10g}", f"{lo.std[i]:.6g}", f"{un.mean[i]:.10g}",
                             f"{un.std[i]:.6g}", str(int(lo.count[i]))]
                f.write(",".join(vals) + "\n")
        return path

    def save_figure(self, fig, name: str) -> None:
        """PNG (for the gallery) and PDF of a matplotlib figure."""
        if self.comm.rank == 0:
            fig.savefig(self.out / f"{name}.png", dpi=110)
            fig.savefig(self.out / f"{name}.pdf")
            self.say(f"  wrote {self.out / name}.png and .pdf")

    def check(self, statement: str, passed: bool | None, detail: str) -> None:
        """Record a check of the paper's statement: True PASS, False FAIL, None SKIP.

        A check whose numbers are not finite (`detail` shows a nan: members not computed, or
        strains not reached) is a SKIP, whatever `passed` says.
        """
        if passed is not None and re.search(r"\bnan\b", detail):
            passed, detail = None, f"no data: {detail}"
        elif (passed is None and "±" in detail and "within the margin" not in detail
              and not re.search(r"\bnan\b|not computed|ends at", detail)):
            detail += " (within the margin: more seeds would decide)"
        word = {True: "PASS", False: "FAIL", None: "SKIP"}[passed]
        self.checks.append({"statement": statement, "result": word, "detail": detail})
        self.say(f"  {word}: {statement} ({detail})")

    def finish(self) -> int:
        """Write checks.json; exit code 0 (the checks are reported, not enforced)."""
        if self.comm.rank == 0:
            (self.out / "checks.json").write_text(json.dumps(
                {"figure": self.figure, "mode": self.mode.name, "checks": self.checks},
                indent=2) + "\n")
        return 0


# ------------------------------------------------------------------ plotting helpers
def pyplot():
    """matplotlib.pyplot with the file backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_branches(ax, loading, unloading, label, colour, band=True):
    """Loading solid, unloading dotted (the paper's convention), ± one std as a band."""
    ax.plot(loading.strain, loading.mean, "-", color=colour, label=label)
    ax.plot(unloading.strain, unloading.mean, ":", color=colour)
    if band and np.nanmax(loading.count, initial=0) > 1:
        ax.fill_between(loading.strain, loading.mean - loading.std,
                        loading.mean + loading.std, color=colour, alpha=0.15, lw=0)


def snapshot(ax, st, title: str, box=None, axes: bool = False) -> None:
    """3-D view of the particles of a saved state: spheres, moments (or particle axes).

    `st` None (a run not computed yet, --plot-only): an empty panel that says so.
    """
    if st is None:
        ax.set_axis_off()
        ax.set_title(title, fontsize=9)
        ax.text2D(0.5, 0.5, "not computed", transform=ax.transAxes, ha="center",
                  color="0.4")
        return
    x = st["centers"] + st["U"]
    u, v = np.mgrid[0:2 * np.pi:14j, 0:np.pi:8j]
    sphere = np.array([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)])
    m = np.asarray(st["moments"])
    if axes or not np.any(m):
        m = np.array([rotations.expm(r)[:, 0] for r in st["rot"]])
        arrows = "particle axes"
    else:
        arrows = "moments"
    for p in range(len(x)):
        ax.plot_surface(x[p, 0] + sphere[0], x[p, 1] + sphere[1], x[p, 2] + sphere[2],
                        color="0.7", alpha=0.35, linewidth=0, shade=True)
    n = m / np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)
    colour = np.where(n[:, 0] >= 0, "tab:red", "tab:blue")
    ax.quiver(x[:, 0] - n[:, 0], x[:, 1] - n[:, 1], x[:, 2] - n[:, 2], 2 * n[:, 0],
              2 * n[:, 1], 2 * n[:, 2], colors=colour, arrow_length_ratio=0.3, linewidth=1.2)
    if box is not None:
        ax.set_xlim(0, box[0])
        ax.set_ylim(0, box[1])
        ax.set_zlim(0, box[2])
    try:
        ax.set_box_aspect(tuple(np.ptp(np.vstack([x - 1, x + 1]), axis=0)))
    except AttributeError:  # older matplotlib
        pass
    ax.set_title(f"{title}\n({arrows}; red: +x, blue: −x)", fontsize=8)
    ax.set_xlabel("x / R")
    ax.set_ylabel("y / R")
    ax.set_zlabel("z / R")


def cross_section(ax, st) -> None:
    """Inset: the chains seen along x (y–z positions), coloured by the moment's x sign."""
    from matplotlib.patches import Circle

    x = st["centers"] + st["U"]
    m = np.asarray(st["moments"])
    sign = np.sign(m[:, 0]) if np.any(m) else np.ones(len(x))
    for p in range(len(x)):
        ax.add_patch(Circle(
            (x[p, 1], x[p, 2]), 1.0, fill=False,
            color="tab:red" if sign[p] >= 0 else "tab:blue", lw=0.8))
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title("y–z", fontsize=7)


# ------------------------------------------------------------------ Figs. 7–12
def field_figure(figure: str, system: str, axis: str, fields, snapshot_at, doc: str,
                 argv=None, checks=None) -> int:
    """One of Figs. 7–12: a system under fields along x or y.

    Panels: (a) stress–strain per field, (b) a snapshot at (field, strain) = `snapshot_at`
    (the paper's; the strain capped at the mode's largest; where that field has no state,
    the largest field that has one, and the title says so), (c) magnetic and (d) structural
    order against strain per field (S̃ for free, as the paper, S for the cov systems).
    `checks(demo, table, fields)` checks the paper's statements. In quick and tiny modes the
    field list is the `quick_fields` subset; `demo.paper_fields` keeps the paper's, for the
    statements about every field, and `table` has a branch without data for each field the
    mode does not run.
    """
    args = parser(doc).parse_args(argv)
    demo = Demo(figure, args)
    demo.paper_fields = tuple(fields)  # what "every field" means, whatever the mode runs
    if demo.mode.name == "tiny":  # zero and the weakest nonzero field: cheap, no flips
        fields = (fields[0], fields[1])
    elif demo.mode.name == "quick":
        fields = tuple(b for b in fields if b in QUICK_FIELDS)
    k = {"x": 0, "y": 1}[axis]

    def vec(b):
        v = [0.0, 0.0, 0.0]
        v[k] = float(b)
        return tuple(v)

    demo.run(demo.members([system], [vec(b) for b in fields]))
    grid = demo.grid()
    order = ("S_m_tilde", "S_r_tilde") if system == "free" else ("S_m", "S_r")
    table = {(b, c): demo.curves(system, c, vec(b), grid=grid) for b in fields
             for c in ("force", *order)}
    demo.save_curves(f"{figure}_curves", {f"B{axis}={b:g} {c}": v
                                          for (b, c), v in table.items()})
    none = ensemble.Averaged.none(grid)  # the paper's fields this mode does not run
    for b in demo.paper_fields:
        for c in ("force", *order):
            table.setdefault((b, c), (none, none))
    plt = pyplot()
    cmap = plt.get_cmap("viridis")
    fig = plt.figure(figsize=(10, 7.5))
    ax_f = fig.add_subplot(2, 2, 1)
    ax_s = fig.add_subplot(2, 2, 2, projection="3d")
    ax_m = fig.add_subplot(2, 2, 3)
    ax_r = fig.add_subplot(2, 2, 4)
    for i, b in enumerate(fields):
        colour = cmap(i / max(len(fields) - 1, 1))
        label = f"B_{axis} = {b:g} B0"
        if not np.isfinite(table[(b, "force")][0].mean).any():
            label += " (not computed)"
        plot_branches(ax_f, *table[(b, "force")], label, colour, band=False)
        plot_branches(ax_m, *table[(b, order[0])], label, colour, band=False)
        plot_branches(ax_r, *table[(b, order[1])], label, colour, band=False)
    ax_f.set_ylabel("force F / F0")
    ax_f.legend(fontsize=7)
    for ax, name in ((ax_f, "stress–strain"), (ax_m, order[0]), (ax_r, order[1])):
        ax.set_xlabel("strain ΔL / L0")
        ax.set_title(name, fontsize=9)
    # the paper's snapshot field; where it has no state (not in this mode, or not computed),
    # the largest field that has one
    b_want, e_snap = snapshot_at
    e_snap = min(e_snap, demo.mode.scene.load.max_strain)
    st, b_snap = None, b_want
    for b in dict.fromkeys([b_want, *sorted(fields, reverse=True)]):
        if b in fields and (st := demo.state(system, e_snap, vec(b))) is not None:
            b_snap = b
            break
    note = "" if b_snap == b_want else f" (B = {b_want:g} B0 not computed)"
    snapshot(ax_s, st, f"{LABELS[system]}, B_{axis} = {b_snap:g} B0 at "
             f"{float(st['strain']) if st is not None else e_snap:.2f} strain{note}")
    fig.suptitle(f"{figure} ({demo.mode.name}): {LABELS[system]}, field along {axis}",
                 fontsize=9)
    fig.tight_layout()
    demo.save_figure(fig, f"{figure}_{system}_B{axis}")
    if checks is not None:
        checks(demo, table, fields)
    return demo.finish()


def plateau_removed(r0: float, r1: float) -> bool | None:
    """The plateau removed by a field: its slope ratio grows from r0 and reaches 1/3.

    Each ratio is one member's, so both comparisons are made beyond the one-seed margins
    (`ferrofem.curves.Estimate`); None where a margin decides neither way.
    """
    grows, reaches = above(Estimate([r1]), Estimate([r0])), above(Estimate([r1]), 1 / 3)
    return False if False in (grows, reaches) else (True if grows and reaches else None)


#: "Beyond the plateau": slopes from its end (50 %) on, where the protocol reaches at least
#: BEYOND[1] (the quick mode's 60 % leaves one step, too few to tell).
BEYOND = (0.5, 0.8)


def _beyond_slopes(zero, top):
    """(k_zero, k_top, detail): the mean slopes from BEYOND[0] on; None, None, why if unknown."""
    ok = np.isfinite(zero.mean) & np.isfinite(top.mean)
    if not ok.any():
        return None, None, "no data"
    end = float(zero.strain[ok].max())
    if end < BEYOND[1]:
        return None, None, f"the protocol ends at {end:.0%}"
    k0, k1 = (mean_slope(c, BEYOND[0], end) for c in (zero, top))
    return k0, k1, (f"{k1:.4g} against {k0:.4g} F0 per unit strain over "
                    f"{BEYOND[0]:.0%}–{end:.0%}")


def stiffening(zero, top) -> tuple[bool | None, str]:
    """Whether `top`'s loading curve is stiffer beyond the plateau than `zero`'s.

    The mean slopes from BEYOND[0] to the largest strain both reach, each a one-seed
    `ferrofem.curves.Estimate`: True if `top`'s exceeds `zero`'s beyond the margins, False
    if it lies below them, None within them or where the protocol ends before BEYOND[1].
    Also the detail.
    """
    k0, k1, detail = _beyond_slopes(zero, top)
    if k0 is None:
        return None, detail
    return above(Estimate([k1]), Estimate([k0])), detail


def no_stiffening(zero, top) -> tuple[bool | None, str]:
    """The paper's "no significant stiffening" beyond the plateau (see `stiffening`).

    False if `top` is stiffer beyond the margins; True otherwise: a difference within them
    is "not significant" (the one check where the margins decide for a PASS, as the
    statement is that none can be seen); None where the protocol cannot tell.
    """
    k0, k1, detail = _beyond_slopes(zero, top)
    if k0 is None:
        return None, detail
    return above(Estimate([k1]), Estimate([k0])) is not True, detail


def gradually_removed(demo, ratios: dict) -> tuple[bool | None, str]:
    """"Gradually removes the superelastic plateau": the slope ratio larger at each field.

    Each ratio is one member's (one-seed margins, as `plateau_removed`): True if it grows
    beyond the margins at every step between the computed fields, False if it falls beyond
    them at one; None within them, or while one of the paper's fields is missing (unless a
    computed one already contradicts). Also the detail.
    """
    have = [b for b, r in ratios.items() if np.isfinite(r)]
    told = []
    for a, b in zip(have[:-1], have[1:], strict=True):
        ra, rb = Estimate([ratios[a]]), Estimate([ratios[b]])
        told.append(False if below(rb, ra) else above(rb, ra))
    absent = [b for b in demo.paper_fields if b not in have]
    return (every(told, bool(absent) or len(have) < 2),
            by_field({b: ratios.get(b, np.nan) for b in demo.paper_fields}))


def seed_spread(loading, floor: float) -> float:
    """σ of an order parameter: the seeds' standard deviation averaged over `loading`.

    At least `floor` (one seed has no spread to measure; `Demo.curves` gives ``std``).
    """
    std = getattr(loading, "std", None)
    if std is not None:  # only where two members or more have a value (one has std 0)
        count = getattr(loading, "count", None)
        std = np.where(np.asarray(count) >= 2, std, np.nan) if count is not None else std
    ok = std is not None and np.isfinite(std).any()
    return max(float(np.nanmean(std)) if ok else 0.0, floor)


#: The strains where the paper's plateaus lie (`ferrofem.curves.plateau_ratio`'s window):
#: `inside_plateau` takes a span that reaches into them for the plateau.
PLATEAU_SOFT = (0.1, 0.5)


#: A mean particle rotation above this is "significant" (Figs. 4, 8, 12).
SIGNIFICANT_DEG = 10.0


def mean_rotation_deg(st) -> float:
    """The mean angle of the particles' rotations in a state, in degrees."""
    return float(np.degrees(np.linalg.norm(np.asarray(st["rot"]), axis=1)).mean())


#: A particle counts as detached from its chain when its nearest neighbour lies more than
#: 45° off the chain axis (unstretched every neighbour lies along it).
OFF_AXIS = np.sqrt(0.5)


def detached_share(st) -> float:
    """The share of a state's particles whose nearest neighbour lies off the chain axis.

    A particle detached along its chain keeps its neighbour on the axis: a lower bound.
    """
    x = np.asarray(st["centers"]) + np.asarray(st["U"])
    r = observables.nearest_neighbour_vectors(x)
    return float(np.mean(np.abs(r[:, 0]) < OFF_AXIS))


def inside_plateau(forces, strains: dict) -> tuple[bool | None, str]:
    """Whether the strains of each seed lie inside that seed's plateau.

    The plateau of each force curve is `ferrofem.curves.plateau_extent`'s span. A strain
    inside it is a True for its seed, one more than a window (`PLATEAU_WINDOW`, the span's
    resolution) outside it a False, one within a window of it undecided. A span that does
    not reach into `PLATEAU_SOFT`, where the paper's plateaus lie, is not the plateau the
    statement means (the soft windows found lie elsewhere): that seed is undecided. The
    verdict: False if a seed says False or has no plateau at all, True if every seed says
    True, None otherwise (also without force curves to 150 %). Also the detail.

    Args:
        forces: [(loading, unloading)] of the force, one pair per seed.
        strains: {label: [strain per seed]}, in the order of `forces` (NaN: undecided).
    """
    def judge(a, b, x):
        return (True if a <= x <= b else
                False if x < a - PLATEAU_WINDOW or x > b + PLATEAU_WINDOW else None)
    return _per_plateau(forces, strains, judge)


def at_plateau_end(forces, strains: dict, within: float) -> tuple[bool | None, str]:
    """Whether the strains of each seed lie within `within` of that seed's plateau's end.

    As `inside_plateau`, with the end of the span in place of the span: a True within
    `within` of it, a False more than a window (`PLATEAU_WINDOW`) further, undecided
    between. A strain beyond the protocol (+inf) is a False: the plateau ends by 100 %
    (`PLATEAU_END`), the protocols at 150 %.
    """
    def judge(a, b, x):
        d = abs(x - b)
        return True if d <= within else False if d > within + PLATEAU_WINDOW else None
    return _per_plateau(forces, strains, judge)


def _per_plateau(forces, strains: dict, judge) -> tuple[bool | None, str]:
    """`inside_plateau`'s verdict with ``judge(first, last, strain)`` for one seed."""
    ext = [plateau_extent(lo) for lo, _ in forces]
    seeds = [k for k, x in enumerate(ext) if np.isfinite(x[0])]
    if not seeds:
        return None, "no force curve to 150 %"
    flat = [k for k in seeds if ext[k][0] == 0]
    if flat:
        return False, f"no plateau on {len(flat)} of {len(seeds)} seeds"
    located = [k for k in seeds if ext[k][1] < PLATEAU_SOFT[1] and ext[k][2] > PLATEAU_SOFT[0]]
    told, shown = [], []
    for label, at in strains.items():
        for k in seeds:
            x = at[k]
            told.append(None if k not in located or np.isnan(x) else
                        judge(ext[k][1], ext[k][2], x))
        shown.append(f"{label} at " + ", ".join(
            "beyond" if np.isinf(at[k]) else f"{100 * at[k]:.0f}" for k in seeds) + " %")
    spans = ", ".join(f"{100 * ext[k][1]:.0f}–{100 * ext[k][2]:.0f}" for k in seeds)
    elsewhere = len(seeds) - len(located)
    note = (f" ({elsewhere} of {len(seeds)} outside {100 * PLATEAU_SOFT[0]:.0f}–"
            f"{100 * PLATEAU_SOFT[1]:.0f} %: not located)" if elsewhere else "")
    return every(told, False), f"plateau {spans} %{note}; " + "; ".join(shown)


def every(verdicts, missing: bool) -> bool | None:
    """The verdict on a statement about every field (or member).

    False if one verdict is False; True if all are True and none is `missing`; else None.
    """
    verdicts = list(verdicts)
    if False in verdicts:
        return False
    if missing or not verdicts or None in verdicts:
        return None
    return True


def by_field(values: dict) -> str:
    """'0: 0.079, 10: 0.382 (2, 4, 6, 8 B0 not computed)': the finite values per field.

    Fields without data are named apart, not printed as nan: a nan in a check's detail makes
    it a SKIP (`Demo.check`), which is right only where the check needs those fields.
    """
    shown = ", ".join(f"{b:g}: {v:.3f}" for b, v in values.items() if np.isfinite(v))
    missing = [f"{b:g}" for b, v in values.items() if not np.isfinite(v)]
    if missing:
        shown += f" ({', '.join(missing)} B0 not computed)"
    return shown.strip()
