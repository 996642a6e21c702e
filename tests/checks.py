"""Assertion helpers shared by the test modules."""

import os
import signal
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
import scipy.sparse as sp

import eittrack_rs as et
from eittrack_rs.experiment.simulation import neighbour_table, random_walk


def rel(a, b) -> float:
    """max |a - b| / max |b|: the relative error the tests' tolerances refer to."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / np.abs(b).max())


def raises_named(exc, name: str, fn, *args, **kwargs):
    """Asserts ``fn(*args)`` raises ``exc`` whose message starts with ``"name:"``."""
    with pytest.raises(exc) as info:
        fn(*args, **kwargs)
    msg = str(info.value)
    assert msg.startswith(f"{name}:"), f"message does not lead with {name!r}: {msg!r}"
    return msg


@contextmanager
def killing_a_busy_worker(client, when, timeout: float = 120):
    """While the block runs, SIGKILLs the process of a Dask worker that is running a task, once
    ``when()`` is true; yields the list of the killed pid (empty if the block ended first)."""
    killed, done = [], threading.Event()

    def kill_one():
        deadline = time.monotonic() + timeout
        while not killed and not done.is_set() and time.monotonic() < deadline:
            busy = [w for w, keys in client.processing().items() if keys]
            if busy and when():
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.01)

    t = threading.Thread(target=kill_one)
    t.start()
    try:
        yield killed
    finally:
        done.set()
        t.join()


def incidence_adjacency(mesh) -> np.ndarray:
    """Elements sharing an edge OR a node, from the element-node incidence (boolean E x E,
    zero diagonal): independent of the package's adjacency code."""
    el = np.asarray(mesh.elements)
    e, n = el.shape[0], int(el.max()) + 1
    b = sp.csr_matrix((np.ones(el.size), (np.repeat(np.arange(e), 3), el.ravel())), (e, n))
    s = (b @ b.T).toarray() > 0
    np.fill_diagonal(s, False)
    return s


def walk_frames(fwd_mesh, snr: float, reps: int, frames: int, seed: int, protocol=None):
    """The experiment's target (a random walk over the forward mesh's elements, 1000x
    conductive) with noise at ``snr``: frames (R, T, n) and the true positions (R, T, 2)."""
    rng = np.random.default_rng(seed)
    table, deg = neighbour_table(fwd_mesh)
    paths = random_walk(table, deg, rng.integers(fwd_mesh.n_elements, size=reps),
                        rng.random((reps, frames - 1)))  # fmt: skip
    fwd = et.ForwardModel(fwd_mesh, protocol)
    v = fwd.dictionary(1.0, 1000.0)[paths]
    v0 = fwd.solve(1.0)
    std = np.sqrt((v**2).mean(axis=-1, keepdims=True)) / 10 ** (snr / 20)
    y = v + std * rng.standard_normal(v.shape) - v0
    return y, fwd_mesh.centroids[paths]
