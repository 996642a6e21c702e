"""How each method locates the target on one SNR's frames: the paper's methods fused with the
simulation, the others on stored frames."""

from __future__ import annotations

import numpy as np

from .. import _core
from .config import LIKELIHOOD_METHODS, Config, default_params
from .setup import Setup


class Frames:
    """One SNR's frames and the reconstructions H y shared by the methods that use them."""

    def __init__(self, y: np.ndarray, setup: Setup):
        self.y, self.setup, self._x = y, setup, {}

    def recon(self, lam: float) -> np.ndarray:
        if lam not in self._x:
            r, t, n = self.y.shape
            self._x[lam] = _core.reconstruct_frames(self.setup.h(lam), self.y.reshape(-1, n))
        return self._x[lam]


def locate(method: str, frames: Frames, setup: Setup, params: dict) -> np.ndarray:
    """Estimated centres (R, T, 2) for one SNR's frames."""
    r, t, n = frames.y.shape
    cent = setup.inverse_mesh.centroids
    if method == "jac":
        return cent[np.argmax(frames.recon(params["lam"]), axis=1)].reshape(r, t, 2)
    if method == "kf":
        kf = setup.kalman(params["q"], params["r"], frames.y.shape[1])
        return cent[kf.filter_argmax(frames.y, 1.0)]
    if method == "hmm":
        le = _core.paper_log_emission(
            frames.recon(params["lam"]), setup.log_pi, params["floor"], 1.0
        )
        paths, _ = _core.viterbi_batch(le.reshape(r, t, -1), setup.transition, setup.log_pi)
        return cent[paths]
    if method == "hmm-likelihood":
        # Exactly et.track with its defaults on the inverse mesh: the automatic state mesh,
        # and each sequence's step, noise and mismatch from its own frames.
        tracker = setup.auto_tracker()
        return np.stack([res.centers for res in tracker.track_many(frames.y)])
    sm = setup.state_mesh(params["cfg"])
    trans = _core.Transition.gaussian(sm, params["step"], 3.0)
    log_prior = np.log(trans.stationary())
    le = setup.likelihood(params["cfg"]).log_emission_batch(frames.y)
    paths, _ = _core.viterbi_batch(le, trans, log_prior)
    return sm.centroids[paths]


def locate_paper(
    todo: dict, setup: Setup, paths: np.ndarray, snr: float, seeds: np.ndarray
) -> tuple[dict, dict]:
    """Estimated centres (R, T, 2) of the paper's methods in ``todo`` (method -> params) on
    the frames ``simulate_frames`` would give, in one fused pass that never stores them
    (``_core.track_simulated``; the same estimates as :func:`locate`). Also returns the
    pass's thread-seconds per part (noise, jac, kf, hmm)."""
    kw = {}
    if "jac" in todo:
        kw["h_jac"] = setup.h(todo["jac"]["lam"])
    if "kf" in todo:
        kw["kalman"] = setup.kalman(todo["kf"]["q"], todo["kf"]["r"], paths.shape[1])
    if "hmm" in todo:
        p = todo["hmm"]
        kw.update(
            h_hmm=setup.h(p["lam"]),
            transition=setup.transition,
            log_pi=setup.log_pi,
            floor=p["floor"],
        )
    out = _core.track_simulated(setup.dictionary, setup.v0, paths, float(snr), seeds, **kw)
    cent = setup.inverse_mesh.centroids
    return {m: cent[out[m]] for m in todo}, out["seconds"]


def mean_errors(paths: np.ndarray, centers: np.ndarray, setup: Setup) -> np.ndarray:
    """Per repetition, the mean distance between true and estimated centres (R,)."""
    truth = setup.forward_mesh.centroids[paths]
    return np.linalg.norm(truth - centers, axis=-1).mean(axis=1)


def method_params(method: str, cfg: Config, setup: Setup, snr: float) -> dict:
    """The parameters a method uses at an SNR when nothing is tuned."""
    if method == "hmm-likelihood":
        return {"cfg": cfg}  # et.track's defaults: nothing of the paper's parameters
    p = default_params(cfg)
    if method in LIKELIHOOD_METHODS:
        p.update(cfg=cfg, step=setup.step(cfg, snr))
    return p
