"""The multi-target scenario as specified, and ``et.track_multi`` on it."""

import dataclasses
import pickle

import numpy as np
import pytest
from checks import raises_named
from scipy.special import logsumexp

import eittrack_rs as et
from eittrack_rs.experiment.multi import sequence
from eittrack_rs.experiment.multi_scenario import simulate_multi, simulate_pair
from eittrack_rs.experiment.simulation import neighbour_table
from eittrack_rs.track.multi_model import JointLikelihood


@pytest.fixture(scope="module")
def mesh():
    return et.disk_mesh(16, h0=0.15, seed=0)


def test_scenario_births_deaths_and_separation(mesh):
    """Over 40 000 frames: never more than 3 targets; no two in the same or adjacent
    elements; a surviving target moves to an adjacent element or stays (when every
    neighbour is blocked); births per frame while fewer than 3 are present and deaths per
    target-frame match 0.01 and 0.005 within 4 binomial standard errors."""
    table, deg = neighbour_table(mesh)
    adj = [set(table[e, : deg[e]]) for e in range(len(deg))]
    sc = simulate_multi(table, deg, 40_000, np.random.default_rng(5))
    el, ids = sc.elements, sc.ids
    births = deaths = open_frames = lives = 0
    for t in range(len(el)):
        live = el[t][el[t] >= 0]
        assert len(live) <= 3
        for a in live:
            for b in live:
                if a != b:
                    assert b not in adj[a]
        assert len(set(live)) == len(live)
        if t == 0:
            continue
        prev = {i: e for i, e in zip(ids[t - 1], el[t - 1]) if i >= 0}
        cur = {i: e for i, e in zip(ids[t], el[t]) if i >= 0}
        lives += len(prev)
        deaths += sum(i not in cur for i in prev)
        new = [i for i in cur if i not in prev]
        assert len(new) <= 1
        # A birth is drawn after the deaths, while fewer than 3 remain.
        if len(prev) - sum(i not in cur for i in prev) < 3:
            open_frames += 1
            births += len(new)
        for i in cur:
            if i in prev:
                assert cur[i] in adj[prev[i]] or cur[i] == prev[i]
    for count, n, p in ((births, open_frames, 0.01), (deaths, lives, 0.005)):
        assert abs(count / n - p) < 4 * np.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize("d", [0.3, 0.6])
def test_pair_scenario_holds_the_separation(mesh, d):
    """Two targets, always present, whose centroids are d apart to within an element's size
    (each is the element nearest its point; the forward mesh's elements are < 0.25 across)."""
    table, deg = neighbour_table(mesh)
    sc = simulate_pair(mesh, table, deg, 300, d, np.random.default_rng(1))
    c = mesh.centroids
    sep = np.linalg.norm(c[sc.elements[:, 0]] - c[sc.elements[:, 1]], axis=1)
    assert (sc.elements >= 0).all()
    assert np.abs(sep - d).max() < 0.25


def test_track_multi_bad_input_is_named(mesh):
    y = np.zeros((10, 192))
    for bad in (0, 1.5, True, "3"):
        raises_named(ValueError, "max_targets", et.track_multi, y, mesh, max_targets=bad)
    raises_named(ValueError, "y", et.track_multi, np.zeros((10, 191)), mesh)
    raises_named(ValueError, "step", et.track_multi, y + 1e-6, mesh, step=-1.0)
    raises_named(ValueError, "target_cost", et.track_multi, y, mesh, target_cost="aic")
    raises_named(ValueError, "presence", et.track_multi, y, mesh, presence="mpm")
    # Frames of zeros: no noise to measure (the scan once panicked there, no state gaining).
    raises_named(ValueError, "y", et.track_multi, y, mesh)
    # A state mesh on other electrodes (it named y's width, 32 columns for 8 electrodes).
    eight = et.disk_mesh(8, h0=0.3)
    raises_named(ValueError, "state_mesh", et.track_multi, y + 1e-6, mesh, state_mesh=eight)
    raises_named(ValueError, "state_mesh", et.OnlineMultiTracker, mesh, state_mesh=eight)


