"""The paper's numerical experiment (section 4), end to end.

A target (one forward-mesh element at ``target`` S/m in a ``background`` of 1 S/m) starts
in a random element and at every frame moves to a uniformly random adjacent element. Its
difference voltages come from ``ForwardModel.dictionary`` on the forward mesh, with Gaussian
noise on the absolute voltages at each SNR. The trackers only know the coarser inverse mesh
(no inverse crime). The error of a frame is the distance between the true element's
centroid and the estimate; a repetition's score is its mean over frames.
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from . import _core
from ._forward import ForwardModel
from ._mesh import disk_mesh
from ._protocol import Protocol
from .likelihood import LikelihoodEmission, estimate_step
from .simulate import neighbour_table, random_walk
from .trackers import DEFAULT_FLOOR, DEFAULT_LAM, jac_matrix

PAPER_METHODS = ("jac", "kf", "hmm")
#: Beyond the paper: the likelihood emission on a finer state mesh with a distance motion
#: model, estimated by the posterior mean (or the Viterbi path).
LIKELIHOOD_METHODS = ("hmm-likelihood", "hmm-likelihood-viterbi")
ALL_METHODS = PAPER_METHODS + LIKELIHOOD_METHODS
LAM_GRID = tuple(float(x) for x in np.logspace(-5, 0, 11))
NOISE_RATIO_GRID = tuple(float(x) for x in np.logspace(-6, 4, 11))


@dataclass
class Config:
    """Everything that defines a run; defaults are the paper's setup."""

    reps: int = 100
    frames: int = 500
    snrs: tuple = (100.0, 80.0, 60.0, 40.0, 20.0)
    methods: tuple = PAPER_METHODS
    lam: float = DEFAULT_LAM
    q: float = 1.0
    r: float = 1.0
    floor: float = DEFAULT_FLOOR
    forward_h0: float = 0.15
    inverse_h0: float = 0.212
    mesh_seed: int = 0
    n_electrodes: int = 16
    background: float = 1.0
    target: float = 1000.0
    seed: int = 0
    tune: bool = False
    tune_seed: int = 1
    tune_reps: int = 20
    state_h0: float = 0.09
    step_reps: int = 2

    def validate(self) -> Config:
        if self.reps < 1:
            raise ValueError(f"reps: expected at least 1, got {self.reps}")
        if self.frames < 2:
            raise ValueError(f"frames: expected at least 2, got {self.frames}")
        if not self.snrs:
            raise ValueError("snr: expected at least one SNR")
        for m in self.methods:
            if m not in ALL_METHODS:
                raise ValueError(f"methods: unknown method {m!r}; choose from {ALL_METHODS}")
        if self.tune and self.tune_seed == self.seed:
            raise ValueError("tune_seed: must differ from seed (tuning and evaluation data)")
        return self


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
        """The likelihood methods' state mesh: finer than the inverse mesh and, with its
        own mesh seed, never the forward mesh."""
        if self._state_mesh is None:
            self._state_mesh = disk_mesh(cfg.n_electrodes, h0=cfg.state_h0, seed=cfg.mesh_seed + 1)
        return self._state_mesh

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
    pyEIT meshes the forward mesh."""
    t0 = time.perf_counter()
    protocol = Protocol.opposite_adjacent(cfg.n_electrodes)
    inv_mesh = disk_mesh(cfg.n_electrodes, h0=cfg.inverse_h0, seed=cfg.mesh_seed)
    jac = ForwardModel(inv_mesh, protocol).jacobian(cfg.background)
    trans = _core.Transition.neighbour(inv_mesh)
    a_matrix = _core.neighbour_state_matrix(trans)
    t1 = time.perf_counter()
    kalman, timings = {}, {"inverse mesh and Jacobian": t1 - t0}
    with ThreadPoolExecutor(max_workers=1) as pool:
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


def _timed(f, *args):
    t0 = time.perf_counter()
    out = f(*args)
    return out, time.perf_counter() - t0


def simulate_paths(setup: Setup, cfg: Config, seed: int, reps: int) -> np.ndarray:
    """True paths (R, T): repetition r draws its start and the walk's uniforms from
    ``default_rng([seed, r])``."""
    n_el = setup.forward_mesh.n_elements
    starts = np.empty(reps, dtype=np.int64)
    u = np.empty((reps, cfg.frames - 1))
    for r in range(reps):
        rng = np.random.default_rng([seed, r])
        starts[r] = rng.integers(n_el)
        u[r] = rng.random(cfg.frames - 1)
    return random_walk(setup.table, setup.degree, starts, u)


def noise_seeds(seed: int, reps: int, snr_index: int) -> np.ndarray:
    """One 64-bit noise seed per repetition for the SNR at ``snr_index``."""
    return np.array(
        [
            np.random.SeedSequence([seed, r, snr_index]).generate_state(1, np.uint64)[0]
            for r in range(reps)
        ],
        dtype=np.uint64,
    )


def simulate_frames(setup: Setup, paths: np.ndarray, snr: float, seeds: np.ndarray) -> np.ndarray:
    """Frames (R, T, n_meas) for the true paths at one SNR (noise drawn in Rust)."""
    return _core.noisy_frames(setup.dictionary, setup.v0, paths, float(snr), seeds)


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
    sm = setup.state_mesh(params["cfg"])
    trans = _core.Transition.gaussian(sm, params["step"], 3.0)
    log_prior = np.log(trans.stationary())
    le = setup.likelihood(params["cfg"]).log_emission_batch(frames.y)
    if method == "hmm-likelihood":
        return _core.posterior_mean_batch(le, trans, log_prior, sm.centroids)[0]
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


def default_params(cfg: Config) -> dict:
    return {"lam": cfg.lam, "q": cfg.q, "r": cfg.r, "floor": cfg.floor}


def method_params(method: str, cfg: Config, setup: Setup, snr: float) -> dict:
    """The parameters a method uses at an SNR when nothing is tuned."""
    p = default_params(cfg)
    if method in LIKELIHOOD_METHODS:
        p.update(cfg=cfg, step=setup.step(cfg, snr))
    return p


def tune(setup: Setup, cfg: Config, progress=None) -> dict:
    """Per (method, snr), the parameters with the lowest mean error on the tuning seed:
    lambda for JAC and HMM, the noise ratio q / r for the Kalman filter (only the ratio
    changes its estimates)."""
    paths = simulate_paths(setup, cfg, cfg.tune_seed, cfg.tune_reps)
    frames = {
        s: Frames(
            simulate_frames(setup, paths, s, noise_seeds(cfg.tune_seed, cfg.tune_reps, k)), setup
        )
        for k, s in enumerate(cfg.snrs)
    }
    chosen = {}
    for method in cfg.methods:
        if method == "kf":
            grid = [dict(default_params(cfg), q=g, r=1.0) for g in NOISE_RATIO_GRID]
        elif method in ("jac", "hmm"):
            grid = [dict(default_params(cfg), lam=g) for g in LAM_GRID]
        for s in cfg.snrs:
            if method in LIKELIHOOD_METHODS:
                grid = [method_params(method, cfg, setup, s)]
            if len(grid) == 1:
                chosen[(method, s)] = grid[0]
            else:
                scores = [
                    mean_errors(paths, locate(method, frames[s], setup, p), setup).mean()
                    for p in grid
                ]
                chosen[(method, s)] = grid[int(np.argmin(scores))]
            if progress is not None:
                progress.update(1)
    return chosen


def nearest_centroid_floor(paths: np.ndarray, setup: Setup) -> float:
    """The error of always picking the inverse-mesh centroid nearest the truth."""
    from scipy.spatial import cKDTree

    truth = setup.forward_mesh.centroids[paths].reshape(-1, 2)
    return float(cKDTree(setup.inverse_mesh.centroids).query(truth)[0].mean())


@dataclass
class Results:
    config: Config
    rows: list  # (rep, snr, method, variant, mae)
    params: dict
    floor: float
    timings: dict
    sample: dict  # one repetition's true and estimated centres, for the trajectory figure
    meshes: tuple
    thread_seconds: dict = field(default_factory=dict)  # inside the fused pass, per part

    def mae(self, method: str, snr: float, variant: str) -> np.ndarray:
        return np.array(
            [row[4] for row in self.rows if row[1:4] == (snr, method, variant)], dtype=float
        )


def _param_key(p: dict) -> str:
    return repr(sorted((k, v) for k, v in p.items() if k != "cfg"))


def run(cfg: Config, progress: bool = False) -> Results:
    """Runs the experiment: the paper-literal parameters, and with ``cfg.tune`` also the
    per-SNR tuned ones (picked on ``cfg.tune_seed``, evaluated on ``cfg.seed``).

    The paper's methods run fused with the simulation (:func:`locate_paper`); the others
    on stored frames (:func:`locate`)."""
    from tqdm.auto import tqdm

    cfg.validate()
    timings = {}
    setup = build_setup(cfg)
    timings.update(setup.timings)
    variants = {
        "paper": {(m, s): method_params(m, cfg, setup, s) for m in cfg.methods for s in cfg.snrs}
    }
    n_steps = len(cfg.methods) * len(cfg.snrs) * (2 if cfg.tune else 1)
    bar = tqdm(total=n_steps, desc="experiment", disable=not progress, unit="step")
    if cfg.tune:
        t0 = time.perf_counter()
        variants["tuned"] = tune(setup, cfg, bar)
        timings["tuning"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    paths = simulate_paths(setup, cfg, cfg.seed, cfg.reps)
    timings["paths"] = time.perf_counter() - t0
    rows, sample = [], {"truth": setup.forward_mesh.centroids[paths[0]]}
    thread_s = {}
    for k, s in enumerate(cfg.snrs):
        seeds = noise_seeds(cfg.seed, cfg.reps, k)
        frames = None
        # Variants with the same parameters (e.g. untuned methods) share one run.
        done = {}
        for params in variants.values():
            todo = {
                m: params[(m, s)]
                for m in cfg.methods
                if m in PAPER_METHODS and (m, _param_key(params[(m, s)])) not in done
            }
            if todo:
                t0 = time.perf_counter()
                centers, secs = locate_paper(todo, setup, paths, s, seeds)
                key = "paper methods, fused with the simulation"
                timings[key] = timings.get(key, 0.0) + time.perf_counter() - t0
                for part, t in secs.items():
                    thread_s[part] = thread_s.get(part, 0.0) + t
                done.update({(m, _param_key(todo[m])): c for m, c in centers.items()})
            for method in cfg.methods:
                p = params[(method, s)]
                if (method, _param_key(p)) in done:
                    continue
                t0 = time.perf_counter()
                if frames is None:
                    frames = Frames(simulate_frames(setup, paths, s, seeds), setup)
                done[(method, _param_key(p))] = locate(method, frames, setup, p)
                key = f"method {method}"
                timings[key] = timings.get(key, 0.0) + time.perf_counter() - t0
        for method in cfg.methods:
            for variant, params in variants.items():
                centers = done[(method, _param_key(params[(method, s)]))]
                for rep, e in enumerate(mean_errors(paths, centers, setup)):
                    rows.append((rep, s, method, variant, float(e)))
                sample[(method, s, variant)] = centers[0]
        bar.update(len(cfg.methods))
    bar.close()
    return Results(
        config=cfg,
        rows=rows,
        params={
            v: {
                f"{m}@{s:g}": {k: x for k, x in p.items() if k != "cfg"} for (m, s), p in ps.items()
            }
            for v, ps in variants.items()
        },
        floor=nearest_centroid_floor(paths, setup),
        timings=timings,
        sample=sample,
        meshes=(setup.forward_mesh, setup.inverse_mesh),
        thread_seconds=thread_s,
    )


def config_dict(cfg: Config) -> dict:
    d = dataclasses.asdict(cfg)
    d["snrs"] = list(cfg.snrs)
    d["methods"] = list(cfg.methods)
    return d
