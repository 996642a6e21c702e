"""Several targets at once: per-track HMMs with an "absent" state, coupled through the joint
likelihood (the method and its equations: docs/multi-target.md).

Track j (j < max_targets) is an HMM on M + 1 states, 0 = absent and 1 + i = a target in
state element i, whose birth/death prior is the chain

    P(absent -> i) = b pi_i,  P(absent -> absent) = 1 - b,
    P(i -> absent) = d,       P(i -> i') = (1 - d) P_step(i' | i).

Its emission at frame t is the joint log-likelihood of the frame with the other tracks at
their current states, plus this one (at i, amplitude profiled, minus a BIC-type penalty of
(1/2) log n for that amplitude) or not (absent). Block coordinate ascent: each track's Viterbi
path in turn, given the others', until no path changes: every step raises the joint
posterior, each costs one HMM on M + 1 states, never (M + 1)^K.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .. import _core
from .._validate import choice, frames
from ..model.mesh import as_mesh
from .hmm import core_transition
from .likelihood import estimate_step
from .multi_model import JointLikelihood

#: Default birth and death probabilities per frame and track (the prior of the chain above).
BIRTH, DEATH = 0.01, 0.005
MAX_SWEEPS = 5


@dataclass
class MultiTrackResult:
    """Tracks of an unknown, changing number of targets.

    counts : (T,) int, the number of targets per frame (0 allowed).
    centers : list of T arrays (k_t, 2), their positions.
    labels : list of T int arrays (k_t,), a track identity that stays with a target.
    tracks : {identity: (frames (n,) int, positions (n, 2))}.
    states : (K, T) int, each track slot's state-mesh element per frame, -1 when absent.
    step : the motion model's step; noise_var, mismatch_ratio, mismatch_dof: sigma^2, rho^2, n_m.
    """

    counts: np.ndarray
    centers: list
    labels: list
    tracks: dict
    states: np.ndarray
    step: float = 0.0
    noise_var: float = 0.0
    mismatch_ratio: float = 0.0
    mismatch_dof: float = 0.0
    extra: dict = field(default_factory=dict)


def check_max_targets(max_targets) -> int:
    if isinstance(max_targets, bool) or not isinstance(max_targets, (int, np.integer)):
        raise ValueError(f"max_targets: expected a positive integer, got {max_targets!r}")
    if max_targets < 1:
        raise ValueError(f"max_targets: expected a positive integer, got {max_targets}")
    return int(max_targets)


def auto_state_mesh(mesh):
    """The state mesh for ``state_mesh="auto"``: the given mesh refined once (as
    ``track/auto.py`` chooses it for one target; point this at it when both are merged)."""
    return as_mesh(mesh).refined(1)


def auto_step(y: np.ndarray, model: JointLikelihood) -> float:
    """The motion-model step for ``step="auto"``: maximum likelihood over the candidate
    steps under the single-target likelihood (``estimate_step``; the single-target
    search of ``track/auto.py`` can replace it)."""
    return estimate_step(y, model.state_mesh, emission=model.emission)[0]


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


def decode(
    y: np.ndarray,
    model: JointLikelihood,
    step: float,
    max_targets: int,
    *,
    birth: float = BIRTH,
    death: float = DEATH,
):
    """Track slots' states (K, T), -1 absent, and (sigma^2, rho^2) by block coordinate
    ascent over the tracks (module docstring)."""
    t = y.shape[0]
    trans, log_prior = birth_death_transition(
        _core.Transition.gaussian(model.state_mesh, float(step), 3.0), birth, death
    )
    near = model.near
    penalty = 0.5 * np.log(model.n_meas)
    sigma2 = model.noise(y)
    rho2, dof = model.mismatch(y, model.greedy_fit(y, max_targets), sigma2)
    states = np.full((max_targets, t), -1, dtype=np.int64)
    for _ in range(MAX_SWEEPS):
        changed = False
        for j in range(max_targets):
            others = np.delete(states, j, axis=0).T
            signal, basis = model.fit(y, others)
            present, absent = model.one_more(y, signal, basis, sigma2, rho2, dof)
            le = np.empty((t, model.n_states + 1))
            le[:, 0] = absent
            le[:, 1:] = present - penalty
            blocked = np.zeros((t, model.n_states), dtype=bool)
            for o in others.T:
                live = o >= 0
                blocked[live] |= near[o[live]]
            le[:, 1:][blocked] = -np.inf
            path, _ = _core.viterbi(le, trans, log_prior)
            new = path - 1
            if not np.array_equal(new, states[j]):
                states[j] = new
                changed = True
        if not changed:
            break
    return states, sigma2, rho2, dof


def result_from_states(states: np.ndarray, centroids: np.ndarray, **info) -> MultiTrackResult:
    """Counts, positions and identities from track slots' states (K, T): each contiguous
    stretch of a slot's presence is one identity (a death ends it; a later birth in the same
    slot is a new target)."""
    k, t = states.shape
    ident = np.full((k, t), -1, dtype=np.int64)
    nxt = 0
    for j in range(k):
        for ti in range(t):
            if states[j, ti] < 0:
                continue
            if ti == 0 or states[j, ti - 1] < 0:
                nxt += 1
            ident[j, ti] = nxt - 1
    on = states >= 0
    centers = [centroids[states[on[:, ti], ti]] for ti in range(t)]
    labels = [ident[on[:, ti], ti] for ti in range(t)]
    tracks = {}
    for lab in range(nxt):
        j, fr = np.nonzero(ident == lab)
        tracks[lab] = (fr, centroids[states[j, fr]])
    return MultiTrackResult(
        counts=on.sum(axis=0), centers=centers, labels=labels, tracks=tracks, states=states, **info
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
    model: JointLikelihood | None = None,
) -> MultiTrackResult:
    """Track an unknown, changing number of targets (0 to ``max_targets``) in frames ``y``
    (T, n_meas). ``state_mesh``: "auto" (``auto_state_mesh(mesh)``) or a mesh; ``step``:
    "auto" (maximum likelihood) or the motion model's per-axis step in disk radii.
    ``model``: a prebuilt :class:`JointLikelihood` (reused across calls; its state mesh,
    protocol and contrast then apply)."""
    k = check_max_targets(max_targets)
    choice("contrast", contrast, ("conductive", "insulating"))
    if model is None:
        sm = auto_state_mesh(mesh) if isinstance(state_mesh, str) and state_mesh == "auto" else state_mesh
        model = JointLikelihood(sm, protocol=protocol, contrast=contrast)
    yv = frames("y", y, model.n_meas)
    if isinstance(step, str):
        choice("step", step, ("auto",))
        s = auto_step(yv, model)
    else:
        s = float(step)
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"step: expected 'auto' or a positive number, got {step!r}")
    for name, p in (("birth", birth), ("death", death)):
        if not 0.0 < p < 1.0:
            raise ValueError(f"{name}: expected a probability in (0, 1), got {p!r}")
    states, sigma2, rho2, dof = decode(yv, model, s, k, birth=birth, death=death)
    return result_from_states(
        states, model.centroids, step=s, noise_var=sigma2, mismatch_ratio=rho2, mismatch_dof=dof
    )
