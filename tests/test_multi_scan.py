"""The scan for one more target (``_core.TargetScan``, rust/hmm/one_more.rs) and the mismatch
mixture's likelihood (``_core.mixture_log_lik``) against the numpy code they replaced, on
random inputs."""

import numpy as np
import pytest
from checks import raises_named

import eittrack_rs as et
from eittrack_rs import _core

MIN_RESIDUAL_NORM2 = 1e-6


def ref_log_lik(resid2, signal2, sigma2, rho2, n, dof):
    """The mixture as numpy computed it: logaddexp over the grid of each ratio's tempered
    Gaussian log-likelihood."""
    out = None
    for r in np.atleast_1d(rho2):
        mu = r * signal2 / n
        v = sigma2 + mu
        w = v / (sigma2 + mu * (n / dof))
        x = w * (-resid2 / (2.0 * v) - 0.5 * n * np.log(v / sigma2))
        out = x if out is None else np.logaddexp(out, x)
    return out - np.log(np.size(rho2))


def ref_one_more(directions, y, signal, basis, sigma2, rho2, dof):
    """``JointLikelihood.one_more`` as numpy computed it (every basis row, zero or not)."""
    n = y.shape[1]
    r = y - signal
    r2 = np.einsum("ij,ij->i", r, r)
    s2 = np.einsum("ij,ij->i", signal, signal)
    proj = r @ directions.T
    t, k, _ = basis.shape
    if k:
        qu = (basis.reshape(t * k, n) @ directions.T).reshape(t, k, -1)
        denom = np.maximum(1.0 - np.einsum("tkm,tkm->tm", qu, qu), MIN_RESIDUAL_NORM2)
        proj -= np.einsum("tkm,tk->tm", qu, np.einsum("tkn,tn->tk", basis, r))
    else:
        denom = 1.0
    gain = np.minimum(np.maximum(proj, 0.0) ** 2 / denom, r2[:, None])
    absent = ref_log_lik(r2, s2, sigma2, rho2, n, dof)
    on = gain > 0
    rows = np.nonzero(on)[0]
    present = np.repeat(absent[:, None], gain.shape[1], axis=1)
    present[on] = ref_log_lik(r2[rows] - gain[on], s2[rows] + gain[on], sigma2, rho2, n, dof)
    return present, absent


def problem(rng, t, k, m, n):
    """Unit directions, frames with a signal along a few of them, and per frame an
    orthonormal basis of k rows of which a random few are zero (unused slots)."""
    d = rng.standard_normal((m, n))
    d /= np.linalg.norm(d, axis=1)[:, None]
    signal = rng.standard_normal((t, 3)) @ d[:3] * 5.0
    y = signal + rng.standard_normal((t, n)) + 3.0 * d[rng.integers(m, size=t)]
    basis = np.zeros((t, k, n))
    for ti in range(t):
        q, _ = np.linalg.qr(rng.standard_normal((n, k)) if k else np.zeros((n, 0)))
        basis[ti] = q.T * (rng.random(k) < 0.7)[:, None]
    return d, y, signal, basis


@pytest.mark.parametrize("k", [0, 1, 4, 8])
@pytest.mark.parametrize("rho2", [[0.0], [0.0, 0.003, 0.02, 0.1, 0.4]])
def test_scan_matches_the_numpy_one_more(k, rho2):
    """Every state's log-likelihood and the others' alone, to 1e-10 relative: the two sum
    the same terms in other orders and use exp and ln a few ulp apart, on values of a few
    hundred. 300 frames span more than one block of the kernel's products; 70 states are
    not a whole tile of them."""
    rng = np.random.default_rng(k)
    d, y, signal, basis = problem(rng, 300, k, 70, 24)
    rho2 = np.array(rho2)
    got = _core.TargetScan(d).scan(y, signal, basis, 0.8, rho2, 9.0)
    want = ref_one_more(d, y, signal, basis, 0.8, rho2, 9.0)
    for g, w in zip(got, want):
        assert g.shape == w.shape
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-10 * np.abs(w).max())
    # Some states gain nothing, some have their gain capped by the residual: both branches.
    assert (got[0] == got[1][:, None]).any() and (got[0] != got[1][:, None]).any()


