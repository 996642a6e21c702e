"""No input crashes a ``_core`` entry point.

Hypothesis drives every entry point of the extension (functions, constructors, methods)
with arguments that are mostly valid and, argument by argument, wrong: wrong shapes and
ranks, dtypes (int, float32, complex, object, bool), NaN and +/-inf, negative, out-of-range
and 64-bit-overflowing indices and sizes, empty arrays, Fortran-ordered and non-contiguous
arrays, and broadcast views whose C-ordered copy would take terabytes. Only ``EitError`` /
``ValueError`` / ``TypeError`` may come out, naming an argument of the call (the message
leads with ``name:``, or pyo3's note "while processing 'name'"); a returned result holds no
NaN, and a call given a NaN must not return. A valid call must return.

An abort (a failed allocation, a panic) would take the interpreter with it, so the examples
run in child interpreters, one per group of entry points (``python test_no_crash.py GROUP``),
each a deterministic batch (``derandomize=True``, bounded ``max_examples``); the parent
test checks the child's exit status and shows its stderr. The crashes reported in issue 10
are fixed examples (``test_issue_10_crashes``).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from no_crash_multi import child_multi  # noqa: F401 (a group, found by name)
from no_crash_support import Call, fixtures, given_examples, has_nan, strategies

GROUPS = ("model", "forward", "hmm", "filters", "simulated", "multi")


def _run_child(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, __file__, *args],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "EITTRACK_NUM_THREADS": "2"},
    )


@pytest.mark.parametrize("group", GROUPS)
def test_no_input_crashes(group):
    proc = _run_child(group)
    assert proc.returncode == 0, (
        f"group {group!r}: exit status {proc.returncode}\n{proc.stdout[-2000:]}\n"
        f"{proc.stderr[-6000:]}"
    )


def test_issue_10_crashes():
    """The crashes issue 10 reported, each now a named error (run in a child too)."""
    proc = _run_child("issue10")
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stderr[-6000:]}"


# --- the groups, run in the child interpreter ----------------------------------------


def child_model():
    from hypothesis import strategies as st

    arrays, scalars, counts = strategies()
    _core, mesh, prot, _, _, _ = fixtures()
    nodes, elements = mesh.nodes, mesh.elements
    electrodes = [e.tolist() for e in mesh.electrodes]
    call = Call(["nodes", "elements", "electrodes"])
    bad_electrodes = st.sampled_from(
        [
            electrodes,
            [[-1]] + electrodes[1:],
            [[2**63]] + electrodes[1:],
            [[10**30]],
            [],
            [[0]],
            [[0.5], [1]],
            "ab",
            None,
            [[electrodes[0][0]]] * 2,
            [[0, 1, 2, 3]] * 2,
        ]
    )

    @given_examples(arrays(nodes), arrays(elements, index=True), bad_electrodes, n=80)
    def mesh_new(nd, el, ec):
        out = call(_core.Mesh, nd[1] or el[1], nodes=nd[0], elements=el[0], electrodes=ec)
        if out is not None:
            for name in (
                "n_elements",
                "n_nodes",
                "nodes",
                "elements",
                "electrodes",
                "centroids",
                "areas",
                "boundary_edges",
                "n_reoriented",
            ):
                assert not has_nan(getattr(out, name))
            out.adjacency_csr()

    call_rd = Call(["n_rings", "n_electrodes"])

    @given_examples(counts(3), counts(8))
    def ring_disk(r, e):
        call_rd(_core.ring_disk, n_rings=r, n_electrodes=e)

    drive = prot.drive_pairs.tolist()
    meas = [p.tolist() for p in prot.meas_pairs]
    call_p = Call(["drive_pairs", "meas_pairs", "n_electrodes", "dist_exc", "step_meas"])
    bad_pairs = st.sampled_from(
        [
            drive,
            [[0, -1]] + drive[1:],
            [[0, 2**63]],
            [[0, 10**30]],
            [],
            [[0]],
            [[0, 0]],
            [[0, 1, 2]],
            None,
            "ab",
            [[0.0, 1.0]],
        ]
    )
    bad_meas = st.sampled_from([meas, [[[1, -2]]] * len(drive), [[]] * len(drive), [], None])

    @given_examples(bad_pairs, bad_meas, st.one_of(st.none(), counts(8)))
    def protocol_new(d, ms, n):
        p = call_p(_core.Protocol, drive_pairs=d, meas_pairs=ms, n_electrodes=n)
        if p is not None:
            p.rows(), p.drive_pairs, p.meas_pairs, p.n_meas, p.n_electrodes

    @given_examples(counts(8), counts(4), counts(1))
    def pyeit_std(n, d, s):
        call_p(_core.Protocol.pyeit_std, n_electrodes=n, dist_exc=d, step_meas=s)

    return [mesh_new, ring_disk, protocol_new, pyeit_std]


def child_forward():
    from hypothesis import strategies as st

    arrays, scalars, counts = strategies()
    _core, mesh, prot, fm, _, _ = fixtures()
    e = mesh.n_elements
    sigma = np.linspace(0.5, 2.0, e)
    cem = _core.Mesh(mesh.nodes, mesh.elements, [[13, 14], [16, 17]])
    call_fm = Call(["mesh", "protocol", "contact_impedance"])

    @given_examples(
        st.sampled_from([mesh, cem, prot, None, "m"]),
        st.sampled_from([prot, _core.Protocol.pyeit_std(16, 8, 1), mesh, None]),
        st.one_of(st.none(), arrays([0.01, 0.02])),
    )
    def forward_new(m, p, z):
        call_fm(
            _core.ForwardModel,
            z[1] if z else False,
            mesh=m,
            protocol=p,
            contact_impedance=z[0] if z else None,
        )

    call_s = Call(["sigma", "sigmas", "threads", "background", "target", "protocol"])

    @given_examples(arrays(sigma), arrays(np.stack([sigma, 2 * sigma])), counts(2), scalars(3.0))
    def forward_methods(s, ss, threads, target):
        call_s(fm.solve, s[1], sigma=s[0])
        call_s(fm.jacobian, s[1], sigma=s[0])
        call_s(fm.solve_many, ss[1], sigmas=ss[0], threads=threads)
        call_s(fm.dictionary, s[1] or target[1], background=s[0], target=target[0])

    jac = fm.jacobian(sigma)
    call_j = Call(["jac", "lam", "p", "J"])

    @given_examples(arrays(jac), scalars(0.1), scalars(0.5))
    def jac_matrix(j, lam, p):
        call_j(_core.jac_matrix, j[1] or lam[1] or p[1], jac=j[0], lam=lam[0], p=p[0])

    return [forward_new, forward_methods, jac_matrix]


def child_hmm():
    from hypothesis import strategies as st

    arrays, scalars, counts = strategies()
    _core, mesh, _, _, tr, m = fixtures()
    ptr, idx, val = tr.csc()
    call_t = Call(["n", "indptr", "indices", "data", "transition"])

    @given_examples(counts(m), arrays(ptr, index=True), arrays(idx, index=True), arrays(val), n=80)
    def transition_new(n, p, i, d):
        t = call_t(_core.Transition, d[1], n=n, indptr=p[0], indices=i[0], data=d[0])
        if t is not None:
            assert not has_nan(t.csc())
            call_t(t.stationary)

    call_g = Call(["mesh", "step", "cutoff"])

    @given_examples(scalars(0.3), scalars(3.0))
    def transition_gaussian(step, cutoff):
        t = call_g(
            _core.Transition.gaussian,
            step[1] or cutoff[1],
            mesh=mesh,
            step=step[0],
            cutoff=cutoff[0],
        )
        if t is not None:
            t.stationary()
        call_g(_core.neighbour_stationary, mesh=mesh)
        call_g(_core.Transition.neighbour, mesh=mesh)

    rng = np.random.default_rng(0)
    le = np.log(rng.uniform(0.01, 1.0, (5, m)))
    lp = np.full(m, -np.log(m))
    names = ["log_emission", "transition", "log_prior", "smooth", "positions"]
    call_v = Call(names)
    trs = st.sampled_from([tr, tr, mesh, None, le])

    @given_examples(arrays(le), trs, arrays(lp), arrays(np.stack([le, le])), arrays(mesh.centroids))
    def sequences(e, t, p, eb, pos):
        nan = e[1] or p[1]
        call_v(_core.viterbi, nan, log_emission=e[0], transition=t, log_prior=p[0])
        call_v(
            _core.forward_backward,
            nan,
            log_emission=e[0],
            transition=t,
            log_prior=p[0],
            smooth=False,
        )
        nan = eb[1] or p[1]
        call_v(_core.viterbi_batch, nan, log_emission=eb[0], transition=t, log_prior=p[0])
        call_v(
            _core.posterior_mean_batch,
            nan or pos[1],
            log_emission=eb[0],
            transition=t,
            log_prior=p[0],
            positions=pos[0],
        )

    call_f = Call(["transition", "log_p", "log_em"])

    @given_examples(arrays(lp), arrays(le[0]))
    def forward_step(p, e):
        call_f(_core.forward_step, p[1] or e[1], transition=tr, log_p=p[0], log_em=e[0])

    call_e = Call(["recon", "log_pi", "floor", "sign"])
    x = rng.normal(size=(4, m))

    @given_examples(arrays(x), arrays(lp), scalars(1e-9), scalars(1.0))
    def paper_log_emission(r, p, fl, sg):
        call_e(
            _core.paper_log_emission,
            r[1] or p[1] or fl[1] or sg[1],
            recon=r[0],
            log_pi=p[0],
            floor=fl[0],
            sign=sg[0],
        )

    call_l = Call(["y", "d", "variance", "h"])
    y, d = rng.normal(size=(4, 6)), rng.normal(size=(m, 6))

    @given_examples(arrays(y), arrays(d), scalars(0.5))
    def likelihood_and_frames(yy, dd, var):
        call_l(
            _core.profiled_log_likelihood,
            yy[1] or dd[1] or var[1],
            y=yy[0],
            d=dd[0],
            variance=var[0],
        )
        call_l(_core.reconstruct_frames, yy[1] or dd[1], h=dd[0], y=yy[0])

    call_n = Call(["transition"])

    @given_examples(trs, n=10)
    def state_matrix(t):
        call_n(_core.neighbour_state_matrix, transition=t)

    return [
        transition_new,
        transition_gaussian,
        sequences,
        forward_step,
        paper_log_emission,
        likelihood_and_frames,
        state_matrix,
    ]


def child_filters():
    from hypothesis import strategies as st

    arrays, scalars, counts = strategies()
    _core, mesh, _, fm, tr, m = fixtures()
    a = _core.neighbour_state_matrix(tr)
    jac = fm.jacobian(np.ones(m))
    jac /= np.abs(jac).max()
    call_k = Call(["a", "jac", "q", "r", "max_steps", "A", "J", "y", "t", "sign"])
    y = np.random.default_rng(1).normal(size=(2, 3, fm.n_meas))

    @given_examples(
        arrays(a),
        arrays(jac),
        scalars(1.0),
        scalars(1.0),
        counts(50),
        arrays(y),
        counts(2),
        scalars(1.0),
    )
    def kalman(aa, jj, q, r, steps, yy, t, sign):
        kf = call_k(
            _core.KalmanFilter,
            aa[1] or jj[1] or q[1] or r[1],
            a=aa[0],
            jac=jj[0],
            q=q[0],
            r=r[0],
            max_steps=steps,
        )
        if kf is None:
            kf = _core.KalmanFilter(a, jac, max_steps=50)
        call_k(kf.gain, t=t)
        call_k(kf.filter, yy[1], y=yy[0])
        call_k(kf.filter_argmax, yy[1] or sign[1], y=yy[0], sign=sign[0])
        assert kf.n_gains >= 1 and isinstance(kf.converged, bool)

    names = [
        "transition",
        "weights",
        "kind",
        "positions",
        "lag",
        "log_prior",
        "log_pi",
        "floor",
        "sign",
        "variance",
        "y",
        "emission",
    ]
    call_o = Call(names)
    w = np.random.default_rng(2).normal(size=(m, 6))
    lp = np.full(m, -np.log(m))
    pos = mesh.centroids

    @given_examples(
        arrays(w),
        st.sampled_from(["paper", "likelihood", "x", 3]),
        arrays(pos),
        counts(2),
        arrays(lp),
        arrays(lp),
        scalars(1e-9),
        scalars(1.0),
        scalars(0.5),
        arrays(np.ones(6)),
        n=80,
    )
    def online(ww, kind, p, lag, prior, log_pi, fl, sg, var, yy):
        paper = kind == "paper"
        nan = ww[1] or p[1] or prior[1] or (var[1] if not paper else log_pi[1] or fl[1] or sg[1])
        extra = dict(log_pi=log_pi[0], floor=fl[0], sign=sg[0]) if paper else {}
        hmm = call_o(
            _core.OnlineHmm,
            nan,
            transition=tr,
            weights=ww[0],
            kind=kind,
            positions=p[0],
            lag=lag,
            log_prior=prior[0],
            variance=var[0],
            **extra,
        )
        if hmm is None:
            hmm = _core.OnlineHmm(tr, w, "likelihood", pos, 2, lp)
        for _ in range(3):
            call_o(hmm.update, yy[1], y=yy[0])
        assert not has_nan(hmm.flush())
        call_o(hmm.reset, prior[1], log_prior=prior[0])
        assert not has_nan(hmm.log_likelihood)

    return [kalman, online]


def child_simulated():
    from hypothesis import strategies as st

    arrays, scalars, counts = strategies()
    _core, mesh, _, fm, tr, m = fixtures()
    d = fm.dictionary(np.ones(m), 2.0)
    v0 = fm.solve(np.ones(m))
    paths = np.arange(12).reshape(2, 6) % m
    seeds = np.array([1, 2], dtype=np.uint64)
    h = np.random.default_rng(3).normal(size=(m, fm.n_meas))
    lp = np.log(_core.neighbour_stationary(mesh))
    kf = _core.KalmanFilter(_core.neighbour_state_matrix(tr), fm.jacobian(np.ones(m)), max_steps=20)
    names = [
        "dictionary",
        "v0",
        "paths",
        "snr_db",
        "seeds",
        "h_jac",
        "kalman",
        "h_hmm",
        "transition",
        "log_pi",
        "floor",
        "sign",
    ]
    call = Call(names)

    @given_examples(
        arrays(d),
        arrays(v0),
        arrays(paths, index=True),
        scalars(20.0),
        st.sampled_from([seeds, seeds[:1], seeds.astype(np.int64), np.array([], np.uint64)]),
        n=60,
    )
    def frames(dd, vv, pp, snr, s):
        call(
            _core.noisy_frames,
            dd[1] or vv[1] or snr[1],
            dictionary=dd[0],
            v0=vv[0],
            paths=pp[0],
            snr_db=snr[0],
            seeds=s,
        )

    @given_examples(
        arrays(d),
        arrays(paths, index=True),
        arrays(h),
        st.sampled_from([kf, None, tr]),
        arrays(lp),
        scalars(1e-9),
        scalars(1.0),
        st.booleans(),
        n=60,
    )
    def tracked(dd, pp, hh, k, logpi, fl, sg, with_hmm):
        extra = dict(h_hmm=hh[0], transition=tr, log_pi=logpi[0], floor=fl[0]) if with_hmm else {}
        nan = dd[1] or hh[1] or sg[1] or (with_hmm and (logpi[1] or fl[1]))
        call(
            _core.track_simulated,
            nan,
            dictionary=dd[0],
            v0=v0,
            paths=pp[0],
            snr_db=20.0,
            seeds=seeds,
            h_jac=hh[0],
            kalman=k,
            sign=sg[0],
            **extra,
        )

    return [frames, tracked]


def child_issue10():
    """The issue's crashes, each a named EitError now, and their valid neighbours."""
    _core, mesh, _, _, tr, m = fixtures()

    def named(name, fn, *args, **kwargs):
        try:
            fn(*args, **kwargs)
        except _core.EitError as e:
            assert str(e).startswith(f"{name}:"), e
        else:
            raise AssertionError(f"{fn.__name__} accepted bad {name}")

    named("indptr", _core.Transition, 2, np.array([0, 3, 1]), np.array([0]), np.array([1.0]))
    pos, w, lp = mesh.centroids, np.ones((m, 4)), np.full(m, -np.log(m))
    named("lag", _core.OnlineHmm, tr, w, "likelihood", pos, 10**12, lp)
    named("positions", _core.OnlineHmm, tr, w, "likelihood", np.zeros((m, 0)), 2, lp)
    named("lag", _core.OnlineHmm, tr, w, "likelihood", pos, -1, lp)
    named("cutoff", _core.Transition.gaussian, mesh, 0.3, float("nan"))
    named("recon", _core.paper_log_emission, np.full((2, m), np.nan), lp, 1e-9, 1.0)
    d, v0 = np.ones((3, 4)), np.ones(4)
    d[1, 2] = np.nan
    named(
        "dictionary",
        _core.noisy_frames,
        d,
        v0,
        np.zeros((1, 2), np.int64),
        20.0,
        np.array([1], np.uint64),
    )
    y = np.ones((2, 4))
    y[0, 0] = np.nan
    named("y", _core.profiled_log_likelihood, y, np.ones((m, 4)), 1.0)
    import eittrack_rs as et

    named("lag", et.OnlineTracker, mesh, lag=10**12)
    # Valid calls still return.
    assert _core.OnlineHmm(tr, w, "likelihood", pos, 3, lp).update(np.ones(4))[0][1] < m
    assert _core.Transition.gaussian(mesh, 0.3, 3.0).n_states == m


if __name__ == "__main__":
    group = sys.argv[1]
    if group == "issue10":
        child_issue10()
        sys.exit(0)
    for case in globals()[f"child_{group}"]():
        print(f"running {group}.{case.__name__}", file=sys.stderr, flush=True)
        case()
