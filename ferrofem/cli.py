"""Command line: ``ferrofem run | mesh | check | study SCENE.toml``.

PETSc options for ferrofem's solver can follow the other arguments, with the prefix, e.g.
``ferrofem run scene.toml --out out -ferrofem_snes_monitor -ferrofem_ksp_type cg``; they
override the scene's ``[solver.petsc]`` and ferrofem's defaults.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from mpi4py import MPI


def _configure_logging(quiet: bool, logfile: str | None) -> None:
    comm = MPI.COMM_WORLD
    root = logging.getLogger()
    root.handlers.clear()
    level = logging.WARNING if (quiet or comm.rank != 0) else logging.INFO
    h = logging.StreamHandler(sys.stderr)
    h.setLevel(level)
    h.setFormatter(logging.Formatter("%(asctime)s %(name)s: %(message)s", "%H:%M:%S"))
    # the form compiler's first build of a form logs each compiler command on the root logger
    # (distutils): debug detail, kept for the --log file, not the terminal
    h.addFilter(lambda r: r.name != "root" or r.levelno >= logging.WARNING)
    root.addHandler(h)
    if logfile and comm.rank == 0:
        fh = logging.FileHandler(logfile)
        fh.setLevel(logging.DEBUG)
        fh.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        root.addHandler(fh)
    root.setLevel(logging.DEBUG if logfile else level)
    for noisy in ("UFL", "FFCX"):  # (getLogger("root") is the root logger itself)
        logging.getLogger(noisy).setLevel(logging.WARNING)


def _petsc_args(rest: list[str]) -> None:
    from petsc4py import PETSc

    bad = [a for a in rest if a.startswith("-") and not a.startswith("-ferrofem_")]
    if rest and (not rest[0].startswith("-") or bad):
        raise SystemExit(f"ferrofem: unrecognised arguments {rest} (PETSc options must start "
                         "with -ferrofem_)")
    if rest:
        PETSc.Options().insertString(" ".join(rest))


def _command_line_options(rest: list[str]) -> dict[str, str]:
    """{name without -ferrofem_: value} of the command line's PETSc options ("" for flags)."""
    out: dict[str, str] = {}
    for i, a in enumerate(rest):
        if a.startswith("-ferrofem_"):
            nxt = rest[i + 1] if i + 1 < len(rest) else ""
            out[a[len("-ferrofem_"):]] = "" if nxt.startswith("-") else nxt
    return out


def _unused_petsc_options(rest: list[str]) -> list[str]:
    """The command line's PETSc options that no PETSc object has read (typos, mostly).

    PETSc marks an option used when an object queries it (PetscOptionsUsed, reached through
    ctypes: petsc4py 3.18 does not expose it). Called after the run: options read only at a
    solve (MUMPS controls at the first factorisation) count by then.
    """
    import ctypes

    try:
        lib = ctypes.CDLL("libpetsc_real.so.3.18")
        used = lib.PetscOptionsUsed
    except (OSError, AttributeError):  # another PETSc build: no check
        return []
    used.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.POINTER(ctypes.c_int)]
    unused = []
    for a in rest:
        if a.startswith("-ferrofem_"):
            flag = ctypes.c_int(0)
            if used(None, a[1:].encode(), ctypes.byref(flag)) == 0 and not flag.value:
                unused.append(a)
    return unused


def _after_a_stop(status: str) -> str:
    """What to do after a stretch stopped with `status`.

    A resume repeats the steps from the last checkpoint with the same options, so after a
    solver failure it would stop again at the same strain: the options must change first.
    """
    if status.startswith("stopped"):
        return ("--resume repeats the failing step with the same options: try PETSc "
                "options on the command line (-ferrofem_..., not part of the scene) or "
                "benchmarks/replay.py's solver variants on hard_steps/ first; docs/outputs.md, "
                "'When a run fails'")
    return "continue with --resume"


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, not {value}")
    return value


def _minutes(text: str) -> float:
    value = float(text)
    if not value >= 0:  # (NaN too)
        raise argparse.ArgumentTypeError(f"must be >= 0, not {text}")
    return value


