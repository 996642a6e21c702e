"""The K-target forward model (``_core.JointModel``, a rank-2K Woodbury update) and GOSPA."""

import itertools

import numpy as np
import pytest
from checks import raises_named, rel

import eittrack_rs as et
from eittrack_rs import _core
from eittrack_rs.experiment.metrics import gospa, sequence_metrics
from eittrack_rs.track.multi_model import JointLikelihood


@pytest.fixture(scope="module")
def fwd():
    return et.ForwardModel(et.disk_mesh(16, h0=0.15, seed=0))


@pytest.fixture(scope="module")
def small_model_and_frames():
    """A coarse state mesh's JointLikelihood and a frame of one forward-mesh element (not a
    state element) with a little noise."""
    from eittrack_rs.experiment.multi_scenario import noisy_frames

    fm = et.disk_mesh(16, h0=0.15, seed=0)
    f = et.ForwardModel(fm)
    joint = _core.JointModel(f, np.ones(fm.n_elements))
    rng = np.random.default_rng(4)
    y = noisy_frames(joint, f.solve(1.0), 1000.0, np.array([[40]]), 60.0, rng)
    return JointLikelihood(et.disk_mesh(16, h0=0.2, seed=1)), y


@pytest.mark.parametrize("target", [1000.0, 1e-3, 7.5])
@pytest.mark.parametrize("k", [1, 2, 3])
def test_joint_voltages_match_direct_solves(fwd, k, target):
    """The K targets' shares sum to the voltages of a direct FEM solve with those K elements
    set (``ForwardModel.solve``), an independent path (fresh assembly and factorisation).
    Both are exact up to rounding: 1e-10 relative leaves room for the conditioning of the
    2K x 2K system at a contrast of 1000."""
    e = fwd.mesh.n_elements
    jm = _core.JointModel(fwd, np.ones(e))
    v0 = fwd.solve(1.0)
    rng = np.random.default_rng(k)
    for _ in range(3):
        s = rng.choice(e, size=k, replace=False)
        c = jm.contributions(list(s), target)
        sigma = np.ones(e)
        sigma[s] = target
        assert c.shape == (k, fwd.n_meas)
        assert rel(c.sum(axis=0), fwd.solve(sigma) - v0) < 1e-10


def test_batch_matches_single_sets_with_padding(fwd):
    """contributions_batch with -1 padding gives each set's rows in its slots, zero rows in
    empty ones (against contributions of each set on its own)."""
    jm = _core.JointModel(fwd, np.ones(fwd.mesh.n_elements))
    sets = np.array([[5, -1, 40], [-1, -1, -1], [7, 100, 200]], dtype=np.int64)
    out = jm.contributions_batch(sets, 1000.0)
    assert out.shape == (3, 3, fwd.n_meas)
    np.testing.assert_array_equal(out[1], 0.0)
    np.testing.assert_array_equal(out[0, 1], 0.0)
    np.testing.assert_allclose(out[0, [0, 2]], jm.contributions([5, 40], 1000.0), rtol=0, atol=0)
    np.testing.assert_allclose(out[2], jm.contributions([7, 100, 200], 1000.0), rtol=0, atol=0)


def test_sum_of_single_responses_is_not_enough(fwd):
    """Why the joint model: two well-separated 1000 S/m elements interact by far more than
    the noise at 100 dB (std = rms(v) 1e-5 per channel), so a sum of one-target responses
    would be a model error at the SNRs used."""
    e = fwd.mesh.n_elements
    d = fwd.dictionary(1.0, 1000.0) - fwd.solve(1.0)
    c = fwd.mesh.centroids
    a = int(np.argmin(((c - [0.4, 0.0]) ** 2).sum(1)))
    b = int(np.argmin(((c - [-0.4, 0.0]) ** 2).sum(1)))
    sigma = np.ones(e)
    sigma[[a, b]] = 1000.0
    joint = fwd.solve(sigma) - fwd.solve(1.0)
    noise = np.sqrt(np.mean(fwd.solve(sigma) ** 2)) * 1e-5
    assert np.sqrt(np.mean((d[a] + d[b] - joint) ** 2)) > 10 * noise


def test_joint_model_bad_input_is_named(fwd):
    jm = _core.JointModel(fwd, np.ones(fwd.mesh.n_elements))
    raises_named(ValueError, "set", jm.contributions, [3, 3], 1000.0)
    raises_named(ValueError, "set", jm.contributions, [fwd.mesh.n_elements], 1000.0)
    raises_named(ValueError, "target", jm.contributions_batch, np.zeros((1, 1), np.int64), -1.0)
    raises_named(ValueError, "background", _core.JointModel, fwd, np.ones(3))


