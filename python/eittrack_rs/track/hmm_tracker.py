"""``track_hmm``: the paper's HMM tracker, and the emissions and estimates that go past it."""

from __future__ import annotations

import numpy as np

from .. import _core
from .._validate import choice, frames, positive_scalar
from ..model.mesh import as_mesh
from ..model.reconstruction import DEFAULT_LAM, model_and_protocol, reconstruction_for
from . import gmm as _gmm
from .hmm import core_transition, first_state_prior
from .likelihood import LikelihoodEmission
from .paper_emission import DEFAULT_FLOOR, paper_log_emission
from .result import TrackResult, contrast_sign

EMISSIONS = ("paper", "likelihood")
ESTIMATES = ("viterbi", "posterior_mean")


def state_model(mesh, state_mesh, step, transition):
    """The state mesh and its validated Rust transition (neighbour rule unless ``step`` or
    an explicit ``transition`` says otherwise)."""
    sm = as_mesh(mesh if state_mesh is None else state_mesh)
    if transition is None:
        # The Rust transition as built: it keeps its closed-form stationary distribution.
        if step is None:
            return sm, _core.Transition.neighbour(sm)
        return sm, _core.Transition.gaussian(sm, float(step), 3.0)
    return sm, core_transition(transition, sm.n_elements)


def log_pi(trans) -> np.ndarray:
    return np.log(trans.stationary())


def track_hmm(
    y,
    mesh,
    *,
    H=None,
    lam: float = DEFAULT_LAM,
    protocol=None,
    floor: float = DEFAULT_FLOOR,
    gmm: bool = True,
    contrast: str = "conductive",
    prior=None,
    emission: str = "paper",
    estimate: str = "viterbi",
    state_mesh=None,
    step: float | None = None,
    transition=None,
    return_posterior: bool = False,
    gmm_components: int = 2,
) -> TrackResult:
    """Track a target with a hidden Markov model whose states are mesh elements.

    The default is the paper's method: states = elements of ``mesh`` (the inverse mesh), the
    neighbour transition ``P = (S + I)(D + I)^-1``, the emission
    ``E_it = ((H y_t)_+)_i p_Z(y_t) / (||(H y_t)_+||_1 pi_i)`` and the Viterbi path.
    Normalised entries of ``(H y_t)_+`` below ``floor`` are raised to it so a path always
    exists; a frame with no positive entry has a uniform emission.

    ``p_Z(y_t)`` (a Gaussian mixture fitted on the frames, ``gmm=True``) is the same for every
    state at time t: it enters ``log_likelihood`` and never changes the path or posterior.
    With fewer than ``5 * gmm_components`` frames it is skipped (``gmm_used=False``).

    Beyond the paper:
    ``emission="likelihood"``: log p(y_t | target in element i) under Gaussian noise, with the
    target's amplitude profiled out and the noise variance estimated from the data
    (:class:`eittrack_rs.likelihood.LikelihoodEmission`); ``estimate="posterior_mean"``: the
    posterior mean of the centroid from the forward-backward marginals; ``state_mesh``: the
    states' own mesh (likelihood emission only); ``step``: a Gaussian motion model of that
    length per frame instead of the neighbour rule; ``contrast="insulating"`` for targets
    less conductive than the background (uses ``(-H y)_+``); ``prior``: the first state's
    distribution, or a state index (the last state of the previous window).
    """
    choice("emission", emission, EMISSIONS)
    choice("estimate", estimate, ESTIMATES)
    sign = contrast_sign(contrast)
    m, prot = model_and_protocol(mesh, protocol)
    yv = frames("y", y, prot.n_meas)
    if emission == "paper":
        if state_mesh is not None:
            raise ValueError(
                "state_mesh: the paper's emission lives on the reconstruction mesh; "
                "use emission='likelihood' for a separate state mesh"
            )
        sm, trans = state_model(m, None, step, transition)
        h = reconstruction_for(m, prot, H, positive_scalar("lam", lam))
        le = paper_log_emission(yv @ h.T, log_pi(trans), positive_scalar("floor", floor), sign)
    else:
        sm, trans = state_model(m, state_mesh, step, transition)
        le = LikelihoodEmission(sm, protocol=prot, contrast=contrast).log_emission(yv)
    p0 = first_state_prior(prior, sm.n_elements)
    with np.errstate(divide="ignore"):
        lp0 = np.log(trans.stationary() if p0 is None else p0)
    smooth = return_posterior or estimate == "posterior_mean"
    post, ll = _core.forward_backward(le, trans, lp0, smooth=smooth)
    path, path_lp = _core.viterbi(le, trans, lp0)
    used = False
    if gmm:
        lz = _gmm.log_evidence(yv, n_components=int(gmm_components))
        if lz is not None:
            used = True
            ll += float(lz.sum())
            path_lp += float(lz.sum())
    if estimate == "viterbi":
        centers = sm.centroids[path]
    else:
        centers = post @ sm.centroids
    return TrackResult(
        path=path,
        centers=centers,
        log_likelihood=float(ll),
        path_log_prob=float(path_lp),
        gmm_used=used,
        posterior=post if return_posterior else None,
    )
