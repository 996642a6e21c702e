"""``et.track``: the recommended tracker, every choice made from the frames and the model.

The likelihood emission (``track/likelihood.py``: noise and model mismatch estimated from the
frames) on a state mesh finer than the inverse mesh, a Gaussian motion model whose step is the
maximum-likelihood step of the sequence itself, and the posterior mean with its spread. Nothing
comes from the true SNR, a tuning seed or the true positions.

The rules (measured in ``docs/likelihood.md``, "et.track"):

- state mesh (:func:`auto_state_mesh`): ``mesh.refined(levels)`` (uniform red refinement, so
  any geometry a user brings works: a disk, a square, an ellipse, CEM electrodes), with
  ``levels`` the refinement whose element count is nearest to :data:`TARGET_STATES` on a
  logarithmic scale, at most :data:`MAX_LEVELS`. A count of states over the domain is a
  target element size relative to the domain: ``h ~ sqrt(area / TARGET_STATES)``.
- step (:func:`estimate_step_ml`): Brent's bounded search on ``log(step)`` between
  :func:`step_bounds`, ``STEP_LO_ELEMENTS`` element sizes of the mesh searched on and
  ``STEP_HI_DOMAIN`` times the domain's diameter, maximising the forward-algorithm
  likelihood of the frames. With an automatic state mesh of ``levels >= 1`` the search runs
  on the mesh one refinement coarser (a quarter of the states, a sixteenth of the
  transition's entries): the step is a length, and measured on the paper's setup it comes
  out within 5% of the fine mesh's, with the same errors to 3 decimals, at 3-4x less cost.
- resolution (:func:`resolved`): the final pass stays on that coarser mesh when its
  posterior is broader than :data:`RESOLVED_SPREAD` of its elements.

The two kernel calls (:func:`sequence_log_likelihood`, :func:`posterior_moments`) are the only
places that run the HMM recursions.
"""

from __future__ import annotations

import hashlib
import pickle
import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy import optimize
from scipy.spatial import ConvexHull, cKDTree

from .. import _core
from .._validate import choice, positive_scalar, real_array
from ..model.mesh import Mesh, as_mesh
from ..model.protocol import as_protocol
from .hmm import first_state_prior
from .likelihood import LikelihoodEmission, noise_variance
from .result import TrackResult

#: The state count the automatic state mesh aims at (nearest refinement, log scale).
TARGET_STATES = 2000
#: At most this many uniform refinements (each multiplies the states by 4).
MAX_LEVELS = 3
#: The step search's lower bound, in state-mesh element sizes (sqrt of the mean area): below
#: it the Gaussian kernel keeps almost all its mass on the element itself.
STEP_LO_ELEMENTS = 0.5
#: The upper bound, as a fraction of the domain's diameter: a target crossing a tenth of the
#: domain per frame and axis is beyond what a frame rate resolves.
STEP_HI_DOMAIN = 0.1
#: Relative precision of the step (Brent's tolerance on log(step)): the errors of the
#: paper's experiment agree to 4 decimals between 0.03 and 0.2 (docs/likelihood.md), and
#: each halving of it costs one or two more passes.
STEP_LOG_TOL = 0.1
#: The Gaussian kernel's truncation, in steps (``transition_matrix``'s default).
CUTOFF = 3.0
#: The state mesh's neighbour lists are built for this many times the first step's
#: truncation radius, so that the next sequences' steps (within 25%) reuse them.
KERNEL_MARGIN = 1.25
#: The final pass stays on the search mesh when the posterior there has a median spread of
#: at least this many of its element sizes (:func:`resolved`).
RESOLVED_SPREAD = 0.75


# ------------------------------------------------------------------ the reusable rules


def auto_levels(n_elements: int, target: int = TARGET_STATES, max_levels: int = MAX_LEVELS) -> int:
    """The number of uniform refinements whose element count ``n_elements * 4**levels`` is
    nearest to ``target`` in ratio (ties to the finer), between 0 and ``max_levels``."""
    if n_elements < 1:
        raise ValueError(f"mesh: expected at least one element, got {n_elements}")
    dist = [abs(np.log(n_elements * 4.0**k / target)) for k in range(max_levels + 1)]
    best = min(dist)
    return max(k for k, d in enumerate(dist) if d <= best + 1e-12)


