"""The K-target observation model and its likelihood (derivation in docs/multi-target.md).

A frame with targets on the state-mesh elements S = {i_1..i_K} is

    y_t = sum_k a_k c_k(S) + e_t,   a_k >= 0,   e_t ~ N(0, v_t I),

with c_k(S) target k's share of the FEM voltages of all K together (``_core.JointModel``, a
rank-2K Woodbury update: the shares sum exactly to v(S) - v0), K = 0 allowed. The variance
has a noise part and a model-mismatch part that grows with the signal,

    v_t = sigma^2 + rho^2 |s_t|^2 / n,   s_t = sum_k a_k c_k(S),

because the mismatch (state mesh != surface, target != element) is a fraction of each
target's response: a frame with no target has none, one with three has more. sigma^2 is the
frames' mean energy outside the span of every noise-free voltage change (which reciprocity
makes a fixed subspace of the measurements, ``LikelihoodEmission.complement_``); rho^2 the pooled
relative residual of the current fit, both from the data only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _core
from .._validate import positive_scalar
from ..model.forward import ForwardModel
from .likelihood import TARGET_CONTRAST, LikelihoodEmission, noise_variance
from .motion import domain_diameter

#: The mismatch ratio's grid: the G mid-quantiles (g + 1/2) / G of the frames' relative
#: residuals, over which each frame's likelihood is averaged (docs/multi-target.md). Eight
#: resolve a spread of ~30x (0.4-13 % of the response energy) by factors of ~1.6.
MISMATCH_GRID = 8
#: Two targets closer than this (domain radii, :attr:`JointLikelihood.radius`) are one: the
#: states around another track's are closed to it, so that no second track fits the first's
#: model mismatch.
MIN_SEPARATION = 0.25
#: A target's local correction (docs/multi-target.md, "A target's local correction"): the
#: leading ``correction_dim`` directions, off its own, of the states within
#: CORRECTION_RADIUS (domain radii) of its state: its sub-element position and shape.
CORRECTION_RADIUS = 0.15
#: The wider correction where the model mismatch is MISMATCH_TO_NOISE times the noise or
#: more (:meth:`JointLikelihood.correction_radius_for`): it holds more of a target's
#: mismatch, which otherwise a third target beside two close ones fits; where the noise is
#: comparable it leaves a spurious second target beside a lone one room instead
#: (docs/multi-target.md, "Sixth pass": measured, 80-100 dB against 60 dB and below).
WIDE_CORRECTION_RADIUS = 0.2
MISMATCH_TO_NOISE = 100.0
#: The correction's next directions (after its ``correction_dim``), whose coefficients are
#: random effects N(0, tau^2) rather than free (docs/multi-target.md, "The correction's next
#: directions"): tau^2 from the tracks, so that they weigh as much as the data say.
RIDGE_DIM = 2
#: As ``et.track``'s amplitude prior (rust/hmm/amplitude.rs): the least spread relative to
#: a0 (a deconvolved spread of 0 would pin every frame's amplitude at a0), and 1.4826 MAD,
#: a normal sample's standard deviation.
MIN_RELATIVE_SPREAD = 0.05
#: The scan's floor on the part of a direction off the others' span (rust/hmm/one_more.rs).
MIN_RESIDUAL_NORM2 = 1e-6
MAD_TO_SD = 1.482602218505602


class JointLikelihood:
    """The K-target likelihood on ``state_mesh``: the single-element directions (to scan all
    states for one more target) and the joint model (to fit a set exactly)."""

    def __init__(
        self,
        state_mesh,
        *,
        protocol=None,
        contrast="conductive",
        sigma0=1.0,
        correction_dim=3,
        correction_radius=CORRECTION_RADIUS,
    ):
        # What a pickle carries: the model is rebuilt from it (its kernels hold factorised
        # systems and tables that are cheaper to rebuild than to send).
        self._args = (
            state_mesh,
            {
                "protocol": protocol,
                "contrast": contrast,
                "sigma0": sigma0,
                "correction_dim": correction_dim,
                "correction_radius": correction_radius,
            },
        )
        self.emission = LikelihoodEmission(
            state_mesh, protocol=protocol, contrast=contrast, sigma0=sigma0
        )
        self.state_mesh = self.emission.state_mesh
        self.protocol = self.emission.protocol
        self.directions = self.emission.directions_
        m = self.state_mesh.n_elements
        fwd = ForwardModel(self.state_mesh, self.protocol)
        self.joint = _core.JointModel(fwd, np.full(m, float(sigma0)))
        ratio = TARGET_CONTRAST if contrast == "conductive" else 1.0 / TARGET_CONTRAST
        self.target = float(sigma0) * ratio
        self.centroids = self.state_mesh.centroids
        #: (M,) each state's response per unit of its area, |d_i| / area_i: a target's
        #: amplitude in these units (its area times the contrast's) does not depend on where
        #: it is, so one prior holds for every state (as ``et.track``'s, rust/hmm/amplitude.rs).
        self.scales = self.emission.norms_ / self.state_mesh.areas
        # The products in the coordinates of the directions' span (76 of 192 for the paper's
        # protocol): every direction lies in it, so a product with it needs a row's part in it only.
        span = None if self.emission.span_ is None else self.emission.span_[0]
        self.scan = _core.TargetScan(self.directions, self.scales, span)
        self.n_meas = self.protocol.n_meas
        #: (n - r, n) orthonormal basis of the measurements no conductivity change reaches.
        self.noise_basis = self.emission.complement_
        self.n_states = m
        #: The domain's radius, half its largest node distance (1 for the unit disk): the
        #: unit of this module's lengths and of ``track.multi``'s, so that a mesh in metres
        #: tracks as the same mesh in any other unit.
        self.radius = domain_diameter(self.state_mesh) / 2.0
        #: (M, M) states closer than MIN_SEPARATION: two targets there would be one.
        self.near = self.within(MIN_SEPARATION)
        # Each radius's correction tables, shared with :meth:`with_correction_radius`'s copies.
        self._corrections: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._use_correction(positive_scalar("correction_radius", correction_radius))
        #: The state mesh refined once: where in its state element a target is (the
        #: positions reported, ``track.multi.slot_posteriors``).
        self.children = Children.of(self)

    def within(self, radius: float) -> np.ndarray:
        """(M, M) the pairs of states whose centroids are closer than ``radius`` (domain
        radii)."""
        d2 = ((self.centroids[:, None, :] - self.centroids[None, :, :]) ** 2).sum(-1)
        return d2 / self.radius**2 < radius**2

    def _use_correction(self, radius: float) -> None:
        if radius not in self._corrections:
            dim = int(self._args[1]["correction_dim"])
            corr = local_corrections(self.directions, self.within(radius), dim + RIDGE_DIM)
            self._corrections[radius] = (
                np.ascontiguousarray(corr[:, :dim]),
                np.ascontiguousarray(corr[:, dim:]),
            )
        #: The local correction's radius (domain radii).
        self.correction_radius = radius
        #: (M, correction_dim, n) each state's local correction, orthonormal and off its own
        #: direction; (M, RIDGE_DIM, n) its next directions (:meth:`ridge`). Without it a
        #: second state fits what of a target's response its own direction misses, and a
        #: spurious target is counted (docs/multi-target.md).
        self.correction, self.ridge_directions = self._corrections[radius]

    def with_correction_radius(self, radius: float) -> JointLikelihood:
        """This model with its local corrections taken within ``radius`` (domain radii): a
        copy sharing everything else (each radius's tables built once, kept by both)."""
        radius = positive_scalar("correction_radius", radius)
        if radius == self.correction_radius:
            return self
        # Not copy.copy, which goes through the pickle state and would rebuild the model.
        other = object.__new__(type(self))
        other.__dict__.update(self.__dict__)
        mesh, kwargs = self._args
        other._args = (mesh, {**kwargs, "correction_radius": radius})
        other._use_correction(radius)
        return other

    def __getstate__(self):
        return self._args

    def __setstate__(self, args) -> None:
        state_mesh, kwargs = args
        self.__init__(state_mesh, **kwargs)

    def fit(self, y: np.ndarray, states: np.ndarray, amplitudes: np.ndarray | None = None):
        """The joint model of ``states`` (T, K), -1 = no target, fitted to frames ``y``
        (T, n): non-negative amplitudes (NNLS) of the targets' contributions, then each
        target's local correction (least squares, off the contributions' span). Returns
        (signal (T, n), basis (T, K (1 + correction_dim), n)): the fitted voltages and an
        orthonormal basis of everything fitted. ``amplitudes`` (T, K), if given, receives
        the NNLS amplitudes (of the contributions, as ``JointModel`` scales them)."""
        t, k = states.shape
        states = np.ascontiguousarray(states, dtype=np.int64)
        if k == 0 or (states < 0).all():
            width = k * (1 + self.correction.shape[1])
            return np.zeros((t, y.shape[1])), np.zeros((t, width, y.shape[1]))
        c = self.joint.contributions_batch(states, self.target)
        signal, basis, amp = _core.fit_frames(
            np.ascontiguousarray(y, dtype=float), states, c, self.correction
        )
        if amplitudes is not None:
            amplitudes[:] = amp
        return signal, basis

    def noise(self, y: np.ndarray) -> float:
        """sigma^2 = sum_t |P y_t|^2 / (T (n - r)), P the projector on ``noise_basis``: the
        targets, wherever they are, put nothing there, so the estimate has no signal bias
        (the spectrum's lower quantiles, ``likelihood.noise_variance``, are lifted by targets
        that move over the whole domain); relative standard error sqrt(2 / (T (n - r))).
        Without such a complement (a protocol with no redundant measurement) the spectrum's
        estimate is all there is. A ValueError naming ``y`` when it is 0."""
        if len(self.noise_basis) == 0:
            return noise_variance(y)
        sigma2 = float(np.mean((y @ self.noise_basis.T) ** 2))
        if not sigma2 > 0:  # frames of zeros, or of one constant that no target changes
            raise ValueError(
                "y: the frames carry no noise (nothing outside the span of the targets' "
                "responses): no noise variance to use"
            )
        return sigma2

    def greedy_states(self, y: np.ndarray, k: int) -> np.ndarray:
        """(T, k) states of ``k`` targets per frame, added one at a time, each the state that
        explains most of the residual of the joint :meth:`fit` of those before it, at least
        ``MIN_SEPARATION`` from them. Each frame's first k' < k are its greedy choice of k'
        (:func:`first_states`). With k = max_targets they hold every target there is, but
        the spare ones absorb some of the mismatch (``track.multi.decode`` measures it on
        both)."""
        t = y.shape[0]
        states = np.full((t, k), -1, dtype=np.int64)
        signal, basis = np.zeros_like(y), np.zeros((t, 0, y.shape[1]))
        for j in range(k):
            if j:
                signal, basis = self.fit(y, states[:, :j])
            present, _ = self.one_more(y, signal, basis, 1.0, 0.0, float(self.n_meas))
            present[self.blocked(states[:, :j])] = -np.inf
            best = present.argmax(axis=1)
            # None where the others close every state (more targets than the domain holds).
            open_ = np.isfinite(present[np.arange(t), best])
            states[:, j] = np.where(open_, best, -1)
        return states

    def greedy_fit(self, y: np.ndarray, k: int):
        """:meth:`fit` of :meth:`greedy_states`."""
        return self.fit(y, self.greedy_states(y, k))

    def blocked(self, states: np.ndarray) -> np.ndarray:
        """(T, M) the states closer than MIN_SEPARATION to a target of ``states`` (T, K)."""
        out = np.zeros((states.shape[0], self.n_states), dtype=bool)
        for o in states.T:
            live = o >= 0
            out[live] |= self.near[o[live]]
        return out

    def mismatch(self, y: np.ndarray, fit, sigma2: float) -> tuple[float, float]:
        """(rho^2 grid (G,), n_m) from the residual of ``fit`` = (signal (T, n), basis
        (T, p, n)), a :meth:`fit` of frames ``y``.

        The grid is the G mid-quantiles of the frames' excess residual
        (|r_t|^2 - (n - p_t) sigma^2) / |s_t|^2 over the frames with a signal, p_t the
        directions fitted in frame t (the noise they absorb is not mismatch): the mismatch
        fraction depends on where in its state element, and of what shape, each target is,
        which no frame tells, so the likelihood averages over its empirical distribution
        (a frame whose mismatch is large is then explained by a large ratio, not by a
        spurious target fitting it; one median under-states it for half the frames), with
        the spread the ratios' own estimation noise adds taken out (:func:`deconvolved_grid`:
        at low SNR that noise, not the mismatch, made the grid's upper end). n_m,
        the mismatch's effective number of independent channels, is the participation
        ratio (sum lambda)^2 / sum lambda^2 of the residual covariance (each frame scaled by
        its signal) less the noise floor: a target's mismatch is a smooth pattern in a few
        directions, not n independent errors (n_m = n when there is none to measure)."""
        signal, basis = fit
        s2 = np.einsum("ij,ij->i", signal, signal)
        on = np.flatnonzero(s2 > self.n_meas * sigma2)
        if on.size < 2:
            return np.zeros(1), float(self.n_meas)
        r = y[on] - signal[on]
        p = (np.abs(basis[on]).max(axis=2) > 0).sum(axis=1)
        noise = (self.n_meas - p) * sigma2
        excess = np.einsum("ij,ij->i", r, r) - noise
        # |m + e|^2 with e ~ N(0, sigma^2) on the n - p free channels has variance
        # 2 (n - p) sigma^4 + 4 sigma^2 |m|^2.
        error2 = (2.0 * noise * sigma2 + 4.0 * sigma2 * np.maximum(excess, 0.0)) / s2[on] ** 2
        rho2 = np.maximum(deconvolved_grid(excess / s2[on], error2, MISMATCH_GRID), 0.0)
        return rho2, self.mismatch_dof(r, s2[on], sigma2)

    def correction_radius_for(self, fit, sigma2: float, rho2) -> float:
        """The correction's radius for frames whose :meth:`fit` is ``fit`` and whose noise
        and mismatch are ``sigma2`` and ``rho2`` (:meth:`mismatch`): WIDE_CORRECTION_RADIUS
        where the median mismatch variance of the frames with a signal, median(rho^2)
        median(|s_t|^2) / n, is at least MISMATCH_TO_NOISE times sigma^2; else
        CORRECTION_RADIUS (also with fewer than two such frames)."""
        s2 = np.einsum("ij,ij->i", fit[0], fit[0])
        on = s2[s2 > self.n_meas * sigma2]
        if on.size < 2:
            return CORRECTION_RADIUS
        ratio = float(np.median(rho2)) * float(np.median(on)) / (self.n_meas * sigma2)
        return WIDE_CORRECTION_RADIUS if ratio >= MISMATCH_TO_NOISE else CORRECTION_RADIUS

    def mismatch_dof(self, r: np.ndarray, s2: np.ndarray, sigma2: float) -> float:
        """n_m from residuals ``r`` (F, n) of frames with signal energies ``s2`` (F,): the
        participation ratio of the signal-normalised residual covariance less the noise."""
        rb = r / np.sqrt(s2)[:, None]
        noise = sigma2 * float((1.0 / s2).sum())
        lam = np.maximum(np.linalg.eigvalsh(rb.T @ rb) - noise, 0.0)
        if lam.sum() <= 0:
            return float(self.n_meas)
        return float(np.clip(lam.sum() ** 2 / (lam**2).sum(), 1.0, self.n_meas))

    def log_lik(self, resid2, signal2, sigma2: float, rho2, dof: float):
        """The frame's log-likelihood under the scale mixture of the mismatch ratio: the mean
        over the grid ``rho2`` (G,) of the likelihood at each, log (1/G) sum_g L(rho_g^2)
        (docs/multi-target.md; one value is a mixture of one), L(rho^2) = log N(residual;
        0, v I), v = sigma^2 + mu, mu = rho^2 |s|^2 / n, relative to the noise alone's
        normalisation (without (n/2) log(2 pi sigma^2), the same for every hypothesis),
        tempered by the frame's share of independent information
        w = (sigma^2 + mu) / (sigma^2 + mu n / n_m): a composite likelihood that counts the
        mismatch's n channels as the n_m they are worth (1 when there is no mismatch). The
        weight multiplies the part that differs between hypotheses only: weighting
        -(n/2) log v itself would make the comparison depend on the units of y (at v << 1 it
        rewards a low weight, i.e. a missed target, by up to (1 - w) (n/2) |log v|).
        ``_core.mixture_log_lik``, elementwise over ``resid2`` and ``signal2``."""
        r, s = np.broadcast_arrays(np.asarray(resid2, dtype=float), np.asarray(signal2, float))
        out = _core.mixture_log_lik(
            np.ascontiguousarray(r.ravel()),
            np.ascontiguousarray(s.ravel()),
            float(sigma2),
            np.atleast_1d(np.asarray(rho2, dtype=float)),
            self.n_meas,
            float(dof),
        )
        return out.reshape(r.shape)

    def amplitude_variance(self, signal2, sigma2: float, rho2, dof: float):
        """The variance v / w of one more target's amplitude estimate on its unit direction in
        frames whose fitted signal energy is ``signal2``: the Gaussian likelihood's variance v
        at the grid's mean mismatch ratio, over the composite weight w (the tempered
        likelihood's curvature is w / v; the scan's ``Mixture::amplitude_variance``)."""
        return sigma2 + float(np.mean(rho2)) / dof * np.asarray(signal2)

    def amplitude_prior(self, y, states, sigma2: float, rho2, dof: float):
        """The empirical-Bayes prior N(a0, s^2) of a target's amplitude in units of area
        (:attr:`scales`) from the targets of ``states`` (T, K) fitted to ``y`` (jointly): a0
        the median of their amplitudes, s^2 their robust variance (1.4826 MAD) less the part the
        noise explains (the mean of v / (w n_i^2)), at least (MIN_RELATIVE_SPREAD a0)^2: as
        ``et.track``'s (``cells::amplitude_prior``). None without a target."""
        amp = np.zeros(states.shape)
        signal, _ = self.fit(y, states, amp)
        on = states >= 0
        if not on.any():
            return None
        n_i = self.scales[states[on]]
        # The contributions are the states' responses at the dictionary's contrast: the
        # amplitude of contribution c_k = d_i is a |d_i| on the unit direction, a area_i in
        # units of area.
        alpha = amp[on] * self.emission.norms_[states[on]] / n_i
        a0 = float(np.median(alpha))
        if a0 <= 0:
            return None
        sd = MAD_TO_SD * float(np.median(np.abs(alpha - a0)))
        s2 = np.einsum("ij,ij->i", signal, signal)
        var = self.amplitude_variance(np.broadcast_to(s2[:, None], on.shape)[on], sigma2, rho2, dof)
        noise = float(np.mean(var / n_i**2))
        return a0, float(np.sqrt(max(sd**2 - noise, (MIN_RELATIVE_SPREAD * a0) ** 2)))

    def ridge(self, others: np.ndarray, basis: np.ndarray, scale=None) -> np.ndarray:
        """(T, K RIDGE_DIM, n) the next correction directions of the targets ``others``
        (T, K), -1 none, taken off the fit's ``basis`` (T, p, n) and orthonormal (Gram-Schmidt
        in order; zero rows where a target is absent or a direction lies in what came
        before), each frame's rows times ``scale`` (T,) if given."""
        t, k = others.shape
        e = self.ridge_directions[np.maximum(others, 0)] * (others >= 0)[:, :, None, None]
        e = e.reshape(t, k * RIDGE_DIM, self.n_meas)  # no other target (K = 0): no row
        e = e - np.einsum("tjp,tpn->tjn", np.einsum("tjn,tpn->tjp", e, basis), basis)
        for j in range(e.shape[1]):
            e[:, j] -= np.einsum("ti,tin->tn", np.einsum("tin,tn->ti", e[:, :j], e[:, j]), e[:, :j])
            norm = np.sqrt(np.einsum("tn,tn->t", e[:, j], e[:, j]))
            # A direction whose part off what came before is below 1e-6 of its unit norm: none.
            ok = norm > 1e-6
            e[:, j] = np.where(ok[:, None], e[:, j] / np.where(ok, norm, 1.0)[:, None], 0.0)
        return e if scale is None else e * np.asarray(scale)[:, None, None]

    def ridge_variance(self, y, states: np.ndarray, sigma2: float) -> float:
        """tau^2, the variance of a target's coefficients on its correction's next directions
        (:meth:`ridge`), from the targets of ``states`` (T, K) fitted to ``y``: the mean square
        of the frames' projections on them less the noise's sigma^2 (each projection of
        white noise on a unit direction has variance sigma^2), at least 0."""
        _, basis = self.fit(y, states)
        e = self.ridge(states, basis)
        c = np.einsum("tjn,tn->tj", e, y)
        live = np.abs(e).max(axis=2) > 0
        if not live.any():
            return 0.0
        return max(float(np.mean(c[live] ** 2)) - sigma2, 0.0)

    def ridge_rows(self, others, fit, tau2: float, sigma2: float, rho2, dof: float):
        """The others' next correction directions for the scan (``_core.TargetScan.scan``'s
        ``ridge``): each times sqrt(kappa_t), kappa_t = tau^2 / (tau^2 + V_t) the shrinkage of
        a coefficient N(0, tau^2) seen with the frame's variance V_t
        (:meth:`amplitude_variance`). None when tau^2 is 0 (no random effects)."""
        if not tau2 > 0:
            return None
        signal, basis = fit
        v = self.amplitude_variance(np.einsum("tn,tn->t", signal, signal), sigma2, rho2, dof)
        return self.ridge(others, basis, np.sqrt(tau2 / (tau2 + v)))

    def one_more(self, y, signal, basis, sigma2: float, rho2, dof: float, prior=None, ridge=None):
        """(T, M) log-likelihood of each state as one more target beside the fitted others,
        and (T,) that of the others alone (``_core.TargetScan``, rust/hmm/one_more.rs). The
        new target's amplitude is profiled on its direction off the others' span (first
        order in its interaction with them); a state that gains nothing has the others'
        likelihood itself. With an amplitude prior ``prior`` = (a0, s), each state's value
        is less what integrating the target's amplitude over it costs against profiling it
        (docs/multi-target.md, "The cost of a target"): with the others refitted, the
        likelihood in the amplitude b of direction u_i is Gaussian about
        b^ = proj_i / (1 - sq_i) with variance V / (1 - sq_i), sq_i the part of u_i in the
        others' span and V = v / w (:meth:`amplitude_variance`); with n_i its scale,

            1/2 log(1 + s^2 n_i^2 (1 - sq_i) / V)
                + (b^ - a0 n_i)^2 / (2 (V / (1 - sq_i) + s^2 n_i^2)),

        the exact log-ratio of the marginal to the profiled likelihood of a Gaussian
        likelihood in the amplitude. ``ridge`` (T, R, n): the others' random-effect rows
        (:meth:`ridge_rows`)."""
        return self.scan.scan(
            np.ascontiguousarray(y, dtype=float),
            np.ascontiguousarray(signal, dtype=float),
            np.ascontiguousarray(basis, dtype=float),
            float(sigma2),
            np.atleast_1d(np.asarray(rho2, dtype=float)),
            float(dof),
            prior,
            ridge,
        )


def deconvolved_grid(ratio: np.ndarray, error2: np.ndarray, size: int) -> np.ndarray:
    """The ``size`` mid-quantiles (g + 1/2) / size of the frames' mismatch ratios ``ratio``,
    drawn toward their median by the share of their spread that the ratios' estimation
    errors (variances ``error2``) do not explain: k = sqrt(1 - e^2 / d^2), d = 1.4826 MAD of
    the ratios, e^2 the median of ``error2`` (both robust: the frames of least signal have
    the largest errors, which the MAD discounts), so that the grid's spread is the true
    ratios' (a ratio is the true one plus an independent error, and variances add), not the
    noise's. Measured on the scenario (reps 0-2, both measurements of ``decode``): k = 1 at
    100 dB, 0.59-0.95 at 40 dB, 0-0.62 at 20 dB, where the raw grid's upper end was noise
    that flattened the likelihood of the frames it was averaged over (docs/multi-target.md,
    "Likelihood, noise and mismatch": "The grid and its estimation noise")."""
    q = np.quantile(ratio, (np.arange(size) + 0.5) / size)
    mid = float(np.median(ratio))
    d2 = (MAD_TO_SD * float(np.median(np.abs(ratio - mid)))) ** 2
    k = np.sqrt(max(1.0 - float(np.median(error2)) / d2, 0.0)) if d2 > 0 else 0.0
    return mid + k * (q - mid)


def first_states(states: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``states`` (T, K) with all but the first ``counts[t]`` of each frame's set absent."""
    return np.where(np.arange(states.shape[1])[None, :] < counts[:, None], states, -1)


def local_corrections(directions: np.ndarray, near: np.ndarray, dim: int) -> np.ndarray:
    """(M, dim, n): per state i, the leading ``dim`` right singular vectors of the unit
    directions of the states ``near[i]``, each first taken off direction i (a target off
    the state's centroid, or of another shape, responds in their span)."""
    m, n = directions.shape
    out = np.zeros((m, dim, n))
    for i in range(m if dim else 0):
        u = directions[i]
        nb = directions[near[i]]
        nb = nb - np.outer(nb @ u, u)
        _, sv, vt = np.linalg.svd(nb, full_matrices=False)
        keep = min(dim, int((sv > 1e-9 * max(sv[0], 1e-300)).sum()))
        out[i, :keep] = vt[:keep]
    return out


@dataclass
class Children:
    """The state mesh refined once, whose children come in fours, consecutive per state
    (``Mesh.refined``): where in its state element a target is. ``directions`` (M, 4, n)
    are the children's unit single-element responses, ``log_share`` (M, 4) their prior
    share of their state, log(area_f / area_i), and ``centroids`` (M, 4, 2)."""

    directions: np.ndarray
    log_share: np.ndarray
    centroids: np.ndarray

    @classmethod
    def of(cls, model: JointLikelihood) -> Children:
        fine = model.state_mesh.refined(1)
        em = LikelihoodEmission(
            fine,
            protocol=model.protocol,
            contrast=model.emission.contrast,
            sigma0=model.emission.sigma0,
        )
        m, n = model.n_states, model.n_meas
        areas = fine.areas.reshape(m, 4)
        return cls(
            em.directions_.reshape(m, 4, n),
            np.log(areas / areas.sum(axis=1, keepdims=True)),
            fine.centroids.reshape(m, 4, 2),
        )

    def shares(
        self, model, y, signal, basis, frames, states, sigma2: float, rho2, dof: float, ridge=None
    ):
        """(P, 4) the posterior shares of state ``states[p]``'s children in frame
        ``frames[p]`` (indices into ``y``, ``signal``, ``basis``: frames and the others'
        :meth:`JointLikelihood.fit`), given that one more target is in that state: each
        child's prior share times its likelihood as that target, scored as the scan scores
        a state (amplitude profiled off the others' span, and with the others' random-effect
        rows ``ridge`` (frames, R, n), :meth:`JointLikelihood.ridge_rows`, if given: their
        share of the residual and of each projection, rust/hmm/one_more.rs; what a target
        costs is the same for the four)."""
        n = y.shape[1]
        proj = np.empty((len(states), 4))
        qu2 = np.empty((len(states), 4))
        res = y - signal
        r2 = np.einsum("tn,tn->t", res, res)
        if ridge is not None:
            r2 = r2 - (np.einsum("trn,tn->tr", ridge, res) ** 2).sum(axis=1)
            basis = np.concatenate([basis, ridge], axis=1)
        # Frame by frame: where the posterior is broad (20 dB) a frame has hundreds of
        # states, and gathering each pair's basis (P, width, n) took gigabytes.
        order = np.argsort(frames, kind="stable")
        cuts = np.flatnonzero(np.diff(frames[order])) + 1
        for part in np.split(order, cuts) if len(order) else ():
            f = frames[part[0]]
            r = res[f]
            q = basis[f]  # (width, n); rows of zeros where the frame fits fewer
            u = self.directions[states[part]].reshape(-1, n)  # (4 p, n)
            ur, uq = u @ r, u @ q.T
            proj[part] = (ur - uq @ (q @ r)).reshape(-1, 4)
            qu2[part] = (uq**2).sum(axis=1).reshape(-1, 4)
        r2 = r2[frames, None]
        s2 = np.einsum("tn,tn->t", signal, signal)[frames, None]
        denom = np.maximum(1.0 - qu2, MIN_RESIDUAL_NORM2)
        gain = np.minimum(np.maximum(proj, 0.0) ** 2 / denom, r2)
        lw = model.log_lik(r2 - gain, s2 + gain, sigma2, rho2, dof) + self.log_share[states]
        w = np.exp(lw - lw.max(axis=1, keepdims=True))
        return w / w.sum(axis=1, keepdims=True)
