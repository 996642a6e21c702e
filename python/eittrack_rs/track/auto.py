"""``et.track``: the recommended tracker, every choice made from the frames and the model.

The likelihood emission (``track/likelihood.py``: noise and model mismatch estimated from the
frames) on a state mesh finer than the inverse mesh, with the target's amplitude drawn from a
prior estimated from the sequence, a random walk whose step and shape (Gaussian or annular,
``track/motion.py``) are the maximum-likelihood ones of the sequence itself, and the posterior
mean with its spread. Nothing comes
from the true SNR, a tuning seed or the true positions.

The rules (measured in ``docs/likelihood.md``, "et.track"):

- state mesh (:func:`auto_state_mesh`): ``mesh.refined(levels)`` (uniform red refinement, so
  any geometry a user brings works: a disk, a square, an ellipse, CEM electrodes), with
  ``levels`` the refinement whose element count is nearest to :data:`TARGET_STATES` on a
  logarithmic scale, at most :data:`MAX_LEVELS`. A count of states over the domain is a
  target element size relative to the domain: ``h ~ sqrt(area / TARGET_STATES)``.
- two levels (``rust/hmm/cells.rs``): with an automatic state mesh of ``levels >= 1`` the
  target moves over the cells of the mesh one refinement coarser and sits, within its cell,
  in one of the cell's 4 states with probability proportional to its area. The emission
  keeps the state mesh's resolution; the recursions run on a quarter of the states and a
  sixteenth of the transition's entries (on the paper's setup the errors are those of the
  2,448-state chain to 4 decimals at 20-100 dB, docs/likelihood.md).
- amplitude: each frame's amplitude (the target's area times its contrast) is drawn from
  N(a0, s^2), a0 the median of the frames' best-fit amplitudes and s^2 their robust
  variance less the noise's share (empirical Bayes; ``cells::amplitude_prior``).
- motion (``track/motion.py``): an annular walk whose step and ring radius are the
  maximum-likelihood ones of the sequence itself (the Gaussian walk is its ring radius 0).

The HMM recursions run in two kernel calls only: ``motion.sequence_log_likelihood`` (the
search) and :func:`cell_posterior` (the final pass, whose states' moments
:func:`state_moments` gives).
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
from scipy.spatial import cKDTree

from .. import _core
from .._validate import choice, positive_scalar, real_array
from ..model.mesh import Mesh, as_mesh, as_state_mesh
from ..model.protocol import as_protocol
from .hmm import first_state_prior
from .likelihood import LikelihoodEmission, noise_variance
from .motion import (
    RING,
    estimate_shape_ml,
    gaussian_model,
    log_first,
    step_bounds,
    step_kernel,
    step_search,
)
from .result import TrackResult

#: The state count the automatic state mesh aims at (nearest refinement, log scale).
TARGET_STATES = 2000
#: At most this many uniform refinements (each multiplies the states by 4).
MAX_LEVELS = 3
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


# ------------------------------------------------------------------ the kernel call


def cell_posterior(em, tracker, trans, log_prior: np.ndarray) -> tuple[float, np.ndarray]:
    """The sequence's log-likelihood and the cells' posterior marginals (T, C), from a
    :class:`CellEmission` and the motion model on the cells: the final pass's recursions."""
    _, _, ll, gamma = _core.posterior_batch(
        em.lc[None], trans, log_prior, tracker.chain_mesh.centroids, marginals=True
    )
    return float(ll[0]), gamma[0]


def state_moments(em, tracker, gamma: np.ndarray, keep: bool):
    """Posterior mean (T, 2), spread (T,) (the root of the trace of the position's posterior
    covariance) and, when ``keep``, marginals (T, M) of the states, from the cells' posterior
    ``gamma`` (:func:`cell_posterior`) and each state's share of its cell."""
    return _core.cell_moments(
        gamma,
        em.within,
        tracker.state_mesh.centroids,
        tracker.log_weights,
        tracker.cell_size,
        marginals=keep,
    )


# ------------------------------------------------------------------ the tracker