def auto_state_mesh(mesh, target: int = TARGET_STATES) -> tuple[Mesh, int]:
    """The automatic state mesh of ``mesh`` and its refinement level: ``mesh.refined(levels)``
    with :func:`auto_levels`. Works for any geometry and electrode model the mesh has."""
    m = as_mesh(mesh)
    levels = auto_levels(m.n_elements, target)
    return (m.refined(levels) if levels else m), levels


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


def gaussian_model(state_mesh, step: float, kernel=None):
    """The Gaussian-kernel transition and the log of its stationary distribution (closed
    form). ``kernel``: a ``_core.GaussianKernel`` of the state mesh whose radius covers
    ``CUTOFF * step``, so that many steps share one neighbour search."""
    if kernel is None:
        trans = _core.Transition.gaussian(state_mesh, float(step), CUTOFF)
    else:
        trans = kernel.transition(float(step), CUTOFF)
    return trans, np.log(trans.stationary())


def step_kernel(state_mesh, bounds: tuple[float, float]):
    """The neighbour lists every step of the search needs, built once."""
    return _core.GaussianKernel(as_mesh(state_mesh), CUTOFF * bounds[1] * (1 + 1e-9))


# ------------------------------------------------------------------ the kernel calls


def sequence_log_likelihood(log_emission: np.ndarray, trans, log_prior: np.ndarray) -> float:
    """The forward-algorithm log-likelihood of one sequence (T, M) (up to the emission's
    per-frame constants). The step search's only kernel call."""
    return float(_core.log_likelihood_batch(log_emission[None], trans, log_prior)[0])


def posterior_moments(
    log_emission: np.ndarray, trans, log_prior: np.ndarray, positions: np.ndarray, keep: bool
):
    """Posterior mean (T, 2), spread (T,) (the root of the trace of the position's posterior
    covariance), log-likelihood, and the marginals (T, M) when ``keep``. The final pass's
    only kernel call."""
    mean, spread, ll, post = _core.posterior_batch(
        log_emission[None], trans, log_prior, positions, marginals=keep
    )
    return mean[0], spread[0], float(ll[0]), (post[0] if keep else None)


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
    log-emissions (T, M) over a continuous range (Brent's bounded search on log(step),
    relative tolerance :data:`STEP_LOG_TOL`). ``bounds``: (lo, hi), default
    :func:`step_bounds`; ``prior``: the first state's distribution (None: stationary);
    ``kernel``: :func:`step_kernel` of these bounds, if already built. Returns (step, its
    log-likelihood, number of likelihood evaluations)."""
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

    res = optimize.minimize_scalar(
        negll, bounds=(np.log(lo), np.log(hi)), method="bounded", options={"xatol": STEP_LOG_TOL}
    )
    # The bounded search never evaluates the ends: where it converged next to one, check
    # it, so that an optimum at a bound is found as such.
    ends = [e for e in (np.log(lo), np.log(hi)) if abs(float(res.x) - e) < 3 * STEP_LOG_TOL]
    best = min([float(res.x), *ends], key=negll)
    return float(np.exp(best)), -cache[best], len(cache)


def log_first(p0, log_stationary):
    """The log of the first state's distribution: ``p0``, or the stationary one."""
    if p0 is None:
        return log_stationary
    with np.errstate(divide="ignore"):
        return np.log(p0)


# ------------------------------------------------------------------ the tracker


