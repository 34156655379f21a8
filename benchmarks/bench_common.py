"""What several benchmarks share: console logging, and a scene varied by coupling, field, seed."""

import logging
from pathlib import Path

from ferrofem.scene import Scene, load_scene

TOP = Path(__file__).resolve().parents[1]


def log_to_console(comm) -> None:
    """INFO from rank 0 (WARNING from the others), timestamped; UFL and FFCx quiet."""
    logging.basicConfig(level=logging.INFO if comm.rank == 0 else logging.WARNING,
                        format="%(asctime)s %(name)s: %(message)s", datefmt="%H:%M:%S",
                        force=True)
    for noisy in ("UFL", "FFCX"):
        logging.getLogger(noisy).setLevel(logging.WARNING)


def add_scene_args(ap, coupling: str = "cov-aligned") -> None:
    """--scene (default the paper's sample), --coupling, --field, --seed."""
    ap.add_argument("--scene", default=str(TOP / "scenes" / "paper_stretch.toml"))
    ap.add_argument("--coupling", default=coupling)
    ap.add_argument("--field", default="0,0,0", help="B in B0, as x,y,z")
    ap.add_argument("--seed", type=int, default=1)


def varied_scene(args) -> tuple[Scene, dict]:
    """The scene of `add_scene_args`' options, and its dict (for further changes)."""
    sc = load_scene(args.scene)
    d = sc.to_dict()
    d["magnetics"].update(coupling=args.coupling,
                          field=[float(v) for v in args.field.split(",")])
    d["chains"].update(seed=args.seed)
    return sc.replace(magnetics=d["magnetics"], chains=d["chains"]), d