@pytest.mark.slow
def test_track_multi_counts_targets_and_noise(small_setup):
    """On a short (150-frame) simulated sequence at 60 dB on a coarse state mesh the count is
    right in most frames and GOSPA is well below that of reporting nothing (c / sqrt(2) per
    missed target; a sanity bar, the scenario's figures are in BENCHMARKS.md);
    on pure noise it reports no target in at least 95% of frames (the issue's bar)."""
    from eittrack_rs.experiment.metrics import sequence_metrics

    s = small_setup
    sc, y = sequence(s, 3, 0, 0)
    r = et.track_multi(y, None, model=s.model)
    pos, ids = sc.truth(s.forward_mesh.centroids)
    m = sequence_metrics(pos, ids, r.centers, r.labels)
    nothing = sequence_metrics(pos, ids, [np.zeros((0, 2))] * len(pos), [np.zeros(0)] * len(pos))
    assert m.count_right > 0.7
    assert m.gospa < 0.6 * nothing.gospa
    assert len(r.centers) == len(y) and all(len(c) == k for c, k in zip(r.centers, r.counts))
    for _lab, (fr, p) in r.tracks.items():
        assert (np.diff(fr) > 0).all() and p.shape == (len(fr), 2)
    noise = np.random.default_rng(0).standard_normal(y.shape) * 1e-5
    r0 = et.track_multi(noise, None, model=s.model)
    assert (r0.counts == 0).mean() >= 0.95


def test_one_slot_tracks_one_target(small_setup):
    """``max_targets=1`` (a slot with no others, so no other target's fit or random effects
    to score beside), offline and online, on a 60 dB sequence of the scenario that holds one
    target throughout: one target reported in every frame, within 0.1 of the truth in at
    least 90 % of them (95 % measured; the median error is 0.03), and online at most one."""
    s = small_setup
    sc, y = sequence(s, 6, 0, 0)
    pos, _ = sc.truth(s.forward_mesh.centroids)
    assert all(len(p) == 1 for p in pos)  # the case: one target in every frame
    r = et.track_multi(y, None, max_targets=1, model=s.model)
    assert r.states.shape == (1, len(y)) and (r.counts == 1).all()
    err = np.array([np.linalg.norm(p[0] - c[0]) for c, p in zip(r.centers, pos)])
    assert np.mean(err < 0.1) >= 0.9, np.mean(err < 0.1)
    ot = et.OnlineMultiTracker(None, model=s.model, max_targets=1, lag=2)
    ot.calibrate(y)
    outs = [o for o in (ot.update(f) for f in y[:20]) if o is not None]
    assert len(outs) == 18 and all(len(o[2]) <= 1 for o in outs)


def test_online_flush_ends_each_frame_as_a_shorter_lag_would(small_setup):
    """``OnlineMultiTracker.flush`` at the end of the input: the last ``lag`` frames, oldest
    first, each estimated from the frames that follow it, so frame T - k (k <= lag) at the
    states a tracker of lag k - 1 gives it (its window then ends at the last frame too; the
    filtered messages do not depend on the lag); the window is empty after it, and a frame
    fed later is numbered on."""
    s = small_setup
    _, y = sequence(s, 6, 0, 0)
    y, lag = y[:40], 4
    base = et.OnlineMultiTracker(None, model=s.model, lag=lag)
    base.calibrate(y)

    def fed(lag_):
        ot = pickle.loads(pickle.dumps(base))
        ot.lag = lag_
        return ot, [e for e in (ot.update(f) for f in y) if e is not None]

    ot, early = fed(lag)
    tail = ot.flush()
    assert [e[0] for e in early + tail] == list(range(len(y)))
    assert ot.flush() == []
    for k in range(1, lag + 1):
        _, shorter = fed(k - 1)
        frame, centers, _ = tail[lag - k]
        assert frame == len(y) - k == shorter[-1][0]
        assert sorted(map(tuple, centers)) == sorted(map(tuple, shorter[-1][1]))
    assert ot.update(y[0]) is None  # the window refills: the estimate comes lag frames on
    assert ot.flush()[0][0] == len(y)


