"""The likelihood HMM's fast kernels: scaled forward-backward with posterior means and
spreads, the forward log-likelihood of the step search, the Gaussian kernel's shared
geometry, the one profiled-likelihood formula, and the online window."""

import numpy as np
import pytest
from checks import raises_named
from scipy.special import logsumexp

import eittrack_rs as et
from eittrack_rs import _core
from eittrack_rs import experiment as ex
from eittrack_rs.track.likelihood import LikelihoodEmission


@pytest.fixture(scope="module")
def sim():
    """Real likelihood emissions: the experiment's simulation (2 x 200 frames at 40 and
    100 dB) seen through the likelihood emission on the 153-element inverse mesh."""
    cfg = ex.Config(reps=2, frames=200)
    setup = ex.build_setup(cfg)
    paths = ex.simulate_paths(setup, cfg, 3, cfg.reps)
    mesh = setup.inverse_mesh
    lik = LikelihoodEmission(mesh)
    out = {}
    for k, snr in enumerate((40.0, 100.0)):
        y = ex.simulate_frames(setup, paths, snr, ex.noise_seeds(3, cfg.reps, k))
        out[snr] = (y, np.stack([lik.log_emission(seq) for seq in y]))
    return mesh, lik, out


def dense_posterior(le, p, log_pi):
    """Forward-backward written out densely with logsumexp: (marginals, log-likelihood)."""
    with np.errstate(divide="ignore"):
        log_p = np.log(p)
    t_len, m = le.shape
    alpha = np.empty((t_len, m))
    alpha[0] = log_pi + le[0]
    for t in range(1, t_len):
        alpha[t] = logsumexp(log_p + alpha[t - 1][None, :], axis=1) + le[t]
    beta = np.zeros((t_len, m))
    for t in range(t_len - 2, -1, -1):
        beta[t] = logsumexp(log_p + (le[t + 1] + beta[t + 1])[:, None], axis=0)
    g = alpha + beta
    g = np.exp(g - logsumexp(g, axis=1, keepdims=True))
    return g, float(logsumexp(alpha[-1]))


@pytest.mark.parametrize("snr", [40.0, 100.0])
def test_posterior_equals_dense_logsumexp_and_hmmlearn(sim, snr):
    """References: the dense numpy logsumexp forward-backward and hmmlearn's compiled
    ``_hmmc.forward_log`` + ``backward_log`` (row-stochastic: P.T), on real likelihood
    emissions whose log-values reach 1e3-1e5 per frame. Marginals to 1e-8 absolute, the
    log-likelihood to 1e-10 relative (sums of 200 terms of order 1e3, round-off ~1e-13);
    means and spreads are those of the reference marginals."""
    _hmmc = pytest.importorskip("hmmlearn._hmmc")
    mesh, _, data = sim
    _, les = data[snr]
    trans = _core.Transition.gaussian(mesh, 0.12, 3.0)
    p = et.transition_matrix(mesh, step=0.12).toarray()
    pi = trans.stationary()
    means, spread, lls, marg = _core.posterior_batch(
        les, trans, np.log(pi), mesh.centroids, marginals=True
    )
    c = mesh.centroids
    for b, le in enumerate(les):
        g, ll = dense_posterior(le, p, np.log(pi))
        ll_h, fwd = _hmmc.forward_log(pi, np.ascontiguousarray(p.T), le)
        bwd = _hmmc.backward_log(pi, np.ascontiguousarray(p.T), le)
        gh = np.exp(fwd + bwd - logsumexp(fwd + bwd, axis=1, keepdims=True))
        assert np.abs(marg[b] - g).max() < 1e-8
        assert np.abs(marg[b] - gh).max() < 1e-8
        assert lls[b] == pytest.approx(ll, rel=1e-10)
        assert lls[b] == pytest.approx(ll_h, rel=1e-10)
        mu = g @ c
        assert np.abs(means[b] - mu).max() < 1e-8
        sd = np.sqrt((g * ((c[None, :, :] - mu[:, None, :]) ** 2).sum(-1)).sum(1))
        assert np.abs(spread[b] - sd).max() < 1e-8
    # The forward pass alone, and the old entry points, give the same numbers.
    assert np.allclose(_core.log_likelihood_batch(les, trans, np.log(pi)), lls, rtol=1e-12)
    post, ll0 = et.forward_backward(les[0], trans)
    assert np.abs(post - marg[0]).max() < 1e-12 and ll0 == pytest.approx(lls[0], rel=1e-12)
    pm, _ = _core.posterior_mean_batch(les, trans, np.log(pi), mesh.centroids)
    assert np.array_equal(pm, means)


