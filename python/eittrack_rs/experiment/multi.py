"""``eittrack experiment --scenario multi``: several targets that come and go (issue 12).

The unit of work is a cell, :func:`run_cell` (one SNR, one method, a chunk of repetitions):
it simulates its repetitions from the seed alone, so cells run in any order or place and
give the same numbers. :func:`run_multi` makes them tasks of :mod:`.tasks` (in-process or on
Dask, with ``--resume``), after the per-SNR tuning of the JAC baseline, tasks too.
"""

from __future__ import annotations

import dataclasses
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
from .tasks import (
    Stats,
    Store,
    Task,
    chunk_size,
    chunks,
    execute_groups,
    progress_bar,
    worker_cached,
)

MULTI_METHODS = ("track-multi", "jac-peaks", "pursuit")
FRAC_GRID = (0.3, 0.5, 0.7, 0.9)
LAM_GRID = (1e-3, 1e-2, 1e-1)
#: Separations (disk radii) of the two-target scenario.
SEPARATIONS = (0.2, 0.3, 0.4, 0.6, 0.8)
#: The configuration fields a :class:`MultiSetup`'s meshes and models depend on; runs that
#: agree on them share a worker's setup.
MULTI_SETUP_FIELDS = (
    "n_electrodes",
    "forward_h0",
    "inverse_h0",
    "mesh_seed",
    "background",
    "state_h0",
)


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


def estimate(setup: MultiSetup, method: str, y: np.ndarray, params=None):
    """(centers per frame, labels per frame) of one method; ``params`` is jac-peaks'
    (frac, lam)."""
    m = setup.model
    if method == "track-multi":
        r = track_multi(y, None, max_targets=MAX_TARGETS, model=m)
        return r.centers, r.labels
    if method == "pursuit":
        st = matching_pursuit(y, m, MAX_TARGETS)
        centers = [m.centroids[s[s >= 0]] for s in st]
        return centers, hungarian_labels(centers)
    if method == "jac-peaks":
        frac, lam = params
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
            c, lab = estimate(setup, "jac-peaks", y, (frac, lam))
            g += sequence_metrics(pos, ids, c, lab).gospa
        if g < best:
            best, arg = g, (frac, lam)
    return arg


def run_cell(
    setup: MultiSetup, snr_index: int, method: str, reps, *, pair_d=None, params=None
) -> list:
    """Rows (rep, snr, method, d, metrics dict, seconds) of one cell; ``params`` is
    jac-peaks' (frac, lam) (:func:`tune_jac`)."""
    cfg = setup.cfg
    snr = cfg.snrs[snr_index]
    rows = []
    for rep in reps:
        sc, y = sequence(setup, cfg.seed, rep, snr_index, pair_d=pair_d)
        pos, ids = sc.truth(setup.forward_mesh.centroids)
        t0 = time.perf_counter()
        c, lab = estimate(setup, method, y, params)
        dt = time.perf_counter() - t0
        rows.append((rep, snr, method, pair_d, asdict(sequence_metrics(pos, ids, c, lab)), dt))
    return rows


def sample_trajectory(setup: MultiSetup, snr_index: int, rep: int = 0):
    """(truth positions, truth ids, track_multi result, title) of one repetition."""
    cfg = setup.cfg
    sc, y = sequence(setup, cfg.seed, rep, snr_index)
    pos, ids = sc.truth(setup.forward_mesh.centroids)
    r = track_multi(y, None, max_targets=MAX_TARGETS, model=setup.model)
    return pos, ids, r, f"repetition {rep} at {cfg.snrs[snr_index]:g} dB"


# The scenario as tasks (:mod:`.tasks`): module-level functions of the configuration and small
# arguments, each rebuilding the setup once per process rather than receiving it.


