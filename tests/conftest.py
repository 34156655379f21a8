"""Shared fixtures: a per-session mesh cache and PETSc/MPI hygiene."""

import gc
import os
import sys
from pathlib import Path

from mpi4py import MPI

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(autouse=True, scope="session")
def _mesh_cache(tmp_path_factory):
    """Keep the test meshes in one temporary cache shared by the ranks of a run."""
    if "FERROFEM_MESH_DIR" not in os.environ:
        path = tmp_path_factory.getbasetemp() / "meshes" if MPI.COMM_WORLD.rank == 0 else None
        path = MPI.COMM_WORLD.bcast(str(path) if path else None, root=0)
        os.environ["FERROFEM_MESH_DIR"] = path
    yield


@pytest.fixture(autouse=True)
def _collect():
    """Free PETSc objects collectively after every test (PetscFinalize can hang otherwise)."""
    from petsc4py import PETSc

    yield
    gc.collect()
    PETSc.garbage_cleanup(MPI.COMM_WORLD)
    PETSc.garbage_cleanup(MPI.COMM_SELF)
    MPI.COMM_WORLD.barrier()