@pytest.mark.slow
def test_the_correction_radius_is_chosen_from_the_frames(small_setup):
    """``correction_radius="auto"``: at 100 dB, where the model mismatch is far above the
    noise, the wide correction after the first sweep (the mismatch then measured with it:
    not the default radius's); at 60 dB on this coarse state mesh the default, with the
    result of giving it; the same whatever radius the model was built with; a radius given
    is used; ``calibrate`` hands the online tracker the radius chosen."""
    from eittrack_rs.track import multi_model as mm

    s, m = small_setup, small_setup.model
    loud = dataclasses.replace(s, cfg=dataclasses.replace(s.cfg, snrs=(100.0,)))
    _, y = sequence(loud, 3, 0, 0)
    y = y[:80]
    auto = et.track_multi(y, None, model=m)
    assert auto.correction_radius == mm.WIDE_CORRECTION_RADIUS
    narrow = et.track_multi(y, None, model=m, correction_radius=mm.CORRECTION_RADIUS)
    assert narrow.correction_radius == mm.CORRECTION_RADIUS
    assert not np.array_equal(narrow.mismatch_ratio, auto.mismatch_ratio)
    wide_model = m.with_correction_radius(mm.WIDE_CORRECTION_RADIUS)
    again = et.track_multi(y, None, model=wide_model)
    np.testing.assert_array_equal(again.states, auto.states)
    _, quiet = sequence(s, 3, 0, 0)
    quiet = quiet[:80]
    a = et.track_multi(quiet, None, model=m)
    b = et.track_multi(quiet, None, model=m, correction_radius=mm.CORRECTION_RADIUS)
    assert a.correction_radius == mm.CORRECTION_RADIUS
    np.testing.assert_array_equal(a.states, b.states)
    ot = et.OnlineMultiTracker(None, model=m, lag=2)
    assert ot.model.correction_radius == mm.CORRECTION_RADIUS
    ot.calibrate(y)
    assert ot.model.correction_radius == mm.WIDE_CORRECTION_RADIUS
    assert m.correction_radius == mm.CORRECTION_RADIUS  # the shared model unchanged
    for bad in (0.0, -1.0):
        raises_named(
            ValueError, "correction_radius", et.track_multi, y, None, model=m, correction_radius=bad
        )
    raises_named(
        ValueError, "correction_radius", et.track_multi, y, None, model=m, correction_radius="wide"
    )


def test_more_slots_than_the_domain_holds():
    """``max_targets`` beyond how many targets MIN_SEPARATION lets the domain hold (82
    states on a coarse disk, 60 slots): the slots for which every state is closed stay
    absent (the greedy fit's as well, which before the tenth session put them all on state
    0 and raised an error from the joint model), and the result is the one of 3 slots: a
    slot that no target gains in stays empty."""
    m = et.disk_mesh(16, h0=0.3)
    fine = et.ForwardModel(et.disk_mesh(16, h0=0.15))
    d = fine.dictionary(1.0, 1000.0) - fine.solve(1.0)
    rng = np.random.default_rng(0)
    y = d[[10, 200]].sum(axis=0) + 3e-4 * rng.standard_normal((12, d.shape[1]))
    r = et.track_multi(y, m, max_targets=60, state_mesh=None)
    few = et.track_multi(y, m, max_targets=3, state_mesh=None)
    assert r.states.shape == (60, 12) and (r.states[3:] < 0).all()
    assert few.counts.min() >= 1
    np.testing.assert_array_equal(r.counts, few.counts)
    np.testing.assert_array_equal(r.states[:3], few.states)


def test_online_multi_bad_input_and_lag(small_setup):
    """The online tracker names bad input, needs its variances before the first frame, and
    with lag L returns nothing for L frames, then frame t - L (its count within max_targets)."""
    m = small_setup.model
    raises_named(ValueError, "lag", et.OnlineMultiTracker, None, model=m, lag=-1)
    raises_named(ValueError, "max_targets", et.OnlineMultiTracker, None, model=m, max_targets=0)
    for bad in ((0.0, 1.0), (1.0, -1.0), (1.0, np.nan), (1.0,), "ab"):
        raises_named(
            ValueError, "amplitude_prior", et.OnlineMultiTracker, None, model=m, amplitude_prior=bad
        )
    for bad in (-1.0, np.inf, np.nan):
        raises_named(
            ValueError, "ridge_variance", et.OnlineMultiTracker, None, model=m, ridge_variance=bad
        )
    ot = et.OnlineMultiTracker(None, model=m, lag=2)
    raises_named(ValueError, "noise_var", ot.update, np.zeros(192))
    ot.noise_var = 1e-10
    raises_named(ValueError, "y_t", ot.update, np.zeros(191))
    _, y = sequence(small_setup, 4, 0, 0)
    outs = [ot.update(f) for f in y[:6]]
    assert outs[:2] == [None, None]
    for t, o in enumerate(outs[2:]):
        frame, centers, labels = o
        assert frame == t and centers.shape == (len(labels), 2) and len(labels) <= 3


