# %% [markdown]
# # Archive the completed members of an ensemble
#
# A full member of the paper's sample costs an hour of this machine; its run directory
# (matrix series, checkpoints, every state) is tens of MB and is not committed. This keeps
# what the figures need — `steps.csv`, `summary.json`, `scene.toml`, `attempts.csv` and the
# particle states every 5 % strain — in `docs/data/ensemble_<mode>/` (about 1 MB a member),
# where the figure demos find it: an archived member is not run again and is plotted like
# one in the ensemble directory (`ensemble.locate`).
#
# Run: `python demos/archive_members.py --full` after members completed in
# `out/ensemble_full/`; `--ensemble DIR` and `--archive DIR` as for the figure demos.

"""Archive the completed members of an ensemble directory (compact, committable)."""

# %%
import sys

from figures_common import Demo, parser

from ferrofem import ensemble


def main(argv=None) -> int:
    """Archive what completed; print one line per member archived now."""
    args = parser(__doc__).parse_args(argv)
    args.plot_only = True
    demo = Demo("archive", args)
    if demo.comm.rank:
        return 0
    if not demo.runs.is_dir():
        print(f"no ensemble directory {demo.runs}", file=sys.stderr)
        return 1
    done = ensemble.archive(demo.runs, demo.archive)
    for name, size in done.items():
        print(f"  archived {name}: {size / 1e6:.2f} MB")
    print(f"{len(done)} member(s) archived now in {demo.archive}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