@dataclass
class AutoTracker:
    """The state mesh and its dictionary, built once for a mesh, protocol and contrast;
    :meth:`track` runs ``et.track`` on one sequence. ``et.track`` builds one per call; build
    one yourself to track many sequences without rebuilding the dictionary."""

    mesh: Mesh
    state_mesh: Mesh
    levels: int | None
    emission: LikelihoodEmission
    build_seconds: float
    #: The emission on the mesh the step search runs on (``emission`` itself, or one level
    #: coarser for an automatic state mesh).
    search: LikelihoodEmission | None = None
    _kernel: object = field(default=None, repr=False)
    #: The final pass's neighbour lists on the state mesh, kept for the next sequences.
    _state_kernel: object = field(default=None, repr=False)

    @classmethod
    def build(cls, mesh, *, protocol=None, contrast="conductive", state_mesh="auto"):
        t0 = time.perf_counter()
        m = as_mesh(mesh)
        prot = as_protocol(protocol, m.n_electrodes)
        choice("contrast", contrast, ("conductive", "insulating"))
        if isinstance(state_mesh, str):
            choice("state_mesh", state_mesh, ("auto",))
            sm, levels = auto_state_mesh(m)
        elif state_mesh is None:
            sm, levels = m, 0
        else:
            sm, levels = as_mesh(state_mesh), None
            if sm.n_electrodes != m.n_electrodes:
                raise ValueError(
                    f"state_mesh: expected {m.n_electrodes} electrodes (as mesh), "
                    f"got {sm.n_electrodes}"
                )
        lik = LikelihoodEmission(sm, protocol=prot, contrast=contrast)
        search = lik
        if isinstance(state_mesh, str) and levels >= 1:
            coarse = m.refined(levels - 1) if levels > 1 else m
            search = LikelihoodEmission(coarse, protocol=prot, contrast=contrast)
        return cls(m, sm, levels, lik, time.perf_counter() - t0, search)

    def __getstate__(self) -> dict:
        # The neighbour lists (Rust objects) are rebuilt on first use.
        return {**self.__dict__, "_kernel": None, "_state_kernel": None}

    def search_step(self, le_search: np.ndarray, p0_search=None) -> tuple[float, int]:
        """The maximum-likelihood step of a sequence from its log-emissions on
        :attr:`search`'s mesh (and the first state's prior there): (step, likelihood
        evaluations)."""
        bounds = self.bounds
        s, _, n_evals = estimate_step_ml(
            le_search,
            self.search.state_mesh,
            bounds=bounds,
            prior=p0_search,
            kernel=self.kernel(bounds),
        )
        return s, n_evals

    def kernel(self, bounds: tuple[float, float]):
        """The step search's neighbour lists (on the search mesh), built once and kept."""
        if self._kernel is None:
            self._kernel = step_kernel(self.search.state_mesh, bounds)
        return self._kernel

    def kernel_for(self, lik: LikelihoodEmission, step: float):
        """Neighbour lists of ``lik``'s state mesh that serve ``step``: the step search's
        on the search mesh, else the state mesh's, built with :data:`KERNEL_MARGIN` and
        kept (rebuilt only for a larger step): finding 2,448 states' neighbours costs more
        than weighing them."""
        radius = CUTOFF * step
        if lik is self.search:
            k = self.kernel(self.bounds)
            if k.radius >= radius:
                return k
        k = self._state_kernel
        if k is None or k.radius < radius:
            k = _core.GaussianKernel(lik.state_mesh, radius * KERNEL_MARGIN)
            if lik is self.emission:
                self._state_kernel = k
        return k

    @cached_property
    def bounds(self) -> tuple[float, float]:
        """The step search's range (:func:`step_bounds`) on the mesh it runs on: a step below
        half of its elements keeps nearly all the mass on the element there, so the search
        cannot tell such steps apart."""
        return step_bounds(self.search.state_mesh)

    @property
    def n_meas(self) -> int:
        return self.emission.protocol.n_meas

    @property
    def coarse(self) -> bool:
        """Whether the step search (and possibly the final pass) runs one level coarser."""
        return self.search is not self.emission

    def fit(self, y: np.ndarray, *, step="auto", prior=None, adapt=True, keep=False) -> Fit:
        """The choices for one sequence (T, n_meas), already validated, and the final pass's
        posterior. ``adapt``: with an automatic state mesh, stay on the search mesh when its
        posterior is broader than its elements (:func:`resolved`)."""
        times = {"state mesh and dictionary": self.build_seconds}
        t0 = time.perf_counter()
        p0 = first_state_prior(prior, self.state_mesh.n_elements)
        noise = noise_variance(y) if self.emission.noise_var is None else None
        le_s, noise, mismatch_s = self.search.emission(y, noise)
        p0_s = parent_prior(p0) if self.coarse else p0
        t1 = time.perf_counter()
        times["emission"] = t1 - t0
        if isinstance(step, str):
            choice("step", step, ("auto",))
            s, n_evals = self.search_step(le_s, p0_s)
        else:
            s, n_evals = positive_scalar("step", step), 0
        t2 = time.perf_counter()
        times["step search"] = t2 - t1
        fit = Fit(self.search, s, n_evals, p0_s, noise, mismatch_s, times)
        fit.kernel = self.kernel_for(self.search, s)
        if self.coarse:
            fit.posterior = fit.smooth(le_s, keep)
            fit.search_spread = float(np.median(fit.posterior[1]))
            t2 = _lap(times, "forward-backward, search mesh", t2)
            if adapt and resolved(fit.search_spread, self.search.state_mesh):
                return fit
            le, _, mismatch = self.emission.emission(y, noise)
            t2 = _lap(times, "emission, state mesh", t2)
            fit.emission, fit.p0, fit.mismatch = self.emission, p0, mismatch
            fit.kernel = self.kernel_for(self.emission, s)
        else:
            le = le_s
        fit.posterior = fit.smooth(le, keep)
        _lap(times, "forward-backward", t2)
        return fit

    def track(self, y: np.ndarray, *, step="auto", prior=None, return_posterior=False):
        """One sequence (T, n_meas), already validated."""
        fit = self.fit(y, step=step, prior=prior, keep=return_posterior)
        mean, spread, ll, post = fit.posterior
        sm = fit.emission.state_mesh
        bounds = self.bounds
        levels = self.levels
        if levels is not None and fit.emission is self.search and self.coarse:
            levels -= 1
        info = {
            "state_mesh_elements": sm.n_elements,
            "state_mesh_levels": levels,
            "search_spread": fit.search_spread,
            "step": fit.step,
            "step_auto": fit.n_evals > 0,
            "step_bounds": bounds,
            "step_at_bound": bool(fit.n_evals > 0 and np.isclose(bounds, fit.step).any()),
            "step_evaluations": fit.n_evals,
            "step_search_elements": self.search.state_mesh.n_elements,
            "noise_var": fit.noise,
            "mismatch_var": fit.mismatch,
            "seconds": fit.times,
        }
        # The most probable state per frame is the posterior's argmax when kept; otherwise the
        # state nearest to the mean (no second pass over the marginals).
        path = np.argmax(post, axis=1) if post is not None else nearest_state(sm.centroids, mean)
        return TrackResult(
            path=path.astype(np.int64),
            centers=mean,
            log_likelihood=ll,
            posterior=post,
            spread=spread,
            info=info,
            state_mesh=sm,
        )

    def track_many(self, seqs, **kw) -> list[TrackResult]:
        """:meth:`track` on each sequence of ``seqs`` (B, T, n_meas), in order; with
        ``get_num_threads() > 1``, sequences run side by side on that many threads (the
        kernels release the GIL; each sequence's result does not depend on the others)."""
        n = min(_core.get_num_threads(), len(seqs))
        if n <= 1:
            return [self.track(s, **kw) for s in seqs]
        with ThreadPoolExecutor(max_workers=n) as pool:
            return list(pool.map(lambda s: self.track(s, **kw), seqs))


