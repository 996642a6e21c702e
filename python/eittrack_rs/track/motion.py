"""The motion model of ``et.track`` and its maximum-likelihood fit to a sequence.

The walk: from state j the target moves to state i with probability proportional to

    k(d) = exp(-(d - q w)^2 / (2 w^2)),   d = |c_i - c_j| <= CUTOFF * step,

an annular kernel of ring radius q widths (``shape`` = q; ``rust/hmm/gaussian.rs``) whose
width w gives it the mean squared displacement 2 step^2 of a Gaussian walk of per-axis step
``step``; q = 0 is that Gaussian walk. A larger q says the target moves about as far every
frame and seldom stands still (the paper's walk moves to an adjacent element every frame);
q = 0 that a short move, or none, is the likeliest.

Both are fitted by the forward-algorithm likelihood of the sequence's own frames: the step
first, as a Gaussian walk (:func:`estimate_step_ml`: a bracketing search on ``log(step)``
between :func:`step_bounds`, started from a moment estimate, :func:`moment_step`, or
Brent's bounded search over the range when the frames are too noisy for that estimate),
then the shape at that step (:func:`estimate_shape_ml`): the shape keeps the displacement's
second moment, so the step found for q = 0 stays near the optimum for the others.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import ConvexHull

from .. import _core
from ..model.mesh import as_mesh
from .search1d import bounded_search, bracket_search

#: The step search's lower bound, in state-mesh element sizes (sqrt of the mean area): below
#: it the Gaussian kernel keeps almost all its mass on the element itself.
STEP_LO_ELEMENTS = 0.5
#: The upper bound, as a fraction of the domain's diameter: a target crossing a tenth of the
#: domain per frame and axis is beyond what a frame rate resolves.
STEP_HI_DOMAIN = 0.1
#: Relative precision of the step (the search's tolerance on log(step)): the errors of the
#: paper's experiment agree to 4 decimals between 0.03 and 0.2 (docs/likelihood.md), and
#: each halving of it costs one or two more passes (0.1 -> 0.2: 0.2-0.9 fewer passes per
#: sequence, the same errors; 12-16 sequences at 100, 40 and 20 dB).
STEP_LOG_TOL = 0.2
#: The Gaussian kernel's truncation, in steps (``transition_matrix``'s default).
CUTOFF = 3.0


def element_size(mesh) -> float:
    """The typical element length: the square root of the mean element area."""
    return float(np.sqrt(np.mean(as_mesh(mesh).areas)))


def domain_diameter(mesh) -> float:
    """The largest distance between two nodes (from the convex hull's vertices)."""
    nodes = as_mesh(mesh).nodes
    hull = nodes[ConvexHull(nodes).vertices]
    return float(np.sqrt(((hull[:, None, :] - hull[None, :, :]) ** 2).sum(-1).max()))


def step_bounds(state_mesh) -> tuple[float, float]:
    """(lowest, highest) step the search considers, in the mesh's length unit."""
    lo = STEP_LO_ELEMENTS * element_size(state_mesh)
    hi = STEP_HI_DOMAIN * domain_diameter(state_mesh)
    return lo, max(hi, 2.0 * lo)


def gaussian_model(state_mesh, step: float, kernel=None, shape: float = 0.0):
    """The walk's transition (module docs; ``shape`` 0: the Gaussian kernel) and the log of
    its stationary distribution (closed form). ``kernel``: a ``_core.GaussianKernel`` of the
    state mesh whose radius covers ``CUTOFF * step``, so that many steps share one
    neighbour search."""
    if kernel is None:
        kernel = step_kernel(state_mesh, (step, step))
    trans = kernel.ring(float(step), float(shape), CUTOFF)
    return trans, np.log(trans.stationary())


def step_kernel(state_mesh, bounds: tuple[float, float]):
    """The neighbour lists every step of the search needs, built once."""
    return _core.GaussianKernel(as_mesh(state_mesh), CUTOFF * bounds[1] * (1 + 1e-9))


def sequence_log_likelihood(log_emission: np.ndarray, trans, log_prior: np.ndarray) -> float:
    """The forward-algorithm log-likelihood of one sequence (T, M) (up to the emission's
    per-frame constants). The step search's only kernel call."""
    return float(_core.log_likelihood_batch(log_emission[None], trans, log_prior)[0])


# ------------------------------------------------------------------ the step search


def estimate_step_ml(
    log_emission: np.ndarray,
    state_mesh,
    *,
    bounds: tuple[float, float] | None = None,
    prior=None,
    kernel=None,
) -> tuple[float, float, int]:
    """The motion step that maximises the forward-algorithm likelihood of one sequence's
    log-emissions (T, M) over a continuous range, to a relative precision of
    :data:`STEP_LOG_TOL` in log(step): :func:`bracket_search` from :func:`moment_step`'s
    guess, or, when the frames are too noisy for one, Brent's bounded search over the
    whole range. ``bounds``: (lo, hi), default :func:`step_bounds`; ``prior``: the first
    state's distribution (None: stationary); ``kernel``: :func:`step_kernel` of these
    bounds, if already built. The search's first three probes (the guess and its
    neighbours, which it needs unless the optimum lies far below) run as one fused pass.
    Returns (step, its log-likelihood, number of likelihood evaluations)."""
    return step_search(log_emission, state_mesh, bounds=bounds, prior=prior, kernel=kernel)[:3]


def step_search(
    log_emission: np.ndarray,
    state_mesh,
    *,
    bounds=None,
    prior=None,
    kernel=None,
    workers: int = 1,
    speculate=None,
) -> tuple[float, float, int, tuple | None]:
    """:func:`estimate_step_ml`, and ``speculate(step)`` run at the guess beside the first
    probes, on a thread that would otherwise wait for them (``workers`` > 1 and a guess):
    the search usually ends at the guess, and the caller then has its next stage's result
    already. Returns (step, log-likelihood, evaluations, (guess, ``speculate(guess)``) or
    None)."""
    sm = as_mesh(state_mesh)
    lo, hi = step_bounds(sm) if bounds is None else bounds
    if not (0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"bounds: expected 0 < lo < hi, got ({lo}, {hi})")
    kernel = step_kernel(sm, (lo, hi)) if kernel is None else kernel
    cache: dict[float, float] = {}

    def negll(log_s: float) -> float:
        if log_s not in cache:
            trans, lp = gaussian_model(sm, np.exp(log_s), kernel)
            cache[log_s] = -sequence_log_likelihood(log_emission, trans, log_first(prior, lp))
        return cache[log_s]

    guess = moment_step(log_emission, sm)
    log_bounds = (np.log(lo), np.log(hi))
    ahead, spec = None, None
    if guess is None:
        best = bounded_search(negll, log_bounds, STEP_LOG_TOL)
    else:
        start = np.log(max(guess, lo))
        clip = lambda x: float(min(max(x, log_bounds[0]), log_bounds[1]))  # noqa: E731
        first = [clip(x) for x in (start, start - STEP_LOG_TOL, start + STEP_LOG_TOL)]

        def probe_first():
            # The three walks in one fused pass (`GaussianKernel.log_likelihoods`): about
            # 0.7 of the time of three separate passes at 20 dB (docs/likelihood.md).
            xs = sorted(set(first))
            lls = kernel.log_likelihoods(
                np.ascontiguousarray(log_emission, dtype=np.float64),
                [float(np.exp(x)) for x in xs],
                0.0,
                CUTOFF,
                None if prior is None else log_first(prior, None),
            )
            cache.update((x, -float(ll)) for x, ll in zip(xs, lls))

        if workers > 1 and speculate is not None:
            pool = ThreadPoolExecutor(max_workers=1)
            try:
                ahead = pool.submit(speculate, float(np.exp(first[0])))
                probe_first()
            finally:
                # The speculation goes on beside the rest of the search; it is waited for
                # only if the search ends at the guess.
                pool.shutdown(wait=False)
        else:
            probe_first()
        best = bracket_search(negll, start, log_bounds, STEP_LOG_TOL)[0]
        if ahead is not None and best == first[0]:
            spec = (float(np.exp(best)), ahead.result())
    return float(np.exp(best)), -cache[best], len(cache), spec


def moment_step(log_emission: np.ndarray, state_mesh) -> float | None:
    """A first guess of the step from the most likely state of each frame: a Gaussian step s
    per axis makes the squared displacement s^2 chi^2_2, of mean 2 s^2 and median
    2 ln(2) s^2; of the two estimates the smaller (noise moves the most likely state and
    only inflates them; the median resists its far jumps), over the pairs of frames whose
    emissions both single out their state (:data:`CONFIDENT_STATES`). None when fewer
    than :data:`MIN_PAIRS` pairs do: the guess would be noise's."""
    if len(log_emission) < 2:
        return None
    best = np.argmax(log_emission, axis=1)
    top = log_emission[np.arange(len(best)), best]
    near = (log_emission > top[:, None] - NEAR_NATS).sum(axis=1)
    pairs = np.flatnonzero(np.maximum(near[1:], near[:-1]) <= CONFIDENT_STATES)
    if len(pairs) < MIN_PAIRS:
        return None
    c = as_mesh(state_mesh).centroids[best]
    d2 = ((c[pairs + 1] - c[pairs]) ** 2).sum(axis=1)
    return float(np.sqrt(min(d2.mean() / 2.0, np.median(d2) / (2.0 * np.log(2.0)))))


#: A frame's "near" states are those within this many nats of its best (a factor 100).
NEAR_NATS = np.log(100.0)
#: A frame singles out its state when at most this many are near it: a Gaussian emission
#: of per-axis spread sigma has about 2 pi NEAR_NATS sigma^2 / h^2 near states on elements of
#: size h, so pi * NEAR_NATS (~15) is a spread of the order of one element. Measured on the
#: paper's setup, the guess from such frames is within 10% of the maximum-likelihood step
#: down to 20 dB, where the guess from all frames is 40% above it.
CONFIDENT_STATES = 15
#: The fewest pairs of frames a guess rests on (a relative error of about 10%). Of the 499
#: pairs of the paper's 500-frame sequences, all have a confident state at 40 dB and above,
#: 105-230 at 20 dB, 49-112 at 17 dB, 20-44 at 15 dB and 0-4 at 10 dB (6 sequences each).
MIN_PAIRS = 50


def log_first(p0, log_stationary):
    """The log of the first state's distribution: ``p0``, or the stationary one."""
    if p0 is None:
        return log_stationary
    with np.errstate(divide="ignore"):
        return np.log(p0)


#: The annular walk's ring radius (in widths) that the search weighs against the Gaussian walk
#: (q = 0). The likelihood is flat in q at this scale: measured on the experiment's walk, the
#: best of q = 0, 1, 2 (and a fourth pass at the vertex of the parabola through them) gave
#: the same mean errors to 1e-4 as the better of 0 and 1.5 (16 sequences at 20 dB, 12 at 40
#: and at 100 dB), which costs one pass.
RING = 1.5


def estimate_shape_ml(
    log_emission: np.ndarray,
    state_mesh,
    step: float,
    log_likelihood: float,
    *,
    prior=None,
    kernel=None,
    final=None,
    ring=None,
) -> tuple[float, float, int, object]:
    """The walk's ring radius q (in widths) at ``step``: :data:`RING` (an annular walk) or 0
    (the Gaussian walk, whose ``log_likelihood`` the step search found), whichever gives one
    sequence's log-emissions (T, M) the larger forward-algorithm likelihood.

    ``final``: q -> (log-likelihood, result) (the final pass, ``auto.cell_posterior``). Given,
    the annular walk is tried by a final pass, so that the search costs no pass of its own
    unless the Gaussian walk wins (then its final pass follows); ``ring``: ``final(RING)``
    if already run. Returns (q, its log-likelihood, number of evaluations, ``final(q)`` or
    None)."""
    if final is not None:
        ring = final(RING) if ring is None else ring
        if ring[0] >= log_likelihood:
            return RING, float(ring[0]), 1, ring
        return 0.0, log_likelihood, 1, final(0.0)
    trans, lp = gaussian_model(as_mesh(state_mesh), step, kernel, RING)
    ll = sequence_log_likelihood(log_emission, trans, log_first(prior, lp))
    best = RING if ll >= log_likelihood else 0.0
    return best, max(ll, log_likelihood), 1, None
