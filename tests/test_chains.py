"""Free moments in chains embedded in the matrix (paper Sec. III, Fig. 2a).

The example scenes `scenes/chain8.toml` and `scenes/two_free_chains.toml`, on a coarser mesh.
"""

from pathlib import Path

from mpi4py import MPI

import numpy as np

from ferrofem.ferrogel import Ferrogel
from ferrofem.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"
COARSE = {"size": 0.5, "far_size": 1.0}


def equilibrated(name, **magnetics):
    sc = load_scene(SCENES / name)
    mag = {"coupling": sc.magnetics.coupling, "moment": sc.magnetics.moment, **magnetics}
    sc = sc.replace(mesh=COARSE, magnetics=mag)
    fg = Ferrogel(sc, MPI.COMM_WORLD)
    fg.equilibrate()
    out = {"m": fg.terms[0].moments(fg.q_aug()) / sc.magnetics.moment,
           "U": fg.q.reshape(-1, 6)[:, :3].copy(), "E": fg.energy(), "min_J": fg.min_det_F(),
           "residual": fg.records[-1].residual_norms[-1], "chains": sc.chain_ids}
    fg.destroy()
    return out


def test_free_chain_of_8_aligns_head_to_tail():
    """All eight moments along the chain axis, one direction; the chain contracts."""
    r = equilibrated("chain8.toml")
    m = r["m"]
    assert np.all(np.abs(m[:, 0]) > 0.99), m
    assert np.all(np.sign(m[:, 0]) == np.sign(m[0, 0]))
    U = r["U"]
    assert U[-1, 0] - U[0, 0] < -1e-3  # head-to-tail attraction shortens the chain
    assert np.all(np.diff(U[:, 0]) < 0)  # every gap closes a little
    assert r["min_J"] > 0


def test_two_adjacent_free_chains_order_antiparallel():
    """Each chain head-to-tail, the two chains opposite (Fig. 2a); lower energy than parallel.

    The all-+x start (magnetics.initial = "x") stays in the parallel state, a local minimum
    of higher total energy: the moment search is what finds the antiparallel order.
    """
    r = equilibrated("two_free_chains.toml")
    m, ids = r["m"], np.asarray(r["chains"])
    signs = [np.sign(m[ids == c, 0]) for c in np.unique(ids)]
    assert len(signs) == 2
    for s in signs:
        assert np.all(s == s[0])
    assert signs[0][0] == -signs[1][0]
    inner = np.concatenate([np.flatnonzero(ids == c)[1:-1] for c in np.unique(ids)])
    assert np.all(np.abs(m[inner, 0]) > 0.95)  # only the chain ends splay (flux closure)
    par = equilibrated("two_free_chains.toml", initial="x")
    assert np.all(par["m"][:, 0] > 0.9)
    assert r["E"] < par["E"]
