"""Several targets online, one frame at a time, with a fixed lag (docs/multi-target.md).

Each track slot keeps the forward message of its (M + 1)-state birth/death HMM. A new frame
updates the slots in turn, each with the joint likelihood given the others' current most
probable states (the sweep of :func:`track_multi.decode`, one frame deep); the estimate of
frame t - lag is each slot's Viterbi path over the window t - lag .. t, started from the
filtered message before the window.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .. import _core
from .._blas import single_threaded
from .._validate import choice, frames
from .hmm import _to_scipy
from .multi import (
    BIRTH,
    CUTOFF,
    DEATH,
    INITIAL_STEP,
    birth_death_transition,
    check_max_targets,
    multi_state_mesh,
    slot_emissions,
    track_multi,
    viterbi_blocks,
)
from .multi_labels import relabel
from .multi_model import JointLikelihood


class OnlineMultiTracker:
    """``update(y_t)`` returns None for the first ``lag`` frames, then
    ``(frame, centers (k, 2), labels (k,))`` for frame t - lag. The variances and the step are
    fixed online: give ``noise_var``, ``mismatch_ratio``, ``mismatch_dof``,
    ``amplitude_prior``, ``ridge_variance`` (and ``step``: by default ``INITIAL_STEP``
    domain radii, ``JointLikelihood.radius``; ``correction_radius``, of the local
    correction, by default the model's), or call :meth:`calibrate` on
    recorded frames (it runs :func:`track_multi` on them). Each estimate's states are handed
    to the identities of the last one in the order the prior likes best (:func:`relabel`'s
    step for one pair of frames), so a crossing or a hand-over between slots keeps each
    target's identity; a stretch of presence is one identity. :meth:`flush` gives the last
    ``lag`` frames' estimates at the end of the input."""

    def __init__(
        self,
        mesh,
        *,
        max_targets=3,
        lag: int = 5,
        protocol=None,
        contrast: str = "conductive",
        state_mesh="auto",
        step: float | None = None,
        birth: float = BIRTH,
        death: float = DEATH,
        noise_var: float | None = None,
        mismatch_ratio=0.0,
        mismatch_dof: float | None = None,
        amplitude_prior: tuple | None = None,
        ridge_variance: float = 0.0,
        correction_radius: float | None = None,
        model: JointLikelihood | None = None,
    ):
        self.max_targets = check_max_targets(max_targets)
        if isinstance(lag, bool) or not isinstance(lag, (int, np.integer)) or lag < 0:
            raise ValueError(f"lag: expected a non-negative integer, got {lag!r}")
        self.lag = int(lag)
        choice("contrast", contrast, ("conductive", "insulating"))
        if model is None:
            sm = multi_state_mesh(mesh, state_mesh)
            model = JointLikelihood(sm, protocol=protocol, contrast=contrast)
        if correction_radius is not None:
            model = model.with_correction_radius(correction_radius)
        self.model = model
        self.birth, self.death = birth, death
        self.noise_var = noise_var
        #: rho^2: one value or the grid of ``MultiTrackResult.mismatch_ratio``.
        self.mismatch_ratio = np.atleast_1d(np.asarray(mismatch_ratio, dtype=float))
        self.mismatch_dof = float(mismatch_dof or model.n_meas)
        #: (a0, s) of a target's amplitude (``MultiTrackResult.amplitude_prior``); None: a
        #: target costs the BIC penalty.
        self.amplitude_prior = checked_amplitude_prior(amplitude_prior)
        tau2 = float(ridge_variance)
        if not (np.isfinite(tau2) and tau2 >= 0):
            raise ValueError(
                f"ridge_variance: expected a finite value >= 0, got {ridge_variance!r}"
            )
        #: tau^2 of a target's next correction directions (``MultiTrackResult.ridge_variance``).
        self.ridge_variance = tau2
        self.set_step(INITIAL_STEP * model.radius if step is None else step)
        self.reset()

    def __getstate__(self):
        # The step's chain is rebuilt on unpickling (its blocked Viterbi does not pickle).
        state = self.__dict__.copy()
        for name in ("_trans", "_log_prior", "_blocked", "_p"):
            del state[name]
        return state

    def __setstate__(self, state) -> None:
        self.__dict__.update(state)
        self.set_step(self.step)

    def set_step(self, step: float) -> None:
        s = float(step)
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"step: expected a positive number, got {step!r}")
        self.step = s
        trans, self._log_prior = birth_death_transition(
            _core.Transition.gaussian(self.model.state_mesh, s, CUTOFF), self.birth, self.death
        )
        self._trans = trans
        self._blocked = viterbi_blocks(trans, self.model.centroids, self.model.radius)
        # Dense (to, from) for relabel's look-ups of a few pairs per frame, where scipy's
        # sparse indexing costs more than the rest of a frame's relabelling.
        self._p = _to_scipy(trans).toarray()

    def calibrate(self, y) -> None:
        """Noise, mismatch, the local correction's radius and the step from recorded frames
        (``track_multi`` on them)."""
        r = track_multi(y, None, max_targets=self.max_targets, model=self.model)
        self.model = self.model.with_correction_radius(r.correction_radius)
        self.noise_var, self.mismatch_ratio = r.noise_var, r.mismatch_ratio
        self.mismatch_dof = r.mismatch_dof
        self.amplitude_prior = r.amplitude_prior
        self.ridge_variance = r.ridge_variance
        self.set_step(r.step)

    def reset(self) -> None:
        k = self.max_targets
        self._t = 0
        self._alpha = [None] * k  # filtered log-messages (M + 1,)
        self._state = np.full(k, -1, dtype=np.int64)
        self._window = deque()  # per frame: (predicted messages, emissions (K, M + 1))
        self._last = np.full(k, -1, dtype=np.int64)
        self._ident = np.full(k, -1, dtype=np.int64)
        self._next = 0

    def _predict(self, alpha):
        return self._log_prior if alpha is None else self._trans.predict_log(alpha)

    def update(self, y_t):
        """Adds one frame; returns the fixed-lag estimate of frame t - lag (None before)."""
        with single_threaded():  # small fits: BLAS's thread team would only spin
            return self._update(y_t)

    def _update(self, y_t):
        if self.noise_var is None:
            raise ValueError("noise_var: unknown; pass it or call calibrate(y) first")
        m = self.model
        y = frames("y_t", np.atleast_2d(y_t), m.n_meas)
        if y.shape[0] != 1:
            raise ValueError(f"y_t: expected one frame, got {y.shape[0]}")
        # The predicted messages are kept for the window's Viterbi, which starts from them
        # lag frames later.
        priors = [self._predict(a) for a in self._alpha]
        emis = np.empty((self.max_targets, m.n_states + 1))
        # A slot's emission depends on the set of the others' states alone (as offline,
        # ``SlotEmissions``): slots that see the same set, as the absent ones do while
        # fewer than max_targets - 1 targets are present, share one fit and scan.
        seen: dict = {}
        for j in range(self.max_targets):
            others = np.sort(np.delete(self._state, j))
            key = others.tobytes()
            if key not in seen:
                seen[key] = slot_emissions(
                    m,
                    y,
                    others[None, :],
                    self.noise_var,
                    self.mismatch_ratio,
                    self.mismatch_dof,
                    self.amplitude_prior,
                    self.ridge_variance,
                )[0]
            emis[j] = seen[key]
            alpha = priors[j] + emis[j]
            alpha -= alpha.max()
            self._alpha[j] = alpha
            self._state[j] = int(alpha.argmax()) - 1
        self._window.append((priors, emis))
        self._t += 1
        if len(self._window) <= self.lag:
            return None
        return self._oldest()

    def flush(self) -> list:
        """The estimates of the frames still in the window (the last ``lag``), oldest first,
        each as :meth:`update` would give it with the frames that follow it (fewer than
        ``lag``: the end of the input); the window is then empty. More frames may follow, as
        after a pause: their estimates start from the filtered messages."""
        with single_threaded():
            return [self._oldest() for _ in range(len(self._window))]

    def _oldest(self):
        """The estimate of the window's first frame: each slot's Viterbi path over the
        window, from that frame's predicted message; the frame leaves the window."""
        start, _ = self._window[0]
        le = np.stack([w[1] for w in self._window], axis=1)  # (K, window, M + 1)
        out = np.empty(self.max_targets, dtype=np.int64)
        for j in range(self.max_targets):
            prior = np.where(np.isfinite(start[j]), start[j], -1e300)
            path, _ = self._blocked.viterbi(le[j], prior)
            out[j] = path[0] - 1
        self._window.popleft()
        return self._emit(self._t - 1 - len(self._window), out)

    def _emit(self, frame: int, states: np.ndarray):
        if frame > 0:
            states = relabel(np.stack([self._last, states], axis=1), self._p)[:, 1]
        for j, s in enumerate(states):
            if s >= 0 and self._last[j] < 0:
                self._ident[j] = self._next
                self._next += 1
        self._last = states
        on = states >= 0
        return frame, self.model.centroids[states[on]], self._ident[on].copy()


def checked_amplitude_prior(prior):
    """``prior`` = (a0, s), both positive and finite, as floats; or None."""
    if prior is None:
        return None
    try:
        a0, s = (float(v) for v in prior)
    except (TypeError, ValueError):
        raise ValueError(f"amplitude_prior: expected (a0, s) or None, got {prior!r}") from None
    if not (np.isfinite(a0) and np.isfinite(s) and a0 > 0 and s > 0):
        raise ValueError(f"amplitude_prior: expected positive finite (a0, s), got {prior!r}")
    return a0, s