def test_teleport_at_extreme_sharpness_still_matches_dense(sim):
    """A target that jumps across the disk under emissions 1e4 times sharper than real
    ones: the linear recursions cannot carry the revived states and fall back to log space.
    Reference: the dense logsumexp forward-backward, to 1e-8 where it matters (states of
    posterior probability above 1e-6; the log-space recursion carries states it cannot add
    up exactly at a lower bound)."""
    mesh, _, _ = sim
    c = mesh.centroids
    target = np.where(np.arange(60)[:, None] < 30, [[0.5, 0.0]], [[-0.5, 0.0]])
    le = -1e4 * ((c[None, :, :] - target[:, None, :]) ** 2).sum(-1)
    trans = _core.Transition.gaussian(mesh, 0.3, 3.0)
    p = et.transition_matrix(mesh, step=0.3).toarray()
    lp = np.log(trans.stationary())
    means, _, lls, marg = _core.posterior_batch(le[None], trans, lp, c, marginals=True)
    g, ll = dense_posterior(le, p, lp)
    assert np.isfinite(marg).all()
    big = g > 1e-6
    assert np.abs(marg[0][big] - g[big]).max() < 1e-8
    assert np.abs(means[0] - g @ c).max() < 1e-6


def test_gaussian_kernel_serves_every_step_up_to_its_radius(sim):
    """Reference: ``Transition.gaussian`` built for each step on its own (its own neighbour
    search): the same sparse matrix, bit for bit; the stationary distribution (closed form
    by detailed balance, also for the same matrix handed over as scipy CSC) against the
    dense eigenvector of eigenvalue 1."""
    mesh, _, _ = sim
    kernel = _core.GaussianKernel(mesh, 0.6)
    assert kernel.n_states == mesh.n_elements and kernel.radius == 0.6
    for step in (0.05, 0.12, 0.2):
        a, b = kernel.transition(step).csc(), _core.Transition.gaussian(mesh, step).csc()
        assert all(np.array_equal(x, y) for x, y in zip(a, b))
    p = et.transition_matrix(mesh, step=0.2)
    w, v = np.linalg.eig(p.toarray())
    pi = np.abs(np.real(v[:, np.argmax(np.real(w))]))
    pi /= pi.sum()
    assert np.abs(kernel.transition(0.2).stationary() - pi).max() < 1e-12
    from_scipy = et.track.hmm.core_transition(p)
    assert np.abs(from_scipy.stationary() - pi).max() < 1e-12
    raises_named(ValueError, "step", kernel.transition, 0.25)
    raises_named(ValueError, "radius", _core.GaussianKernel, mesh, float("nan"))