def worker_multi_setup(cfg: Config) -> MultiSetup:
    """This process's :class:`MultiSetup` for ``cfg``, built once per process."""
    setup, _ = worker_cached(build_multi_setup, cfg, MULTI_SETUP_FIELDS)
    # The cached meshes and models serve every configuration that agrees on
    # MULTI_SETUP_FIELDS; the frames, SNRs, target and seeds the cells read from setup.cfg
    # must be this task's.
    return dataclasses.replace(setup, cfg=cfg)


def tune_task(cfg: Config, snr_index: int) -> tuple:
    return tune_jac(worker_multi_setup(cfg), snr_index)


def cell_task(cfg: Config, snr_index: int, method: str, pair_d, first: int, stop: int, params):
    return run_cell(
        worker_multi_setup(cfg), snr_index, method, range(first, stop), pair_d=pair_d, params=params
    )


def sample_task(cfg: Config, snr_index: int) -> tuple:
    return sample_trajectory(worker_multi_setup(cfg), snr_index)


def multi_cells(n_snrs: int, methods, separations) -> list[tuple]:
    """(snr_index, method, separation or None) of every cell, in the order of the rows:
    each method at each SNR, then the two-target runs (track-multi only, at each SNR)."""
    cells = [(k, m, None) for k in range(n_snrs) for m in methods]
    return cells + [(k, "track-multi", d) for k in range(n_snrs) for d in separations]


def cell_tasks(cfg: Config, cell: tuple, params, size: int | None) -> list[Task]:
    k, method, d = cell
    name = f"multi-snr{k}-{method}" + ("" if d is None else f"-d{d:g}")
    return [
        Task(f"{name}-r{r0}-{r1}", cell_task, (k, method, d, r0, r1, params))
        for r0, r1 in chunks(cfg.reps, chunk_size(cfg, "multi", size))
    ]


@dataclass
class MultiResults:
    config: Config
    rows: list  # (rep, snr, method, separation or None, metrics dict, seconds), cell by cell
    jac_params: dict  # snr -> jac-peaks' (frac, lam), tuned on cfg.tune_seed
    sample: tuple  # sample_trajectory() at the middle SNR, for the trajectory figure
    timings: dict = field(default_factory=dict)
    tasks: Stats = field(default_factory=Stats)


def run_multi(
    cfg: Config,
    client=None,
    progress: bool = False,
    *,
    methods=MULTI_METHODS,
    separations=SEPARATIONS,
    chunk_size: int | None = None,
    store: Store | None = None,
) -> MultiResults:
    """Every cell of the scenario (:func:`multi_cells`) as tasks of ``chunk_size``
    repetitions, run in-process or on the Dask cluster of ``client``; ``store`` saves each
    finished task and skips those it holds (as :func:`.run.run`).

    jac-peaks needs its per-SNR tuning first: the tuning tasks go first, with every cell
    that does not need them; the jac-peaks cells follow with the tuned (frac, lam) as an
    argument, so that they do not depend on which worker tuned what."""
    cfg.validate()
    stats = Stats.on(client)
    bar = progress_bar(progress, "multi")
    cells = multi_cells(len(cfg.snrs), methods, separations)
    tuned = range(len(cfg.snrs)) if "jac-peaks" in methods else ()
    first = {f"tune-{k}": [Task(f"multi-tune-snr{k}", tune_task, (k,))] for k in tuned}
    first["sample"] = [Task("multi-sample", sample_task, (len(cfg.snrs) // 2,))]
    first |= {c: cell_tasks(cfg, c, None, chunk_size) for c in cells if c[1] != "jac-peaks"}
    done = execute_groups(cfg, first, client, bar, store, stats)
    params = {k: done[f"tune-{k}"][0] for k in tuned}
    then = {c: cell_tasks(cfg, c, params[c[0]], chunk_size) for c in cells if c[1] == "jac-peaks"}
    done |= execute_groups(cfg, then, client, bar, store, stats)
    bar.close()
    return MultiResults(
        config=cfg,
        rows=[row for c in cells for res in done[c] for row in res],
        jac_params={cfg.snrs[k]: p for k, p in params.items()},
        sample=done["sample"][0],
        tasks=stats,
    )
