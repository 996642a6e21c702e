"""Several targets at once: per-track HMMs with an "absent" state, coupled through the joint
likelihood (the method and its equations: docs/multi-target.md).

Track j (j < max_targets) is an HMM on M + 1 states, 0 = absent and 1 + i = a target in
state element i, whose birth/death prior is the chain

    P(absent -> i) = b pi_i,  P(absent -> absent) = 1 - b,
    P(i -> absent) = d,       P(i -> i') = (1 - d) P_step(i' | i).

Its emission at frame t is the joint log-likelihood of the frame with the other tracks at
their current states, plus this one (at i, its amplitude integrated over an empirical-Bayes
prior, or profiled less a BIC penalty with ``target_cost="bic"``) or not (absent). Block
coordinate ascent: each track's Viterbi path in turn, given the others', until no path
changes: every step raises the joint posterior, each costs one HMM on M + 1 states, never
(M + 1)^K. After each sweep the frames' sets of states are handed to the slots in the
labelling the prior likes best (:func:`relabel`), which the coordinate ascent cannot reach
itself (slots that exchanged targets at a crossing). Then (``presence="marginal"``, the
default) each slot is present where its marginal posterior of presence given the others
exceeds 1/2 (:func:`presence_pass`). The positions reported are each slot's posterior mean given
presence (:func:`slot_posteriors`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .. import _core
from .._blas import single_threaded
from .._validate import choice, frames, positive_scalar
from ..model.mesh import as_mesh, as_state_mesh
from .hmm import _to_scipy, core_transition
from .multi_labels import identities, relabel
from .multi_model import CORRECTION_RADIUS, JointLikelihood, first_states

#: Default birth and death probabilities per frame and track (the prior of the chain above).
BIRTH, DEATH = 0.01, 0.005
#: Sweeps of the coordinate ascent at most, by ``presence``: the marginal's presence pass
#: is one more sweep of its own (each slot given the others), and the ascent can stop two
#: sweeps earlier for the same counts and errors (docs/multi-target.md, "Presence by the
#: marginal posterior"), 0.3-0.5 s sooner.
MAX_SWEEPS = {"path": 6, "marginal": 4}
#: The walk's step before the tracks refine it, and its range (domain radii per frame,
#: ``JointLikelihood.radius``).
INITIAL_STEP, MIN_STEP, MAX_STEP = 0.08, 0.02, 0.3
#: The walk's kernel is truncated at CUTOFF steps: a longer hop is impossible, and a track
#: that cannot follow its target dies and is reborn (a new identity), so not too short.
CUTOFF = 4.0
#: BIC penalty per target and frame, in units of log n: an amplitude and two coordinates
#: (``target_cost="bic"``; with "marginal", the default, in the first two sweeps only,
#: before an amplitude prior is measured).
PENALTY = 1.5
#: What a present target costs (``track_multi(target_cost=)``): the BIC penalty, or its
#: amplitude integrated over an empirical-Bayes prior (docs/multi-target.md).
TARGET_COSTS = ("bic", "marginal")
#: Where a track is present (``track_multi(presence=)``): its Viterbi path, or its marginal
#: posterior above 1/2 (the default; docs/multi-target.md, "Presence by the marginal
#: posterior").
PRESENCES = ("path", "marginal")
#: Side (disk radii) of the square cells that group the states for Viterbi's branch and
#: bound (``_core.BlockedTransition``): a few per kernel radius, so that most of a state's
#: predecessors lie in cells whose best message cannot win.
VITERBI_CELL = 0.3
#: The sets of other targets whose emissions :class:`SlotEmissions` keeps per frame: a
#: sweep and the labelling after it bring back sets a few calls old.
CACHE_DEPTH = 8
#: The share of a frame's posterior mass left at its states' area prior in
#: :func:`slot_posteriors` (the least probable states, whose children's likelihood is not
#: computed): it moves a mean by at most this times an element's diameter (1e-5 of the
#: disk radius on the 862-state mesh).
FINE_TAIL = 1e-4


@dataclass
class MultiTrackResult:
    """Tracks of an unknown, changing number of targets.

    counts : (T,) int, the number of targets per frame (0 allowed).
    centers : list of T arrays (k_t, 2), their positions: each target's posterior mean given
        the other tracks' paths (:func:`slot_posteriors`).
    labels : list of T int arrays (k_t,), a track identity that stays with a target.
    tracks : {identity: (frames (n,) int, positions (n, 2))}.
    states : (K, T) int, each track slot's state-mesh element per frame (its Viterbi path),
        -1 when absent.
    spreads : list of T arrays (k_t,), the posterior standard deviation of each position
        (root of the covariance's trace).
    step : the motion model's step; noise_var, mismatch_ratio, mismatch_dof: sigma^2, the
    grid (G,) of rho^2 the likelihood averages over, n_m; amplitude_prior: (a0, s) of a
    target's amplitude in units of area (``JointLikelihood.amplitude_prior``), or None;
    ridge_variance: tau^2 of a target's next correction directions
    (``JointLikelihood.ridge_variance``); correction_radius: its local correction's radius
    (domain radii, ``track_multi(correction_radius=)``).
    """

    counts: np.ndarray
    centers: list
    labels: list
    tracks: dict
    states: np.ndarray
    spreads: list = field(default_factory=list)
    step: float = 0.0
    noise_var: float = 0.0
    mismatch_ratio: np.ndarray = field(default_factory=lambda: np.zeros(1))
    mismatch_dof: float = 0.0
    amplitude_prior: tuple | None = None
    ridge_variance: float = 0.0
    correction_radius: float = 0.0
    extra: dict = field(default_factory=dict)


def check_max_targets(max_targets) -> int:
    if isinstance(max_targets, bool) or not isinstance(max_targets, (int, np.integer)):
        raise ValueError(f"max_targets: expected a positive integer, got {max_targets!r}")
    if max_targets < 1:
        raise ValueError(f"max_targets: expected a positive integer, got {max_targets}")
    return int(max_targets)


def multi_state_mesh(mesh, state_mesh):
    """The state mesh of ``state_mesh``: "auto", ``mesh`` refined once (each slot's
    likelihood is a scan over every state in every sweep, so not ``et.track``'s finer rule
    of about 2,000 states); None, ``mesh`` itself (as for ``et.track``); or a mesh."""
    m = as_mesh(mesh)
    if isinstance(state_mesh, str):
        choice("state_mesh", state_mesh, ("auto",))
        return m.refined(1)
    return m if state_mesh is None else as_state_mesh(state_mesh, m)


def auto_step(y: np.ndarray, model: JointLikelihood) -> float:
    """The first motion-model step for ``step="auto"``, which :func:`decode` then refines
    from the tracks (``track/auto.py``'s single-target step search can replace this start;
    a single-target likelihood on frames with several targets would prefer steps long
    enough to jump between them, so it is not used here)."""
    return INITIAL_STEP * model.radius


def path_step(states: np.ndarray, model: JointLikelihood, fallback: float) -> float:
    """The maximum-likelihood per-axis step of a Gaussian walk given the tracks (K, T):
    s^2 = mean |c(t+1) - c(t)|^2 / 2 over the consecutive frames a track is present in
    (hard EM: the Viterbi paths stand in for the posterior), within MIN_STEP .. MAX_STEP
    domain radii. ``fallback`` if none."""
    a, b = states[:, :-1], states[:, 1:]
    on = (a >= 0) & (b >= 0)
    if not on.any():
        return fallback
    c = model.centroids
    d2 = ((c[a[on]] - c[b[on]]) ** 2).sum(-1)
    lo, hi = MIN_STEP * model.radius, MAX_STEP * model.radius
    return float(np.clip(np.sqrt(d2.mean() / 2.0), lo, hi))


def birth_death_transition(step_transition, birth: float, death: float):
    """The (M + 1)-state chain above from a column-stochastic transition; returns it as a
    ``_core.Transition`` and its stationary log-distribution."""
    ptr, idx, data = step_transition.csc()
    m = step_transition.n_states
    p = sp.csc_matrix((data, idx, ptr), shape=(m, m))
    pi = np.asarray(step_transition.stationary())
    aug = sp.bmat(
        [
            [sp.csc_matrix([[1.0 - birth]]), sp.csc_matrix(np.full((1, m), death))],
            [sp.csc_matrix(birth * pi[:, None]), (1.0 - death) * p],
        ],
        format="csc",
    )
    on = birth / (birth + death)
    log_prior = np.log(np.concatenate([[1.0 - on], on * pi]))
    return core_transition(aug), log_prior


def viterbi_blocks(transition, centroids: np.ndarray, radius: float):
    """``transition`` on the (M + 1) states above as a ``_core.BlockedTransition``: the
    absent state one block, the others by the square of side VITERBI_CELL ``radius`` (the
    domain's, ``JointLikelihood.radius``) their centroid is in."""
    cell = np.floor(centroids / (VITERBI_CELL * radius)).astype(np.int64)
    _, labels = np.unique(cell, axis=0, return_inverse=True)
    blocks = np.concatenate([[0], 1 + labels.ravel()]).astype(np.int64)
    return _core.BlockedTransition(transition, blocks)


def slot_emissions(
    model: JointLikelihood, y, others, sigma2: float, rho2, dof: float, prior=None, tau2=0.0
):
    """(T, M + 1) log-emissions of one slot given the other slots' states ``others``
    (T, K - 1): column 0 absent, 1 + i a target at i less its cost, -inf where closed
    (within MIN_SEPARATION of another slot's target). The cost: with an amplitude prior
    ``prior`` = (a0, s), the amplitude integrated over it (``JointLikelihood.one_more``);
    without, the BIC penalty."""
    fit = model.fit(y, others)
    return fitted_emissions(model, y, others, fit, sigma2, rho2, dof, prior, tau2)


def fitted_emissions(model, y, others, fit, sigma2: float, rho2, dof: float, prior, tau2):
    """:func:`slot_emissions` given the others' :meth:`JointLikelihood.fit` ``fit``; with
    ``tau2`` > 0 the others' next correction directions are random effects of that variance
    (:meth:`JointLikelihood.ridge_rows`)."""
    signal, basis = fit
    ridge = model.ridge_rows(others, fit, tau2, sigma2, rho2, dof)
    present, absent = model.one_more(y, signal, basis, sigma2, rho2, dof, prior, ridge)
    le = np.empty((y.shape[0], model.n_states + 1))
    le[:, 0] = absent
    le[:, 1:] = present
    if prior is None:  # with a prior the scan has priced each target itself
        le[:, 1:] -= PENALTY * np.log(model.n_meas)
    le[:, 1:][model.blocked(others)] = -np.inf
    return le


class SlotEmissions:
    """Each slot's :func:`slot_emissions`, computed only on the frames whose set of other
    targets was not seen there before: the emission of a frame depends on that set alone
    (not on the slot, nor on the order of the others), a sweep of the coordinate ascent
    moves the others in a few frames only, and :func:`relabel` exchanges targets between
    slots, which gives one slot the set another had, or had sweeps ago. The last
    CACHE_DEPTH sets of each frame are kept. :meth:`reprice` changes the cost of a
    target."""

    def __init__(
        self, y, model: JointLikelihood, sigma2: float, rho2, dof: float, prior=None, tau2=0.0
    ):
        self.y, self.model, self.args = y, model, (sigma2, rho2, dof, prior, tau2)
        # per frame: {sorted others' bytes: emission row (M + 1,)}
        self._seen: list[dict] = [{} for _ in range(y.shape[0])]

    def __call__(self, others: np.ndarray) -> np.ndarray:
        """(T, M + 1) the emissions of a slot whose others are ``others`` (T, K - 1)."""
        key = np.sort(others, axis=1)
        le = np.empty((self.y.shape[0], self.model.n_states + 1))
        todo = []
        for t, (seen, k) in enumerate(zip(self._seen, key)):
            hit = seen.get(k.tobytes())
            if hit is None:
                todo.append(t)
            else:
                le[t] = hit
        rows = np.array(todo, dtype=np.int64)
        if rows.size:
            fit = self.model.fit(self.y[rows], key[rows])
            le[rows] = fitted_emissions(self.model, self.y[rows], key[rows], fit, *self.args)
            for t in rows:
                seen = self._seen[t]
                if len(seen) >= CACHE_DEPTH:
                    del seen[next(iter(seen))]  # the oldest
                seen[key[t].tobytes()] = le[t].copy()  # its own memory, freed on eviction
        return le

    def reprice(self, prior, tau2: float) -> None:
        """A target's cost under amplitude prior ``prior``, and the others' next correction
        directions with variance ``tau2``, from now on: the cached emissions are dropped (the
        cost needs each direction's overlap with the others' span, which only the scan
        has)."""
        sigma2, rho2, dof, _, _ = self.args
        self.args = (sigma2, rho2, dof, prior, tau2)
        self._seen = [{} for _ in self._seen]


def decode(
    y: np.ndarray,
    model: JointLikelihood,
    step: float,
    max_targets: int,
    *,
    birth: float = BIRTH,
    death: float = DEATH,
    refine_step: bool = False,
    target_cost: str = "marginal",
    presence: str = "marginal",
    correction_radius="auto",
):
    """Track slots' states (K, T), -1 absent, sigma^2, rho^2, n_m, the step, the positions
    and spreads (:func:`slot_posteriors`), the amplitude prior (a0, s) or None, tau^2 and
    the local correction's radius (``correction_radius``: "auto", chosen from the frames by
    :meth:`JointLikelihood.correction_radius_for`, or domain radii), by block
    coordinate ascent over the tracks (module docstring), each sweep followed by the best
    labelling of its sets (:func:`relabel`); with ``refine_step`` the step is re-estimated
    from the tracks after each sweep (:func:`path_step`). ``target_cost``: what a present
    target costs against its profiled likelihood, "bic" (PENALTY log n) or "marginal" (its
    amplitude integrated over the prior measured after the first sweep). ``presence``: each
    slot present where its Viterbi path is ("path") or where its marginal posterior of
    presence exceeds 1/2 ("marginal", :func:`presence_pass`)."""
    t = y.shape[0]

    def chain(s):
        walk = _core.Transition.gaussian(model.state_mesh, float(s), CUTOFF)
        trans, log_prior = birth_death_transition(walk, birth, death)
        blocked = viterbi_blocks(trans, model.centroids, model.radius)
        return blocked, trans, _to_scipy(trans).tocsr(), log_prior, walk

    blocked, full, p, log_prior, walk = chain(step)
    sigma2 = model.noise(y)
    # "auto" starts from the default radius whatever the model's, and chooses after the
    # first sweep, from the mismatch of the tracks' count (which, unlike the greedy fit of
    # max_targets, does not depend on how many slots there are).
    auto = isinstance(correction_radius, str)
    model = model.with_correction_radius(CORRECTION_RADIUS if auto else correction_radius)
    # The mismatch is first measured on the per-frame fit of max_targets targets, which holds
    # every target there is but fits some mismatch with its spare ones: the grid reads low
    # (3-4x at 100 dB) and the first sweep over-counts. It is measured once more, after the
    # first sweep, on the greedy fit of each frame's count of those tracks: no spare target
    # where the tracks see none, and, the tracks over-counting rather than missing, still
    # every target there is in most frames. Not again, nor on the tracks' own fit: there a
    # missed target reads as mismatch, the grid's upper end rises and explains away more
    # targets (a feedback that took a coarse state mesh's count right from 0.97 to 0.58).
    greedy = model.greedy_states(y, max_targets)
    rho2, dof = model.mismatch(y, model.fit(y, greedy), sigma2)
    emissions = SlotEmissions(y, model, sigma2, rho2, dof)
    prior, tau2 = None, 0.0
    states = np.full((max_targets, t), -1, dtype=np.int64)
    for sweep in range(MAX_SWEEPS[presence]):
        changed = False
        for j in range(max_targets):
            le = emissions(np.delete(states, j, axis=0).T)
            path, _ = blocked.viterbi(le, log_prior)
            new = path - 1
            if not np.array_equal(new, states[j]):
                states[j] = new
                changed = True
        relabelled = relabel(states, p)
        moved = not np.array_equal(relabelled, states)
        states = relabelled
        if sweep == 0:
            counts = (states >= 0).sum(axis=0)
            tracked = first_states(greedy, counts)
            fit = model.fit(y, tracked)
            rho2, dof = model.mismatch(y, fit, sigma2)
            if auto:
                chosen = model.correction_radius_for(fit, sigma2, rho2)
                if chosen != model.correction_radius:
                    model = model.with_correction_radius(chosen)
                    rho2, dof = model.mismatch(y, model.fit(y, tracked), sigma2)
            tau2 = model.ridge_variance(y, states.T, sigma2)
            emissions = SlotEmissions(y, model, sigma2, rho2, dof, None, tau2)
            changed = True
        elif sweep == 1 and target_cost == "marginal":
            # The amplitude prior, from the tracks' own targets once the mismatch has been
            # measured again (until then a target costs the BIC penalty): after the first
            # sweep they include its spurious targets at 100 dB (small amplitudes, which
            # widened the prior and made more of them cheap: over-count 146 frames of 1500
            # against 31), and the greedy fit's strongest target of a frame is biased high
            # where two targets are close (one state between them explains both: a0 0.017
            # on the d = 0.4 pair against 0.011).
            prior = model.amplitude_prior(y, states.T, sigma2, rho2, dof)
            emissions.reprice(prior, tau2)
            changed = True
        if refine_step:
            new_step = path_step(states, model, step)
            if not np.isclose(new_step, step, rtol=0.1, atol=0.0):
                step, changed = new_step, True
                blocked, full, p, log_prior, walk = chain(step)
        if not changed:
            break
    # Each slot's path is its Viterbi path given the others' unless the ascent stopped at
    # MAX_SWEEPS with a change in its last sweep, or the labelling after it moved a target.
    if presence == "marginal":
        # One pass, a sweep of its own (a second changed the counts by noise only).
        fresh = not (changed or moved)
        states, changed = presence_pass(states, emissions, blocked, full, log_prior, fresh)
        if changed:
            states = relabel(states, p)
    means, spreads = slot_posteriors(emissions, states, walk, model)
    return states, sigma2, rho2, dof, step, means, spreads, prior, tau2, model.correction_radius


def presence_pass(states: np.ndarray, emissions, blocked, transition, log_prior, fresh: bool):
    """Each slot in turn present where its marginal posterior of presence given the other
    slots' paths exceeds 1/2, and on those frames at its Viterbi path given that presence;
    returns the states (K, T) and whether any changed. The coordinate ascent's paths are the
    slots' MAP paths, whose presence under-counts weak targets: the mass of a present target
    is spread over many positions, and no one path of them outweighs absence; the marginal
    sums over them (one forward-backward on the M + 1 states, ``transition``, the chain
    ``blocked`` is of) and decides each frame as a per-frame 0-1 loss on presence wants
    (docs/multi-target.md, "Presence by the marginal posterior"). ``fresh``: each slot's
    path is its Viterbi path given the others' (the ascent converged), so a slot whose
    presence the marginal confirms keeps it until another slot changes."""
    states = states.copy()
    changed = False
    for j in range(states.shape[0]):
        le = emissions(np.delete(states, j, axis=0).T)
        gamma, _ = _core.forward_backward(le, transition, log_prior)
        present = gamma[:, 0] < 0.5
        if fresh and np.array_equal(present, states[j] >= 0):
            continue  # its Viterbi path has that presence: the constrained optimum too
        le[present, 0] = -np.inf
        le[~present, 1:] = -np.inf
        path, _ = blocked.viterbi(le, log_prior)
        new = path - 1
        if not np.array_equal(new, states[j]):
            states[j] = new
            changed, fresh = True, False
    return states, changed


def slot_posteriors(emissions, states: np.ndarray, step_transition, model):
    """(K, T, 2) posterior means and (K, T) spreads of each slot's target position on the
    frames its path says present (zero elsewhere): the slot's smoothed marginals given the
    other slots' paths and its own presence (the emissions of its last Viterbi,
    ``emissions`` a :class:`SlotEmissions`). Given when the target is present, each stretch
    of presence is a chain of its own on the M states: the walk ``step_transition`` (the
    factor 1 - d of staying is the same for every state), started from the walk's
    stationary distribution (a birth's, and the first frame's given presence), and a
    death's probability d does not depend on where; so one forward-backward per stretch, on
    M states, whose recursions keep to the states that carry mass. Within each state, over
    its four children of the state mesh refined once (``JointLikelihood.children``): the
    target sits in a child with the child's share of the area a priori and, given the
    frame, in proportion
    to that times the child's likelihood as the target (as ``et.track``'s two levels, the
    chain on the states; the children only place the target within its state). The spread
    is the root of the trace of that conditional covariance. The Viterbi path stays the
    slot's state: the count and the identities are the decoded ones, the mean refines the
    position within them."""
    k, t = states.shape
    means, spreads = np.zeros((k, t, 2)), np.zeros((k, t))
    ch = model.children
    prior_share = np.exp(ch.log_share)  # (M, 4)
    # Each state's mean and second moment of position under its children's area prior.
    c = np.einsum("mc,mcd->md", prior_share, ch.centroids)
    c2 = np.einsum("mc,mc->m", prior_share, (ch.centroids**2).sum(axis=2))
    y = emissions.y
    sigma2, rho2, dof, _, tau2 = emissions.args
    log_pi = np.log(step_transition.stationary())
    for j in range(k):
        on = np.flatnonzero(states[j] >= 0)
        if on.size == 0:
            continue
        others = np.delete(states, j, axis=0).T
        le = emissions(others)[:, 1:]
        w = np.empty((on.size, model.n_states))
        # The stretches of presence: runs of consecutive frames in ``on``.
        cuts = np.flatnonzero(np.diff(on) > 1) + 1
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, on.size]):
            frames = np.ascontiguousarray(le[on[a] : on[b - 1] + 1])
            w[a:b] = _core.posterior_batch(
                frames[None], step_transition, log_pi, model.centroids, marginals=True
            )[3][0]
        m, m2 = w @ c, w @ c2
        # Where in its state element: the most probable states, 1 - FINE_TAIL of the
        # frame's mass, are split among their children by the frame (their shares replace
        # the area prior's); the rest keep the prior's.
        order = np.argsort(-w, axis=1)
        mass = np.take_along_axis(w, order, axis=1)
        keep = np.cumsum(mass, axis=1) - mass < 1.0 - FINE_TAIL
        fr, rank = np.nonzero(keep)
        st = order[fr, rank]
        fit = model.fit(y[on], others[on])
        ridge = model.ridge_rows(others[on], fit, tau2, sigma2, rho2, dof)
        share = ch.shares(model, y[on], *fit, fr, st, sigma2, rho2, dof, ridge)
        d = share - prior_share[st]
        wp = w[fr, st]
        np.add.at(m, fr, wp[:, None] * np.einsum("pc,pcd->pd", d, ch.centroids[st]))
        np.add.at(m2, fr, wp * np.einsum("pc,pc->p", d, (ch.centroids[st] ** 2).sum(axis=2)))
        means[j, on] = m
        spreads[j, on] = np.sqrt(np.maximum(m2 - (m**2).sum(axis=1), 0.0))
    return means, spreads