def test_noise_estimate_is_not_biased_by_moving_targets(small_setup):
    """sigma^2 from the measurements no conductivity change reaches
    (``LikelihoodEmission.complement_``) matches the simulated noise of a multi-target
    sequence to within 4 standard errors of its chi-square sampling, sqrt(2 / (T (n - r)))
    relative; the spectrum's estimate (``likelihood.noise_variance``) is off by more on the
    same frames. The complement holds no signal: every target's response is orthogonal to it
    to rounding."""
    from eittrack_rs.track.likelihood import noise_variance

    s, m = small_setup, small_setup.model
    sc, y = sequence(s, 3, 0, 0)
    clean = s.joint.contributions_batch(np.ascontiguousarray(sc.elements), s.cfg.target).sum(1)
    true = float(((s.v0[None] + clean) ** 2).mean(axis=1).mean() / 10 ** (s.cfg.snrs[0] / 10))
    dof = len(y) * len(m.noise_basis)
    assert len(m.noise_basis) > 0
    assert abs(m.noise(y) / true - 1) < 4 * np.sqrt(2 / dof)
    assert abs(noise_variance(y) / true - 1) > 4 * np.sqrt(2 / dof)
    assert np.abs(clean @ m.noise_basis.T).max() < 1e-9 * np.abs(clean).max()


@pytest.mark.parametrize("seed", range(4))
def test_blocked_viterbi_is_the_plain_viterbi(mesh, seed):
    """The branch-and-bound Viterbi (``_core.BlockedTransition``, as ``decode`` builds it)
    gives the plain Viterbi's path and score, to the bit, on the birth/death chain with
    peaked log-emissions (large gaps between states, as the joint likelihood's), with
    rounded ones (many exact ties) and with the absent state 1e10 below the rest in half the
    frames (a slot's absence at high SNR, which widens the pruning's margin no more: it
    must stay safe)."""
    from eittrack_rs import _core
    from eittrack_rs.track.multi import CUTOFF, birth_death_transition, viterbi_blocks

    rng = np.random.default_rng(seed)
    step = (0.06, 0.12)[seed % 2]
    trans, log_prior = birth_death_transition(
        _core.Transition.gaussian(mesh, step, CUTOFF), 0.01, 0.005
    )
    blocked = viterbi_blocks(trans, mesh.centroids, 1.0)  # the unit disk
    m = mesh.n_elements + 1
    peaked = -200.0 * rng.random((60, m)) ** 4
    rounded = np.round(-5.0 * rng.random((60, m)))
    far = -200.0 * rng.random((60, m)) ** 4
    far[rng.random(60) < 0.5, 0] = -1e10
    for le in (peaked, rounded, far):
        le[rng.random(le.shape) < 0.05] = -np.inf
        path, score = blocked.viterbi(le, log_prior)
        ref_path, ref_score = _core.viterbi(le, trans, log_prior)
        np.testing.assert_array_equal(path, ref_path)
        assert score == ref_score


def _chain(mesh, step=0.1):
    from eittrack_rs import _core
    from eittrack_rs.track.hmm import _to_scipy
    from eittrack_rs.track.multi import CUTOFF, birth_death_transition

    trans, _ = birth_death_transition(_core.Transition.gaussian(mesh, step, CUTOFF), 0.01, 0.005)
    return _to_scipy(trans).tocsr()


def _walk(mesh, start, stop, n):
    """States nearest n points evenly spaced from ``start`` to ``stop``."""
    pts = np.linspace(start, stop, n)
    return ((mesh.centroids[None] - pts[:, None]) ** 2).sum(-1).argmin(axis=1)