def _output_problem(out: Path, resume: bool, log_file: str | None,
                    overwrite: bool = False) -> str | None:
    """What is wrong with the output paths, or None: checked on rank 0 before any work.

    `out` must be a directory (made if missing, unless resuming) that can be written and
    that no live run holds (`ferrofem.rundir.RunLock`); with `resume` it must hold a
    checkpoint; without it (and without `overwrite`) it must not
    hold an earlier run's outputs (one run per directory: files of two runs are never
    mixed); the log file must be writable. Nothing is created where a problem is found.
    """
    import os

    from .rundir import LOCK_NAME, holds_run, lock_holder

    for parent in [out, *out.parents]:
        if parent.exists() and not parent.is_dir():
            return (f"--out {out}: {parent} is a file, not a directory" if parent != out
                    else f"--out {out}: is a file, not a directory")
    holder = lock_holder(out) if out.is_dir() else None
    if holder is not None:
        return (f"--out {out}: in use by {holder} (its lock {out / LOCK_NAME}); wait for "
                "that run to end, or choose another directory")
    if resume and not (out / "checkpoint" / "meta.json").is_file():
        again = ("start it again with --overwrite" if out.is_dir() and holds_run(out)
                 else "start without --resume")
        return (f"--resume: no checkpoint in {out / 'checkpoint'} ({again}, or give the "
                "directory of the run to continue)")
    found = None if resume or overwrite or not out.is_dir() else holds_run(out)
    if found is not None:
        cont = ("continue it with --resume, " if (out / "checkpoint" / "meta.json").is_file()
                else "")
        return (f"--out {out}: holds an earlier run ({found}); {cont}replace it with "
                "--overwrite, or choose another directory")
    existing = next(p for p in [out, *out.parents] if p.exists())
    if not os.access(existing, os.W_OK | os.X_OK):
        return f"--out {out}: {existing} is not writable"
    if log_file is not None:
        log_path = Path(log_file)
        if log_path.exists():  # appended to (a resumed run's log goes on in the same file)
            ok = log_path.is_file() and os.access(log_path, os.W_OK)
        else:
            ok = log_path.parent.is_dir() and os.access(log_path.parent, os.W_OK)
        if not ok:
            return f"--log {log_file}: cannot be written"
    return None


