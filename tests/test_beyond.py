"""Beyond the paper: the likelihood emission, its noise estimate, posterior means, separate
state meshes and online tracking."""

import numpy as np
import pytest

import eittrack_rs as et
from eittrack_rs import _core
from eittrack_rs import experiment as ex
from eittrack_rs.track.likelihood import LikelihoodEmission, noise_variance


@pytest.fixture(scope="module")
def sim():
    """The paper's setup, small: 2 repetitions x 300 frames per SNR."""
    cfg = ex.Config(reps=2, frames=300)
    setup = ex.build_setup(cfg)
    paths = ex.simulate_paths(setup, cfg, 0, cfg.reps)
    frames = {
        s: ex.simulate_frames(setup, paths, s, ex.noise_seeds(0, cfg.reps, k))
        for k, s in enumerate(cfg.snrs)
    }
    return cfg, setup, paths, frames


def test_noise_variance_estimate_within_factor_two_at_every_snr(sim):
    """Reference: the variance actually used to draw the noise, rms(v_t)^2 / 10^(snr/10)
    averaged over frames (the estimator never sees it). The estimate comes from the lower
    quartile of the frames' covariance spectrum against the Marchenko-Pastur law; the issue
    asks for a factor of 2."""
    cfg, setup, paths, frames = sim
    v = setup.dictionary[paths[0]]
    for s in cfg.snrs:
        truth = np.mean(np.mean(v**2, axis=1) / 10 ** (s / 10))
        est = noise_variance(frames[s][0])
        assert truth / 2 <= est <= truth * 2, (s, est, truth)


def test_profiled_emission_matches_brute_force_amplitude_search(sim):
    """Reference: the Gaussian log-likelihood maximised over the amplitude a >= 0 on a fine
    grid, per state, in numpy. Profiled and brute-force values must differ by the same
    constant for every state of a frame (the dropped per-frame term); the grid step bounds
    the tolerance."""
    cfg, setup, paths, frames = sim
    lik = LikelihoodEmission(setup.inverse_mesh, noise_var=1e-6, mismatch_var=0.0)
    y = frames[40.0][0][:3]
    le = lik.log_emission(y)
    d = lik.directions_
    for t in range(3):
        proj = d @ y[t]
        a = np.linspace(0, max(proj.max(), 0) * 1.5 + 1e-12, 20001)
        resid = ((y[t][None, None, :] - a[None, :, None] * d[:, None, :]) ** 2).sum(-1)
        brute = (-resid / (2 * 1e-6)).max(axis=1)
        diff = le[t] - brute
        assert np.ptp(diff) < 1e-3 * np.abs(brute).max() + 1e-6


def test_online_tracker_equals_offline_posterior_and_forward_pass(sim):
    """References: track_hmm's offline posterior (forward-backward) for the smoothed
    estimates when lag >= T, and et.forward_filter for the filtered ones; both are the same
    arithmetic in another order, so 1e-9."""
    cfg, setup, paths, frames = sim
    mesh = setup.inverse_mesh
    y = frames[60.0][0][:80]
    tr = et.OnlineTracker(mesh, lag=200, estimate="posterior_mean")
    filt = []
    for yt in y:
        f, s = tr.update(yt)
        assert s is None
        filt.append(f.center)
    smooth = np.array([e.center for e in tr.flush()])
    off = et.track_hmm(y, mesh, estimate="posterior_mean", gmm=False)
    assert np.abs(smooth - off.centers).max() < 1e-9
    h = et.jac_matrix(et.ForwardModel(mesh).jacobian(1.0), et.model.DEFAULT_LAM)
    le = _core.paper_log_emission(y @ h.T, np.log(_core.neighbour_stationary(mesh)), 1e-12, 1.0)
    post, ll = et.forward_filter(le, et.transition_matrix(mesh))
    assert np.abs(np.array(filt) - post @ mesh.centroids).max() < 1e-9
    assert abs(tr.log_likelihood - off.log_likelihood) < 1e-9 * abs(ll)


def test_online_fixed_lag_returns_frame_t_minus_lag_and_resets(sim):
    cfg, setup, paths, frames = sim
    mesh = setup.inverse_mesh
    y = frames[40.0][1][:20]
    tr = et.OnlineTracker(mesh, lag=3)
    for t, yt in enumerate(y):
        f, s = tr.update(yt)
        assert f.frame == t
        assert (s is None) == (t < 3)
        if s is not None:
            assert s.frame == t - 3
    assert [e.frame for e in tr.flush()] == [17, 18, 19]
    tr.reset(prior=5)
    f, _ = tr.update(y[0])
    assert tr.frames_seen == 1 and f.frame == 0
    with pytest.raises(ValueError, match="y_t"):
        tr.update(y[0][:10])
    with pytest.raises(ValueError, match="lag"):
        et.OnlineTracker(mesh, lag=-1)
    with pytest.raises(ValueError, match="noise_var"):
        et.OnlineTracker(mesh, emission="likelihood").update(y[0])


def test_likelihood_tracker_on_separate_state_mesh_beats_paper_hmm_at_20db(sim):
    """No inverse crime: the data come from the forward mesh's dictionary and the tracker
    only sees its own 862-element state mesh (another distmesh seed and size). Fixed seeds,
    so the comparison is deterministic; the full comparison is the experiment's."""
    cfg, setup, paths, frames = sim
    state = et.disk_mesh(16, h0=0.09, seed=1)
    fwd = setup.forward_mesh
    assert state.n_nodes != fwd.n_nodes
    y = frames[20.0][0]
    truth = fwd.centroids[paths[0]]
    new = et.track_hmm(
        y,
        setup.inverse_mesh,
        emission="likelihood",
        estimate="posterior_mean",
        state_mesh=state,
        step=0.12,
    )
    old = et.track_hmm(y, setup.inverse_mesh)
    e_new = np.linalg.norm(new.centers - truth, axis=1).mean()
    e_old = np.linalg.norm(old.centers - truth, axis=1).mean()
    assert e_new < e_old
    assert np.all(np.hypot(*new.centers.T) < 1.0)


def test_estimate_step_scores_are_the_dense_forward_likelihood(sim):
    """Reference: the forward algorithm written out densely in numpy (logsumexp over the
    dense transition of ``transition_matrix(mesh, step)``, started from its stationary
    distribution), on the same likelihood emissions. Agreement to 1e-8 relative (sums of
    500 log-sum-exps of terms of order 1e3); the best step is the reference's argmax."""
    from scipy.special import logsumexp

    cfg, setup, paths, frames = sim
    mesh, y = setup.inverse_mesh, frames[40.0][0]
    best, scores = et.estimate_step(y, mesh, candidates=(0.05, 0.12, 0.3))
    le = LikelihoodEmission(mesh).log_emission(y)
    ref = {}
    for s in (0.05, 0.12, 0.3):
        log_p = np.log(et.transition_matrix(mesh, step=s).toarray())
        w, v = np.linalg.eig(et.transition_matrix(mesh, step=s).toarray())
        pi = np.abs(np.real(v[:, np.argmax(np.real(w))]))
        alpha = np.log(pi / pi.sum()) + le[0]
        for t in range(1, len(le)):
            alpha = logsumexp(log_p + alpha[None, :], axis=1) + le[t]
        ref[s] = float(logsumexp(alpha))
    for s, v in ref.items():
        assert scores[s] == pytest.approx(v, rel=1e-8, abs=1e-6), s
    assert best == max(ref, key=ref.get)
