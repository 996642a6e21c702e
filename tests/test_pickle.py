"""Every public object pickles to an equal object that computes the same results to the bit,
in this process and in a joblib (loky) worker process.

The reference is always the original object: pickling must not change a number, so arrays
are compared with ``np.array_equal`` (exact) and floats with ``==``, never a tolerance.
"""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
import scipy.sparse as sp

import eittrack_rs as et
from eittrack_rs import _core


def roundtrip(obj):
    return pickle.loads(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL))


@pytest.fixture(scope="module")
def mesh():
    return et.disk_mesh(16, h0=0.212)


@pytest.fixture(scope="module")
def frames(mesh):
    """40 noisy frames of a target walking over neighbouring elements (the model's own
    dictionary: these tests check reproduction, not accuracy)."""
    fwd = et.ForwardModel(mesh)
    d = fwd.dictionary(1.0, 1000.0) - fwd.solve(1.0)
    adj = mesh.adjacency().tolil().rows
    rng = np.random.default_rng(3)
    path = [int(rng.integers(mesh.n_elements))]
    for _ in range(39):
        path.append(int(rng.choice(adj[path[-1]])))
    y = d[path]
    return y + rng.normal(scale=0.05 * np.abs(y).mean(), size=y.shape)


def test_meshes_round_trip_with_their_orientation_and_geometry(mesh):
    """A mesh given with clockwise triangles unpickles with the same n_reoriented (it is
    rebuilt from the input as given) and the same arrays; core meshes stay core meshes."""
    tri = mesh.elements.copy()
    tri[::3] = tri[::3, ::-1]  # every third triangle clockwise
    flipped = et.Mesh(mesh.nodes, tri, mesh.electrodes)
    assert flipped.n_reoriented == len(tri[::3])
    for m in (mesh, flipped, _core.ring_disk(4, 8), et.ring_disk_mesh(5)):
        m2 = roundtrip(m)
        assert type(m2) is type(m)
        assert m2 == m and hash(m2) == hash(m) and not (m2 != m)
        assert m2.n_reoriented == m.n_reoriented
        for attr in ("nodes", "elements", "centroids", "areas", "boundary_edges"):
            assert np.array_equal(getattr(m2, attr), getattr(m, attr)), attr
        assert all(np.array_equal(a, b) for a, b in zip(m2.electrodes, m.electrodes))
        assert all(np.array_equal(a, b) for a, b in zip(m2.adjacency_csr(), m.adjacency_csr()))
    for proto in range(pickle.HIGHEST_PROTOCOL + 1):
        m2 = pickle.loads(pickle.dumps(flipped, protocol=proto))
        assert m2 == flipped and m2.n_reoriented == flipped.n_reoriented, proto
    # __eq__ compares content, so it can tell meshes apart.
    moved = et.Mesh(mesh.nodes * 1.5, mesh.elements, mesh.electrodes)
    assert moved != mesh and mesh != "a mesh"


def test_protocols_round_trip():
    for p in (
        et.Protocol.opposite_adjacent(16),
        et.Protocol.adjacent(8),
        _core.Protocol.pyeit_std(16, 8, 1),
        et.Protocol([[0, 2]], [[[1, 3], [3, 1]]], n_electrodes=6),
    ):
        p2 = roundtrip(p)
        assert type(p2) is type(p) and p2 == p and hash(p2) == hash(p)
        assert p2.n_electrodes == p.n_electrodes
        assert np.array_equal(p2.rows(), p.rows())
    assert et.Protocol.adjacent(16) != et.Protocol.opposite_adjacent(16)


