"""Online tracking: one frame at a time, as in the real-time use the paper points to."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _core
from .._validate import choice, frames, positive_scalar, real_array
from ..model.reconstruction import DEFAULT_LAM, model_and_protocol, reconstruction_for
from .auto import AutoTracker, auto_state_mesh
from .hmm import core_transition, first_state_prior
from .hmm_tracker import ESTIMATES, state_model
from .likelihood import ERRORS
from .motion import gaussian_model
from .paper_emission import DEFAULT_FLOOR
from .result import contrast_sign


@dataclass
class OnlineEstimate:
    """The estimate of one frame: its index, the most probable state, the centre (the
    state's centroid, or the posterior mean with ``estimate="posterior_mean"``) and the
    spread (the position's posterior standard deviation: sqrt of the trace of its
    covariance)."""

    frame: int
    state: int
    center: np.ndarray
    spread: float = float("nan")


class OnlineTracker:
    """The HMM tracker, one frame at a time, without re-decoding the history.

    ``update(y_t)`` returns ``(filtered, smoothed)``: the estimate of frame t from frames
    0..t, and the fixed-lag estimate of frame t - lag from frames 0..t (None until t >= lag).
    ``flush()`` gives the smoothed estimates of the frames still in the window; with
    ``lag >= T`` they are the offline posterior. ``reset(prior=...)`` starts a new window,
    e.g. from the last state of the previous one.

    Emissions and defaults are ``track_hmm``'s: ``emission="paper"`` (H from ``lam`` unless
    given, ``floor``, ``contrast``, the neighbour transition on ``mesh``) or ``"likelihood"``,
    which is ``et.track``'s model: ``state_mesh="auto"`` (``auto_state_mesh(mesh)``, the
    motion over the cells of the mesh one refinement coarser; a mesh, or None for ``mesh``
    itself) and ``step="auto"`` (et.track's walk, whose step ``step_`` and shape ``shape_``
    :meth:`calibrate` sets by maximum likelihood; or a number, a Gaussian walk, in which case
    the motion runs on the cells too). Its
    variances are fixed online: give ``noise_var`` and ``mismatch_var`` (the amplitude then
    profiled), or call :meth:`calibrate` on recorded frames first, which also sets the
    amplitude prior, the composite-likelihood weight and an automatic step. A ``transition``
    is over the state mesh (no cells). ``errors``: the likelihood's error model, as
    ``et.track``'s ("absolute", or "relative" to each channel's empty-surface voltage).
    Online there is no Viterbi path: the estimate is the most probable state's centroid
    (default) or the posterior mean.
    """

    def __init__(
        self,
        mesh,
        *,
        lag: int = 0,
        H=None,
        lam: float = DEFAULT_LAM,
        protocol=None,
        floor: float = DEFAULT_FLOOR,
        contrast: str = "conductive",
        prior=None,
        emission: str = "paper",
        estimate: str = "viterbi",
        state_mesh="auto",
        step="auto",
        transition=None,
        noise_var: float | None = None,
        mismatch_var: float | None = None,
        errors: str = "absolute",
    ):
        if isinstance(lag, bool) or int(lag) != lag or lag < 0:
            raise ValueError(f"lag: expected a non-negative integer, got {lag}")
        self.lag = int(lag)
        self.emission = choice("emission", emission, ("paper", "likelihood"))
        self.estimate = choice("estimate", estimate, ESTIMATES)
        self.errors = choice("errors", errors, ERRORS)
        if emission == "paper" and errors != "absolute":
            raise ValueError("errors: the paper's emission has no error model; use 'likelihood'")
        self.mesh, self.protocol = model_and_protocol(mesh, protocol)
        self.contrast, self.floor, self.lam = contrast, positive_scalar("floor", floor), lam
        auto_mesh = isinstance(state_mesh, str) and choice("state_mesh", state_mesh, ("auto",))
        self.auto_step = isinstance(step, str) and choice("step", step, ("auto",)) == "auto"
        if emission == "paper":
            if not (auto_mesh or state_mesh is None):
                raise ValueError(
                    "state_mesh: the paper's emission lives on the reconstruction mesh"
                )
            # The paper's model: the neighbour rule unless a numeric step says otherwise.
            self.auto_step = False
            self.state_mesh, self._trans = state_model(
                self.mesh, None, None if isinstance(step, str) else step, transition
            )
        else:
            # et.track's state mesh, emission and step search; a transition over the states
            # themselves leaves no cells.
            sm = (
                auto_state_mesh(self.mesh)[0]
                if auto_mesh and transition is not None
                else state_mesh
            )
            self._auto = AutoTracker.build(
                self.mesh, protocol=self.protocol, contrast=contrast, state_mesh=sm, errors=errors
            )
            self.auto_step = self.auto_step and transition is None
            self._fixed_step = None if self.auto_step else step
            self._prior_arg = prior
            self.state_mesh = self._auto.state_mesh
            self.amplitude_, self.weight_ = None, 1.0
            if transition is not None:
                self._trans = core_transition(transition, self.state_mesh.n_elements)
            elif not self.auto_step:
                self._trans = gaussian_model(self._auto.chain_mesh, positive_scalar("step", step))[
                    0
                ]
            else:
                self._trans = None
        self._mean = self.estimate == "posterior_mean"
        self._centroids = self.state_mesh.centroids
        self.noise_var, self.mismatch_var = noise_var, mismatch_var
        # A frame's projections are weights @ (project @ y_t): the likelihood's through the
        # dictionary's span where it is smaller than the channels (76 of 192: 40% of the
        # product), the channels' weights of errors="relative" folded into the first factor.
        self._project = None
        if emission == "paper":
            self._weights = reconstruction_for(self.mesh, self.protocol, H, lam)
        else:
            lik = self._auto.emission
            w = np.ones(self.protocol.n_meas) if lik.weights_ is None else lik.weights_
            if lik.span_ is None:
                self._weights = lik.directions_ * w
            else:
                self._weights = lik.span_[1]
                self._project = np.ascontiguousarray(lik.span_[0] * w)
        self._first = first_state_prior(prior, self.state_mesh.n_elements)
        self._core = None
        if self._ready():
            self._build()

    def _ready(self) -> bool:
        return self._trans is not None and (
            self.emission == "paper" or None not in (self.noise_var, self.mismatch_var)
        )

    def _prior(self, prior) -> np.ndarray:
        p = first_state_prior(prior, self.state_mesh.n_elements)
        if p is not None and self.emission == "likelihood":
            p = self._auto.cell_prior(p)
        with np.errstate(divide="ignore"):
            return np.log(self._trans.stationary() if p is None else p)

    def _build(self):
        if self.emission == "paper":
            kw = dict(
                log_pi=np.log(self._trans.stationary()),
                floor=self.floor,
                sign=contrast_sign(self.contrast),
            )
        else:
            var = positive_scalar("noise_var", self.noise_var + self.mismatch_var)
            auto = self._auto
            kw = dict(
                variance=var,
                amplitude=self.amplitude_,
                scales=auto.scales,
                cell_size=auto.cell_size,
                log_weights=auto.log_weights,
                weight=self.weight_,
            )
        self._core = _core.OnlineHmm(
            self._trans,
            np.ascontiguousarray(self._weights),
            self.emission,
            self.state_mesh.centroids,
            self.lag,
            self._prior(self._first),
            **kw,
        )

    def calibrate(self, y) -> OnlineTracker:
        """Fixes the likelihood emission's variances (noise and mismatch) from recorded frames
        (T, n_meas) and, with ``step="auto"``, the motion step by maximum likelihood of those
        frames (``estimate_step_ml``), and with ``state_mesh="auto"`` its resolution: the
        choices ``et.track`` makes for those frames. Starts a new sequence."""
        if self.emission != "likelihood":
            raise ValueError("emission: calibrate() sets the likelihood emission's variances")
        yv = frames("y", y, self.protocol.n_meas)
        step = "auto" if self.auto_step else self._fixed_step
        fit = self._auto.fit(yv, step=step, prior=self._prior_arg)
        em = fit.emission
        self.noise_var, self.mismatch_var = em.noise, em.mismatch
        self.amplitude_, self.weight_ = em.amplitude, em.weight
        if self.auto_step:
            self.step_, self.shape_ = fit.step, fit.shape
            self._trans = fit.transition()[0]
        self._build()
        return self

    def _wrap(self, e) -> OnlineEstimate:
        frame, state, mean, spread = e
        center = np.array(mean) if self._mean else self._centroids[state]
        return OnlineEstimate(frame, state, center, spread)

    def update(self, y_t):
        """Adds one frame (n_meas,); returns (filtered, smoothed or None)."""
        if self._core is None:
            raise ValueError(
                "noise_var: the likelihood emission needs noise_var and mismatch_var and a "
                "numeric step, or calibrate() on recorded frames"
            )
        if not (type(y_t) is np.ndarray and y_t.dtype == np.float64 and y_t.ndim == 1):
            y_t = real_array("y_t", y_t, ndim=1)
        if y_t.shape != (self.protocol.n_meas,):
            raise ValueError(f"y_t: expected shape ({self.protocol.n_meas},), got {y_t.shape}")
        if self._project is not None:
            with np.errstate(invalid="ignore", over="ignore"):
                y_t = self._project @ y_t
        # The kernel refuses NaN and infinities by name ("y").
        f, s = self._core.update(y_t)
        return self._wrap(f), (None if s is None else self._wrap(s))

    def flush(self) -> list:
        """Smoothed estimates of the frames still in the window, oldest first."""
        return [] if self._core is None else [self._wrap(e) for e in self._core.flush()]

    def reset(self, prior=None) -> None:
        """Starts a new sequence; ``prior``: a state index or a distribution (None: keep)."""
        if self._core is None:
            return
        self._core.reset(None if prior is None else self._prior(prior))

    @property
    def frames_seen(self) -> int:
        return 0 if self._core is None else self._core.frames_seen

    @property
    def log_likelihood(self) -> float:
        """The forward log-likelihood of the frames since the last reset."""
        return 0.0 if self._core is None else self._core.log_likelihood