def test_relabel_undoes_a_swap_and_a_hand_over(mesh):
    """Two targets crossing the disk that the slots exchanged mid-way, and a target that one
    slot dropped where another took it up: the relabelled slots each follow one target
    throughout, and every frame keeps its set of states (the likelihood is unchanged)."""
    from eittrack_rs.track.multi_labels import relabel

    t = 20
    a = _walk(mesh, (-0.6, -0.3), (0.6, -0.3), t)
    b = _walk(mesh, (0.6, 0.3), (-0.6, 0.3), t)
    swapped = np.stack([np.r_[a[:10], b[10:]], np.r_[b[:10], a[10:]]])
    handed = np.full((2, t), -1, dtype=np.int64)
    handed[0, :10], handed[1, 10:] = a[:10], a[10:]
    p = _chain(mesh)
    for states, want in ((swapped, {tuple(a), tuple(b)}), (handed, {tuple(a)})):
        out = relabel(states, p)
        for ti in range(t):
            assert sorted(out[:, ti]) == sorted(states[:, ti])
        assert want <= {tuple(row) for row in out.tolist()}


def test_online_identities_follow_the_targets_through_a_swap(mesh):
    """The online tracker's labelling of each estimate (``_emit``) on the slots' states of
    the constructed crossing above, where the slots exchange their targets mid-way: each
    identity stays with one target throughout (without the relabelling step, identity 0
    jumps from one target to the other at frame 10)."""
    t = 20
    a = _walk(mesh, (-0.6, -0.3), (0.6, -0.3), t)
    b = _walk(mesh, (0.6, 0.3), (-0.6, 0.3), t)
    slots = np.stack([np.r_[a[:10], b[10:]], np.r_[b[:10], a[10:]]])
    model = JointLikelihood(mesh)
    ot = et.OnlineMultiTracker(None, model=model, max_targets=2, step=0.1)
    ot.reset()
    track = {}
    for ti in range(t):
        _, centers, labels = ot._emit(ti, slots[:, ti])
        for c, lab in zip(centers, labels):
            track.setdefault(int(lab), []).append(c)
    want = {tuple(map(tuple, model.centroids[x])) for x in (a, b)}
    assert {tuple(map(tuple, np.array(v))) for v in track.values()} == want


def test_greedy_states_of_fewer_targets_are_the_first_ones(small_setup):
    """The greedy choice of k' < k targets is the first k' of the choice of k, so the fit of
    each frame's count of the tracks (``first_states``) is the greedy fit of that count."""
    from eittrack_rs.track.multi_model import first_states

    m = small_setup.model
    _, y = sequence(small_setup, 3, 0, 0)
    y = y[:30]
    g = m.greedy_states(y, 3)
    assert (g >= 0).all()
    for k in range(3):
        np.testing.assert_array_equal(m.greedy_states(y, k), g[:, :k])
    counts = np.arange(30) % 4
    st = first_states(g, counts)
    np.testing.assert_array_equal((st >= 0).sum(axis=1), counts)
    np.testing.assert_array_equal(st[counts == 2, :2], g[counts == 2, :2])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 5])
def test_no_spare_targets_at_high_snr(small_setup, seed, monkeypatch):
    """At 100 dB the model mismatch dominates the noise; a mismatch measured on a fit with
    spare targets (max_targets in every frame) reads low and spurious targets fit the rest
    (over-count in 13 % and 5 % of these sequences' frames). Measured again on each frame's
    count, the tracks over-count less: 3 % and 0 % (11 % and 0 % before the correction's
    next directions were random effects, docs/multi-target.md, "The correction's next
    directions"; 0 % and 0 % before the amplitude's cost took the overlap with the others'
    span into account, which let duplicates beside a boundary target through). The slots'
    Viterbi paths decide presence here, the subject being the mismatch's measurement (the
    default marginal presence adds one more spurious frame in 30 on the first)."""
    from eittrack_rs.track import multi

    s = small_setup
    cfg = dataclasses.replace(s.cfg, snrs=(100.0,))
    sc, y = sequence(dataclasses.replace(s, cfg=cfg), seed, 0, 0)
    pos, _ = sc.truth(s.forward_mesh.centroids)

    def over_count():
        r = et.track_multi(y, None, model=s.model, presence="path")
        return np.mean([len(c) > len(p) for c, p in zip(r.centers, pos)])

    over = over_count()
    monkeypatch.setattr(multi, "first_states", lambda greedy, counts: greedy)
    spare = over_count()
    assert over < spare and over <= 0.04, (over, spare)