def _lap(times: dict, name: str, since: float) -> float:
    now = time.perf_counter()
    times[name] = now - since
    return now


@dataclass
class Fit:
    """What :meth:`AutoTracker.fit` chose for a sequence: the emission (and so the state
    mesh) of the final pass, the step, the first state's prior on that mesh, the
    variances, seconds per stage, and the final pass's (mean, spread, log-likelihood,
    marginals or None)."""

    emission: LikelihoodEmission
    step: float
    n_evals: int
    p0: np.ndarray | None
    noise: float
    mismatch: float
    times: dict
    posterior: tuple | None = None
    #: The median posterior spread on the search mesh (None without a coarser search).
    search_spread: float | None = None
    #: Neighbour lists of the final mesh that serve the step (``AutoTracker.kernel_for``).
    kernel: object = None

    def transition(self):
        """The Gaussian transition of the step on the final mesh, and its log prior."""
        trans, lp = gaussian_model(self.emission.state_mesh, self.step, self.kernel)
        return trans, log_first(self.p0, lp)

    def smooth(self, le: np.ndarray, keep: bool) -> tuple:
        trans, lp = self.transition()
        return posterior_moments(le, trans, lp, self.emission.state_mesh.centroids, keep)


def resolved(spread: float, mesh) -> bool:
    """Whether a state mesh already resolves a posterior of this (median) spread: the spread
    is at least :data:`RESOLVED_SPREAD` element sizes, so that the position's quantisation
    to an element (variance h^2 / 6 for a square cell of side h) is at most 30% of the
    posterior variance and a finer mesh has little left to gain."""
    return spread >= RESOLVED_SPREAD * element_size(mesh)


def parent_prior(p0):
    """A prior over a refined mesh as one over the mesh it was refined from: the children of
    element k are elements 4k .. 4k + 3 (``Mesh.refined``)."""
    return None if p0 is None else p0.reshape(-1, 4).sum(axis=1)