def _gospa_brute(x, y, c=0.3, p=2.0):
    """GOSPA^p by enumerating every partial assignment of truth to estimates (the
    definition, with pairs only at d < c)."""
    best = np.inf
    n, m = len(x), len(y)
    for k in range(min(n, m) + 1):
        for xs in itertools.combinations(range(n), k):
            for ys in itertools.permutations(range(m), k):
                d = [np.linalg.norm(x[i] - y[j]) for i, j in zip(xs, ys)]
                if any(v >= c for v in d):
                    continue
                best = min(best, sum(v**p for v in d) + c**p / 2 * (n + m - 2 * k))
    return best


def test_gospa_matches_brute_force():
    """The Hungarian-based GOSPA equals the brute-force minimum over all assignments on small
    random sets (0..4 points each, spread so that some pairs fall beyond c), to rounding;
    its parts add up to GOSPA^p."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform(-0.5, 0.5, (rng.integers(0, 5), 2))
        y = rng.uniform(-0.5, 0.5, (rng.integers(0, 5), 2))
        g = gospa(x, y)
        assert g.total**2 == pytest.approx(_gospa_brute(x, y), rel=1e-12, abs=1e-15)
        assert g.localisation + g.missed + g.false == pytest.approx(g.total**2, rel=1e-12)


def test_identity_switches_are_counted():
    """A truth track whose estimate label changes once (frames 2 -> 3) is one switch; a
    second track with a constant label is none; 10 track-frames in all."""
    pos = [np.array([[0.0, 0.0], [0.5, 0.5]])] * 5
    ids = [np.array([0, 1])] * 5
    est = [np.array([[0.01, 0.0], [0.5, 0.51]])] * 5
    labels = [np.array([7, 9])] * 3 + [np.array([8, 9])] * 2
    m = sequence_metrics(pos, ids, est, labels)
    assert m.switches == 1
    assert m.switches_per_100 == pytest.approx(100 / 10)
    assert m.count_right == 1.0


def test_identity_switch_definition_on_hand_made_cases():
    """A switch is a change of the label assigned (GOSPA pair) to a true target between
    consecutive frames where it is assigned: a gap with no estimate is no switch when the
    same label comes back; a duplicate estimate nearer than the track's own in alternate
    frames is a switch each time the pairing flips (the tracker's duplicates, not the
    metric, make those)."""
    pos = [np.array([[0.0, 0.0]])] * 4
    ids = [np.array([3])] * 4
    gap = [np.array([[0.01, 0.0]]), np.zeros((0, 2)), np.array([[0.02, 0.0]])]
    gap.append(np.array([[0.0, 0.01]]))
    labels = [np.array([5]), np.zeros(0, int), np.array([5]), np.array([5])]
    m = sequence_metrics(pos, ids, gap, labels)
    assert m.switches == 0 and m.count_right == 0.75
    near = np.array([[0.05, 0.0], [0.0, 0.02]])
    far = np.array([[0.0, 0.02], [0.05, 0.0]])
    est = [near, far, near, far]
    labs = [np.array([1, 2])] * 4
    # Frames alternate which of labels 1, 2 is nearer: 2, 1, 2, 1 -> three switches.
    assert sequence_metrics(pos, ids, est, labs).switches == 3


def test_local_correction_is_orthonormal_and_absorbs_a_neighbour():
    """Each state's correction is orthonormal and orthogonal to its own direction, and a
    neighbouring state's response leaves less residual with it than with the direction
    alone (what a second, spurious target would otherwise fit)."""
    from eittrack_rs.track.multi_model import local_corrections

    mesh = et.disk_mesh(16, h0=0.15, seed=0)
    d = mesh_directions(mesh)
    c = mesh.centroids
    near = ((c[:, None] - c[None]) ** 2).sum(-1) < 0.2**2
    corr = local_corrections(d, near, 3)
    i = int(np.argmin((c**2).sum(1)))
    q = np.vstack([d[i], corr[i]])
    np.testing.assert_allclose(q @ q.T, np.eye(4), atol=1e-10)
    j = int(np.flatnonzero(near[i] & (np.arange(len(c)) != i))[0])
    alone = 1 - (d[j] @ d[i]) ** 2
    with_corr = 1 - ((q @ d[j]) ** 2).sum()
    assert with_corr < 0.5 * alone


def test_a_model_with_another_correction_radius_is_the_model_built_with_it():
    """``with_correction_radius`` gives the tables a model built with that radius has (the
    same ``local_corrections``, to the bit), leaves the original's as they were, shares each
    radius's tables between the two, and pickles with its radius."""
    import pickle

    from eittrack_rs.track import multi_model as mm

    mesh = et.disk_mesh(16, h0=0.25, seed=0)
    m = JointLikelihood(mesh)
    wide = m.with_correction_radius(mm.WIDE_CORRECTION_RADIUS)
    ref = JointLikelihood(mesh, correction_radius=mm.WIDE_CORRECTION_RADIUS)
    assert wide.correction_radius == mm.WIDE_CORRECTION_RADIUS
    assert m.correction_radius == mm.CORRECTION_RADIUS
    # The case: the two radii give different corrections.
    assert not np.array_equal(m.correction, ref.correction)
    for a, b in ((wide, ref), (pickle.loads(pickle.dumps(wide)), ref), (m, JointLikelihood(mesh))):
        np.testing.assert_array_equal(a.correction, b.correction)
        np.testing.assert_array_equal(a.ridge_directions, b.ridge_directions)
    assert wide.with_correction_radius(mm.CORRECTION_RADIUS).correction is m.correction
    assert m.with_correction_radius(mm.CORRECTION_RADIUS) is m
    for bad in (0.0, -0.2, np.inf):
        raises_named(ValueError, "correction_radius", m.with_correction_radius, bad)
    raises_named(TypeError, "correction_radius", JointLikelihood, mesh, correction_radius="0.2")