def test_capped_gain_and_mixture_match_numpy():
    """A frame that is one direction exactly (the gain capped at the residual, the
    residual 0) and the mixture on its own, at 1e-10 relative."""
    rng = np.random.default_rng(5)
    d, _, _, _ = problem(rng, 1, 0, 30, 12)
    y = 4.0 * d[[7]]
    zero = np.zeros_like(y)
    rho2 = np.array([0.0, 0.05])
    got = _core.TargetScan(d).scan(y, zero, np.zeros((1, 0, 12)), 0.5, rho2, 3.0)
    want = ref_one_more(d, y, zero, np.zeros((1, 0, 12)), 0.5, rho2, 3.0)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-10)
    resid2, signal2 = rng.random(1000) * 500.0, rng.random(1000) * 3000.0
    ll = _core.mixture_log_lik(resid2, signal2, 0.7, rho2, 12, 3.0)
    np.testing.assert_allclose(ll, ref_log_lik(resid2, signal2, 0.7, rho2, 12, 3.0), rtol=1e-10)


@pytest.mark.parametrize("k", [0, 3])
def test_scan_in_the_directions_span_matches_numpy(k):
    """With ``span`` (the orthonormal rows every direction lies in; ``JointLikelihood`` passes
    the dictionary's, 76 of 192) the products are taken in its coordinates: the same values
    as the numpy reference in all n dimensions, whose frames and fitted basis have parts off
    the span (one target's share of the joint voltages does), to 1e-10 relative as above. A
    direction off the span, a span that is not orthonormal or not n wide, is refused."""
    rng = np.random.default_rng(10 + k)
    n, r, m = 24, 9, 70
    span = np.linalg.qr(rng.standard_normal((n, r)))[0].T
    _, y, signal, basis = problem(rng, 300, k, m, n)
    d = rng.standard_normal((m, r)) @ span
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rho2 = np.array([0.0, 0.01, 0.2])
    got = _core.TargetScan(d, None, span).scan(y, signal, basis, 0.8, rho2, 9.0)
    want = ref_one_more(d, y, signal, basis, 0.8, rho2, 9.0)
    for g, w in zip(got, want):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-10 * np.abs(w).max())
    err = _core.EitError
    off = d.copy()
    off[5] = rng.standard_normal(n) / np.sqrt(n)
    raises_named(err, "span", _core.TargetScan, off, None, span)
    raises_named(err, "span", _core.TargetScan, d, None, 2.0 * span)
    raises_named(err, "span", _core.TargetScan, d, None, span[:, :-1])


def test_random_effect_rows_give_the_gaussian_marginal():
    """The rows ``ridge`` are random effects: directions e (orthonormal, off the free rows Q
    of ``basis``) whose coefficients are N(0, tau^2), given as sqrt(kappa) e with
    kappa = tau^2 / (tau^2 + sigma^2). Without mismatch (rho^2 = 0) the scan's absent value
    is then -r^T C^-1 r / 2 and each state's present value the same with the new target's
    amplitude b >= 0 and Q's coefficients fitted by generalised least squares in C, for
    C = sigma^2 I + tau^2 E^T E: against dense solves with C (numpy), 1e-9 relative."""
    rng = np.random.default_rng(8)
    n, m, t, sigma2, tau2 = 20, 40, 6, 0.7, 3.0
    q, _ = np.linalg.qr(rng.standard_normal((n, 4)))
    free, e = q[:, :2].T, q[:, 2:].T
    d = rng.standard_normal((m, n))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    signal = rng.standard_normal((t, n))
    r = rng.standard_normal((t, n)) * 2.0
    r -= (r @ free.T) @ free  # the free rows' least-squares residual
    y = signal + r
    kappa = tau2 / (tau2 + sigma2)
    basis = np.broadcast_to(free, (t, 2, n)).copy()
    ridge = np.broadcast_to(np.sqrt(kappa) * e, (t, 2, n)).copy()
    scan = _core.TargetScan(d)
    present, absent = scan.scan(y, signal, basis, sigma2, np.zeros(1), n, None, ridge)
    ci = np.linalg.inv(sigma2 * np.eye(n) + tau2 * e.T @ e)
    for ti in range(t):
        rt = r[ti]
        np.testing.assert_allclose(absent[ti], -0.5 * rt @ ci @ rt, rtol=1e-9)
        for i in range(m):
            x = np.column_stack([d[i], free.T])  # b, then Q's coefficients
            coef = np.linalg.solve(x.T @ ci @ x, x.T @ ci @ rt)
            if coef[0] <= 0:  # b >= 0: the target adds nothing
                want = absent[ti]
            else:
                res = rt - x @ coef
                want = -0.5 * res @ ci @ res
            np.testing.assert_allclose(present[ti, i], want, rtol=1e-9)
    assert (present > absent[:, None]).any()
    raises_named(
        _core.EitError,
        "ridge",
        scan.scan,
        y,
        signal,
        basis,
        1.0,
        np.zeros(1),
        3.0,
        None,
        ridge[..., 1:],
    )