@dataclass
class CellEmission:
    """One sequence's emission on the two-level state space (``rust/hmm/cells.rs``): the
    cells' log-emissions ``lc`` (T, C), each state's share of its cell ``within`` (T, M),
    the variances, the amplitude prior (a0, spread) or None (the profiled emission), the
    mismatch's effective channels n_m (None when the weight was given) and the
    composite-likelihood weight."""

    lc: np.ndarray
    within: np.ndarray
    noise: float
    mismatch: float
    amplitude: tuple[float, float] | None
    mismatch_dof: float | None
    weight: float


@dataclass
class AutoTracker:
    """The state mesh and its dictionary, built once for a mesh, protocol and contrast;
    :meth:`track` runs ``et.track`` on one sequence. ``et.track`` builds one per call; build
    one yourself to track many sequences without rebuilding the dictionary.

    The motion model runs on ``chain_mesh``: for an automatic state mesh of ``levels >= 1``
    the mesh one refinement coarser, whose elements (cells) hold 4 states each; otherwise
    the state mesh itself (cells of one state)."""

    mesh: Mesh
    state_mesh: Mesh
    levels: int | None
    emission: LikelihoodEmission
    build_seconds: float
    chain_mesh: Mesh
    #: States per cell (4 or 1), log(area / cell area) per state, and each state's response
    #: per unit area |d_k| / area_k (the amplitude's unit: a target's area times contrast).
    cell_size: int
    log_weights: np.ndarray
    scales: np.ndarray
    _kernel: object = field(default=None, repr=False)

    @classmethod
    def build(
        cls, mesh, *, protocol=None, contrast="conductive", state_mesh="auto", errors="absolute"
    ):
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
            sm, levels = as_state_mesh(state_mesh, m), None
        lik = LikelihoodEmission(sm, protocol=prot, contrast=contrast, errors=errors)
        if isinstance(state_mesh, str) and levels >= 1:
            chain, size = (m.refined(levels - 1) if levels > 1 else m), 4
        else:
            chain, size = sm, 1
        areas = sm.areas
        log_w = np.log(areas / np.repeat(areas.reshape(-1, size).sum(axis=1), size))
        scales = lik.norms_ / areas
        return cls(m, sm, levels, lik, time.perf_counter() - t0, chain, size, log_w, scales)

    def __getstate__(self) -> dict:
        # The neighbour lists (a Rust object) are rebuilt on first use.
        return {**self.__dict__, "_kernel": None}

    @cached_property
    def state_tree(self) -> cKDTree:
        """The states' centroids, for the state nearest to each posterior mean."""
        return cKDTree(self.state_mesh.centroids)

    @cached_property
    def bounds(self) -> tuple[float, float]:
        """The step search's range (:func:`step_bounds`) on the motion model's mesh: a step
        below half of its elements keeps nearly all the mass on the element there, so the
        search cannot tell such steps apart."""
        return step_bounds(self.chain_mesh)

    @property
    def n_meas(self) -> int:
        return self.emission.protocol.n_meas

    def kernel(self):
        """The motion mesh's neighbour lists for every step within :attr:`bounds`, built once
        and kept: finding them costs more than weighing them."""
        if self._kernel is None:
            self._kernel = step_kernel(self.chain_mesh, self.bounds)
        return self._kernel

    def cell_emission(self, y: np.ndarray, amplitude=None, weight=None) -> CellEmission:
        """The emission of frames ``y`` (T, n_meas), C-contiguous, with the variances fixed
        at construction or estimated from ``y``, and the amplitude prior and the
        composite-likelihood weight given or estimated from ``y`` (``rust/hmm/cells.rs``)."""
        lik = self.emission
        y = lik.weigh(y)
        noise = noise_variance(y) if lik.noise_var is None else lik.noise_var
        lc, within, mismatch, amp, dof, w = _core.cell_emission(
            y,
            lik.directions_,
            self.scales,
            self.log_weights,
            self.cell_size,
            float(noise),
            lik.mismatch_var,
            amplitude,
            weight,
            lik.span_,
        )
        return CellEmission(lc, within, float(noise), float(mismatch), amp, dof, w)

    def cell_prior(self, p0):
        """A prior over the states as one over the cells (the sum of each cell's states)."""
        return None if p0 is None else p0.reshape(-1, self.cell_size).sum(axis=1)

    def fit(self, y: np.ndarray, *, step="auto", prior=None, keep=False, workers=1) -> Fit:
        """The choices for one sequence (T, n_meas), already validated, and the final pass's
        posterior. ``workers`` > 1: the final pass at the guessed step runs beside the step
        search's first probes (:func:`step_search`)."""
        times = {"state mesh and dictionary": self.build_seconds}
        t0 = time.perf_counter()
        p0 = first_state_prior(prior, self.state_mesh.n_elements)
        em = self.cell_emission(y)
        p0_c = self.cell_prior(p0)
        t1 = _lap(times, "emission", t0)
        if isinstance(step, str):
            choice("step", step, ("auto",))
            kw = {"prior": p0_c, "kernel": self.kernel()}

            def final_at(s: float, q: float) -> tuple:
                return Fit(self, s, q, 0, p0_c, em, times).chain_posterior()

            # The annular walk's final pass at the guessed step runs beside the step
            # search's first probes: the search usually ends there.
            s, ll, n_evals, ahead = step_search(
                em.lc,
                self.chain_mesh,
                bounds=self.bounds,
                workers=workers,
                speculate=lambda g: final_at(g, RING),
                **kw,
            )
            t1 = _lap(times, "step search", t1)
            ring = ahead[1] if ahead is not None and ahead[0] == s else None
            q, _, n_shape, chain = estimate_shape_ml(
                em.lc, self.chain_mesh, s, ll, final=lambda q: final_at(s, q), ring=ring, **kw
            )
            fit = Fit(self, s, q, n_evals + n_shape, p0_c, em, times)
            fit.posterior = fit.moments(chain, keep)
            # The annular walk is tried by the final pass itself.
            _lap(times, "shape search and forward-backward", t1)
            return fit
        fit = Fit(self, positive_scalar("step", step), 0.0, 0, p0_c, em, times)
        fit.posterior = fit.smooth(keep)
        _lap(times, "forward-backward", t1)
        return fit

    def track(self, y: np.ndarray, *, step="auto", prior=None, return_posterior=False, workers=1):
        """One sequence (T, n_meas), already validated; ``workers`` as :meth:`fit`."""
        fit = self.fit(y, step=step, prior=prior, keep=return_posterior, workers=workers)
        mean, spread, ll, post = fit.posterior
        sm, em = self.state_mesh, fit.emission
        amp = em.amplitude
        info = {
            "state_mesh_elements": sm.n_elements,
            "state_mesh_levels": self.levels,
            "motion_mesh_elements": self.chain_mesh.n_elements,
            "step": fit.step,
            "motion_shape": fit.shape,
            "step_auto": fit.n_evals > 0,
            "step_bounds": self.bounds,
            "step_at_bound": bool(fit.n_evals > 0 and np.isclose(self.bounds, fit.step).any()),
            "step_evaluations": fit.n_evals,
            "errors": self.emission.errors,
            "noise_var": em.noise,
            "mismatch_var": em.mismatch,
            "amplitude": None if amp is None else amp[0],
            "amplitude_spread": None if amp is None else amp[1],
            "mismatch_dof": em.mismatch_dof,
            "emission_weight": em.weight,
            "seconds": fit.times,
        }
        # The most probable state per frame is the posterior's argmax when kept; otherwise the
        # state nearest to the mean (no second pass over the marginals).
        path = np.argmax(post, axis=1) if post is not None else self.state_tree.query(mean)[1]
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
            # One sequence at a time: its step search may use the package's threads.
            w = _core.get_num_threads()
            return [self.track(s, workers=w, **kw) for s in seqs]
        with ThreadPoolExecutor(max_workers=n) as pool:
            return list(pool.map(lambda s: self.track(s, **kw), seqs))


