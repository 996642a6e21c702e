"""``et.track`` (the recommended tracker) against independent references.

- the posterior mean, spread and log-likelihood: a dense numpy forward-backward in log space
  (scipy's logsumexp) over a dense Gaussian kernel built from the centroids here;
- the step search: a fine grid of that dense likelihood;
- the automatic state mesh: areas, parents and electrodes of ``Mesh.refined`` on a square and
  on a complete-electrode-model disk, and the documented size rule;
- the experiment's ``hmm-likelihood`` method and the online tracker: equal to ``et.track``;
- data the project never saw (another pyEIT forward mesh and seed): ``et.track`` against the
  best JAC and Kalman filter tuned on the very data they are scored on.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from checks import raises_named, walk_frames
from scipy import integrate, optimize
from scipy.special import logsumexp

import eittrack_rs as et
from eittrack_rs import experiment as ex
from eittrack_rs.experiment.config import LAM_GRID, NOISE_RATIO_GRID
from eittrack_rs.experiment.methods import Frames, locate, method_params
from eittrack_rs.track import auto, motion, search1d

# --------------------------------------------------------------------------- references


def dense_gaussian(centroids: np.ndarray, step: float, cutoff: float = 3.0):
    """P[i, j] = P(next = i | now = j) and its stationary distribution, dense."""
    d2 = ((centroids[:, None, :] - centroids[None, :, :]) ** 2).sum(-1)
    k = np.exp(-d2 / (2 * step**2)) * (d2 <= (cutoff * step) ** 2)
    tot = k.sum(axis=0)
    return k / tot, tot / tot.sum()


def dense_ring(centroids: np.ndarray, step: float, shape: float, cutoff: float = 3.0):
    """The annular walk exp(-(d - q w)^2 / (2 w^2)), d <= cutoff * step, dense, with w found
    here by numerical integration (scipy's quad and brentq): the width whose density on the
    plane has the mean squared displacement 2 step^2."""

    def second_moment(w: float) -> float:
        f = lambda r, k: r**k * np.exp(-((r - shape * w) ** 2) / (2 * w * w))  # noqa: E731
        hi = (shape + 15) * w
        return integrate.quad(f, 0, hi, args=(3,))[0] / integrate.quad(f, 0, hi, args=(1,))[0]

    w = optimize.brentq(lambda w: second_moment(w) - 2 * step**2, 0.05 * step, 2 * step, xtol=1e-14)
    d = np.sqrt(((centroids[:, None, :] - centroids[None, :, :]) ** 2).sum(-1))
    k = np.exp(-((d - shape * w) ** 2) / (2 * w * w)) * (d <= cutoff * step)
    tot = k.sum(axis=0)
    return k / tot, tot / tot.sum()


def dense_forward_backward(le: np.ndarray, p: np.ndarray, prior: np.ndarray):
    """Posterior marginals (T, M) and log-likelihood by the textbook log-space recursions."""
    t, m = le.shape
    with np.errstate(divide="ignore"):
        lp = np.log(p)
    la = np.empty((t, m))
    la[0] = np.log(prior) + le[0]
    for k in range(1, t):
        la[k] = logsumexp(lp + la[k - 1][None, :], axis=1) + le[k]
    lb = np.zeros((t, m))
    for k in range(t - 2, -1, -1):
        lb[k] = logsumexp(lp + (le[k + 1] + lb[k + 1])[:, None], axis=0)
    ll = logsumexp(la[-1])
    return np.exp(la + lb - ll), ll


def projections(y: np.ndarray, state_mesh):
    """x_ti = u_i . y_t and n_i = |d_i| / area_i, from the forward model's dictionary."""
    fwd = et.ForwardModel(state_mesh)
    d = fwd.dictionary(1.0, 1000.0) - fwd.solve(1.0)
    norms = np.linalg.norm(d, axis=1)
    return y @ (d / norms[:, None]).T, norms / state_mesh.areas


def dense_log_emission(y, state_mesh, variance: float, a0: float, s: float, weight: float):
    """The Gaussian likelihood of y_t = a d_i + e with a ~ N(a0, s^2) in area units
    (docs/likelihood.md), up to a per-frame constant: the projection x ~ N(a0 n, v + s^2 n^2)
    and the rest of y_t noise; times the composite-likelihood weight."""
    x, n = projections(y, state_mesh)
    var = variance + (s * n) ** 2
    return weight * (x**2 / (2 * variance) - (x - a0 * n) ** 2 / (2 * var) - 0.5 * np.log(var))


def composite_weight(y: np.ndarray, state_mesh, noise: float, mismatch: float):
    """n_m, the participation ratio of the eigenvalues (less the noise, clipped at 0) of the
    covariance of each frame's residual at its best state, and w = v / (sigma^2 + tau^2 n /
    n_m): the rule as documented, written out in numpy (numpy's eigvalsh)."""
    fwd = et.ForwardModel(state_mesh)
    d = fwd.dictionary(1.0, 1000.0) - fwd.solve(1.0)
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    x = y @ u.T
    k = np.argmax(x, axis=1)
    r = y - np.maximum(x[np.arange(len(k)), k], 0.0)[:, None] * u[k]
    lam = np.maximum(np.linalg.eigvalsh(r.T @ r / len(y)) - noise, 0.0)
    n = y.shape[1]
    dof = np.clip(lam.sum() ** 2 / (lam**2).sum(), 1, n)
    return dof, (noise + mismatch) / (noise + mismatch * n / dof)


def empirical_bayes_amplitude(y: np.ndarray, state_mesh, variance: float):
    """a0 = median of each frame's best-fit amplitude (x_t)_+ / n at its largest projection,
    s^2 = (1.4826 MAD)^2 less the mean noise variance of those amplitudes, at least
    (0.05 a0)^2: the rule as documented, written out in numpy."""
    x, n = projections(y, state_mesh)
    k = np.argmax(x, axis=1)
    a = np.maximum(x[np.arange(len(k)), k], 0.0) / n[k]
    a0 = np.median(a)
    sd = 1.4826022185056018 * np.median(np.abs(a - a0))
    return a0, np.sqrt(max(sd**2 - np.mean(variance / n[k] ** 2), (0.05 * a0) ** 2))


def assert_posterior(res, post, ll, c):
    """``res``'s marginals, posterior mean, spread and log-likelihood against the reference
    marginals ``post`` (T, M) over positions ``c`` and log-likelihood ``ll``: 1e-9."""
    mean = post @ c
    cov_trace = np.array([p_t @ ((c - m_t) ** 2).sum(1) for p_t, m_t in zip(post, mean)])
    assert np.abs(res.posterior - post).max() < 1e-9
    assert np.abs(res.centers - mean).max() < 1e-9
    assert np.abs(res.spread - np.sqrt(cov_trace)).max() < 1e-9
    assert abs(res.log_likelihood - ll) < 1e-9 * abs(ll)


@pytest.fixture(scope="module")
def small():
    """A 96-element ring disk as the inverse mesh, frames from a 600-element one (60 frames
    at 40 dB): small enough for the dense references."""
    fwd_mesh = et.ring_disk_mesh(10)
    y, truth = walk_frames(fwd_mesh, 40.0, 1, 60, seed=3)
    return et.ring_disk_mesh(4), y[0], truth[0]


# --------------------------------------------------------------------------- posterior


def test_posterior_mean_and_spread_equal_dense_logsumexp_forward_backward(small):
    """Same emission (the variance and amplitude prior et.track estimated, fed to an
    emission built here from the dictionary), a dense kernel and log-space recursions: the
    same arithmetic in another order, so 1e-9 (relative for the log-likelihood)."""
    mesh, y, _ = small
    res = et.track(y, mesh, state_mesh=None, step=0.3, return_posterior=True)
    var = res.info["noise_var"] + res.info["mismatch_var"]
    a0, s = res.info["amplitude"], res.info["amplitude_spread"]
    dof, w = composite_weight(y, mesh, res.info["noise_var"], res.info["mismatch_var"])
    assert res.info["mismatch_var"] > 0 and w < 1.0
    np.testing.assert_allclose(
        (res.info["mismatch_dof"], res.info["emission_weight"]), (dof, w), rtol=1e-9
    )
    le = dense_log_emission(y, mesh, var, a0, s, w)
    p, pi = dense_gaussian(mesh.centroids, 0.3)
    post, ll = dense_forward_backward(le, p, pi)
    assert_posterior(res, post, ll, mesh.centroids)
    np.testing.assert_array_equal(res.path, np.argmax(post, axis=1))
    assert res.info["step"] == 0.3 and res.info["step_evaluations"] == 0
    assert res.info["state_mesh_elements"] == mesh.n_elements
    np.testing.assert_allclose((a0, s), empirical_bayes_amplitude(y, mesh, var), rtol=1e-9)


def test_two_level_posterior_equals_the_dense_mixture_model(small):
    """The automatic state mesh: the chain over the cells (the mesh refined once), each
    cell's emission the area-weighted mixture of its 4 states' (scipy's logsumexp), dense
    log-space recursions, and the states' posterior the cell's times each state's share of
    the mixture. The same model computed another way: 1e-9."""
    mesh, y, _ = small
    res = et.track(y, mesh, step=0.3, return_posterior=True)
    fine, levels = et.auto_state_mesh(mesh)
    cells = mesh.refined(levels - 1)
    assert res.info["motion_mesh_elements"] == cells.n_elements == fine.n_elements // 4
    var = res.info["noise_var"] + res.info["mismatch_var"]
    a0, s = res.info["amplitude"], res.info["amplitude_spread"]
    np.testing.assert_allclose((a0, s), empirical_bayes_amplitude(y, fine, var), rtol=1e-9)
    _, w = composite_weight(y, fine, res.info["noise_var"], res.info["mismatch_var"])
    np.testing.assert_allclose(res.info["emission_weight"], w, rtol=1e-9)
    le = dense_log_emission(y, fine, var, a0, s, w)
    w = fine.areas.reshape(-1, 4) / cells.areas[:, None]
    mix = le.reshape(len(y), -1, 4) + np.log(w)[None]
    lc = logsumexp(mix, axis=2)
    p, pi = dense_gaussian(cells.centroids, 0.3)
    gamma, ll = dense_forward_backward(lc, p, pi)
    post = (gamma[:, :, None] * np.exp(mix - lc[:, :, None])).reshape(len(y), -1)
    assert_posterior(res, post, ll, fine.centroids)


def test_step_search_finds_the_optimum_of_a_fine_grid_of_the_dense_likelihood(small):
    """The dense log-likelihood on 120 log-spaced steps over the search's bounds: the
    search's step has a likelihood within 0.5 nats of the grid's best (the truncation at 3
    steps makes the curve piecewise smooth; 0.5 nats is far below the differences between
    steps a factor 1.2 apart), and lies within the grid's spacing plus the search's
    tolerance of the grid's argmax when the curve has one clear peak."""
    mesh, y, _ = small
    res = et.track(y, mesh, state_mesh=None)
    var = res.info["noise_var"] + res.info["mismatch_var"]
    amp = (res.info["amplitude"], res.info["amplitude_spread"])
    le = dense_log_emission(y, mesh, var, *amp, res.info["emission_weight"])
    lo, hi = res.info["step_bounds"]
    assert (lo, hi) == motion.step_bounds(mesh)
    grid = np.geomspace(lo, hi, 120)
    lls = np.array(
        [dense_forward_backward(le, *dense_gaussian(mesh.centroids, s))[1] for s in grid]
    )
    best = grid[np.argmax(lls)]
    ll_found = dense_forward_backward(le, *dense_gaussian(mesh.centroids, res.info["step"]))[1]
    assert ll_found >= lls.max() - 0.5, (res.info["step"], best, ll_found, lls.max())
    spacing = np.log(grid[1] / grid[0])
    assert abs(np.log(res.info["step"] / best)) <= spacing + 2 * motion.STEP_LOG_TOL
    assert lls.max() - lls.min() > 5.0  # the step matters: the test can tell a bad one


@pytest.fixture(scope="module")
def hopping():
    """A walk whose hops (over a 150-element ring disk's elements) span about two elements
    of the 216-element inverse mesh: 80 frames at 40 dB."""
    y, truth = walk_frames(et.ring_disk_mesh(5), 40.0, 1, 80, seed=3)
    return et.ring_disk_mesh(6), y[0], truth[0]


def test_motion_shape_is_the_likelihoods_best_and_its_posterior_the_dense_rings(hopping):
    """The walk's ring radius: the one found (the better of 0 and ``motion.RING`` widths)
    has the larger dense log-likelihood of the two, within 1e-9, and lies within 1 nat of the
    peak of 31 shapes over 0..3 widths (the curve is flat at that scale; its spread is tens
    of nats), and the posterior equals the dense recursions' on the annular kernel built
    here (1e-9).
    The walk moves to an adjacent element every frame, so the likelihood prefers a ring
    (q > 0) and the Gaussian walk is not the answer."""
    mesh, y, _ = hopping
    res = et.track(y, mesh, state_mesh=None, return_posterior=True)
    step, q = res.info["step"], res.info["motion_shape"]
    var = res.info["noise_var"] + res.info["mismatch_var"]
    amp = (res.info["amplitude"], res.info["amplitude_spread"])
    le = dense_log_emission(y, mesh, var, *amp, res.info["emission_weight"])
    shapes = np.linspace(0, 3, 31)
    assert np.isclose(shapes, motion.RING).any()
    lls = np.array(
        [dense_forward_backward(le, *dense_ring(mesh.centroids, step, x))[1] for x in shapes]
    )
    post, ll = dense_forward_backward(le, *dense_ring(mesh.centroids, step, q))
    assert q > 0 and ll > lls[0] + 1.0, (q, ll, lls[0])
    assert ll >= lls.max() - 1.0, (q, shapes[np.argmax(lls)], ll, lls.max())
    tried = {x: lls[np.argmin(abs(shapes - x))] for x in (0.0, motion.RING)}
    assert abs(ll - max(tried.values())) < 1e-9 * abs(ll), (q, tried)
    assert_posterior(res, post, ll, mesh.centroids)


@pytest.mark.parametrize("opt", [-3.6, -3.3, -2.71, -2.2, -2.05, -1.62, -1.6, -1.0])
@pytest.mark.parametrize("start", [-3.3, -2.6, -2.1, -1.6])
def test_bracket_search_ends_within_its_tolerance_of_the_minimum(opt, start):
    """Skewed unimodal curves (as the likelihood's in log(step): steeper below the optimum)
    with the minimum inside, at or beyond either bound, from starts far and near: the
    point returned is within ``tol`` of the minimum clipped to the bounds, its value is
    f's there, and a start better than its neighbours ``tol`` away costs three probes."""
    bounds, tol = (-3.3, -1.6), 0.1
    seen = []

    def f(x):
        seen.append(x)
        d = x - opt
        return d * d * (1.0 + 0.8 * np.tanh(-d))

    x, fx, n = search1d.bracket_search(f, start, bounds, tol)
    assert abs(x - np.clip(opt, *bounds)) <= tol, (x, seen)
    assert fx == f(x) and n == len(set(seen[:-1])) == len(seen) - 1
    assert all(bounds[0] <= s <= bounds[1] for s in seen)
    if bounds[0] < start < bounds[1] and f(start) < min(f(start - tol), f(start + tol)):
        assert n == 3


def test_moment_step_recovers_a_random_walks_step():
    """Emissions peaked at a Gaussian random walk's positions (on the element nearest to
    each) on a square: the moment estimate is the walk's step to within its sampling error
    and the mesh's quantisation, although the walk wraps around the square (far jumps that
    the median resists); None for a single frame and for emissions that single out no
    state."""
    mesh = square_mesh(32)
    c = mesh.centroids
    rng = np.random.default_rng(3)
    walk = (np.cumsum(rng.normal(0, 0.1, (1000, 2)), axis=0) + 1) % 2 - 1
    near = ((walk[:, None, :] - c[None]) ** 2).sum(-1).argmin(1)
    le = np.full((len(walk), len(c)), -50.0)
    le[np.arange(len(walk)), near] = 0.0
    s = motion.moment_step(le, mesh)
    assert abs(s / 0.1 - 1) < 0.08, s
    assert motion.moment_step(le[:1], mesh) is None
    assert motion.moment_step(np.zeros_like(le), mesh) is None


# --------------------------------------------------------------------------- state mesh


def square_mesh(n: int) -> et.Mesh:
    """The square [-1, 1]^2 in n x n cells (n a multiple of 8), 2 triangles each; 16 point
    electrodes on the boundary, 4 per side at +-0.25 and +-0.75."""
    g = np.linspace(-1, 1, n + 1)
    xx, yy = np.meshgrid(g, g)
    nodes = np.column_stack([xx.ravel(), yy.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    tri = np.vstack([np.column_stack([a.ravel(), b.ravel(), c.ravel()]),
                     np.column_stack([a.ravel(), c.ravel(), d.ravel()])])  # fmt: skip
    k = np.arange(n // 8, n, n // 4)
    side = [idx[0, k], idx[k, n], idx[n, k[::-1]], idx[k[::-1], 0]]
    return et.Mesh(nodes, tri, [[int(v)] for v in np.concatenate(side)])


def check_refinement(mesh, state, levels):
    """Children k * 4^L .. of element k cover it: same total area per parent, centroids
    inside the parent's bounding box, the electrodes kept."""
    f = 4**levels
    assert state.n_elements == mesh.n_elements * f
    parent_area = state.areas.reshape(-1, f).sum(axis=1)
    np.testing.assert_allclose(parent_area, mesh.areas, rtol=1e-12)
    box = mesh.nodes[mesh.elements]
    cc = state.centroids.reshape(-1, f, 2)
    assert (cc >= box.min(axis=1)[:, None, :] - 1e-12).all()
    assert (cc <= box.max(axis=1)[:, None, :] + 1e-12).all()
    assert state.n_electrodes == mesh.n_electrodes


def test_auto_levels_rule():
    """Nearest to TARGET_STATES = 2000 in ratio: 153 -> 2 levels (2448; 612 is further),
    293 -> 1 (1172), 686 -> 1 (2744), 5046 -> 0, 20 -> 3 (1280, the cap)."""
    assert [auto.auto_levels(n) for n in (153, 293, 686, 5046, 20)] == [2, 1, 1, 0, 3]
    with pytest.raises(ValueError, match="mesh"):
        auto.auto_levels(0)


def test_auto_state_mesh_on_a_square_tracks_a_target():
    """A geometry that is not a disk: the refined square keeps the electrodes and tiles each
    parent; tracking a target that walks over a finer square (another mesh: no inverse crime)
    at 40 dB from a coarse 32-element model, the mean error is below a third of a coarse cell
    (0.5 / 3 in a side of 2) and the spread is a fair error bar (its median within a factor
    of 3 of the median error)."""
    mesh = square_mesh(8)
    state, levels = et.auto_state_mesh(mesh)
    assert levels == 2  # 128 elements -> 2048
    check_refinement(mesh, state, levels)
    y, truth = walk_frames(square_mesh(16), 40.0, 1, 120, seed=5)
    res = et.track(y[0], mesh)
    err = np.linalg.norm(res.centers - truth[0], axis=1)
    assert err.mean() < 0.5 / 3, err.mean()
    assert res.info["state_mesh_elements"] == state.n_elements
    ratio = np.median(res.spread) / np.median(err)
    assert ratio > 1 / 3 and ratio < 3, ratio


def test_auto_state_mesh_with_cem_electrodes():
    """CEM electrodes: each refined electrode holds its nodes and the midpoints of its
    boundary edges, so it covers the same arc (the same chord endpoints)."""
    mesh = et.disk_mesh(16, h0=0.2, electrode_width=0.1)
    state, levels = et.auto_state_mesh(mesh)
    check_refinement(mesh, state, levels)
    for e_old, e_new in zip(mesh.electrodes, state.electrodes):
        assert set(e_old) <= set(e_new)
        assert len(e_new) == (len(e_old) - 1) * 2**levels + 1
    y, truth = walk_frames(et.disk_mesh(16, h0=0.12, electrode_width=0.1, seed=2), 40.0, 1, 60, 7)
    res = et.track(y[0], mesh)
    assert np.linalg.norm(res.centers - truth[0], axis=1).mean() < 0.1


# --------------------------------------------------------------------------- API


def test_parallel_first_probes_change_nothing_but_the_count(small):
    """The step search's first three probes on two threads: the same step and posterior to
    the bit as one thread (the probes are the same function of the same arguments), with
    at least as many evaluations (a neighbour the walk would not have needed)."""
    mesh, y, _ = small
    tracker = auto.AutoTracker.build(mesh)
    # The bracketing search (not Brent's) is the one that runs here.
    assert motion.moment_step(tracker.cell_emission(y).lc, tracker.chain_mesh) is not None
    one = tracker.track(y, workers=1)
    two = tracker.track(y, workers=2)
    np.testing.assert_array_equal(one.centers, two.centers)
    np.testing.assert_array_equal(one.spread, two.spread)
    assert one.info["step"] == two.info["step"]
    assert two.info["step_evaluations"] >= one.info["step_evaluations"] >= 3


def test_speculation_beside_the_first_probes_is_used_only_at_the_guess(small):
    """``motion.step_search``'s speculation (et.track's final pass at the guessed step) runs
    beside the first probes and is handed back exactly when the search ends at the guess;
    the search itself is the one-thread one."""
    mesh, y, _ = small
    tracker = auto.AutoTracker.build(mesh)
    lc = tracker.cell_emission(y).lc
    kw = {"bounds": tracker.bounds, "kernel": tracker.kernel()}
    guess = motion.moment_step(lc, tracker.chain_mesh)
    calls = []

    def spec(s):
        calls.append(s)
        return ("ahead", s)

    one = motion.step_search(lc, tracker.chain_mesh, workers=1, speculate=spec, **kw)
    assert one[3] is None and calls == []  # one thread: nothing runs ahead
    two = motion.step_search(lc, tracker.chain_mesh, workers=2, speculate=spec, **kw)
    assert two[:2] == one[:2]
    assert len(calls) == 1 and np.isclose(calls[0], guess)
    assert two[3] == ((two[0], ("ahead", two[0])) if two[0] == calls[0] else None)


def test_batch_is_a_list_of_single_calls(small):
    """(B, T, n) frames: one result per sequence, each with its own step and variances,
    equal to tracking the sequences one by one."""
    mesh, y, _ = small
    batch = np.stack([y, y[::-1].copy()])
    out = et.track(batch, mesh, state_mesh=None)
    assert isinstance(out, list) and len(out) == 2
    for res, seq in zip(out, batch):
        one = et.track(seq, mesh, state_mesh=None)
        np.testing.assert_array_equal(res.centers, one.centers)
        assert res.info["step"] == one.info["step"]


def test_the_model_is_built_once_per_mesh(small):
    """et.track keeps the state mesh and dictionary of the last meshes it saw, compared by
    content (an equal mesh unpickled elsewhere shares it); another contrast is another
    model. A kept model gives the same result and reports no building time."""
    _, y, _ = small
    mesh = et.ring_disk_mesh(5)
    first = et.track(y, mesh, state_mesh=None, step=0.2)
    again = et.track(y, pickle.loads(pickle.dumps(mesh)), state_mesh=None, step=0.2)
    assert first.info["seconds"]["state mesh and dictionary"] > 0
    assert again.info["seconds"]["state mesh and dictionary"] == 0
    np.testing.assert_array_equal(first.centers, again.centers)
    other = et.track(y, mesh, state_mesh=None, step=0.2, contrast="insulating")
    assert other.info["seconds"]["state mesh and dictionary"] > 0


def test_bad_input_is_named(small):
    mesh, y, _ = small
    raises_named(ValueError, "y", et.track, y[:, :10], mesh)
    raises_named(ValueError, "y", et.track, y[0], mesh)
    raises_named(ValueError, "y", et.track, y[:0], mesh)
    bad = y.copy()
    bad[3, 4] = np.nan
    raises_named(ValueError, "y", et.track, bad, mesh)
    raises_named(TypeError, "y", et.track, y.astype(str), mesh)
    raises_named(ValueError, "state_mesh", et.track, y, mesh, state_mesh="fine")
    raises_named(ValueError, "state_mesh", et.track, y, mesh, state_mesh=et.ring_disk_mesh(4, 8))
    raises_named(ValueError, "step", et.track, y, mesh, step=-0.1)
    raises_named(ValueError, "step", et.track, y, mesh, step="fast")
    raises_named(TypeError, "step", et.track, y, mesh, step=True)
    raises_named(ValueError, "contrast", et.track, y, mesh, contrast="metal")
    raises_named(ValueError, "prior", et.track, y, mesh, state_mesh=None, prior=10**6)
    raises_named(ValueError, "bounds", motion.estimate_step_ml, np.zeros((3, 96)), mesh,
                 bounds=(0.2, 0.1))  # fmt: skip


# --------------------------------------------------------------------------- users of it


@pytest.fixture(scope="module")
def experiment_frames():
    """The paper's setup, 2 repetitions x 30 frames at 20 dB (the posterior there is broader
    than the search mesh's elements, so et.track stays on it) and at 60 dB (it refines)."""
    cfg = ex.Config(reps=2, frames=30, snrs=(20.0, 60.0), methods=("hmm-likelihood",))
    setup = ex.build_setup(cfg)
    paths = ex.simulate_paths(setup, cfg, 0, cfg.reps)
    y = {snr: ex.simulate_frames(setup, paths, snr, ex.noise_seeds(0, cfg.reps, k))
         for k, snr in enumerate(cfg.snrs)}  # fmt: skip
    return cfg, setup, y


def test_experiment_method_is_et_track_with_its_defaults(experiment_frames):
    """``hmm-likelihood`` in the experiment gives et.track(y_r, inverse mesh)'s centres for
    every repetition, bit for bit: the same calls."""
    cfg, setup, frames = experiment_frames
    y = frames[20.0]
    p = method_params("hmm-likelihood", cfg, setup, 20.0)
    got = locate("hmm-likelihood", Frames(y, setup), setup, p)
    for r in range(cfg.reps):
        np.testing.assert_array_equal(got[r], et.track(y[r], setup.inverse_mesh).centers)


@pytest.mark.parametrize(
    ("snr", "errors"), [(20.0, "absolute"), (60.0, "absolute"), (60.0, "relative")]
)
def test_online_smoothed_with_full_lag_equals_et_track(experiment_frames, snr, errors):
    """OnlineTracker(emission="likelihood") calibrated on the frames it then tracks: the same
    automatic state mesh and cells, walk, noise, mismatch and amplitude prior as et.track
    (at a low and a high SNR, and with relative errors, whose channel weights the online
    tracker folds into its projection), and with lag >= T its smoothed estimates and spreads
    are et.track's posterior means and spreads (another order of the same sums: 1e-9)."""
    cfg, setup, y = experiment_frames
    seq = y[snr][0]
    off = et.track(seq, setup.inverse_mesh, errors=errors)
    tr = et.OnlineTracker(
        setup.inverse_mesh,
        emission="likelihood",
        estimate="posterior_mean",
        lag=len(seq),
        errors=errors,
    ).calibrate(seq)
    np.testing.assert_array_equal(tr.state_mesh.centroids, off.state_mesh.centroids)
    assert (tr.step_, tr.shape_) == (off.info["step"], off.info["motion_shape"])
    assert (tr.noise_var, tr.mismatch_var) == (off.info["noise_var"], off.info["mismatch_var"])
    assert tr.amplitude_ == (off.info["amplitude"], off.info["amplitude_spread"])
    assert tr.weight_ == off.info["emission_weight"]
    for yt in seq:
        tr.update(yt)
    est = tr.flush()
    assert np.abs(np.array([e.center for e in est]) - off.centers).max() < 1e-9
    assert np.abs(np.array([e.spread for e in est]) - off.spread).max() < 1e-9


def test_online_likelihood_needs_calibration_or_numbers(experiment_frames):
    _, setup, frames = experiment_frames
    y = frames[20.0]
    with pytest.raises(ValueError, match="calibrate"):
        et.OnlineTracker(setup.inverse_mesh, emission="likelihood").update(y[0][0])
    tr = et.OnlineTracker(
        setup.inverse_mesh,
        emission="likelihood",
        state_mesh=None,
        step=0.1,
        noise_var=1e-8,
        mismatch_var=1e-8,
    )
    f, _ = tr.update(y[0][0])
    assert 0 <= f.state < setup.inverse_mesh.n_elements
    with pytest.raises(ValueError, match="emission"):
        et.OnlineTracker(setup.inverse_mesh).calibrate(y[0])
    # The paper's emission has no error model to weigh; a misspelt one is named.
    raises_named(ValueError, "errors", et.OnlineTracker, setup.inverse_mesh, errors="relative")
    raises_named(
        ValueError, "errors", et.OnlineTracker, setup.inverse_mesh, emission="likelihood",
        errors="relativ",
    )  # fmt: skip


@pytest.mark.slow
def test_beats_the_best_tuned_jac_and_kalman_on_unseen_data(pyeit_create):
    """Data the project never saw: a pyEIT forward mesh of another size and seed (h0 = 0.13,
    seed 7), the inverse mesh pyEIT's 153-element one; 3 walks x 150 frames at 40 and 20 dB.
    JAC and the Kalman filter are tuned on the very frames they are scored on (lambda over
    11 values, q/r over 11: an oracle, so a strict reference); et.track has no knob set. It
    must beat the better of them at each SNR."""
    inv = et.Mesh.from_pyeit(pyeit_create(0.212, 0))
    fwd_mesh = et.Mesh.from_pyeit(pyeit_create(0.13, 7))
    jac = et.ForwardModel(inv).jacobian(1.0)
    for snr in (40.0, 20.0):
        y, truth = walk_frames(fwd_mesh, snr, 3, 150, seed=int(snr))

        def err(centers, truth=truth):
            return float(np.linalg.norm(centers - truth, axis=-1).mean())

        best_jac = min(
            err(np.stack([et.track_jac(s, inv, H=et.jac_matrix(jac, lam)).centers for s in y]))
            for lam in LAM_GRID
        )
        best_kf = min(
            err(np.stack([et.track_kalman(s, inv, J=jac, q=q).centers for s in y]))
            for q in NOISE_RATIO_GRID
        )
        ours = err(np.stack([r.centers for r in et.track(y, inv)]))
        assert ours < min(best_jac, best_kf), (snr, ours, best_jac, best_kf)


def test_et_track_is_the_tracker_and_still_the_subpackage():
    """``et.track`` is the function of the API contract and the ``eittrack_rs.track``
    subpackage of old code at once: its submodules import by name, and its signature is the
    tracker's."""
    import inspect
    import subprocess
    import sys

    import eittrack_rs.track.hmm as hmm_module

    assert et.track.hmm is hmm_module
    assert et.track.track_hmm is et.track_hmm
    assert list(inspect.signature(et.track).parameters)[:2] == ["y", "mesh"]
    # In a fresh interpreter, the submodule import before anything else also works.
    code = "import eittrack_rs.track.online as o, eittrack_rs as et; print(callable(et.track))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"