def test_fused_probes_equal_separate_passes(sim):
    """Reference: ``log_likelihood_batch`` on each walk alone (the step search's separate
    probes), Gaussian and annular, with the stationary or a given prior, on the real
    emissions and on a tempered copy (a tenth of the log-emission: broad enough that the
    active-state recursion refuses it and the fused pass runs). Tolerance 1e-12 relative:
    the fused sums run in another order (rounding, 1e-16 per step over 200 frames)."""
    mesh, _, out = sim
    kernel = _core.GaussianKernel(mesh, 0.6)
    steps = [0.2 * np.exp(-0.2 * k) for k in range(3)]
    for snr in (40.0, 100.0):
        le = out[snr][1][0]
        for em, shape in [(le, 0.0), (le, 1.5), (0.1 * le, 0.0), (0.1 * le, 1.5)]:
            em = np.ascontiguousarray(em)
            for prior in (None, np.full(mesh.n_elements, -np.log(mesh.n_elements))):
                got = kernel.log_likelihoods(em, steps, shape, 3.0, prior)
                for s, g in zip(steps, got):
                    t = kernel.ring(s, shape)
                    lp = np.log(t.stationary()) if prior is None else prior
                    want = _core.log_likelihood_batch(em[None], t, lp)[0]
                    assert abs(g - want) <= 1e-12 * abs(want)
    le = np.ascontiguousarray(out[40.0][1][0])
    raises_named(ValueError, "step", kernel.log_likelihoods, le, [0.1, 0.25])
    raises_named(ValueError, "step", kernel.log_likelihoods, le, [float("nan")])
    raises_named(ValueError, "steps", kernel.log_likelihoods, le, [])
    raises_named(ValueError, "log_emission", kernel.log_likelihoods, le[:, 1:], [0.1])
    bad = le.copy()
    bad[3, 5] = np.nan
    raises_named(ValueError, "log_emission", kernel.log_likelihoods, bad, [0.1])
    raises_named(ValueError, "log_prior", kernel.log_likelihoods, le, [0.1], 0.0, 3.0, le[0])


def test_profiled_emission_is_the_documented_formula(sim):
    """Reference: docs/likelihood.md in numpy: ((u_i . y_t)_+)^2 / (2 v) with
    v = noise + mismatch and mismatch = max(mean_t (|y_t|^2 - max_i ((u_i . y_t)_+)^2) / n
    - noise, 0); 1e-12 relative (one matrix product in another order)."""
    _, lik, data = sim
    y = data[40.0][0][0]
    d = lik.directions_
    s = np.maximum(y @ d.T, 0) ** 2
    noise = 1e-9
    mismatch = max(((y**2).sum(1) - s.max(1)).mean() / y.shape[1] - noise, 0.0)
    le, got = _core.profiled_emission(y, d, noise)
    assert got == pytest.approx(mismatch, rel=1e-12)
    assert np.abs(le - s / (2 * (noise + mismatch))).max() < 1e-12 * np.abs(le).max()
    le2, fixed = _core.profiled_emission(y, d, noise, 2e-6)
    assert fixed == 2e-6
    assert np.abs(le2 - _core.profiled_log_likelihood(y, d, noise + 2e-6)).max() == 0.0
    raises_named(ValueError, "noise_var", _core.profiled_emission, y, d, float("nan"))
    raises_named(ValueError, "mismatch_var", _core.profiled_emission, y, d, 0.0, -1.0)


def test_projections_through_the_dictionary_span(sim):
    """The emission's projections taken through the dictionary's row space
    (``LikelihoodEmission.span_``): the basis is orthonormal and holds every single-element
    response (to 1e-12: rounding), its dimension is the transfer matrix's 76 for 16
    electrodes with the opposite-adjacent protocol (the conductivity-independent count), and
    the cell emission through it equals the full product's (1e-12 relative: the same sums in
    another order); a span of the wrong shape is refused by name."""
    mesh, lik, data = sim
    basis, reduced = lik.span_
    d = lik.directions_
    assert basis.shape == (76, 192)
    assert np.abs(basis @ basis.T - np.eye(76)).max() < 1e-12
    assert np.abs(reduced @ basis - d).max() < 1e-12
    y = np.ascontiguousarray(data[40.0][0][0])
    args = (y, d, lik.norms_ / mesh.areas, np.zeros(mesh.n_elements), 1, 1e-6)
    full, spanned = _core.cell_emission(*args), _core.cell_emission(*args, span=lik.span_)
    scale = np.abs(full[0]).max()
    assert np.abs(full[0] - spanned[0]).max() < 1e-12 * scale
    assert spanned[2] == pytest.approx(full[2], rel=1e-12)
    raises_named(ValueError, "span", _core.cell_emission, *args, span=(basis[:, :100], reduced))
    raises_named(ValueError, "span", _core.cell_emission, *args, span=(basis, reduced[:10]))
    np.testing.assert_allclose(lik.project(y), y @ d.T, rtol=0, atol=1e-12 * np.abs(y).max())
    # The profiled emission (track_hmm's likelihood emission) takes the same route.
    le, mismatch = _core.profiled_emission(y, d, 1e-6)
    le_s, mismatch_s = _core.profiled_emission(y, d, 1e-6, span=lik.span_)
    assert np.abs(le - le_s).max() < 1e-12 * np.abs(le).max()
    assert mismatch_s == pytest.approx(mismatch, rel=1e-12)
    raises_named(ValueError, "span", _core.profiled_emission, y, d, 1e-6, span=(basis, d))


