"""``test_no_crash.py``'s group for the several-target kernels (run in its child
interpreter like the others: ``python test_no_crash.py multi``)."""

from __future__ import annotations

import numpy as np
from no_crash_support import Call, fixtures, given_examples, strategies


def child_multi():
    """The several-target kernels: the joint model, the scan for one more target (with an
    amplitude prior and random-effect rows), the mixture, the joint fit and the blocked
    Viterbi; and a scan frame where no state gains (a zero residual), which once panicked."""
    from hypothesis import strategies as st

    arrays, scalars, counts = strategies()
    _core, mesh, _, fm, tr, m = fixtures()
    n = fm.n_meas
    rng = np.random.default_rng(2)
    call_j = Call(["forward", "background", "set", "sets", "target"])
    joint = _core.JointModel(fm, np.ones(m))
    sets = np.array([[0, 3], [1, -1], [-1, -1]], dtype=np.int64)

    @given_examples(
        st.sampled_from([fm, fm, mesh, None]),
        arrays(np.ones(m)),
        arrays(sets, index=True),
        scalars(10.0),
    )
    def joint_model(f, bg, ss, target):
        call_j(_core.JointModel, bg[1], forward=f, background=bg[0])
        call_j(joint.contributions, target[1], set=[0, 3], target=target[0])
        call_j(joint.contributions_batch, target[1], sets=ss[0], target=target[0])

    d = rng.normal(size=(m, n))
    d /= np.linalg.norm(d, axis=1)[:, None]
    scan = _core.TargetScan(d, np.ones(m))
    y, signal = rng.normal(size=(3, n)), 0.1 * rng.normal(size=(3, n))
    q = np.zeros((3, 2, n))
    q[:, 0, 0] = 1.0
    ridge = np.zeros((3, 1, n))
    ridge[:, 0, 1] = 0.5
    names = ["directions", "scales", "span", "y", "signal", "basis", "sigma2", "rho2", "dof"]
    call_s = Call([*names, "prior", "ridge"])

    @given_examples(arrays(d), arrays(np.ones(m)), n=30)
    def scan_new(dd, sc):
        call_s(_core.TargetScan, dd[1] or sc[1], directions=dd[0], scales=sc[0])

    priors = st.sampled_from([None, (1.0, 0.5), (0.0, 1.0), (1.0, float("nan")), "ab", (1.0,)])

    @given_examples(
        arrays(y),
        arrays(signal),
        arrays(q),
        scalars(0.5),
        arrays(np.array([0.0, 0.1])),
        scalars(4.0),
        priors,
        st.one_of(st.none(), arrays(ridge)),
        n=80,
    )
    def scan_frames(yy, ss, qq, s2, r2, dof, prior, rr):
        nan = yy[1] or ss[1] or qq[1] or s2[1] or r2[1] or dof[1] or bool(rr and rr[1])
        nan = nan or (isinstance(prior, tuple) and len(prior) == 2 and prior[1] != prior[1])
        call_s(
            scan.scan,
            nan,
            y=yy[0],
            signal=ss[0],
            basis=qq[0],
            sigma2=s2[0],
            rho2=r2[0],
            dof=dof[0],
            prior=prior,
            ridge=rr[0] if rr else None,
        )

    def scan_no_gain():
        present, absent = scan.scan(signal, signal, q, 0.5, np.array([0.0, 0.1]), 4.0)
        assert np.isfinite(present).all() and (present == absent[:, None]).all()

    call_m = Call(["resid2", "signal2", "sigma2", "rho2", "n_meas", "dof"])

    @given_examples(
        arrays(np.array([1.0, 2.0, 0.0])),
        arrays(np.array([0.5, 0.0, 3.0])),
        scalars(0.3),
        arrays(np.array([0.0, 0.2])),
        counts(n),
        scalars(4.0),
    )
    def mixture(a, b, s2, r2, nm, dof):
        call_m(
            _core.mixture_log_lik,
            a[1] or b[1] or s2[1] or r2[1] or dof[1],
            resid2=a[0],
            signal2=b[0],
            sigma2=s2[0],
            rho2=r2[0],
            n_meas=nm,
            dof=dof[0],
        )

    contrib = joint.contributions_batch(sets, 10.0)
    corr = np.zeros((m, 1, n))
    corr[:, 0, 2] = 1.0
    call_f = Call(["frames", "states", "contributions", "corrections"])

    @given_examples(arrays(y), arrays(sets, index=True), arrays(contrib), arrays(corr), n=60)
    def fit(yy, st_, cc, co):
        call_f(
            _core.fit_frames,
            yy[1] or cc[1] or co[1],
            frames=yy[0],
            states=st_[0],
            contributions=cc[0],
            corrections=co[0],
        )

    blocks = np.arange(m, dtype=np.int64) % 3
    blocked = _core.BlockedTransition(tr, blocks)
    le = np.log(rng.uniform(0.01, 1.0, (4, m)))
    lp = np.full(m, -np.log(m))
    call_b = Call(["transition", "blocks", "log_emission", "log_prior"])

    @given_examples(
        st.sampled_from([tr, tr, mesh, None]),
        arrays(blocks, index=True),
        arrays(le),
        arrays(lp),
    )
    def blocked_viterbi(t, bb, e, p):
        call_b(_core.BlockedTransition, transition=t, blocks=bb[0])
        call_b(blocked.viterbi, e[1] or p[1], log_emission=e[0], log_prior=p[0])

    return [joint_model, scan_new, scan_frames, scan_no_gain, mixture, fit, blocked_viterbi]