def dense_smoother(le: np.ndarray, p: np.ndarray, log_prior: np.ndarray) -> np.ndarray:
    """Smoothed marginals (T, S) by log-space forward-backward over a dense transition
    ``p[to, from]``: the textbook recursions, none of the package's scaling or sparsity."""
    with np.errstate(divide="ignore"):
        logp = np.log(p)
    t = len(le)
    alpha, beta = np.empty_like(le), np.zeros_like(le)
    alpha[0] = log_prior + le[0]
    for ti in range(1, t):
        alpha[ti] = le[ti] + logsumexp(logp + alpha[ti - 1][None, :], axis=1)
    for ti in range(t - 2, -1, -1):
        beta[ti] = logsumexp(logp + (le[ti + 1] + beta[ti + 1])[:, None], axis=0)
    g = alpha + beta
    return np.exp(g - logsumexp(g, axis=1, keepdims=True))


def dense_chain(state_mesh, step: float):
    """The slots' (M + 1)-state chain at the default birth and death: the ``_core``
    transition, the same as a dense array ``p[to, from]``, and its log-prior."""
    from scipy.sparse import csc_matrix

    from eittrack_rs import _core
    from eittrack_rs.track import multi

    walk = _core.Transition.gaussian(state_mesh, step, multi.CUTOFF)
    trans, log_prior = multi.birth_death_transition(walk, multi.BIRTH, multi.DEATH)
    ptr, idx, data = trans.csc()
    return trans, csc_matrix((data, idx, ptr), shape=(trans.n_states,) * 2).toarray(), log_prior


def test_positions_are_the_smoothed_posterior_mean_given_presence(small_setup, monkeypatch):
    """``track_multi``'s positions against a dense log-space forward-backward over each slot's
    M + 1 states (the same emissions, given the other slots' paths), conditioned on the
    slot's presence in every frame (each frame's absent state closed: -inf), and within each
    state its children's shares from the Rust scan over every child of the
    refined state mesh (area share times the child's likelihood as one more target beside
    the others, their random-effect rows included): the mean and spread of the children's
    centroids. 1e-9 with every state
    split (FINE_TAIL = 0): the scaled linear recursions against log space, and the scan
    against the numpy one, differ by rounding only. With the default tail the mean moves
    by at most FINE_TAIL times the largest distance between two children of a state (the
    tail's mass is placed by the area prior instead of the frame, both within the
    children's hull)."""
    from eittrack_rs import _core
    from eittrack_rs.track import multi
    from eittrack_rs.track.likelihood import LikelihoodEmission

    s = small_setup
    _, y = sequence(s, 3, 0, 0)
    y = y[:40]
    m = s.model
    states, sigma2, rho2, dof, step, means, spreads, prior, tau2, _ = multi.decode(y, m, 0.1, 3)
    assert (states >= 0).sum() > 40  # the case has targets to locate
    assert tau2 > 0  # and random effects beside them
    trans, p, log_prior = dense_chain(m.state_mesh, step)
    fine = m.state_mesh.refined(1)
    scan = _core.TargetScan(LikelihoodEmission(fine, protocol=m.protocol).directions_)
    areas = fine.areas.reshape(-1, 4)
    log_share = np.log(areas / areas.sum(axis=1, keepdims=True)).ravel()
    c = fine.centroids
    emissions = multi.SlotEmissions(y, m, sigma2, rho2, dof, prior, tau2)
    want_mean, want_spread = np.zeros_like(means), np.zeros_like(spreads)
    for j in range(3):
        on = states[j] >= 0
        if not on.any():  # a slot the decoding never used: no position to check
            assert (means[j] == 0).all()
            continue
        others = np.delete(states, j, axis=0).T
        le = emissions(others).copy()
        # The slot's presence path as evidence: present where it says so, absent elsewhere.
        le[on, 0] = -np.inf
        le[~on, 1:] = -np.inf
        gamma = dense_smoother(le, p, log_prior)
        w = gamma[on, 1:] / gamma[on, 1:].sum(axis=1, keepdims=True)
        fit = m.fit(y[on], others[on])
        ridge = m.ridge_rows(others[on], fit, tau2, sigma2, rho2, dof)
        lf, _ = scan.scan(y[on], *fit, sigma2, np.atleast_1d(rho2), dof, None, ridge)
        lf = (lf + log_share).reshape(on.sum(), -1, 4)
        share = np.exp(lf - lf.max(axis=2, keepdims=True))
        wf = (w[:, :, None] * share / share.sum(axis=2, keepdims=True)).reshape(on.sum(), -1)
        want_mean[j, on] = wf @ c
        var = wf @ (c**2).sum(axis=1) - (want_mean[j, on] ** 2).sum(axis=1)
        want_spread[j, on] = np.sqrt(var)
        assert (means[j, ~on] == 0).all()
    cf = c.reshape(-1, 4, 2)
    reach = np.sqrt(((cf[:, :, None] - cf[:, None]) ** 2).sum(-1)).max()
    assert np.abs(means - want_mean).max() <= multi.FINE_TAIL * reach + 1e-12
    monkeypatch.setattr(multi, "FINE_TAIL", 0.0)
    states0, *_, means0, spreads0, _, _, _ = multi.decode(y, m, 0.1, 3)
    np.testing.assert_array_equal(states0, states)
    np.testing.assert_allclose(means0, want_mean, atol=1e-9)
    np.testing.assert_allclose(spreads0, want_spread, atol=1e-9)
    monkeypatch.undo()
    # The result reports them per frame (the same decode; its rounding may differ by the
    # order in which the cached emissions were filled).
    r = et.track_multi(y, None, model=m, step=0.1)
    on = states >= 0
    for ti in range(len(y)):
        np.testing.assert_allclose(r.centers[ti], means[on[:, ti], ti], atol=1e-12)
        np.testing.assert_allclose(r.spreads[ti], spreads[on[:, ti], ti], atol=1e-12)