def test_a_replaced_dictionary_has_its_own_span(sim):
    """``LikelihoodEmission.set_dictionary`` (another target shape or other channels, as the
    IIRC diagnostics use) recomputes the span with the directions: with the dictionary and
    the frames in rotated channels (a random orthogonal Q), the span holds the new directions
    and the cell emission through it is the original's (projections and residuals are
    invariant under Q; 1e-12 relative: rounding). A span left from the old dictionary would
    not hold the rotated directions."""
    mesh = sim[0]
    lik = LikelihoodEmission(mesh)
    y = np.ascontiguousarray(sim[2][40.0][0][0])
    q = np.linalg.qr(np.random.default_rng(0).standard_normal((y.shape[1],) * 2))[0]

    def emission(lik, y):
        args = (y, lik.directions_, lik.norms_ / mesh.areas, np.zeros(mesh.n_elements), 1, 1e-6)
        return _core.cell_emission(*args, span=lik.span_)

    before = emission(lik, y)
    lik.set_dictionary((lik.directions_ * lik.norms_[:, None]) @ q)
    basis, reduced = lik.span_
    assert np.abs(reduced @ basis - lik.directions_).max() < 1e-12
    after = emission(lik, np.ascontiguousarray(y @ q))
    assert np.abs(after[0] - before[0]).max() < 1e-12 * np.abs(before[0]).max()
    assert after[2] == pytest.approx(before[2], rel=1e-10)


def online(mesh, lik, lag, variance):
    trans = _core.Transition.gaussian(mesh, 0.12, 3.0)
    lp = np.log(trans.stationary())
    hmm = _core.OnlineHmm(
        trans, lik.directions_, "likelihood", mesh.centroids, lag, lp, variance=variance
    )
    return hmm, trans, lp


def test_online_likelihood_equals_offline_posterior(sim):
    """References: the offline posterior (``posterior_batch``) of the whole sequence for
    the estimates ``flush`` gives with lag >= T; and, for a fixed lag L, the offline
    posterior of the sequence cut at frame t for the smoothed estimate of frame t - L (the
    definition of fixed-lag smoothing). Same arithmetic in another order: 1e-9."""
    mesh, lik, data = sim
    y = data[40.0][0][0][:120]
    le, mismatch = _core.profiled_emission(y, lik.directions_, 1e-9)
    var = 1e-9 + mismatch
    hmm, trans, lp = online(mesh, lik, 500, var)
    for yt in y:
        _, s = hmm.update(yt)
        assert s is None
    got = hmm.flush()
    means, spread, ll, _ = _core.posterior_batch(le[None], trans, lp, mesh.centroids)
    assert [e[0] for e in got] == list(range(len(y)))
    assert np.abs(np.array([e[2] for e in got]) - means[0]).max() < 1e-9
    assert np.abs(np.array([e[3] for e in got]) - spread[0]).max() < 1e-9
    assert hmm.log_likelihood == pytest.approx(ll[0], rel=1e-12)
    lag = 4
    hmm, _, _ = online(mesh, lik, lag, var)
    for t, yt in enumerate(y[:40]):
        _, s = hmm.update(yt)
        if t >= lag:
            m, sd, _, _ = _core.posterior_batch(le[None, : t + 1], trans, lp, mesh.centroids)
            assert s[0] == t - lag
            assert np.abs(np.array(s[2]) - m[0, t - lag]).max() < 1e-9
            assert abs(s[3] - sd[0, t - lag]) < 1e-9