def test_bad_input_is_named():
    scan = _core.TargetScan(np.eye(3))
    y, b, g = np.ones((2, 3)), np.zeros((2, 1, 3)), np.zeros(1)
    err = _core.EitError
    raises_named(err, "basis", scan.scan, y, y, np.zeros((2, 1, 4)), 1.0, g, 3.0)
    raises_named(err, "signal", scan.scan, y, np.ones((1, 3)), b, 1.0, g, 3.0)
    raises_named(err, "sigma2", scan.scan, y, y, b, 0.0, g, 3.0)
    raises_named(err, "rho2", scan.scan, y, y, b, 1.0, np.array([-1.0]), 3.0)
    raises_named(err, "dof", scan.scan, y, y, b, 1.0, g, 0.0)
    raises_named(err, "y", scan.scan, np.full((2, 3), np.nan), y, b, 1.0, g, 3.0)
    raises_named(err, "directions", _core.TargetScan, np.full((2, 3), np.inf))
    # An amplitude prior: positive and finite, and the states' scales to state it in.
    raises_named(err, "scales", _core.TargetScan, np.eye(3), np.ones(2))
    raises_named(err, "scales", _core.TargetScan, np.eye(3), np.array([1.0, 0.0, 1.0]))
    raises_named(err, "prior", scan.scan, y, y, b, 1.0, g, 3.0, (1.0, 1.0))
    scaled = _core.TargetScan(np.eye(3), np.ones(3))
    for bad in ((0.0, 1.0), (1.0, np.nan), (-1.0, -1.0)):
        raises_named(err, "prior", scaled.scan, y, y, b, 1.0, g, 3.0, bad)
    raises_named(err, "signal2", _core.mixture_log_lik, np.ones(3), np.ones(2), 1.0, g, 3, 3.0)


def test_fitted_basis_is_a_qr_of_the_rows():
    """The joint fit's basis (``_core.fit_frames``: Gram-Schmidt on a target's contribution
    and then its corrections) is the Q of a Householder QR of those rows (numpy's, an
    independent algorithm), each with the sign of its R diagonal, and a row in the span of
    those before it gives zero. 1e-10: six well-conditioned rows of 40 lose a few ulp per
    projection."""
    rng = np.random.default_rng(3)
    c = rng.standard_normal((6, 40))
    c[3] = 2.0 * c[0] - c[2]  # dependent: zero
    frame, states = rng.standard_normal((1, 40)), np.zeros((1, 1), dtype=np.int64)
    _, basis, _ = _core.fit_frames(frame, states, c[None, :1], c[None, 1:])
    q = basis[0]
    keep = [0, 1, 2, 4, 5]
    qr_q, qr_r = np.linalg.qr(c[keep].T)
    np.testing.assert_allclose(q[keep], (qr_q * np.sign(np.diag(qr_r))).T, atol=1e-10)
    assert np.abs(q[3]).max() < 1e-10
    bad = np.where(np.arange(5)[None, :, None] == 2, np.nan, c[None, 1:])
    raises_named(_core.EitError, "corrections", _core.fit_frames, frame, states, c[None, :1], bad)


def test_predict_log_matches_scipy():
    """``Transition.predict_log`` (the online multi-target tracker's prediction) against the
    scipy product it replaced, log(P exp(a - max)) + max, on a flat message (the row
    product) and a peaked one (the column product from its few live states), 1e-12
    relative on values of order 10-1000: one rounding of a sum of ~50 positive terms."""
    from eittrack_rs.track.hmm import _to_scipy

    mesh = et.disk_mesh(16, h0=0.2, seed=1)
    trans = _core.Transition.gaussian(mesh, 0.15, 4.0)
    p = _to_scipy(trans).tocsr()
    rng = np.random.default_rng(2)
    m = trans.n_states
    flat = -rng.random(m) * 10.0
    peaked = np.where(rng.random(m) < 0.1, -rng.random(m), -1e3)
    peaked[5] = -np.inf
    for a in (flat, peaked):
        with np.errstate(divide="ignore"):
            want = np.log(p @ np.exp(a - a.max())) + a.max()
        got = trans.predict_log(a)
        fin = np.isfinite(want)
        assert np.array_equal(np.isfinite(got), fin)
        np.testing.assert_allclose(got[fin], want[fin], rtol=1e-12)
    raises_named(_core.EitError, "log_p", trans.predict_log, np.full(m, -np.inf))
    raises_named(_core.EitError, "log_p", trans.predict_log, np.zeros(m + 1))
