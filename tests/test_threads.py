"""The package's thread setting: results that do not depend on it, and its errors.

The kernels split independent pieces of work (rows of ``solve_many``, element blocks of the
Jacobian and dictionary, column blocks of K^-1, groups of Viterbi lanes and Kalman
sequences) in the same way whatever the number of threads, and each piece is computed on
one thread. So the reference for each result is the same call on one thread, and the
tolerance is zero: any difference in a bit means the number of threads changed the
arithmetic. Three threads are also tried, so that the work is split even on a one-CPU
machine where the default is one thread.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from checks import raises_named

import eittrack_rs as et
from eittrack_rs import _core
from eittrack_rs.track.hmm import core_transition

PYTHON_DIR = str(Path(et.__file__).resolve().parent.parent)


@pytest.fixture
def restore_threads():
    yield
    et.set_num_threads(None)


def under_each_setting(fn):
    """fn() with 1 thread, the default and 3 threads."""
    out = []
    for n in (1, None, 3):
        et.set_num_threads(n)
        out.append(fn())
    et.set_num_threads(None)
    return out


def assert_all_identical(results):
    first = results[0]
    for other in results[1:]:
        if isinstance(first, tuple):
            for a, b in zip(first, other):
                np.testing.assert_array_equal(a, b)
        else:
            np.testing.assert_array_equal(first, other)


@pytest.fixture(scope="module")
def big_model():
    """ring_disk(40): 9,600 elements (5 Jacobian tasks) and 4,801 nodes (19 column blocks
    of K^-1, 19 dictionary tasks)."""
    return et.ForwardModel(et.ring_disk_mesh(40, 16))


def test_forward_kernels_do_not_depend_on_threads(big_model, restore_threads):
    """solve, solve_many (also with its own ``threads=``), jacobian, dictionary."""
    n = big_model.mesh.n_elements
    rng = np.random.default_rng(0)
    sigma = 1.0 + 0.5 * rng.random(n)
    sigmas = 1.0 + 0.5 * rng.random((5, n))
    assert_all_identical(under_each_setting(lambda: big_model.solve(sigma)))
    many = under_each_setting(lambda: big_model.solve_many(sigmas))
    assert_all_identical(many)
    for threads in (1, 2, 4):
        np.testing.assert_array_equal(big_model.solve_many(sigmas, threads=threads), many[0])
    assert_all_identical(under_each_setting(lambda: big_model.jacobian(sigma)))
    assert_all_identical(under_each_setting(lambda: big_model.dictionary(sigma, 50.0)))


def test_viterbi_batch_and_kalman_do_not_depend_on_threads(pyeit_mesh_153, restore_threads):
    """viterbi_batch of 21 sequences (3 lane groups, one partial), Kalman filtering of 70
    sequences (3 tasks of 32, one partial), and the reconstruction products."""
    mesh = et.Mesh.from_pyeit(pyeit_mesh_153)
    rng = np.random.default_rng(1)
    trans = core_transition(et.transition_matrix(mesh))
    log_pi = np.log(trans.stationary())
    le = np.log(rng.random((21, 40, mesh.n_elements)))
    assert_all_identical(under_each_setting(lambda: _core.viterbi_batch(le, trans, log_pi)))
    kf = et.KalmanFilter(mesh)
    y = rng.normal(size=(70, 30, kf.protocol.n_meas)) * 1e-3
    assert_all_identical(under_each_setting(lambda: kf.filter(y)))
    assert_all_identical(under_each_setting(lambda: kf.locate(y)))
    h = et.jac_matrix(kf.J, 0.01)
    frames = y.reshape(-1, kf.protocol.n_meas)
    assert_all_identical(under_each_setting(lambda: _core.reconstruct_frames(h, frames)))
    np.testing.assert_allclose(_core.reconstruct_frames(h, frames), frames @ h.T, rtol=1e-12)


def test_et_track_batch_does_not_depend_on_threads(restore_threads):
    """A batch of sequences runs side by side on the package's threads: each result is the
    single-thread one, in order (three sequences, so that three threads all get one)."""
    mesh = et.ring_disk_mesh(4)
    rng = np.random.default_rng(1)
    y = rng.normal(size=(3, 40, et.Protocol.opposite_adjacent(16).n_meas)) * 1e-3

    def run():
        out = et.track(y, mesh, state_mesh=None)
        return tuple(np.concatenate([r.centers.ravel(), r.spread, [r.info["step"]]]) for r in out)

    assert_all_identical(under_each_setting(run))


def test_setting_round_trip(restore_threads):
    """get_num_threads reports what was set; None restores the default, the CPUs this
    process may run on (os.sched_getaffinity, where the platform has it)."""
    et.set_num_threads(3)
    assert et.get_num_threads() == 3
    et.set_num_threads(np.int64(2))
    assert et.get_num_threads() == 2
    et.set_num_threads(None)
    if hasattr(os, "sched_getaffinity"):
        assert et.get_num_threads() == len(os.sched_getaffinity(0))


@pytest.mark.parametrize("bad", [0, -1, 1025, 2**70])
def test_bad_values_are_refused_by_name(bad, restore_threads):
    before = et.get_num_threads()
    raises_named(et.EitError, "n", et.set_num_threads, bad)
    assert et.get_num_threads() == before


@pytest.mark.parametrize("bad", [2.5, "2", True, [2]])
def test_non_integers_are_refused_by_name(bad, restore_threads):
    raises_named(TypeError, "n", et.set_num_threads, bad)


def test_solve_many_threads_argument_is_checked(big_model):
    sigmas = np.ones((2, big_model.mesh.n_elements))
    raises_named(et.EitError, "threads", big_model.solve_many, sigmas, threads=0)


def run_python(code: str, **env) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k != "EITTRACK_NUM_THREADS"}
    full.update(env)
    full["PYTHONPATH"] = PYTHON_DIR + os.pathsep + full.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, "-c", code], env=full, capture_output=True, text=True, timeout=120
    )


def test_env_var_sets_the_pool_at_import():
    """EITTRACK_NUM_THREADS=3: the setting is 3 and a parallel kernel runs on exactly 3
    threads named eittrack-* (counted in /proc on Linux); RAYON_NUM_THREADS, which sizes
    rayon's global pool, changes nothing."""
    code = (
        "import os, eittrack_rs as et\n"
        "m = et.ForwardModel(et.ring_disk_mesh(30, 16)); m.jacobian(1.0)\n"
        "names = []\n"
        "if os.path.isdir('/proc/self/task'):\n"
        "    for t in os.listdir('/proc/self/task'):\n"
        "        names.append(open(f'/proc/self/task/{t}/comm').read().strip())\n"
        "print(et.get_num_threads(), sum(n.startswith('eittrack-') for n in names), len(names))\n"
    )
    r = run_python(code, EITTRACK_NUM_THREADS="3", RAYON_NUM_THREADS="1")
    assert r.returncode == 0, r.stderr
    setting, pool, _ = map(int, r.stdout.split())
    assert setting == 3
    if os.path.isdir("/proc/self/task"):
        assert pool == 3
    r = run_python("import eittrack_rs as et; print(et.get_num_threads())", EITTRACK_NUM_THREADS="")
    assert r.returncode == 0, r.stderr
    if hasattr(os, "sched_getaffinity"):
        assert int(r.stdout) == len(os.sched_getaffinity(0))


@pytest.mark.parametrize("bad", ["0", "-2", "2.5", "many", "5000"])
def test_bad_env_var_fails_the_import_by_name(bad):
    r = run_python("import eittrack_rs", EITTRACK_NUM_THREADS=bad)
    assert r.returncode != 0
    last = r.stderr.strip().splitlines()[-1]
    assert "EitError: EITTRACK_NUM_THREADS:" in last, r.stderr
    assert "Traceback" in r.stderr  # an exception, not an abort
