"""``eittrack experiment --scenario multi``: several targets that come and go (issue 12).

The unit of work is a cell, :func:`run_cell` (one SNR, one method, a chunk of repetitions):
it simulates its repetitions from the seed alone, so cells run in any order or place (the
task layer of ``experiment/run.py`` can distribute them) and give the same numbers.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .. import _core
from ..model.forward import ForwardModel
from ..model.mesh import disk_mesh
from ..model.protocol import Protocol
from ..model.reconstruction import jac_matrix
from ..track.multi import track_multi
from ..track.multi_model import JointLikelihood
from .config import Config
from .metrics import sequence_metrics
from .multi_baselines import hungarian_labels, jac_peaks, matching_pursuit
from .multi_scenario import MAX_TARGETS, noisy_frames, simulate_multi, simulate_pair
from .simulation import neighbour_table

MULTI_METHODS = ("track-multi", "jac-peaks", "pursuit")
FRAC_GRID = (0.3, 0.5, 0.7, 0.9)
LAM_GRID = (1e-3, 1e-2, 1e-1)
#: Separations (disk radii) of the two-target scenario.
SEPARATIONS = (0.2, 0.3, 0.4, 0.6, 0.8)


@dataclass
class MultiSetup:
    cfg: Config
    forward_mesh: object
    joint: object
    v0: np.ndarray
    table: np.ndarray
    degree: np.ndarray
    inverse_mesh: object
    jacobian: np.ndarray
    neighbours: list
    model: JointLikelihood
    _h: dict = field(default_factory=dict)
    jac_params: dict = field(default_factory=dict)  # snr -> (frac, lam)

    def h(self, lam: float) -> np.ndarray:
        if lam not in self._h:
            self._h[lam] = jac_matrix(self.jacobian, lam)
        return self._h[lam]


def build_multi_setup(cfg: Config) -> MultiSetup:
    protocol = Protocol.opposite_adjacent(cfg.n_electrodes)
    fm = disk_mesh(cfg.n_electrodes, h0=cfg.forward_h0, seed=cfg.mesh_seed)
    fwd = ForwardModel(fm, protocol)
    im = disk_mesh(cfg.n_electrodes, h0=cfg.inverse_h0, seed=cfg.mesh_seed)
    sm = disk_mesh(cfg.n_electrodes, h0=cfg.state_h0, seed=cfg.mesh_seed + 1)
    table, degree = neighbour_table(fm)
    indptr, indices = im.adjacency_csr()
    return MultiSetup(
        cfg=cfg,
        forward_mesh=fm,
        joint=_core.JointModel(fwd, np.full(fm.n_elements, cfg.background)),
        v0=fwd.solve(cfg.background),
        table=table,
        degree=degree,
        inverse_mesh=im,
        jacobian=ForwardModel(im, protocol).jacobian(cfg.background),
        neighbours=[indices[indptr[e] : indptr[e + 1]] for e in range(im.n_elements)],
        model=JointLikelihood(sm, protocol=protocol),
    )


def sequence(setup: MultiSetup, seed: int, rep: int, snr_index: int, *, pair_d=None):
    """(scenario, frames) of one repetition, from the seed alone."""
    cfg = setup.cfg
    rng = np.random.default_rng([seed, rep, 12])
    if pair_d is None:
        sc = simulate_multi(setup.table, setup.degree, cfg.frames, rng)
    else:
        sc = simulate_pair(setup.forward_mesh, setup.table, setup.degree, cfg.frames, pair_d, rng)
    noise = np.random.default_rng([seed, rep, 12, snr_index])
    y = noisy_frames(setup.joint, setup.v0, cfg.target, sc.elements, cfg.snrs[snr_index], noise)
    return sc, y


def estimate(setup: MultiSetup, method: str, y: np.ndarray, snr: float, params=None):
    """(centers per frame, labels per frame) of one method."""
    m = setup.model
    if method == "track-multi":
        r = track_multi(y, None, max_targets=MAX_TARGETS, model=m)
        return r.centers, r.labels
    if method == "pursuit":
        st = matching_pursuit(y, m, MAX_TARGETS)
        centers = [m.centroids[s[s >= 0]] for s in st]
        return centers, hungarian_labels(centers)
    if method == "jac-peaks":
        frac, lam = params or setup.jac_params.get(snr, (0.5, setup.cfg.lam))
        x = y @ setup.h(lam).T
        peaks = jac_peaks(x, setup.neighbours, frac, MAX_TARGETS)
        centers = [setup.inverse_mesh.centroids[p] for p in peaks]
        return centers, hungarian_labels(centers)
    raise ValueError(f"method: unknown {method!r}; choose from {MULTI_METHODS}")


def tune_jac(setup: MultiSetup, snr_index: int, reps: int = 2) -> tuple:
    """(frac, lam) of the JAC baseline minimising mean GOSPA on the tuning seed."""
    cfg = setup.cfg
    seqs = [sequence(setup, cfg.tune_seed, r, snr_index) for r in range(reps)]
    fm = setup.forward_mesh.centroids
    best, arg = np.inf, None
    for frac, lam in itertools.product(FRAC_GRID, LAM_GRID):
        g = 0.0
        for sc, y in seqs:
            pos, ids = sc.truth(fm)
            c, lab = estimate(setup, "jac-peaks", y, cfg.snrs[snr_index], (frac, lam))
            g += sequence_metrics(pos, ids, c, lab).gospa
        if g < best:
            best, arg = g, (frac, lam)
    return arg


def run_cell(setup: MultiSetup, snr_index: int, method: str, reps, *, pair_d=None) -> list:
    """Rows (rep, snr, method, d, metrics dict, seconds) of one cell."""
    cfg = setup.cfg
    snr = cfg.snrs[snr_index]
    if method == "jac-peaks" and snr not in setup.jac_params:
        setup.jac_params[snr] = tune_jac(setup, snr_index)
    rows = []
    for rep in reps:
        sc, y = sequence(setup, cfg.seed, rep, snr_index, pair_d=pair_d)
        pos, ids = sc.truth(setup.forward_mesh.centroids)
        t0 = time.perf_counter()
        c, lab = estimate(setup, method, y, snr)
        dt = time.perf_counter() - t0
        rows.append((rep, snr, method, pair_d, asdict(sequence_metrics(pos, ids, c, lab)), dt))
    return rows


def run_multi(cfg: Config, *, methods=MULTI_METHODS, separations=SEPARATIONS, progress=False):
    """Every cell of the scenario, and the two-target separation runs (track-multi only, at
    each SNR). Returns (setup, rows)."""
    from tqdm.auto import tqdm

    setup = build_multi_setup(cfg)
    cells = [(k, m, None) for k in range(len(cfg.snrs)) for m in methods]
    cells += [(k, "track-multi", d) for k in range(len(cfg.snrs)) for d in separations]
    rows = []
    for k, m, d in tqdm(cells, disable=not progress, desc="multi", unit="cell"):
        rows += run_cell(setup, k, m, range(cfg.reps), pair_d=d)
    return setup, rows


def sample_trajectory(setup: MultiSetup, snr_index: int, rep: int = 0):
    """(truth positions, truth ids, track_multi result, title) of one repetition."""
    cfg = setup.cfg
    sc, y = sequence(setup, cfg.seed, rep, snr_index)
    pos, ids = sc.truth(setup.forward_mesh.centroids)
    r = track_multi(y, None, max_targets=MAX_TARGETS, model=setup.model)
    return pos, ids, r, f"repetition {rep} at {cfg.snrs[snr_index]:g} dB"