def test_the_correction_radius_rule_compares_the_mismatch_with_the_noise(small_model_and_frames):
    """``correction_radius_for``: the wide radius exactly where median(rho^2)
    median(|s_t|^2) / n reaches MISMATCH_TO_NOISE sigma^2 (over the frames whose signal
    is above n sigma^2), the default below it and with fewer than two such frames."""
    from eittrack_rs.track import multi_model as mm

    m, _ = small_model_and_frames
    n = m.n_meas
    signal = np.zeros((5, n))
    signal[:, 0] = [10.0, 20.0, 30.0, 0.0, 0.0]  # |s|^2 100, 400, 900; median 400
    fit = (signal, np.zeros((5, 1, n)))
    sigma2 = 1e-3
    at = mm.MISMATCH_TO_NOISE * n * sigma2 / 400.0  # the median rho^2 at the threshold
    rule = m.correction_radius_for
    assert rule(fit, sigma2, np.array([0.0, at, 1.0])) == mm.WIDE_CORRECTION_RADIUS
    assert rule(fit, sigma2, np.array([0.0, 0.99 * at, 1.0])) == mm.CORRECTION_RADIUS
    # A frame's signal below n sigma^2 is not counted: 100 < n sigma^2 at sigma^2 = 1
    # leaves two frames (|s|^2 400 and 900, median 650).
    big = mm.MISMATCH_TO_NOISE * n * 1.0 / 650.0
    assert rule(fit, 0.5, np.array([big])) == mm.WIDE_CORRECTION_RADIUS
    assert rule(fit, 1.0, np.array([0.99 * big])) == mm.CORRECTION_RADIUS
    lone = (signal * (np.arange(5) == 2)[:, None], fit[1])
    assert rule(lone, sigma2, np.array([1.0])) == mm.CORRECTION_RADIUS


def test_mismatch_grid_takes_out_the_ratios_estimation_noise():
    """``deconvolved_grid`` on ratios drawn as a true ratio N(0.02, 0.01^2) plus an
    independent estimation error N(0, 0.02^2): its grid spans what the true distribution's
    mid-quantiles span, +-1.534 sd for the grid of 8 (within 10 %: 20,000 draws give the MAD
    a relative standard error of ~1 %, which the variance difference amplifies ~5x), where
    the raw quantiles span sqrt(5) times more; without error it is the raw quantiles; with
    an error that explains the whole spread (the true ratio a constant) it collapses onto
    the median."""
    from scipy.stats import norm

    from eittrack_rs.track.multi_model import deconvolved_grid

    rng = np.random.default_rng(11)
    true = 0.02 + 0.01 * rng.standard_normal(20_000)
    noisy = true + 0.02 * rng.standard_normal(true.size)
    grid = deconvolved_grid(noisy, np.full(true.size, 0.02**2), 8)
    want = 0.01 * (norm.ppf(15 / 16) - norm.ppf(1 / 16))
    assert abs((grid[-1] - grid[0]) / want - 1) < 0.1
    raw = deconvolved_grid(noisy, np.zeros(true.size), 8)
    np.testing.assert_allclose(raw, np.quantile(noisy, (np.arange(8) + 0.5) / 8), rtol=1e-12)
    assert (raw[-1] - raw[0]) / want > 2.0
    alike = 0.02 + 0.02 * rng.standard_normal(20_000)
    flat = deconvolved_grid(alike, np.full(alike.size, 0.03**2), 8)
    np.testing.assert_allclose(flat, np.median(alike), rtol=1e-12)