def nearest_state(positions: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The index of the nearest position (M, 2) to each point (T, 2)."""
    return cKDTree(positions).query(points)[1].astype(np.int64)


def track(
    y,
    mesh,
    *,
    protocol=None,
    contrast: str = "conductive",
    state_mesh="auto",
    step="auto",
    prior=None,
    return_posterior: bool = False,
):
    """Track a target: the recommended tracker, with every choice made from the data.

    The likelihood HMM (:class:`LikelihoodEmission`: noise and model mismatch estimated from
    the frames) on a state mesh finer than ``mesh``, a Gaussian motion model whose step is
    the maximum-likelihood step of the frames themselves, and the posterior mean.

    Parameters
    ----------
    y : (T, n_meas) difference frames, or (B, T, n_meas) for B sequences.
    mesh : the model mesh (``et.Mesh``, a pyEIT mesh): geometry and electrodes.
    protocol : default ``Protocol.opposite_adjacent(L)``.
    contrast : "conductive" or "insulating" (a target less conductive than the background).
    state_mesh : "auto" (``mesh.refined(levels)``, :func:`auto_state_mesh`), a mesh with the
        same electrodes, or None for ``mesh`` itself.
    step : "auto" (maximum likelihood, :func:`estimate_step_ml`) or a positive number (the
        per-axis displacement per frame, in the mesh's length unit).
    prior : the first state's distribution over the state mesh, or a state index; None: the
        motion model's stationary distribution.
    return_posterior : keep the (T, M) marginals in ``result.posterior``.

    Returns
    -------
    A :class:`TrackResult`: ``centers`` the posterior mean (T, 2), ``spread`` (T,) the
    posterior standard deviation of the position (root of the covariance's trace),
    ``path`` the state nearest to the mean (the posterior's argmax with
    ``return_posterior``), ``log_likelihood``, and ``info``: the choices made (state-mesh
    elements and levels, step and its bounds, noise and mismatch variances, seconds per
    stage). For a batch (B, T, n_meas): a list of B results, each sequence with its own
    step and variances (the state mesh and dictionary are built once).
    """
    arr = real_array("y", y)
    if arr.ndim not in (2, 3):
        raise ValueError(f"y: expected (T, n_meas) or (B, T, n_meas) frames, got shape {arr.shape}")
    tracker, built = cached_tracker(mesh, protocol, contrast, state_mesh)
    seqs = arr if arr.ndim == 3 else arr[None]
    n = tracker.n_meas
    if seqs.shape[2] != n or seqs.shape[1] == 0:
        raise ValueError(
            f"y: expected {n} columns (one per measurement) and at least one frame, "
            f"got shape {arr.shape}"
        )
    out = tracker.track_many(seqs, step=step, prior=prior, return_posterior=return_posterior)
    out[0].info["seconds"]["state mesh and dictionary"] = built
    for res in out[1:]:
        res.info["seconds"]["state mesh and dictionary"] = 0.0
    return out if arr.ndim == 3 else out[0]


#: How many (mesh, protocol, contrast, state mesh) models ``et.track`` keeps built.
CACHED_TRACKERS = 4
_TRACKERS: OrderedDict = OrderedDict()
_TRACKERS_LOCK = threading.Lock()


def cached_tracker(mesh, protocol, contrast, state_mesh) -> tuple[AutoTracker, float]:
    """The :class:`AutoTracker` of these arguments, built on first use and kept for the
    next calls with equal ones (compared by content: their pickles), and the seconds spent
    building it in this call (0 when kept). A tracker's ``fit`` does not change it, so
    threads may share one."""
    m = as_mesh(mesh)
    prot = as_protocol(protocol, m.n_electrodes)
    sm = state_mesh if state_mesh is None or isinstance(state_mesh, str) else as_mesh(state_mesh)
    key = hashlib.sha1(pickle.dumps((m, prot, contrast, sm))).digest()
    with _TRACKERS_LOCK:
        if key in _TRACKERS:
            _TRACKERS.move_to_end(key)
            return _TRACKERS[key], 0.0
    t0 = time.perf_counter()
    tracker = AutoTracker.build(m, protocol=prot, contrast=contrast, state_mesh=sm)
    with _TRACKERS_LOCK:
        _TRACKERS[key] = tracker
        while len(_TRACKERS) > CACHED_TRACKERS:
            _TRACKERS.popitem(last=False)
    return tracker, time.perf_counter() - t0