def _lap(times: dict, name: str, since: float) -> float:
    now = time.perf_counter()
    times[name] = now - since
    return now


@dataclass
class Fit:
    """What :meth:`AutoTracker.fit` chose for a sequence: the step and the walk's ring radius
    (``track/motion.py``), the first cell's prior,
    the emission (with its variances and amplitude prior), seconds per stage, and the final
    pass's (mean, spread, log-likelihood, marginals or None)."""

    tracker: AutoTracker
    step: float
    shape: float
    n_evals: int
    p0: np.ndarray | None
    emission: CellEmission
    times: dict
    posterior: tuple | None = None

    def transition(self):
        """The walk's transition on the motion mesh, and its log prior."""
        tr = self.tracker
        kernel = tr.kernel() if self.step <= tr.bounds[1] else None
        trans, lp = gaussian_model(tr.chain_mesh, self.step, kernel, self.shape)
        return trans, log_first(self.p0, lp)

    def chain_posterior(self) -> tuple[float, np.ndarray]:
        """(log-likelihood, the cells' marginals) of the final pass."""
        return cell_posterior(self.emission, self.tracker, *self.transition())

    def moments(self, chain: tuple, keep: bool) -> tuple:
        """(mean, spread, log-likelihood, marginals or None) from :meth:`chain_posterior`."""
        ll, gamma = chain
        mean, spread, post = state_moments(self.emission, self.tracker, gamma, keep)
        return mean, spread, ll, post

    def smooth(self, keep: bool) -> tuple:
        return self.moments(self.chain_posterior(), keep)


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
    errors: str = "absolute",
):
    """Track a target: the recommended tracker, with every choice made from the data.

    The likelihood HMM (:class:`LikelihoodEmission`: noise and model mismatch estimated from
    the frames) on a state mesh finer than ``mesh``, a random walk whose step and shape
    (Gaussian or annular: a target that moves about as far every frame) are the
    maximum-likelihood ones of the frames themselves, and the posterior mean.

    Parameters
    ----------
    y : (T, n_meas) difference frames, or (B, T, n_meas) for B sequences.
    mesh : the model mesh (``et.Mesh``, a pyEIT mesh): geometry and electrodes.
    protocol : default ``Protocol.opposite_adjacent(L)``.
    contrast : "conductive" or "insulating" (a target less conductive than the background).
    state_mesh : "auto" (``mesh.refined(levels)``, :func:`auto_state_mesh`), a mesh with the
        same electrodes, or None for ``mesh`` itself.
    step : "auto" (maximum likelihood, :func:`estimate_step_ml`, and the walk's shape after
        it, ``motion.estimate_shape_ml``) or a positive number (the per-axis displacement per
        frame, in the mesh's length unit, of a Gaussian walk).
    prior : the first state's distribution over the state mesh, or a state index; None: the
        motion model's stationary distribution.
    return_posterior : keep the (T, M) marginals in ``result.posterior``.
    errors : "absolute" (the same error variance on every channel) or "relative" (errors in
        proportion to the channel's empty-surface voltage |v0_k| of the model: for frames
        from ``et.calibrate``, whose model errors are per-channel relative ones;
        :class:`LikelihoodEmission`). ``info["noise_var"]`` and ``info["mismatch_var"]``
        are then those of the weighted channels.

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
    tracker, built = cached_tracker(mesh, protocol, contrast, state_mesh, errors)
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


#: How many (mesh, protocol, contrast, state mesh, errors) models ``et.track`` keeps built.
CACHED_TRACKERS = 4
_TRACKERS: OrderedDict = OrderedDict()
_TRACKERS_LOCK = threading.Lock()


def cached_tracker(
    mesh, protocol, contrast, state_mesh, errors="absolute"
) -> tuple[AutoTracker, float]:
    """The :class:`AutoTracker` of these arguments, built on first use and kept for the
    next calls with equal ones (compared by content: their pickles), and the seconds spent
    building it in this call (0 when kept). A tracker's ``fit`` does not change it, so
    threads may share one."""
    m = as_mesh(mesh)
    prot = as_protocol(protocol, m.n_electrodes)
    sm = state_mesh if state_mesh is None or isinstance(state_mesh, str) else as_mesh(state_mesh)
    key = hashlib.sha1(pickle.dumps((m, prot, contrast, sm, errors))).digest()
    with _TRACKERS_LOCK:
        if key in _TRACKERS:
            _TRACKERS.move_to_end(key)
            return _TRACKERS[key], 0.0
    t0 = time.perf_counter()
    tracker = AutoTracker.build(m, protocol=prot, contrast=contrast, state_mesh=sm, errors=errors)
    with _TRACKERS_LOCK:
        _TRACKERS[key] = tracker
        while len(_TRACKERS) > CACHED_TRACKERS:
            _TRACKERS.popitem(last=False)
    return tracker, time.perf_counter() - t0
