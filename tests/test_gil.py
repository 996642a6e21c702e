"""Long calls into the extension release the GIL: another Python thread runs meanwhile.

The check is not a timing: with the interpreter's switch interval raised far above the
length of any call here, a thread that holds the GIL is never made to hand it over, so a
second thread can advance its counter during a call only if the call itself released the
GIL. A pure-Python loop of the same length is the control: there the counter must stand
still, which shows the method can fail.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

import eittrack_rs as et
from eittrack_rs import _core


def other_thread_ran_during(call) -> bool:
    """Whether a second Python thread ran Python code while ``call()`` ran in this one."""
    count = [0]
    stop, started = threading.Event(), threading.Event()

    def spin():
        started.set()
        while not stop.is_set():
            count[0] += 1
            # A short sleep lets this thread hand the GIL back at once when it is waited for.
            time.sleep(1e-4)

    old = sys.getswitchinterval()
    sys.setswitchinterval(30.0)
    th = threading.Thread(target=spin)
    try:
        th.start()
        started.wait()
        before = count[0]
        call()
        after = count[0]
    finally:
        stop.set()
        th.join()
        sys.setswitchinterval(old)
    return after > before


@pytest.fixture(scope="module")
def big():
    """A 49,686-element structured disk (its forward model takes tens of milliseconds)."""
    return et.ring_disk_mesh(91)


def _online_args(mesh, lag):
    """An online HMM over the mesh's elements with 64 random unit weight rows, and a frame."""
    rng = np.random.default_rng(0)
    w = rng.normal(size=(mesh.n_elements, 64))
    w /= np.linalg.norm(w, axis=1)[:, None]
    t = _core.Transition.neighbour(mesh)
    args = (t, w, "likelihood", mesh.centroids, lag, np.log(t.stationary()))
    return args, rng.normal(size=64)


def test_control_a_call_that_holds_the_gil_is_seen_as_holding_it():
    def python_loop():
        end = time.perf_counter() + 0.05
        while time.perf_counter() < end:
            pass

    assert not other_thread_ran_during(python_loop)


def test_forward_model_construction_releases_the_gil(big):
    prot = et.Protocol.opposite_adjacent(16)
    assert other_thread_ran_during(lambda: _core.ForwardModel(big, prot))
    assert other_thread_ran_during(lambda: et.ForwardModel(big, prot))


@pytest.mark.parametrize(
    "name",
    [
        "Mesh",
        "ring_disk",
        "adjacency_csr",
        "neighbour_stationary",
        "Transition.neighbour",
        "Transition.gaussian",
        "Transition",
        "neighbour_state_matrix",
    ],
)
def test_mesh_and_transition_kernels_release_the_gil(big, name):
    electrodes = [list(e) for e in big.electrodes]
    csc = _core.Transition.neighbour(big).csc() if name == "Transition" else None
    small = _core.Transition.neighbour(et.ring_disk_mesh(20))  # 2,400 states, dense A
    calls = {
        "Mesh": lambda: _core.Mesh(big.nodes, big.elements, electrodes),
        "ring_disk": lambda: _core.ring_disk(91, 16),
        "adjacency_csr": big.adjacency_csr,
        "neighbour_stationary": lambda: _core.neighbour_stationary(big),
        "Transition.neighbour": lambda: _core.Transition.neighbour(big),
        "Transition.gaussian": lambda: _core.Transition.gaussian(big, 0.01),
        "Transition": lambda: _core.Transition(big.n_elements, *csc),
        "neighbour_state_matrix": lambda: _core.neighbour_state_matrix(small),
    }
    assert other_thread_ran_during(calls[name])


def test_online_hmm_construction_update_and_flush_release_the_gil(big):
    args, y = _online_args(big, lag=8)
    assert other_thread_ran_during(lambda: _core.OnlineHmm(*args))
    h = _core.OnlineHmm(*args)
    for _ in range(8):
        h.update(y)
    assert other_thread_ran_during(lambda: h.update(y))
    assert other_thread_ran_during(h.flush)
