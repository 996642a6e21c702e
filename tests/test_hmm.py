"""HMM kernels: ``viterbi``, ``forward_backward``, ``forward_filter`` (the transitions
themselves: ``test_transitions.py``).

Independent references, each written here in plain numpy / scipy or taken from hmmlearn:

- brute-force enumeration of all M^T state sequences (small random HMMs, hypothesis);
- a dense numpy log-space Viterbi that implements the documented tie rule literally
  (``np.argmax`` returns the first, i.e. smallest, maximiser) in the same order of floating
  point operations as the kernel, so that on exactly tied problems it is bit-for-bit
  comparable;
- hmmlearn 0.3.3's C++ ``_hmmc.viterbi`` / ``forward_log`` / ``backward_log``. hmmlearn stores
  the transition row-stochastic, ``transmat_[j, i] = P(next = i | now = j)``: it gets ``P.T``.
  Its functions take probabilities for the start and transition and log-probabilities for
  the frames;
- a dense log-space forward-backward with ``scipy.special.logsumexp``;
- an element adjacency from the element-node incidence (``checks.incidence_adjacency``).

Tolerances: 1e-9 (absolute on probabilities, relative to max(1, |value|) on
log-probabilities) as the issue asks; the kernels and the references are both exact
algorithms in double precision, whose rounding differences are ~1e-13 at these sizes.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.sparse as sp
from checks import incidence_adjacency
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp
from threadpoolctl import threadpool_limits

import eittrack_rs as et
from eittrack_rs import _core

hmmc = pytest.importorskip("hmmlearn._hmmc")

TOL = 1e-9


def close(a: float, b: float, tol: float = TOL) -> bool:
    """|a - b| <= tol * max(1, |b|): log-probabilities grow with T."""
    return abs(a - b) <= tol * max(1.0, abs(b))


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module", autouse=True)
def single_blas_thread():
    """Small dense references: BLAS threads only add overhead (and contend when loaded)."""
    with threadpool_limits(1):
        yield


@pytest.fixture(scope="module")
def mesh(paper_inverse_mesh):
    return paper_inverse_mesh


@pytest.fixture(scope="module")
def dense_p(mesh):
    return et.transition_matrix(mesh).toarray()


# --------------------------------------------------------------------------- references


def log_dense(p: np.ndarray) -> np.ndarray:
    """Entry-wise log with math.log (the C library's log, as the kernel's f64::ln), -inf at 0."""
    out = np.full(p.shape, -np.inf)
    nz = p > 0
    out[nz] = [math.log(v) for v in p[nz]]
    return out


def dense_viterbi(le: np.ndarray, p: np.ndarray, log_prior: np.ndarray):
    """Textbook dense log-space Viterbi, O(T M^2). Ties: np.argmax takes the first (smallest
    index) maximiser, both for the predecessor and for the final state (the documented rule).
    Returns (path, log_prob), or None when every sequence has probability 0."""
    lp = log_dense(p)
    t_len, m = le.shape
    delta = log_prior + le[0]
    back = np.zeros((t_len, m), dtype=np.int64)
    for t in range(1, t_len):
        cand = delta[None, :] + lp  # cand[i, j] = delta[j] + log P(i | j)
        back[t] = np.argmax(cand, axis=1)
        delta = cand[np.arange(m), back[t]] + le[t]
    state = int(np.argmax(delta))
    if delta[state] == -np.inf:
        return None
    path = [state]
    for t in range(t_len - 1, 0, -1):
        state = int(back[t, state])
        path.append(state)
    return np.array(path[::-1]), float(delta.max())


def brute_force_scores(le: np.ndarray, p: np.ndarray, log_prior: np.ndarray):
    """All M^T sequences (N, T) and their joint log-probabilities (N,)."""
    t_len, m = le.shape
    seqs = np.array(list(itertools.product(range(m), repeat=t_len)), dtype=np.int64)
    with np.errstate(divide="ignore"):
        lp = np.log(p)
    score = log_prior[seqs[:, 0]] + le[0, seqs[:, 0]]
    for t in range(1, t_len):
        score = score + lp[seqs[:, t], seqs[:, t - 1]] + le[t, seqs[:, t]]
    return seqs, score


def path_score(path, le, p, log_prior) -> float:
    with np.errstate(divide="ignore"):
        lp = np.log(p)
    s = log_prior[path[0]] + le[0, path[0]]
    for t in range(1, len(path)):
        s += lp[path[t], path[t - 1]] + le[t, path[t]]
    return float(s)


def dense_forward_backward(le, p, log_prior):
    """Log-space forward-backward with logsumexp: (posterior, filtered, loglik)."""
    with np.errstate(divide="ignore"):
        lp = np.log(p)
    t_len, m = le.shape
    la = np.empty((t_len, m))
    la[0] = log_prior + le[0]
    for t in range(1, t_len):
        la[t] = logsumexp(la[t - 1][None, :] + lp, axis=1) + le[t]
    lb = np.zeros((t_len, m))
    for t in range(t_len - 2, -1, -1):
        # beta_t[j] = sum_i P[i, j] e_{t+1}[i] beta_{t+1}[i]
        lb[t] = logsumexp(lp + (le[t + 1] + lb[t + 1])[:, None], axis=0)
    ll = float(logsumexp(la[-1]))
    post = np.exp(la + lb - ll)
    filt = np.exp(la - logsumexp(la, axis=1, keepdims=True))
    return post, filt, ll


# --------------------------------------------------------------------------- small random HMMs


@st.composite
def small_hmm(draw):
    """(log_emission (T, M), P (M, M) column-stochastic with zeros, log_prior (M,), tied).

    ``tied``: columns uniform over their support, a uniform prior and emissions drawn from
    {0, -1, -inf}, so that many sequences share the optimum exactly."""
    m = draw(st.integers(2, 4))
    t_len = draw(st.integers(1, 5))
    tied = draw(st.booleans())
    p = np.zeros((m, m))
    for j in range(m):
        support = draw(st.lists(st.booleans(), min_size=m, max_size=m))
        if not any(support):
            support[draw(st.integers(0, m - 1))] = True
        idx = np.flatnonzero(support)
        if tied:
            w = np.ones(idx.size)
        else:
            w = np.array(draw(st.lists(st.floats(0.05, 1.0), min_size=idx.size, max_size=idx.size)))
        p[idx, j] = w / w.sum()
    if tied:
        values = st.sampled_from([0.0, -1.0, -np.inf])
        prior = np.full(m, 1.0 / m)
    else:
        values = st.one_of(st.floats(-6.0, 0.0), st.just(-np.inf))
        w = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=m, max_size=m)))
        if w.sum() < 1e-3:
            w[0] = 1.0
        prior = w / w.sum()
    le = np.array(draw(st.lists(values, min_size=t_len * m, max_size=t_len * m))).reshape(t_len, m)
    with np.errstate(divide="ignore"):
        log_prior = np.log(prior)
    return le, p, log_prior, tied


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_hmm())
def test_viterbi_matches_brute_force(hmm):
    """Brute force over all M^T sequences: the best score to 1e-9 and, when the optimum is
    unique (runner-up more than 1e-9 below), the same path. When every sequence has
    probability 0 the kernel must raise ValueError.

    Exact ties: the documented rule (smallest-index final state, then smallest-index
    predecessor at each back-pointer) selects, among the optimal paths, the one smallest in
    the *reversed* order (s_T, s_{T-1}, ..., s_1); it is not the lexicographically smallest
    optimal path. A brute force can only tell exact ties from 1-ulp differences of
    reordered sums by redoing the kernel's arithmetic, so on ties we check that the returned
    path is optimal (its own brute-force score equals the best to 1e-9) and equals the dense
    reference Viterbi, which implements the rule with the same operations (bit-exact)."""
    le, p, log_prior, tied = hmm
    seqs, score = brute_force_scores(le, p, log_prior)
    best = score.max()
    if best == -np.inf:
        event("infeasible")
        with pytest.raises(ValueError, match="log_emission"):
            et.viterbi(le, p, log_prior)
        assert dense_viterbi(le, p, log_prior) is None
        return
    path, lp = et.viterbi(le, p, log_prior)
    assert path.dtype == np.int64 and path.shape == (le.shape[0],)
    assert close(lp, best)
    assert close(path_score(path, le, p, log_prior), best)
    near = np.flatnonzero(score >= best - TOL * max(1.0, abs(best)))
    event("unique optimum" if near.size == 1 else "tied optimum")
    if near.size == 1:
        np.testing.assert_array_equal(path, seqs[near[0]])
    ref_path, ref_lp = dense_viterbi(le, p, log_prior)
    np.testing.assert_array_equal(path, ref_path)
    assert lp == ref_lp  # same operations in the same order: bit-exact


def test_tie_rule_is_reversed_lexicographic_not_lexicographic():
    """Hand-made exact ties (all candidate scores are the same sum of the same terms):

    - swap chain, T = 2: (0, 1) and (1, 0) tie; the final state goes to the smaller index 0,
      so the path is (1, 0), although (0, 1) is lexicographically smaller;
    - 3-cycle i -> i + 1, T = 3: the three rotations tie; final state 0 gives (1, 2, 0);
    - everything uniform: every path ties, the rule gives all zeros."""
    swap = np.array([[0.0, 1.0], [1.0, 0.0]])
    path, lp = et.viterbi(np.zeros((2, 2)), swap, np.log([0.5, 0.5]))
    np.testing.assert_array_equal(path, [1, 0])
    assert lp == pytest.approx(math.log(0.5), abs=1e-15)

    cycle = np.roll(np.eye(3), 1, axis=0)  # P[i+1, i] = 1
    path, _ = et.viterbi(np.zeros((3, 3)), cycle, np.log(np.full(3, 1 / 3)))
    np.testing.assert_array_equal(path, [1, 2, 0])

    full = np.full((4, 4), 0.25)
    path, lp = et.viterbi(np.full((5, 4), -0.5), full)
    np.testing.assert_array_equal(path, np.zeros(5))
    assert lp == pytest.approx(5 * math.log(0.25) - 2.5, abs=1e-12)


def test_tie_rule_on_mesh_with_identical_emissions(mesh, dense_p):
    """Identical (zero) emissions, uniform prior, neighbour transition. A path's probability
    is (1/E) prod_{t < T-1} 1 / (d_{s_t} + 1): the best paths sit on minimum-degree elements
    and the last state is free within the closed neighbourhood of one of them. Every
    optimal score is the same sum of the same terms, so the ties are exact: the last state
    must be the smallest index in those neighbourhoods, and the whole path must equal the
    dense reference implementing the rule."""
    e = mesh.n_elements
    le = np.zeros((6, e))
    log_prior = np.log(np.full(e, 1.0 / e))
    path, lp = et.viterbi(le, et.transition_matrix(mesh), log_prior)
    s = incidence_adjacency(mesh)
    deg = s.sum(axis=0)
    mins = np.flatnonzero(deg == deg.min())
    allowed = np.flatnonzero((s[:, mins].any(axis=1)) | np.isin(np.arange(e), mins))
    assert path[-1] == allowed.min()
    assert np.all(deg[path[:-1]] == deg.min())
    assert close(lp, math.log(1.0 / e) + 5 * math.log(1.0 / (deg.min() + 1)))
    ref_path, ref_lp = dense_viterbi(le, dense_p, log_prior)
    np.testing.assert_array_equal(path, ref_path)
    assert lp == ref_lp


# --------------------------------------------------------------------------- the mesh transition


def random_emissions(rng, t_len, m, scale=3.0):
    return scale * rng.standard_normal((t_len, m))


def test_viterbi_matches_dense_numpy_on_mesh(mesh, dense_p):
    """Dense numpy Viterbi on the ~153-element neighbour transition, random continuous
    emissions (no ties), prior = the closed-form stationary distribution (what
    log_prior=None must mean): identical path, log-probability to 1e-9 relative."""
    rng = np.random.default_rng(1)
    pi = (incidence_adjacency(mesh).sum(axis=0) + 1.0) / (
        incidence_adjacency(mesh).sum() + mesh.n_elements
    )
    for t_len in (1, 2, 40, 200):
        le = random_emissions(rng, t_len, mesh.n_elements)
        path, lp = et.viterbi(le, et.transition_matrix(mesh))
        ref_path, ref_lp = dense_viterbi(le, dense_p, np.log(pi))
        np.testing.assert_array_equal(path, ref_path)
        assert close(lp, ref_lp)


def test_viterbi_matches_hmmlearn_on_mesh(mesh, dense_p):
    """hmmlearn's dense Viterbi (``_hmmc.viterbi(startprob, transmat, framelogprob)``) with
    ``transmat = P.T`` (row-stochastic). Also with -inf emissions (a forbidden region) and an
    explicit prior: same path, log-probability to 1e-9 relative."""
    rng = np.random.default_rng(2)
    e = mesh.n_elements
    pi = _core.neighbour_stationary(mesh)
    transmat = np.ascontiguousarray(dense_p.T)
    le = random_emissions(rng, 300, e)
    path, lp = et.viterbi(le, et.transition_matrix(mesh))
    h_lp, h_path = hmmc.viterbi(pi, transmat, le)
    np.testing.assert_array_equal(path, h_path)
    assert close(lp, h_lp)

    le[:, mesh.centroids[:, 0] > 0.5] = -np.inf
    prior = rng.random(e)
    prior[mesh.centroids[:, 0] > 0.5] = 0.0
    prior /= prior.sum()
    with np.errstate(divide="ignore"):
        path, lp = et.viterbi(le, dense_p, np.log(prior))
    h_lp, h_path = hmmc.viterbi(prior, transmat, le)
    np.testing.assert_array_equal(path, h_path)
    assert close(lp, h_lp)
    assert np.all(mesh.centroids[path, 0] <= 0.5)


def test_viterbi_accepts_sparse_and_dense_alike(mesh, dense_p):
    """The transition as scipy CSC, CSR and dense must give the same answer."""
    rng = np.random.default_rng(3)
    le = random_emissions(rng, 30, mesh.n_elements)
    results = [et.viterbi(le, p) for p in (sp.csc_matrix(dense_p), sp.csr_matrix(dense_p), dense_p)]
    for path, lp in results[1:]:
        np.testing.assert_array_equal(path, results[0][0])
        assert close(lp, results[0][1])


def test_viterbi_keeps_tiny_prior_probabilities():
    """A log prior below exp's underflow (-800) is still a valid, non-zero probability: the
    only feasible path starts there and has log-probability -800 + log P(1|1)."""
    p = np.array([[0.5, 0.0], [0.5, 1.0]])
    le = np.array([[-np.inf, 0.0], [-np.inf, 0.0]])
    log_prior = np.array([math.log1p(-math.exp(-800.0)), -800.0])
    path, lp = et.viterbi(le, p, log_prior)
    np.testing.assert_array_equal(path, [1, 1])
    assert lp == pytest.approx(-800.0, abs=1e-12)


# --------------------------------------------------------------------------- forward-backward


def test_forward_backward_matches_dense_reference_and_hmmlearn(mesh, dense_p):
    """Posterior marginals vs a dense log-space forward-backward (logsumexp) and vs
    hmmlearn's ``forward_log`` / ``backward_log``; filtered marginals vs the dense forward
    pass. 1e-9 absolute on probabilities, relative on the log-likelihood; every row sums to
    1 within 1e-12."""
    rng = np.random.default_rng(4)
    e = mesh.n_elements
    pi = _core.neighbour_stationary(mesh)
    le = random_emissions(rng, 80, e)
    post, ll = et.forward_backward(le, et.transition_matrix(mesh))
    filt, ll_f = et.forward_filter(le, et.transition_matrix(mesh))
    ref_post, ref_filt, ref_ll = dense_forward_backward(le, dense_p, np.log(pi))
    assert post.shape == (80, e) and filt.shape == (80, e)
    np.testing.assert_allclose(post.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(filt.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(post, ref_post, rtol=0, atol=TOL)
    np.testing.assert_allclose(filt, ref_filt, rtol=0, atol=TOL)
    assert close(ll, ref_ll) and close(ll_f, ref_ll)

    transmat = np.ascontiguousarray(dense_p.T)
    h_ll, fwd = hmmc.forward_log(pi, transmat, le)
    bwd = hmmc.backward_log(pi, transmat, le)
    g = fwd + bwd
    h_post = np.exp(g - logsumexp(g, axis=1, keepdims=True))
    np.testing.assert_allclose(post, h_post, rtol=0, atol=TOL)
    assert close(ll, h_ll)


@settings(max_examples=150, deadline=None)
@given(small_hmm())
def test_forward_backward_matches_brute_force(hmm):
    """Small random HMMs: the marginals are sums over all M^T sequences of their joint
    probability, normalised; the log-likelihood is the log of the total. 1e-9. When every
    sequence has probability 0: ValueError."""
    le, p, log_prior, _ = hmm
    seqs, score = brute_force_scores(le, p, log_prior)
    if score.max() == -np.inf:
        with pytest.raises(ValueError, match="log_emission"):
            et.forward_backward(le, p, log_prior)
        return
    ll_ref = float(logsumexp(score))
    w = np.exp(score - ll_ref)
    ref = np.zeros(le.shape)
    for t in range(le.shape[0]):
        np.add.at(ref[t], seqs[:, t], w)
    post, ll = et.forward_backward(le, p, log_prior)
    np.testing.assert_allclose(post, ref, rtol=0, atol=TOL)
    assert close(ll, ll_ref)


def test_forward_backward_follows_a_path_the_linear_tiers_prune():
    """Found by the test above: the only possible sequence starts in a state of prior
    probability e^-328.6 (1e-143 of the other's, so the scaled tiers leave it out of their
    products), and the other state's paths all end at frame 3. Brute force over the 4^4
    sequences against the recursions, 1e-9."""
    inf = np.inf
    le = np.array([[-inf, -inf, 0, 0], [-inf, 0, 0, 0], [0, 0, 0, 0], [0, -inf, 0, -inf]])
    p = np.array([[0, 0, 0, 0], [0, 1, 0.5, 0.5], [0, 0, 0, 0.5], [1, 0, 0.5, 0]], dtype=float)
    log_prior = np.array([-inf, -inf, 0.0, -328.57782587])
    seqs, score = brute_force_scores(le, p, log_prior)
    assert np.isfinite(score).sum() == 1
    ll_ref = float(logsumexp(score))
    post, ll = et.forward_backward(le, p, log_prior)
    np.testing.assert_allclose(post, np.eye(4)[seqs[np.argmax(score)]], rtol=0, atol=TOL)
    assert close(ll, ll_ref)


def test_forward_backward_finite_at_100_db(mesh, dense_p):
    """Emissions as peaked as 100 dB SNR: log e = -(distance to the true position)^2 * 1e8
    (values down to about -4e8). Probabilities underflow to 0 after exp: a kernel that left
    log space would produce 0/0. The posterior must be finite, rows sum to 1, the mass sit
    on the nearest element, and it must still match the log-space dense reference. The
    tolerance is 1e-6 here: a rounding of 1e-16 relative on log values of order 1e8 moves a
    log-probability by about 1e-8."""
    rng = np.random.default_rng(5)
    c = mesh.centroids
    start = c[rng.integers(mesh.n_elements)]
    pos = start + np.cumsum(0.03 * rng.standard_normal((60, 2)), axis=0)
    pos /= np.maximum(1.0, np.hypot(pos[:, 0], pos[:, 1]) / 0.9)[:, None]
    d2 = ((c[None, :, :] - pos[:, None, :]) ** 2).sum(axis=2)
    le = -d2 * 1e8
    post, ll = et.forward_backward(le, et.transition_matrix(mesh))
    assert np.isfinite(post).all() and np.isfinite(ll)
    np.testing.assert_allclose(post.sum(axis=1), 1.0, atol=1e-12)
    ref_post, _, ref_ll = dense_forward_backward(
        le, dense_p, np.log(_core.neighbour_stationary(mesh))
    )
    np.testing.assert_allclose(post, ref_post, rtol=0, atol=1e-6)
    assert close(ll, ref_ll)
    filt, ll_f = et.forward_filter(le, et.transition_matrix(mesh))
    assert np.isfinite(filt).all() and close(ll_f, ll)
    path, lp = et.viterbi(le, et.transition_matrix(mesh))
    assert np.isfinite(lp) and lp <= ll + 1e-6 * abs(ll)
    np.testing.assert_array_equal(path, np.argmax(post, axis=1))


# --------------------------------------------------------------------------- transition matrices


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("func", [et.viterbi, et.forward_backward, et.forward_filter])
def test_bad_input_names_the_argument(func):
    """Each refusal is a ValueError whose message names the argument."""
    p = np.array([[0.7, 0.2, 0.0], [0.3, 0.5, 0.5], [0.0, 0.3, 0.5]])
    le = np.log(np.full((4, 3), 1 / 3))
    for bad in (np.nan, np.inf):
        x = le.copy()
        x[2, 1] = bad
        with pytest.raises(ValueError, match="log_emission"):
            func(x, p)
    with pytest.raises(ValueError, match="log_emission"):
        func(np.zeros((0, 3)), p)
    with pytest.raises(ValueError, match="log_emission"):
        func(np.zeros(3), p)
    with pytest.raises(ValueError, match="transition"):
        func(np.zeros((4, 2)), p)  # wrong column count
    with pytest.raises(ValueError, match="transition"):
        func(le, p * 0.9)  # columns sum to 0.9
    neg = p.copy()
    neg[:, 0] = [1.2, -0.2, 0.0]
    with pytest.raises(ValueError, match="transition"):
        func(le, neg)
    with pytest.raises(ValueError, match="transition"):
        func(le, sp.csc_matrix(neg))
    with pytest.raises(ValueError, match="transition"):
        func(le, np.full((3, 2), 0.5))  # non-square
    nan_p = p.copy()
    nan_p[0, 0] = np.nan
    with pytest.raises(ValueError, match="transition"):
        func(le, nan_p)
    with pytest.raises(ValueError, match="log_prior"):
        func(le, p, np.log(np.full(2, 0.5)))
    with pytest.raises(ValueError, match="log_prior"):
        func(le, p, np.log(np.full(3, 0.3)))
    with pytest.raises(ValueError, match="log_prior"):
        func(le, p, np.array([0.0, np.nan, -np.inf]))


def test_infeasible_sequences_raise():
    """Prior on state 0 only, state 0 impossible afterwards, identity transition: no
    sequence has non-zero probability."""
    le = np.array([[0.0, 0.0], [-np.inf, 0.0]])
    for func in (et.viterbi, et.forward_backward, et.forward_filter):
        with pytest.raises(ValueError, match="non-zero probability"):
            func(le, np.eye(2), np.array([0.0, -np.inf]))


def test_single_frame():
    """T = 1: Viterbi = argmax(log prior + log e), posterior = normalised prior * e."""
    p = np.array([[0.5, 0.25], [0.5, 0.75]])  # stationary (1/3, 2/3)
    le = np.log([[0.9, 0.3]])
    path, lp = et.viterbi(le, p)
    np.testing.assert_array_equal(path, [0])  # 1/3 * 0.9 > 2/3 * 0.3
    assert lp == pytest.approx(math.log(1 / 3 * 0.9), abs=1e-12)
    post, ll = et.forward_backward(le, p)
    joint = np.array([1 / 3 * 0.9, 2 / 3 * 0.3])
    np.testing.assert_allclose(post[0], joint / joint.sum(), atol=1e-12)
    assert ll == pytest.approx(math.log(joint.sum()), abs=1e-12)


# --------------------------------------------------------------------------- batches


@pytest.mark.parametrize("batch", [1, 2, 8, 9, 19])
def test_viterbi_batch_equals_viterbi_sequence_by_sequence(mesh, dense_p, batch):
    """``_core.viterbi_batch`` runs 8 sequences in lockstep (vector lanes across sequences,
    padding lanes when the batch is not a multiple of 8). Against the one-sequence kernel,
    on emissions with exact ties (small integers) and -inf entries: the same paths and
    bit-identical scores (the same additions in the same order). One batch is also held
    against hmmlearn."""
    rng = np.random.default_rng(batch)
    e, t_len = mesh.n_elements, 60
    le = -rng.integers(0, 4, (batch, t_len, e)).astype(float)
    le[rng.random(le.shape) < 0.05] = -np.inf
    trans = _core.Transition.neighbour(mesh)
    log_prior = np.log(_core.neighbour_stationary(mesh))
    paths, scores = _core.viterbi_batch(le, trans, log_prior)
    assert paths.shape == (batch, t_len) and scores.shape == (batch,)
    for s in range(batch):
        path, lp = _core.viterbi(le[s], trans, log_prior)
        np.testing.assert_array_equal(paths[s], path)
        assert scores[s] == lp
    if batch == 9:
        cont = random_emissions(rng, t_len, e)[None].repeat(batch, 0) + rng.random((batch, 1, e))
        paths, scores = _core.viterbi_batch(cont, trans, log_prior)
        transmat = np.ascontiguousarray(dense_p.T)
        for s in range(batch):
            h_lp, h_path = hmmc.viterbi(np.exp(log_prior), transmat, cont[s])
            np.testing.assert_array_equal(paths[s], h_path)
            assert close(scores[s], h_lp)


def test_viterbi_batch_names_the_infeasible_sequence():
    """Sequence 10 of 12 (in the second group of lanes) has no feasible path; a prior of
    the wrong length is refused by name."""
    le = np.zeros((12, 2, 2))
    le[10, 1, 0] = -np.inf
    trans = et.track.hmm.core_transition(np.eye(2), 2)
    with pytest.raises(ValueError, match="sequence 10: no state sequence"):
        _core.viterbi_batch(le, trans, np.array([0.0, -np.inf]))
    with pytest.raises(ValueError, match="log_prior"):
        _core.viterbi_batch(le, trans, np.array([0.0]))