def test_presence_is_the_marginal_posterior_given_the_others(small_setup):
    """One ``presence_pass`` (as ``presence="marginal"`` runs it after the ascent) sets each
    slot present exactly where its marginal posterior of presence given the other slots'
    paths exceeds 1/2, against a dense log-space forward-backward over its M + 1 states (the
    same emissions): the first slot given the others as they came in, the last given the
    others as the pass left them (the slots in between see some of each). On this 20 dB
    sequence the slots' Viterbi paths, which the pass starts from, differ from that decision
    in 28 of these slot-frames, so the check tells the two apart. No frame lies within 1e-6
    of the threshold, where rounding could decide."""
    from eittrack_rs.track import multi

    s = small_setup
    cfg = dataclasses.replace(s.cfg, snrs=(20.0,))
    _, y = sequence(dataclasses.replace(s, cfg=cfg), 4, 0, 0)
    m = s.model
    before, sigma2, rho2, dof, step, *_, prior, tau2, _ = multi.decode(
        y, m, 0.1, 3, presence="path"
    )
    trans, p, log_prior = dense_chain(m.state_mesh, step)
    emissions = multi.SlotEmissions(y, m, sigma2, rho2, dof, prior, tau2)
    blocked = multi.viterbi_blocks(trans, m.centroids, m.radius)
    after, _ = multi.presence_pass(before, emissions, blocked, trans, log_prior, False)
    path_differs = 0
    for j, others in ((0, before), (2, after)):
        le = emissions(np.delete(others, j, axis=0).T)
        present = 1.0 - dense_smoother(le, p, log_prior)[:, 0]
        assert (np.abs(present - 0.5) > 1e-6).all()
        np.testing.assert_array_equal(after[j] >= 0, present > 0.5)
        path_differs += ((before[j] >= 0) != (present > 0.5)).sum()
    assert path_differs > 10, path_differs