def mesh_directions(mesh):
    fwd = et.ForwardModel(mesh)
    dd = fwd.dictionary(1.0, 1000.0) - fwd.solve(1.0)
    return dd / np.linalg.norm(dd, axis=1)[:, None]


def test_joint_likelihood_comparison_does_not_depend_on_units():
    """Scaling the frames by c (every energy and sigma^2 by c^2) leaves the log-likelihood
    differences between hypotheses unchanged, with mismatch (composite weight < 1) and a
    grid of ratios; weighting the noise's own normalisation broke this and missed targets
    at small voltages."""
    from eittrack_rs.track.multi_model import JointLikelihood

    lik = JointLikelihood.__new__(JointLikelihood)
    lik.n_meas = 192
    resid2 = np.array([192.0, 250.0, 900.0])
    signal2 = np.array([0.0, 5000.0, 4000.0])
    grid = np.array([0.0, 0.01, 0.05])
    for c2 in (1.0, 1e-12):
        ll = lik.log_lik(resid2 * c2, signal2 * c2, 1.0 * c2, grid, 20.0)
        if c2 == 1.0:
            ref = ll - ll[0]
        np.testing.assert_allclose(ll - ll[0], ref, rtol=1e-9)


@pytest.mark.parametrize("with_other", [False, True])
def test_amplitude_cost_is_the_marginal_over_the_prior(small_model_and_frames, with_other):
    """One more target's emission with its amplitude integrated over the prior (the scan
    given the prior) against quadrature of the likelihood ratio of the frame with and
    without the target, the others refitted, exp(-(|r - b u_i'|^2 - |r|^2) / (2 sigma^2))
    (u_i' the part of its direction off the others' span, built here by numpy's
    projection), times N(b; a0 n_i, (s n_i)^2) over b. Without mismatch (rho^2 = 0) the
    scan's profiled likelihood is exact, so the two agree to the quadrature's accuracy
    (1e-7) on every state with a positive projection; with another target fitted, on
    states whose directions lie up to 90 % in its span (where taking the raw projection as
    the amplitude, as the cost once did, is several times off)."""
    from scipy.integrate import quad

    model, y = small_model_and_frames
    sigma2 = 1e-6 * float(np.mean(y**2))
    dof = float(model.n_meas)
    x0 = y[0] @ model.directions.T
    if with_other:
        signal, basis = model.fit(y[:1], np.array([[int(np.argmax(x0))]]))
    else:
        signal, basis = np.zeros_like(y[:1]), np.zeros((1, 0, y.shape[1]))
    r = y[0] - signal[0]
    q = basis[0][np.abs(basis[0]).sum(axis=1) > 0]
    u = model.directions - (model.directions @ q.T) @ q  # off the others' span
    proj, keep = u @ r, (u**2).sum(axis=1)
    a0 = float(np.median(x0[x0 > 0] / model.scales[x0 > 0]))
    prior = (a0, 0.3 * a0)
    present, absent = model.one_more(y[:1], signal, basis, sigma2, 0.0, dof, prior)
    got = (present - absent[:, None])[0]
    ok = np.flatnonzero((proj > 0) & (keep > 0.1))
    picks = ok[:: max(1, ok.size // 10)]
    if with_other:
        picks = np.r_[picks, ok[np.argsort(keep[ok])[:4]]]  # the most overlapped
        assert keep[picks].min() < 0.5
    for i in picks:
        mu, sd = a0 * model.scales[i], 0.3 * a0 * model.scales[i]
        bhat = proj[i] / keep[i]
        half = 12 * max(sd, np.sqrt(sigma2 / keep[i]))

        def g(b, i=i, mu=mu, sd=sd, bhat=bhat):
            return -keep[i] * (b - bhat) ** 2 / (2 * sigma2) - (b - mu) ** 2 / (2 * sd**2)

        lo, hi = min(mu, bhat) - half, max(mu, bhat) + half
        top = g(np.linspace(lo, hi, 20001)).max()  # the integrand's scale, against underflow
        val, _ = quad(
            lambda b, g=g, top=top: np.exp(g(b) - top),
            lo,
            hi,
            points=sorted({bhat, mu}),
            limit=400,
            epsabs=0,
            epsrel=1e-11,
        )
        want = proj[i] ** 2 / (2 * sigma2 * keep[i]) + top + np.log(val / (np.sqrt(2 * np.pi) * sd))
        assert abs(got[i] - want) < 1e-7 * max(1.0, abs(want)), (i, keep[i], got[i], want)


def reference_fit(model, y, states):
    """``JointLikelihood.fit`` by scipy's NNLS (Lawson-Hanson on a QR of the design, not the
    normal equations) and numpy's Householder QR for the fitted span (signs as the
    Gram-Schmidt's: each row's own R diagonal positive; zero rows stay zero)."""
    from scipy.optimize import nnls

    t, k = states.shape
    n = y.shape[1]
    width = k * (1 + model.correction.shape[1])
    c = model.joint.contributions_batch(np.ascontiguousarray(states), model.target)
    signal, basis, amp = np.zeros((t, n)), np.zeros((t, width, n)), np.zeros((t, k))
    for ti in range(t):
        live = np.flatnonzero(states[ti] >= 0)
        if live.size == 0:
            continue
        a, _ = nnls(c[ti, live].T, y[ti])
        amp[ti, live] = a
        rows = np.concatenate([c[ti, live], *model.correction[states[ti, live]]])
        # A state with fewer correction directions has zero rows: no direction, and a
        # QR through a zero column would rotate the ones after it.
        nz = np.linalg.norm(rows, axis=1) > 0
        qn, r = np.linalg.qr(rows[nz].T)
        q = np.zeros_like(rows)
        q[nz] = (qn * np.sign(np.diag(r))).T
        fitted = a @ c[ti, live]
        q_corr = q[live.size :]
        signal[ti] = fitted + ((y[ti] - fitted) @ q_corr.T) @ q_corr
        basis[ti, : len(q)] = q
    return signal, basis, amp


def test_fit_matches_scipy_nnls_and_a_qr(small_model_and_frames):
    """The joint fit (rust/hmm/joint_fit.rs: NNLS on the normal equations, Gram-Schmidt)
    against scipy's NNLS and numpy's QR (:func:`reference_fit`) on sets of 0-3 states,
    including frames where an amplitude is held at 0 (a target on the frame's negated
    response). 1e-9 relative: the normal equations square the contributions' condition
    number (nearby states' responses are close)."""
    model, y0 = small_model_and_frames
    rng = np.random.default_rng(8)
    m = model.n_states
    t = 24
    states = np.full((t, 3), -1, dtype=np.int64)
    for ti in range(t):
        kk = ti % 4
        states[ti, :kk] = rng.choice(m, size=kk, replace=False)
    c = model.joint.contributions_batch(states, model.target)
    amps = rng.uniform(-0.5, 1.5, size=(t, 3))  # negative: the NNLS constraint binds
    y = np.einsum("tk,tkn->tn", amps, c) + 1e-3 * np.abs(y0).max() * rng.standard_normal(
        (t, y0.shape[1])
    )
    amp = np.zeros((t, 3))
    signal, basis = model.fit(y, states, amp)
    ref_signal, ref_basis, ref_amp = reference_fit(model, y, states)
    scale = np.abs(y).max()
    np.testing.assert_allclose(signal, ref_signal, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(basis, ref_basis, rtol=0, atol=1e-9)
    np.testing.assert_allclose(amp, ref_amp, rtol=0, atol=1e-9 * np.abs(ref_amp).max())
    assert (amp[states < 0] == 0).all() and (ref_amp == 0).any()
    assert np.abs(signal[(states < 0).all(axis=1)]).max() == 0.0


def test_fit_bad_input_is_named():
    f, s = np.ones((2, 4)), np.zeros((2, 1), dtype=np.int64)
    c, corr = np.ones((2, 1, 4)), np.zeros((3, 1, 4))
    err = _core.EitError
    raises_named(err, "contributions", _core.fit_frames, f, s, np.ones((2, 2, 4)), corr)
    raises_named(err, "corrections", _core.fit_frames, f, s, c, np.zeros((3, 1, 5)))
    raises_named(err, "states", _core.fit_frames, f, np.full((2, 1), 3), c, corr)
    raises_named(err, "frames", _core.fit_frames, np.full((2, 4), np.nan), s, c, corr)
