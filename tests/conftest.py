"""Shared fixtures: pyEIT meshes and protocols at fixed seeds (session-scoped, built once),
and the Dask cluster of the distributed tests.

pyEIT's distmesh draws from numpy's *global* RNG, so each mesh is built right after
``np.random.seed(seed)``; the global state is restored afterwards so that no test depends on
the order in which fixtures were first requested.
"""

from __future__ import annotations

import numpy as np
import pytest

# h0 -> element count at seed 0 with pyEIT 1.2.4 (checked when the fixtures are built):
# 0.15 -> 293 (the paper's ~290-element forward mesh), 0.212 -> 153 (the ~150-element
# inverse mesh), 0.0375 -> 5046 (the "about 5,000 elements" mesh of the issue).
PYEIT_H0 = {"293": 0.15, "153": 0.212, "5k": 0.0375}


def _pyeit_mesh(h0: float, seed: int = 0):
    pm = pytest.importorskip("pyeit.mesh")
    # pyEIT's distmesh only reads numpy's legacy global RNG, hence the legacy calls.
    state = np.random.get_state()  # noqa: NPY002
    try:
        np.random.seed(seed)  # noqa: NPY002
        return pm.create(16, h0=h0)
    finally:
        np.random.set_state(state)  # noqa: NPY002


@pytest.fixture(scope="session")
def paper_inverse_mesh():
    """The paper's inverse mesh from the package's own mesher: disk_mesh(16, h0=0.212),
    about 153 elements."""
    import eittrack_rs as et

    m = et.disk_mesh(16, h0=0.212)
    assert 140 <= m.n_elements <= 170
    return m


@pytest.fixture(scope="session")
def pyeit_create():
    """``pyeit_create(h0, seed)``: ``pyeit.mesh.create(16, h0)`` after seeding numpy's global
    RNG with ``seed`` (the global state is restored afterwards)."""
    return _pyeit_mesh


@pytest.fixture(scope="session")
def pyeit_mesh_293():
    """pyEIT unit disk, 16 point electrodes, h0 = 0.15, seed 0: 293 triangles."""
    m = _pyeit_mesh(PYEIT_H0["293"])
    assert 280 <= m.n_elems <= 300, m.n_elems
    return m


@pytest.fixture(scope="session")
def pyeit_mesh_153():
    """pyEIT unit disk, 16 point electrodes, h0 = 0.212, seed 0: 153 triangles."""
    m = _pyeit_mesh(PYEIT_H0["153"])
    assert 140 <= m.n_elems <= 160, m.n_elems
    return m


@pytest.fixture(scope="session")
def pyeit_mesh_5k():
    """pyEIT unit disk, 16 point electrodes, h0 = 0.0375, seed 0: about 5,000 triangles."""
    m = _pyeit_mesh(PYEIT_H0["5k"])
    assert 4500 <= m.n_elems <= 5500, m.n_elems
    return m


@pytest.fixture(scope="session")
def pyeit_protocol_opposite():
    """pyEIT ``protocol.create(16, 8, 1, "std")``: the paper's protocol, 192 rows."""
    protocol = pytest.importorskip("pyeit.eit.protocol")
    return protocol.create(16, dist_exc=8, step_meas=1, parser_meas="std")


@pytest.fixture(scope="session")
def pyeit_protocol_adjacent():
    """pyEIT ``protocol.create(16, 1, 1, "std")``: adjacent drive, 208 rows."""
    protocol = pytest.importorskip("pyeit.eit.protocol")
    return protocol.create(16, dist_exc=1, step_meas=1, parser_meas="std")


@pytest.fixture(scope="module")
def client():
    """The command's own local cluster (``distributed.connect``): two single-threaded worker
    processes, started once per module that asks for it (and stopped after it, so that no
    other test runs beside idle workers)."""
    pytest.importorskip("dask.distributed")
    from eittrack_rs.experiment.distributed import connect

    with connect(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def small_setup():
    """The multi-target scenario, short (150 frames) at 60 dB on a coarse state mesh (h0
    0.12): the several-target tests' sequences and model, built once per module."""
    from eittrack_rs.experiment.config import Config
    from eittrack_rs.experiment.multi import build_multi_setup

    return build_multi_setup(Config(reps=1, frames=150, snrs=(60.0,), state_h0=0.12))