def test_ridge_variance_recovers_the_coefficients_variance(small_setup):
    """``JointLikelihood.ridge_variance`` on frames built as one target's response plus its
    state's next correction directions (``ridge_directions``) with coefficients drawn from
    N(0, tau^2), plus white noise: the estimate against the tau^2 drawn from, within 10 %
    (2,000 frames give 4,000 projections: the mean square's relative standard error is
    sqrt(2 / 4000) (tau^2 + sigma^2) / tau^2, 2.8 % at tau^2 = 4 sigma^2), and 0 when there
    is no such part (the floor; pure noise reads within 0.1 sigma^2 of it). The rows
    ``ridge`` gives are orthonormal and off the fit's basis, zero where dependent (the same
    state twice)."""
    m = small_setup.model
    rng = np.random.default_rng(4)
    t, sigma2, tau2 = 2000, 1e-8, 4e-8
    st = rng.integers(0, m.n_states, size=t)
    states = st[:, None].astype(np.int64)
    c = m.joint.contributions_batch(states, m.target)[:, 0]
    noise = rng.standard_normal((t, m.n_meas)) * np.sqrt(sigma2)
    b = rng.standard_normal((t, 2)) * np.sqrt(tau2)
    y = c + np.einsum("tl,tln->tn", b, m.ridge_directions[st]) + noise
    assert abs(m.ridge_variance(y, states, sigma2) / tau2 - 1.0) < 0.1
    assert m.ridge_variance(c + noise, states, sigma2) < 0.1 * sigma2
    _, basis = m.fit(y, states)
    e = m.ridge(np.column_stack([states, np.roll(states, 1)]), basis)
    gram = np.einsum("tin,tjn->tij", e, e)
    live = np.abs(e).max(axis=2) > 0  # a direction in the span of those before it: none
    assert live.mean() > 0.95
    want = np.einsum("ti,ij->tij", live.astype(float), np.eye(4))
    np.testing.assert_allclose(gram, want, atol=1e-9)
    assert np.abs(np.einsum("tin,tjn->tij", e, basis)).max() < 1e-9


@pytest.mark.parametrize("noisy", [False, True])
def test_mismatch_grid_is_the_true_ratios_not_the_noise(small_setup, noisy):
    """``JointLikelihood.mismatch`` on frames built as one target's unit response plus a
    mismatch off everything the fit spans, of known energy ratio to the response, plus white
    noise. Without noise (sigma^2 = 1e-14, 1e-9 of the smallest ratio) the grid is the
    mid-quantiles of the ratios drawn (log-normal about 0.01; rtol 1e-3). With noise whose
    estimation error of a ratio (sd ~0.05) is five times the ratio itself, all equal to 0.01,
    the raw quantiles spread over +-0.08; the grid stays within a third of that spread of
    0.01 (2,000 frames: the MAD's sampling error leaves k at most ~0.3), and its median
    within 3 standard errors (1.25 x 0.05 / sqrt(2000))."""
    m = small_setup.model
    rng = np.random.default_rng(7)
    t = 2000
    states = rng.integers(0, m.n_states, size=(t, 1))
    c = m.joint.contributions_batch(states, m.target)[:, 0]
    c /= np.linalg.norm(c, axis=1)[:, None]
    _, basis = m.fit(c, states)
    off = rng.standard_normal((t, m.n_meas))
    off -= np.einsum("tp,tpn->tn", np.einsum("tpn,tn->tp", basis, off), basis)
    off /= np.linalg.norm(off, axis=1)[:, None]
    ratio = np.full(t, 0.01) if noisy else 0.01 * np.exp(0.8 * rng.standard_normal(t))
    sigma2 = 0.05 / np.sqrt(2 * m.n_meas) if noisy else 1e-14
    y = c + np.sqrt(ratio)[:, None] * off + np.sqrt(sigma2) * rng.standard_normal(c.shape)
    grid, _ = m.mismatch(y, m.fit(y, states), sigma2)
    mid = (np.arange(len(grid)) + 0.5) / len(grid)
    if not noisy:
        np.testing.assert_allclose(grid, np.quantile(ratio, mid), rtol=1e-3)
        return
    r = y - m.fit(y, states)[0]
    raw = ((r**2).sum(1) - (m.n_meas - 4) * sigma2) / (m.fit(y, states)[0] ** 2).sum(1)
    spread = np.quantile(raw, mid[-1]) - np.quantile(raw, mid[0])
    assert spread > 0.1
    assert np.abs(grid - 0.01).max() < spread / 3
    assert abs(np.median(grid) - 0.01) < 3 * 1.25 * 0.05 / np.sqrt(t)