def result_from_states(
    states: np.ndarray,
    centroids: np.ndarray,
    step: float,
    means: np.ndarray,
    spreads: np.ndarray,
    **info,
) -> MultiTrackResult:
    """Counts, positions, spreads and identities (:func:`identities`) from track slots' states
    (K, T) and their positions ``means`` (K, T, 2) and ``spreads`` (K, T)
    (:func:`slot_posteriors`)."""
    t = states.shape[1]
    ident = identities(states, centroids, CUTOFF * step)
    on = states >= 0
    centers = [means[on[:, ti], ti] for ti in range(t)]
    labels = [ident[on[:, ti], ti] for ti in range(t)]
    tracks = {}
    for lab in np.unique(ident[ident >= 0]):
        j, fr = np.nonzero(ident == lab)
        order = np.argsort(fr)
        tracks[int(lab)] = (fr[order], means[j[order], fr[order]])
    return MultiTrackResult(
        counts=on.sum(axis=0),
        centers=centers,
        labels=labels,
        tracks=tracks,
        states=states,
        spreads=[spreads[on[:, ti], ti] for ti in range(t)],
        step=step,
        **info,
    )


def track_multi(
    y,
    mesh,
    *,
    max_targets=3,
    protocol=None,
    contrast="conductive",
    state_mesh="auto",
    step="auto",
    birth: float = BIRTH,
    death: float = DEATH,
    target_cost: str = "marginal",
    presence: str = "marginal",
    correction_radius="auto",
    model: JointLikelihood | None = None,
) -> MultiTrackResult:
    """Track an unknown, changing number of targets (0 to ``max_targets``) in frames ``y``
    (T, n_meas). ``state_mesh``: "auto", None or a mesh (:func:`multi_state_mesh`); ``step``:
    "auto" (maximum likelihood) or the motion model's per-axis step in the mesh's length
    unit.
    ``model``: a prebuilt :class:`JointLikelihood` (reused across calls; its state mesh,
    protocol and contrast then apply). ``target_cost``: "marginal" (a present target's
    amplitude integrated over an empirical-Bayes prior; docs/multi-target.md, "The cost of
    a target") or "bic" (profiled, less (3/2) log n). ``presence``: where a track is present,
    "marginal" (where its marginal posterior of presence given the other tracks exceeds 1/2:
    the Bayes decision for counting frames right) or "path" (its Viterbi path: the slots'
    MAP paths, which leave out weak targets at low SNR; docs/multi-target.md, "Presence by
    the marginal posterior"). ``correction_radius``: of a target's local correction, "auto"
    (after the first sweep, wider where the model mismatch is far above the noise,
    :meth:`JointLikelihood.correction_radius_for`) or a length in domain radii."""
    k = check_max_targets(max_targets)
    choice("contrast", contrast, ("conductive", "insulating"))
    choice("target_cost", target_cost, TARGET_COSTS)
    choice("presence", presence, PRESENCES)
    if model is None:
        sm = multi_state_mesh(mesh, state_mesh)
        model = JointLikelihood(sm, protocol=protocol, contrast=contrast)
    yv = frames("y", y, model.n_meas)
    refine = isinstance(step, str)
    if refine:
        choice("step", step, ("auto",))
    else:
        s = float(step)
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"step: expected 'auto' or a positive number, got {step!r}")
    for name, p in (("birth", birth), ("death", death)):
        if not 0.0 < p < 1.0:
            raise ValueError(f"{name}: expected a probability in (0, 1), got {p!r}")
    if isinstance(correction_radius, str):
        choice("correction_radius", correction_radius, ("auto",))
    else:
        correction_radius = positive_scalar("correction_radius", correction_radius)
    # The fits are many small least-squares problems: BLAS's thread team only spins.
    with single_threaded():
        if refine:
            s = auto_step(yv, model)
        states, sigma2, rho2, dof, s, means, spreads, prior, tau2, radius = decode(
            yv,
            model,
            s,
            k,
            birth=birth,
            death=death,
            refine_step=refine,
            target_cost=target_cost,
            presence=presence,
            correction_radius=correction_radius,
        )
    return result_from_states(
        states,
        model.centroids,
        s,
        means,
        spreads,
        noise_var=sigma2,
        mismatch_ratio=rho2,
        mismatch_dof=dof,
        amplitude_prior=prior,
        ridge_variance=tau2,
        correction_radius=radius,
    )