def test_forward_models_round_trip_and_solve_to_the_bit(mesh):
    """Point electrodes (pyEIT mesh), CEM with per-electrode contact impedances, and a bare
    core model: voltages, Jacobian and dictionary equal to the bit after unpickling."""
    cem = et.disk_mesh(8, h0=0.2, electrode_width=0.3)
    z = np.linspace(0.01, 0.02, 8)
    models = [
        (et.ForwardModel(mesh), mesh),
        (et.ForwardModel(cem, contact_impedance=z), cem),
        (_core.ForwardModel(mesh, et.Protocol.adjacent(16)), mesh),
    ]
    for f, m in models:
        f2 = roundtrip(f)
        assert type(f2) is type(f)
        sigma = 1.0 + 0.5 * np.sin(np.arange(m.n_elements))
        assert np.array_equal(f2.solve(sigma), f.solve(sigma))
        assert np.array_equal(f2.jacobian(sigma), f.jacobian(sigma))
    f, f2 = models[1][0], roundtrip(models[1][0])
    assert np.array_equal(f2.contact_impedance, z) and f2.mesh == cem and f2.protocol == f.protocol
    assert np.array_equal(f2.dictionary(1.0, 10.0), f.dictionary(1.0, 10.0))
    # The wrapped mesh itself travels (not the core's copy): one object, shared.
    m2, f3 = roundtrip((mesh, models[0][0]))
    assert f3.mesh is m2


def test_transitions_round_trip_with_their_stationary_distribution(mesh):
    """neighbour and gaussian keep their closed-form stationary distribution (the weight
    totals travel, so it is not replaced by a power iteration that would differ in the last
    bits); a user matrix from CSC arrays stays a user matrix."""
    rng = np.random.default_rng(0)
    dense = rng.random((6, 6))
    dense /= dense.sum(axis=0)
    csc = sp.csc_matrix(dense)
    user = _core.Transition(6, csc.indptr.astype(np.int64), csc.indices.astype(np.int64), csc.data)
    le = rng.normal(size=(30, mesh.n_elements))
    for t in (_core.Transition.neighbour(mesh), _core.Transition.gaussian(mesh, 0.2), user):
        t2 = roundtrip(t)
        assert t2 == t and hash(t2) == hash(t)
        assert np.array_equal(t2.stationary(), t.stationary())
        assert all(np.array_equal(a, b) for a, b in zip(t2.csc(), t.csc()))
        if t.n_states == mesh.n_elements:
            lp = np.log(t.stationary())
            p1, s1 = _core.viterbi(le, t, lp)
            p2, s2 = _core.viterbi(le, t2, lp)
            assert np.array_equal(p1, p2) and s1 == s2
    nb = _core.Transition.neighbour(mesh)
    assert np.array_equal(roundtrip(nb).stationary(), _core.neighbour_stationary(mesh))
    # Without its totals the same matrix is another transition (power iteration).
    assert _core.Transition(mesh.n_elements, *nb.csc()) != nb


def test_kalman_filters_round_trip(mesh, frames):
    """The Python filter and the core one: the same gains, filtered states and argmax."""
    kf = et.KalmanFilter(mesh, q=0.5, r=2.0, initial_gains=30)
    kf2 = roundtrip(kf)
    assert (kf2.q, kf2.r, kf2.gains_, kf2.converged_) == (kf.q, kf.r, kf.gains_, kf.converged_)
    assert kf2.mesh == kf.mesh and np.array_equal(kf2.J, kf.J)
    assert np.array_equal(kf2.filter(frames), kf.filter(frames))
    assert np.array_equal(kf2.locate(frames), kf.locate(frames))
    core = kf._core
    core2 = roundtrip(core)
    assert (core2.n_gains, core2.converged, core2.max_steps) == (
        core.n_gains,
        core.converged,
        core.max_steps,
    )
    for t in range(core.n_gains):
        assert np.array_equal(core2.gain(t), core.gain(t))
    y = np.ascontiguousarray(frames[None])
    assert np.array_equal(core2.filter(y), core.filter(y))