def run_command() -> None:
    """The ``ferrofem`` console script: `main`, and on 2+ ranks no rank left waiting.

    An exception that escapes `main` on one rank (a bug, not a user error) would leave the
    other ranks blocked in a collective call until the job's wall-clock limit. On more than
    one rank it is logged with its traceback and the whole job is aborted instead
    (``MPI_Abort``), as ``python -m mpi4py`` does.
    """
    comm = MPI.COMM_WORLD
    try:
        code = main()
    except (SystemExit, KeyboardInterrupt):
        raise
    except BaseException:
        if comm.size == 1:
            raise
        import traceback

        traceback.print_exc()
        print(f"ferrofem: rank {comm.rank} failed; aborting all {comm.size} ranks",
              file=sys.stderr, flush=True)
        comm.Abort(1)
        raise
    sys.exit(code)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the command line; returns the exit code.

    Args:
        argv: the arguments (default: ``sys.argv[1:]``).

    Returns:
        0 on success, 1 when a simulation did not succeed (its outputs say how far it got),
        2 for a user error (scene, options, output paths), 3 when a mesh cannot be built.
    """
    ap = argparse.ArgumentParser(prog="ferrofem", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p_run = sub.add_parser("run", help="simulate a scene and write its outputs")
    p_run.add_argument("scene", type=Path)
    p_run.add_argument("--out", type=Path, required=True, help="output directory")
    p_run.add_argument("--resume", action="store_true",
                       help="continue from the last checkpoint in --out")
    p_run.add_argument("--overwrite", action="store_true",
                       help="remove an earlier run's outputs from --out first (without it, "
                       "a directory holding a run is refused)")
    p_run.add_argument("--checkpoint-every", type=_positive, default=5, metavar="N",
                       help="stretch: accepted steps between checkpoints (default 5)")
    p_run.add_argument("--checkpoint-minutes", type=_minutes, default=10.0, metavar="M",
                       help="stretch: also a checkpoint after the first step M minutes of "
                       "wall time after the last one (default 10; 0: after every step)")
    p_run.add_argument("--matrix-every", type=_positive, default=10, metavar="N",
                       help="stretch: accepted steps between matrix snapshots (default 10)")
    p_run.add_argument("--no-keep-hard", action="store_true",
                       help="stretch: do not keep the checkpoint before each hard step in "
                       "OUT/hard_steps/ (kept by default, for benchmarks/replay.py)")
    p_mesh = sub.add_parser("mesh", help="build (or find cached) the mesh of a scene")
    p_mesh.add_argument("scene", type=Path)
    p_mesh.add_argument("--force", action="store_true", help="rebuild even if cached")
    p_chk = sub.add_parser("check", help="validate a scene and print it resolved")
    p_chk.add_argument("scene", type=Path)
    p_st = sub.add_parser("study", help="accuracy against cost over mesh size, degree, "
                          "grading, tolerance and load step (stretch scenes)")
    p_st.add_argument("scene", type=Path)
    p_st.add_argument("--out", type=Path, required=True, help="study directory (reused)")
    p_st.add_argument("--sizes", default="0.7,0.5,0.35,0.25",
                      help="element sizes at the particles, in R (default %(default)s)")
    p_st.add_argument("--degrees", default="1,2", help="element degrees of the displacement "
                      "formulation (default %(default)s; --elements replaces it)")
    p_st.add_argument("--elements", default="", help="elements of the grid: P1, P2, P2-mixed "
                      "(comma-separated)")
    p_st.add_argument("--gap-sizes", default="", help="gap element sizes added to the grid")
    p_st.add_argument("--energies", default="", help="matrix energies to try (e.g. log)")
    p_st.add_argument("--flat", action="store_true", help="P2 variants on flat tetrahedra "
                      "(default: curved)")
    p_st.add_argument("--far-sizes", default="", help="far sizes to try at the scene's mesh")
    p_st.add_argument("--atols", default="", help="Newton atol values to try")
    p_st.add_argument("--steps", default="", help="load steps to try")
    p_st.add_argument("--max-strain", type=float, default=None,
                      help="override load.max_strain of the scene")
    p_st.add_argument("--timeout", type=float, default=None, metavar="S",
                      help="give up a variant after S seconds")
    for p in (p_run, p_mesh, p_chk, p_st):
        p.add_argument("--quiet", action="store_true", help="warnings and errors only")
        p.add_argument("--log", metavar="FILE", help="also log (debug level) to FILE")
    args, rest = ap.parse_known_args(argv)
    comm = MPI.COMM_WORLD
    if args.cmd == "run" and args.resume and args.overwrite:
        if comm.rank == 0:
            print("ferrofem: --resume and --overwrite exclude each other", file=sys.stderr)
        return 2
    if args.cmd == "run":  # before any work, and the same answer on every rank
        # rank 0's finding on every rank, so that every rank stops and none waits
        problem = comm.bcast(
            _output_problem(args.out, args.resume, args.log, args.overwrite)
            if comm.rank == 0 else None, root=0)
        if problem is not None:
            if comm.rank == 0:
                print(f"ferrofem: {problem}", file=sys.stderr)
            return 2
    root = logging.getLogger()
    saved_handlers, saved_level = root.handlers[:], root.level
    _configure_logging(args.quiet, args.log)
    try:
        return _command(args, rest, comm)
    finally:  # a caller in the same process (a test, a notebook) keeps its own logging
        for h in root.handlers:
            h.close()
        root.handlers[:] = saved_handlers
        root.setLevel(saved_level)


def _command(args, rest: list[str], comm) -> int:
    """Runs the parsed command `args.cmd`; returns the exit code.

    PETSc options of the command line that nothing read are named at the end (a misspelt
    ``-ferrofem_snes_monitr`` would otherwise pass unnoticed).
    """
    _petsc_args(rest)
    args.petsc_rest = rest
    args.solved = False  # set once the run reaches its solvers
    try:
        return _dispatch(args, comm)
    finally:
        unused = _unused_petsc_options(rest) if args.solved else []
        if unused and comm.rank == 0:
            print(f"ferrofem: warning: PETSc option(s) {' '.join(unused)} were not used by "
                  "any solver (misspelt? PETSc ignores the options it does not know)",
                  file=sys.stderr)


def _dispatch(args, comm) -> int:
    """`_command` after the PETSc options are in."""
    from .scene import SceneError, load_scene

    try:
        scene = load_scene(args.scene)
    except (SceneError, OSError) as err:
        if MPI.COMM_WORLD.rank == 0:  # the path once: a SceneError's message starts with it
            why = err if isinstance(err, SceneError) else f"{args.scene}: {err.strerror}"
            print(f"ferrofem: {why}", file=sys.stderr)
        return 2
    if args.cmd in ("run", "study"):  # PETSc options PETSc refuses: before the mesh is built
        from .linalg import petsc_options_problem

        given = dict(scene.solver.petsc)
        given.update(_command_line_options(args.petsc_rest))
        problem = petsc_options_problem(given)
        if problem is not None:
            if comm.rank == 0:
                print(f"ferrofem: PETSc options ([solver.petsc] or the command line): "
                      f"{problem}", file=sys.stderr)
            return 2
    if args.cmd == "study":
        return _study(scene, args)
    if args.cmd == "check":
        if comm.rank == 0:
            print(scene.to_toml())
        return 0
    if args.cmd == "mesh":
        from .meshing import MeshError, build_mesh, mesh_summary

        if comm.rank == 0:
            try:
                info = build_mesh(scene, force=args.force)
            except MeshError as err:
                print(f"ferrofem: {err}", file=sys.stderr)
                return 3
            print(mesh_summary(info))
        return 0
    from .errors import SolveError
    from .meshing import MeshError
    from .run import run_relax
    from .rundir import RunDirInUse

    args.solved = True
    try:
        if scene.load.kind == "relax":
            from .protocol import ResumeError

            try:
                s = run_relax(scene, args.out, comm, resume=args.resume)
            except (ResumeError, RunDirInUse) as err:
                if comm.rank == 0:
                    print(f"ferrofem: {err}", file=sys.stderr)
                return 2
            if s["status"].startswith("interrupted"):
                if comm.rank == 0:
                    print(f"ferrofem: {s['status']} (continue with --resume)", file=sys.stderr)
                return 1
        else:
            from .protocol import ResumeError, run_stretch

            try:
                s = run_stretch(scene, args.out, comm, resume=args.resume,
                                checkpoint_every=args.checkpoint_every,
                                checkpoint_minutes=args.checkpoint_minutes,
                                matrix_every=args.matrix_every,
                                keep_hard=not args.no_keep_hard)
            except (ResumeError, RunDirInUse) as err:
                if comm.rank == 0:
                    print(f"ferrofem: {err}", file=sys.stderr)
                return 2
            if comm.rank == 0 and not args.quiet:
                print(f"ferrofem: {args.scene} -> {args.out}: {s['status']}, {s['steps']} "
                      f"steps, L0 = {s['L0']:.6g}, {s['dofs']['reduced']} unknowns, "
                      f"{s['newton_its']} Newton iterations, {s['wall_s']:.1f} s")
            if not s["status"].startswith("completed"):
                if comm.rank == 0:
                    print(f"ferrofem: {s['status']} (everything up to there is in {args.out}; "
                          f"{_after_a_stop(s['status'])})", file=sys.stderr)
                return 1
            return 0
    except (SolveError, MeshError) as err:
        if comm.rank == 0:
            print(f"ferrofem: {err}", file=sys.stderr)
        return 1
    if comm.rank == 0 and not args.quiet:
        its = sum(c["iterations"] for c in s["convergence"])
        chord = sum(c.get("chord_iterations", 0) for c in s["convergence"])
        st = s["stability"]
        verified = ("a verified minimum" if st["stable"] else "not verified as a minimum") + (
            f" (a saddle escaped in {st['tries']} tries)" if st["tries"] else "")
        print(f"ferrofem: {args.scene} -> {args.out}: {s['status']}, {verified}, "
              f"{s['dofs']['reduced']} unknowns, {its} Newton + {chord} chord iterations, "
              f"{s['wall_s']:.1f} s")
    return 0


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split(",") if x.strip())


def _study(scene, args) -> int:
    from . import study
    from .scene import SceneError

    if MPI.COMM_WORLD.size > 1:
        print("ferrofem study: run it serially (each variant is its own process)",
              file=sys.stderr)
        return 2
    try:
        if args.max_strain is not None:
            load = {**scene.to_dict()["load"], "max_strain": args.max_strain}
            load["step"] = min(load["step"], args.max_strain)
            scene = scene.replace(load=load)
        vs, skipped = study.variants(
            scene, _floats(args.sizes), tuple(int(d) for d in _floats(args.degrees)),
            _floats(args.far_sizes), _floats(args.atols), _floats(args.steps),
            elements=[e.strip() for e in args.elements.split(",") if e.strip()] or None,
            gap_sizes=_floats(args.gap_sizes),
            energies=[e.strip() for e in args.energies.split(",") if e.strip()],
            flat=args.flat)
    except (SceneError, ValueError) as err:
        print(f"ferrofem study: {err}", file=sys.stderr)
        return 2
    for name, why in skipped:
        print(f"ferrofem study: skipping {name}: {why}", file=sys.stderr)
    results = study.study(scene, args.out, vs, timeout=args.timeout, skipped=skipped)
    if not args.quiet:
        print((args.out / "study.md").read_text())
    return 0 if any(r["status"] == "completed" for r in results) else 1


if __name__ == "__main__":
    run_command()
