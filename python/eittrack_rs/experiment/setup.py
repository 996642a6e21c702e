"""Everything a run needs that does not depend on the data: meshes, models and matrices."""

from __future__ import annotations

import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .. import _core
from ..model.forward import ForwardModel
from ..model.mesh import disk_mesh
from ..model.protocol import Protocol
from ..model.reconstruction import jac_matrix
from ..track.auto import AutoTracker
from ..track.likelihood import LikelihoodEmission, estimate_step
from .config import Config
from .simulation import neighbour_table, noise_seeds, simulate_frames, simulate_paths


@dataclass
class Setup:
    """The meshes and every matrix that does not depend on the data."""

    forward_mesh: object
    inverse_mesh: object
    dictionary: np.ndarray
    v0: np.ndarray
    jacobian: np.ndarray
    table: np.ndarray
    degree: np.ndarray
    transition: object
    log_pi: np.ndarray
    a_matrix: np.ndarray
    timings: dict = field(default_factory=dict)
    _h: dict = field(default_factory=dict)
    _kf: dict = field(default_factory=dict)
    _lik: object = None
    _state_mesh: object = None
    _steps: dict = field(default_factory=dict)
    _auto: object = None

    def h(self, lam: float) -> np.ndarray:
        if lam not in self._h:
            self._h[lam] = jac_matrix(self.jacobian, lam)
        return self._h[lam]

    def kalman(self, q: float, r: float, frames: int):
        """The filter's gains, computed for at most ``frames`` frames (all a sequence uses)."""
        key = (q, r, frames)
        if key not in self._kf:
            self._kf[key] = _core.KalmanFilter(self.a_matrix, self.jacobian, q, r, max_steps=frames)
        return self._kf[key]

    def state_mesh(self, cfg: Config):
        """``hmm-likelihood-viterbi``'s state mesh: finer than the inverse mesh and, with its
        own mesh seed, never the forward mesh."""
        if self._state_mesh is None:
            self._state_mesh = disk_mesh(cfg.n_electrodes, h0=cfg.state_h0, seed=cfg.mesh_seed + 1)
        return self._state_mesh

    def auto_tracker(self):
        """``et.track``'s model on the inverse mesh (the automatic state mesh and its
        dictionary), built once: the ``hmm-likelihood`` method."""
        if self._auto is None:
            self._auto = AutoTracker.build(self.inverse_mesh)
        return self._auto

    def likelihood(self, cfg: Config):
        if self._lik is None:
            self._lik = LikelihoodEmission(self.state_mesh(cfg))
        return self._lik

    def step(self, cfg: Config, snr: float) -> float:
        """The motion model's step at this SNR, by maximum likelihood on tuning-seed data
        (no true positions involved)."""
        if snr not in self._steps:
            paths = simulate_paths(self, cfg, cfg.tune_seed, cfg.step_reps)
            k = list(cfg.snrs).index(snr)
            y = simulate_frames(self, paths, snr, noise_seeds(cfg.tune_seed, cfg.step_reps, k))
            self._steps[snr] = estimate_step(
                y, self.state_mesh(cfg), emission=self.likelihood(cfg)
            )[0]
        return self._steps[snr]


def build_setup(cfg: Config) -> Setup:
    """Meshes, models and matrices. The Kalman gains of the paper-literal (q, r) need only
    the inverse mesh: they are computed on a second thread (in Rust, without the GIL) while
    pyEIT meshes the forward mesh, when the package may use more than one thread
    (``et.set_num_threads``)."""
    t0 = time.perf_counter()
    protocol = Protocol.opposite_adjacent(cfg.n_electrodes)
    inv_mesh = disk_mesh(cfg.n_electrodes, h0=cfg.inverse_h0, seed=cfg.mesh_seed)
    jac = ForwardModel(inv_mesh, protocol).jacobian(cfg.background)
    trans = _core.Transition.neighbour(inv_mesh)
    a_matrix = _core.neighbour_state_matrix(trans)
    t1 = time.perf_counter()
    kalman, timings = {}, {"inverse mesh and Jacobian": t1 - t0}
    with ThreadPoolExecutor(max_workers=1) if _core.get_num_threads() > 1 else _Inline() as pool:
        gains = None
        if "kf" in cfg.methods:
            gains = pool.submit(_timed, _core.KalmanFilter, a_matrix, jac, cfg.q, cfg.r, cfg.frames)
        fwd_mesh = disk_mesh(cfg.n_electrodes, h0=cfg.forward_h0, seed=cfg.mesh_seed)
        fwd = ForwardModel(fwd_mesh, protocol)
        dictionary = fwd.dictionary(cfg.background, cfg.target)
        v0 = fwd.solve(cfg.background)
        t2 = time.perf_counter()
        timings["forward mesh and dictionary"] = t2 - t1
        if gains is not None:
            kf, seconds = gains.result()
            kalman[(cfg.q, cfg.r, cfg.frames)] = kf
            timings["kalman gains (alongside the forward mesh)"] = seconds
            timings["waiting for the gains"] = time.perf_counter() - t2
    table, degree = neighbour_table(fwd_mesh)
    return Setup(
        forward_mesh=fwd_mesh,
        inverse_mesh=inv_mesh,
        dictionary=dictionary,
        v0=v0,
        jacobian=jac,
        table=table,
        degree=degree,
        transition=trans,
        log_pi=np.log(_core.neighbour_stationary(inv_mesh)),
        a_matrix=a_matrix,
        timings=timings,
        _kf=kalman,
    )


class _Inline:
    """An executor that runs each task at once on the calling thread: the one thread."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def submit(self, fn, *args) -> Future:
        f: Future = Future()
        try:
            f.set_result(fn(*args))
        except Exception as e:  # noqa: BLE001 (delivered by f.result(), as a pool would)
            f.set_exception(e)
        return f


def _timed(f, *args):
    t0 = time.perf_counter()
    out = f(*args)
    return out, time.perf_counter() - t0
