"""A likelihood emission for the HMM (beyond the paper; derivation in docs/likelihood.md).

For a target in state element i, the predicted difference voltages are a * d_i, with d_i the
forward model's response to a single-element target there (``ForwardModel.dictionary`` on
the state mesh, minus the empty-surface voltages) and a >= 0 an unknown amplitude that
absorbs the target's size and contrast. With y_t = a d_i + e, e ~ N(0, v I):

    log p(y_t | i, a) = -|y_t - a d_i|^2 / (2 v) - (n / 2) log(2 pi v).

Maximising over a >= 0 (a = (u_i . y_t)_+ / |d_i|, u_i = d_i / |d_i|) leaves

    log p(y_t | i) = ((u_i . y_t)_+)^2 / (2 v) + [-|y_t|^2 / (2 v) - (n / 2) log(2 pi v)],

whose bracket is the same for every state: only the first term is kept. The variance
v = sigma^2 + tau^2 has two parts, both estimated from the frames themselves:

- measurement noise sigma^2: isotropic and independent across frames, it sets the floor
  of the frames' covariance spectrum. Its eigenvalues follow the Marchenko-Pastur law, so
  sigma^2 = (a low quantile of the sample eigenvalues) / (the same quantile of the MP law);
  the signal occupies only the leading eigenvalues and leaves that quantile alone.
- model mismatch tau^2: the part of the best-fit residual that the noise does not explain
  (the state mesh is not the true surface; the target is not exactly an element). At high
  SNR it dominates; without it the emission would be overconfident.

``errors="relative"`` takes the errors of channel k in proportion to the model's empty-
surface voltage |v0_k| instead (what ``et.calibrate``'s per-channel relative model error
gives): the frames and the dictionary are both divided by |v0_k| / rms(v0) first, and the
model above holds for the weighted channels.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import integrate, optimize

from .. import _core
from .._blas import single_threaded
from .._validate import choice, frames
from ..model.forward import ForwardModel
from ..model.mesh import as_mesh
from ..model.protocol import as_protocol

#: Target conductivity relative to the background used for the dictionary's shapes.
TARGET_CONTRAST = 1000.0
#: The eigenvalue quantile that estimates the noise floor.
NOISE_QUANTILE = 0.25


@functools.lru_cache(maxsize=256)
def marchenko_pastur_quantile(q: float, gamma: float) -> float:
    """The q-quantile of the Marchenko-Pastur law with ratio gamma = n / T <= 1, unit variance
    (kept per (q, gamma): a millisecond of quadrature, the same for every sequence of a
    length)."""
    lo, hi = (1 - np.sqrt(gamma)) ** 2, (1 + np.sqrt(gamma)) ** 2

    def density(x):
        return np.sqrt(max((hi - x) * (x - lo), 0.0)) / (2 * np.pi * gamma * x)

    def cdf(x):
        return integrate.quad(density, lo, x, limit=200)[0]

    return float(optimize.brentq(lambda x: cdf(x) - q, lo, hi, xtol=1e-12))


def noise_variance(y: np.ndarray, quantile: float = NOISE_QUANTILE) -> float:
    """The per-channel measurement-noise variance from the frames' covariance spectrum."""
    with single_threaded():
        return _noise_variance(y, quantile)


def _noise_variance(y: np.ndarray, quantile: float) -> float:
    t, n = y.shape
    yc = y - y.mean(axis=0)
    if t - 1 < n:
        # Fewer frames than channels: the spectrum has only t - 1 non-zero eigenvalues;
        # the law is the same with the roles of n and T swapped.
        ev = np.linalg.svd(yc, compute_uv=False) ** 2 / n
        gamma = (t - 1) / n
    else:
        ev = np.linalg.eigvalsh(yc.T @ yc / (t - 1))
        gamma = n / (t - 1)
    ev = np.sort(ev)[::-1][: min(t - 1, n)]
    if gamma >= 1.0:
        gamma = 1.0 - 1e-9
    if len(ev) < 4:
        return float(np.mean(yc**2))
    return float(np.quantile(ev, quantile) / marchenko_pastur_quantile(quantile, gamma))