def test_likelihood_emission_and_track_results_round_trip(mesh, frames):
    lik = et.LikelihoodEmission(mesh)
    lik2 = roundtrip(lik)
    assert np.array_equal(lik2.directions_, lik.directions_)
    assert np.array_equal(lik2.log_emission(frames), lik.log_emission(frames))
    assert (lik2.noise_var_, lik2.mismatch_var_) == (lik.noise_var_, lik.mismatch_var_)
    for res in (
        et.track_hmm(frames, mesh, return_posterior=True),
        et.track_hmm(frames, mesh, emission="likelihood", estimate="posterior_mean"),
        et.track_jac(frames, mesh),
    ):
        res2 = roundtrip(res)
        assert type(res2) is et.TrackResult
        # Every field, including any added later.
        for field in dataclasses.fields(res):
            a, b = getattr(res, field.name), getattr(res2, field.name)
            if isinstance(a, np.ndarray):
                assert np.array_equal(a, b) and a.dtype == b.dtype, field.name
            else:
                assert a == b, field.name


def _run_online(tracker, y):
    """Every estimate the tracker gives for frames ``y`` and then flush, as plain tuples."""
    out = []
    for yt in y:
        f, s = tracker.update(yt)
        out.append((f.frame, f.state, tuple(f.center)))
        out.append(None if s is None else (s.frame, s.state, tuple(s.center)))
    out += [(e.frame, e.state, tuple(e.center)) for e in tracker.flush()]
    return out, tracker.log_likelihood, tracker.frames_seen


@pytest.mark.parametrize(
    ("kwargs", "stop"),
    [
        (dict(lag=3), 10),
        (dict(lag=0, estimate="posterior_mean"), 5),
        (dict(lag=50), 12),  # the window still filling
        (dict(emission="likelihood", lag=4, estimate="posterior_mean"), 9),
        (dict(emission="likelihood", lag=4, noise_var=1e-6, mismatch_var=1e-6), 0),
    ],
)
def test_online_tracker_continues_identically_after_unpickling(mesh, frames, kwargs, stop):
    """Mid-sequence (``stop`` frames in), the unpickled tracker gives the same filtered,
    smoothed and flushed estimates and log-likelihood as the original, to the bit."""
    tr = et.OnlineTracker(mesh, **kwargs)
    if tr._core is None:
        tr.calibrate(frames)
    for yt in frames[:stop]:
        tr.update(yt)
    tr2 = roundtrip(tr)
    assert tr2.frames_seen == tr.frames_seen == stop
    assert tr2.log_likelihood == tr.log_likelihood
    assert _run_online(tr2, frames[stop:]) == _run_online(tr, frames[stop:])


def test_online_tracker_keeps_its_reset_prior_and_uncalibrated_state(mesh, frames):
    tr = et.OnlineTracker(mesh, lag=2)
    for yt in frames[:6]:
        tr.update(yt)
    tr.reset(prior=7)
    tr.update(frames[6])
    tr2 = roundtrip(tr)
    assert _run_online(tr2, frames[7:]) == _run_online(tr, frames[7:])
    # Not calibrated yet: it travels as it is, and calibrates the same afterwards.
    lik = et.OnlineTracker(mesh, emission="likelihood", lag=1)
    lik2 = roundtrip(lik)
    assert lik2._core is None
    lik.calibrate(frames)
    lik2.calibrate(frames)
    assert _run_online(lik2, frames) == _run_online(lik, frames)


def test_online_hmm_state_is_checked_on_unpickling(mesh, frames):
    """A state that update could not have left is refused by name (the window of a lag-2
    tracker after 5 frames has 3 rows, not 2)."""
    tr = et.OnlineTracker(mesh, lag=2)
    for yt in frames[:5]:
        tr.update(yt)
    fn, args, (alphas, emissions, within, frame, ll) = tr._core.__reduce__()
    assert alphas.shape == (3, mesh.n_elements) and within.shape == (3, 0) and frame == 5
    h = fn(*args)
    with pytest.raises(ValueError, match="alphas"):
        h.__setstate__((alphas[1:], emissions[1:], within[1:], frame, ll))
    with pytest.raises(ValueError, match="emissions"):
        h.__setstate__((alphas, emissions[:, :-1], within, frame, ll))
    with pytest.raises(ValueError, match="withins"):
        h.__setstate__((alphas, emissions, np.zeros((3, 4)), frame, ll))
    bad = alphas.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="alphas"):
        h.__setstate__((bad, emissions, within, frame, ll))
    h.__setstate__((alphas, emissions, within, frame, ll))
    assert h.frames_seen == 5 and h.log_likelihood == ll