@pytest.mark.parametrize("lag", [0, 1])
def test_online_filtered_estimates_are_the_forward_filter(sim, lag):
    """Reference: the filtered marginals of ``et.forward_filter`` (the log-space forward
    recursion) on the same emissions: the filtered estimate of every frame is their argmax
    and mean (1e-9), for lag 0 too, where the window holds only the newest frame (a lag-0
    tracker once forgot the previous frame and restarted from the prior every frame)."""
    mesh, lik, data = sim
    y = data[40.0][0][0][:60]
    le, mismatch = _core.profiled_emission(y, lik.directions_, 1e-9)
    hmm, trans, lp = online(mesh, lik, lag, 1e-9 + mismatch)
    filt, _ = et.forward_filter(le, et.transition_matrix(mesh, step=0.12), lp)
    for t, yt in enumerate(y):
        (frame, state, mean, _), _ = hmm.update(yt)
        assert frame == t and state == int(np.argmax(filt[t]))
        assert np.abs(np.array(mean) - filt[t] @ mesh.centroids).max() < 1e-9


def test_online_tracker_wrapper_gives_spread_and_posterior_means(sim):
    """``et.OnlineTracker`` with the likelihood emission on a separate state mesh: its
    flushed posterior means are those of the offline kernel on the same emissions
    (variances and amplitude prior from ``calibrate``), 1e-9."""
    mesh, lik, data = sim
    y = data[100.0][0][1][:60]
    tr = et.OnlineTracker(
        mesh,
        emission="likelihood",
        estimate="posterior_mean",
        state_mesh=None,
        step=0.12,
        lag=100,
    ).calibrate(y)
    for yt in y:
        tr.update(yt)
    est = tr.flush()
    auto = tr._auto
    le, within, _, amp, _, w = _core.cell_emission(
        y,
        lik.directions_,
        auto.scales,
        auto.log_weights,
        1,
        tr.noise_var,
        tr.mismatch_var,
        span=auto.emission.span_,
    )
    assert amp == tr.amplitude_ and w == tr.weight_ and np.all(within == 1.0)
    trans = _core.Transition.gaussian(mesh, 0.12, 3.0)
    means, spread, _, _ = _core.posterior_batch(
        le[None], trans, np.log(trans.stationary()), mesh.centroids
    )
    assert np.abs(np.array([e.center for e in est]) - means[0]).max() < 1e-9
    assert np.abs(np.array([e.spread for e in est]) - spread[0]).max() < 1e-9


def test_online_refuses_bad_input_by_name(sim):
    """NaN and infinities, an absurd lag (refused before anything is allocated: it used to
    abort the interpreter), state positions of the wrong shape (used to panic)."""
    mesh, lik, _ = sim
    hmm, trans, lp = online(mesh, lik, 3, 1e-6)
    y = np.zeros(lik.directions_.shape[1])
    y[5] = np.nan
    raises_named(ValueError, "y", hmm.update, y)
    y[5] = np.inf
    raises_named(ValueError, "y", hmm.update, y)
    d, c = lik.directions_, mesh.centroids
    raises_named(ValueError, "lag", _core.OnlineHmm, trans, d, "likelihood", c, 10**12, lp)
    empty = np.zeros((mesh.n_elements, 0))
    raises_named(ValueError, "positions", _core.OnlineHmm, trans, d, "likelihood", empty, 3, lp)
    bad = c.copy()
    bad[0, 0] = np.nan
    raises_named(ValueError, "positions", _core.OnlineHmm, trans, d, "likelihood", bad, 3, lp)
    w = d.copy()
    w[1, 1] = np.inf
    raises_named(ValueError, "weights", _core.OnlineHmm, trans, w, "likelihood", c, 3, lp)
    raises_named(
        ValueError, "variance", _core.OnlineHmm, trans, d, "likelihood", c, 3, lp, variance=0.0
    )
    raises_named(
        ValueError, "sign", _core.OnlineHmm, trans, d, "paper", c, 3, lp, log_pi=lp, sign=2.0
    )