def row_space(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases ((r, n), (n - r, n)) of the span of the single-element responses
    ``directions`` (M, n), r their numerical rank, and of its complement. Every noise-free
    voltage change lies in that span, whatever the conductivity: the measurements are linear
    in the (symmetric, reciprocal) transfer matrix between the electrodes, which has fewer
    degrees of freedom than a redundant protocol has measurements (16 electrodes, opposite
    drive, adjacent measurements: r = 76 of n = 192). The elements' responses reach all of
    it."""
    m, n = directions.shape
    # All n right singular vectors; the (M, M) left ones only when there are fewer rows.
    _, sv, vt = np.linalg.svd(directions, full_matrices=m < n)
    r = int((sv > sv[0] * max(directions.shape) * np.finfo(float).eps).sum())
    return np.ascontiguousarray(vt[:r]), np.ascontiguousarray(vt[r:])


class LikelihoodEmission:
    """Log-emissions log p(y_t | target in state i) over the elements of ``state_mesh``.

    The dictionary is built once (``ForwardModel.dictionary`` at the background ``sigma0``
    and a target ``TARGET_CONTRAST`` times more, or less for ``contrast="insulating"``,
    conductive). ``noise_var_`` and ``mismatch_var_`` are set by :meth:`log_emission` (or
    fixed by passing ``noise_var`` / ``mismatch_var``; they are then in the units of the
    weighted channels, :meth:`weigh`). ``errors``: "absolute" (the same error variance on
    every channel) or "relative" (in proportion to the channel's |v0|, module docstring).
    """

    def __init__(
        self,
        state_mesh,
        *,
        protocol=None,
        contrast: str = "conductive",
        sigma0: float = 1.0,
        noise_var: float | None = None,
        mismatch_var: float | None = None,
        errors: str = "absolute",
    ):
        self.state_mesh = as_mesh(state_mesh)
        self.protocol = as_protocol(protocol, self.state_mesh.n_electrodes)
        self.contrast = choice("contrast", contrast, ("conductive", "insulating"))
        self.errors = choice("errors", errors, ERRORS)
        self.sigma0 = float(sigma0)
        self.noise_var = noise_var
        self.mismatch_var = mismatch_var
        fwd = ForwardModel(self.state_mesh, self.protocol)
        ratio = TARGET_CONTRAST if contrast == "conductive" else 1.0 / TARGET_CONTRAST
        v0 = fwd.solve(self.sigma0)
        self.weights_ = None if errors == "absolute" else relative_weights(v0)
        self.set_dictionary(self.weigh(fwd.dictionary(self.sigma0, self.sigma0 * ratio) - v0))

    def set_dictionary(self, d: np.ndarray) -> None:
        """The states' responses ``d`` (M, n_meas), in the weighted channels, as the
        dictionary: their norms, unit directions and span (another target shape than the
        single element, or other channels, replace it here)."""
        norms = np.linalg.norm(d, axis=1)
        if (norms == 0).any():
            raise ValueError("state_mesh: an element has no effect on any measurement")
        self.norms_ = norms
        self.directions_ = np.ascontiguousarray(d / norms[:, None])
        # The projections on the dictionary through its span (``_core.cell_emission``),
        # when the protocol's redundancy makes that smaller than the channels. One BLAS
        # thread: the basis must not depend on how many a process has (a Dask worker has
        # one), or the emissions would differ in their last bits between processes.
        with single_threaded():
            span, self.complement_ = row_space(self.directions_)
            reduced = np.ascontiguousarray(self.directions_ @ span.T)
        self.span_ = None if len(span) == len(self.directions_[0]) else (span, reduced)

    def project(self, y: np.ndarray) -> np.ndarray:
        """(..., M): the projections u_i . y of frames ``y`` (..., n_meas), in the weighted
        channels, on the unit directions, through their span when it is smaller."""
        if self.span_ is None:
            return y @ self.directions_.T
        basis, reduced = self.span_
        return (y @ basis.T) @ reduced.T

    def weigh(self, y: np.ndarray) -> np.ndarray:
        """Frames (..., n_meas) in the weighted channels the emission models: ``y`` itself
        for ``errors="absolute"``, else ``y`` times :func:`relative_weights` (C-contiguous)."""
        return y if self.weights_ is None else np.ascontiguousarray(y * self.weights_)

    def emission(
        self, y: np.ndarray, noise: float | None = None
    ) -> tuple[np.ndarray, float, float]:
        """(log-emissions (T, M), noise, mismatch) for frames ``y`` (T, n_meas), C-contiguous:
        the noise fixed at construction, else ``noise`` (the same weighted frames' estimate,
        made once for several state meshes), else from the spectrum; the rest in Rust (one matrix
        product, through the dictionary's span)."""
        y = self.weigh(y)
        if self.noise_var is not None:
            noise = self.noise_var
        elif noise is None:
            noise = noise_variance(y)
        le, mismatch = _core.profiled_emission(
            y, self.directions_, float(noise), self.mismatch_var, self.span_
        )
        return le, float(noise), float(mismatch)

    def variances(self, y: np.ndarray) -> tuple[float, float]:
        """(noise, mismatch) per-channel variances for frames ``y`` (T, n_meas)."""
        _, noise, mismatch = self.emission(frames("y", y, self.protocol.n_meas))
        return noise, mismatch

    def log_emission(self, y) -> np.ndarray:
        """(T, M) log-emissions, up to a per-frame constant; sets ``noise_var_`` and
        ``mismatch_var_``."""
        le, self.noise_var_, self.mismatch_var_ = self.emission(
            frames("y", y, self.protocol.n_meas)
        )
        return le

    def log_emission_batch(self, y: np.ndarray) -> np.ndarray:
        """(B, T, M) for B sequences (B, T, n_meas), each with its own variances."""
        return np.stack([self.emission(np.ascontiguousarray(seq))[0] for seq in y])


#: The error models of :class:`LikelihoodEmission` (``errors``).
ERRORS = ("absolute", "relative")


def relative_weights(v0: np.ndarray) -> np.ndarray:
    """Channel weights rms(v0) / |v0_k| (n_meas,): errors in proportion to |v0_k| become
    equal on every weighted channel, and the weighted frames keep the scale of the raw ones."""
    a = np.abs(np.asarray(v0, dtype=np.float64))
    if not (a > 0).all():
        raise ValueError(
            f'errors="relative": the model\'s empty-surface voltage is zero on channel '
            f"{int(np.flatnonzero(a <= 0)[0])}, so no error can be relative to it"
        )
    return np.sqrt(np.mean(a**2)) / a


#: Candidate motion-model steps (per-axis std of a frame's displacement, disk radius = 1).
DEFAULT_STEPS = (0.03, 0.05, 0.08, 0.12, 0.18, 0.27)


def estimate_step(
    y,
    state_mesh,
    *,
    candidates=DEFAULT_STEPS,
    protocol=None,
    contrast: str = "conductive",
    emission: LikelihoodEmission | None = None,
) -> tuple[float, dict]:
    """The motion-model step (``transition_matrix(state_mesh, step=s)``) that maximises the
    forward-algorithm likelihood of the frames ``y`` (T, n_meas) or (B, T, n_meas) under the
    likelihood emission. Returns (best step, {step: log-likelihood}). Uses only the data."""
    sm = as_mesh(state_mesh)
    lik = emission or LikelihoodEmission(sm, protocol=protocol, contrast=contrast)
    arr = np.asarray(y, dtype=np.float64)
    seqs = arr[None] if arr.ndim == 2 else arr
    les = np.stack([lik.log_emission(seq) for seq in seqs])
    steps = [float(s) for s in candidates]
    # One neighbour search for every candidate: the geometry within the largest cutoff.
    kernel = _core.GaussianKernel(sm, 3.0 * max(steps))
    scores = {}
    for s in steps:
        t = kernel.transition(s, 3.0)
        lp = np.log(t.stationary())
        scores[s] = float(_core.log_likelihood_batch(les, t, lp).sum())
    return max(scores, key=scores.get), scores