def _use_in_worker(fwd, sigma, kf, tracker, y, stop):
    """What a worker does with the objects it was sent: solve, track, filter, continue.

    numpy's BLAS is pinned to one thread on both sides: loky gives its workers fewer BLAS
    threads than the parent has, and OpenBLAS's last bits depend on the thread count (the
    GMM and reconstruction products inside track_hmm), which is not what is tested here."""
    import threadpoolctl

    with threadpoolctl.threadpool_limits(1):
        return (
            fwd.solve(sigma),
            fwd.jacobian(sigma),
            et.track_hmm(y, fwd.mesh, estimate="posterior_mean").centers,
            kf.filter(y),
            _run_online(tracker, y[stop:]),
        )


def _equal(a, b):
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_equal(x, z) for x, z in zip(a, b))
    return a == b


def test_objects_sent_to_joblib_workers_give_the_in_process_results(mesh, frames):
    """Two loky worker processes get the objects (pickled by joblib) and use them; their
    results equal those computed here, to the bit."""
    joblib = pytest.importorskip("joblib")
    sigma = 1.0 + 0.3 * np.cos(np.arange(mesh.n_elements))
    fwd = et.ForwardModel(mesh)
    kf = et.KalmanFilter(mesh, initial_gains=len(frames))
    jobs = []
    for kwargs in (dict(lag=3), dict(emission="likelihood", lag=2)):
        tr = et.OnlineTracker(mesh, **kwargs)
        if tr._core is None:
            tr.calibrate(frames)
        for yt in frames[:8]:
            tr.update(yt)
        jobs.append((fwd, sigma, kf, tr, frames, 8))
    there = joblib.Parallel(n_jobs=2, backend="loky")(
        joblib.delayed(_use_in_worker)(*job) for job in jobs
    )
    # The workers had copies: the originals are as they were and give the reference here.
    assert [job[3].frames_seen for job in jobs] == [8, 8]
    here = [_use_in_worker(*job) for job in jobs]
    assert _equal(list(there), here)


def test_multi_target_objects_round_trip_and_continue_identically():
    """``JointLikelihood`` (rebuilt from its arguments on unpickling) gives ``track_multi``
    the same result to the bit; an ``OnlineMultiTracker`` pickled mid-sequence (its window
    part-filled) gives the same estimates as the original from there on."""
    from eittrack_rs.experiment.config import Config
    from eittrack_rs.experiment.multi import build_multi_setup, sequence

    s = build_multi_setup(Config(reps=1, frames=60, snrs=(40.0,), state_h0=0.15))
    _, y = sequence(s, 4, 0, 0)
    model2 = roundtrip(s.model)
    a = et.track_multi(y, None, model=s.model)
    b = et.track_multi(y, None, model=model2)
    np.testing.assert_array_equal(a.states, b.states)
    for ca, cb in zip(a.centers, b.centers):
        np.testing.assert_array_equal(ca, cb)
    assert roundtrip(a).tracks.keys() == a.tracks.keys()
    ot = et.OnlineMultiTracker(None, model=s.model, lag=3)
    ot.calibrate(y)
    for yt in y[:20]:
        ot.update(yt)
    ot2 = roundtrip(ot)

    def rest(tracker):
        return [
            None if o is None else (o[0], o[1].tolist(), o[2].tolist())
            for o in (tracker.update(yt) for yt in y[20:])
        ]

    assert rest(ot2) == rest(ot)
