"""Shared test set-up: DOLFINx must be imported after dolfinx_solver; collect PETSc objects."""

import gc

import dolfinx_solver  # noqa: F401

import pytest
from mpi4py import MPI


@pytest.fixture(autouse=True)
def _collect():
    yield
    gc.collect()
    MPI.COMM_WORLD.Barrier()
