"""The paper's numerical experiment (section 4), end to end.

A target (one forward-mesh element at ``target`` S/m in a ``background`` of 1 S/m) starts
in a random element and at every frame moves to a uniformly random adjacent element. Its
difference voltages come from ``ForwardModel.dictionary`` on the forward mesh, with Gaussian
noise on the absolute voltages at each SNR. The trackers only know the coarser inverse mesh
(no inverse crime). The error of a frame is the distance between the true element's
centroid and the estimate; a repetition's score is its mean over frames.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import cells
from .cells import group_tasks, params_name
from .config import PAPER_METHODS, Config
from .methods import method_params
from .setup import Setup, build_setup
from .simulation import simulate_paths
from .tasks import Stats, Store, config_json, digest, execute, progress_bar, share_setup
from .tuning import tune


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
    tasks: Stats = field(default_factory=Stats)  # what the task layer did

    def mae(self, method: str, snr: float, variant: str) -> np.ndarray:
        return np.array(
            [row[4] for row in self.rows if row[1:4] == (snr, method, variant)], dtype=float
        )


def _param_key(p: dict) -> str:
    return repr(params_name(p))


def evaluation_groups(cfg: Config, variants: dict) -> list[tuple]:
    """``(snr_index, members, fused)`` per group of work: at each SNR, the paper methods of
    each variant in one fused pass, every other method alone; variants with the same
    parameters (e.g. untuned methods) share one group."""
    groups = []
    for k, s in enumerate(cfg.snrs):
        done = set()
        for params in variants.values():
            todo = []
            for m in cfg.methods:
                if m in PAPER_METHODS and (m, _param_key(params[(m, s)])) not in done:
                    todo.append((m, params[(m, s)]))
                    done.add((m, _param_key(params[(m, s)])))
            if todo:
                groups.append((k, tuple(todo), True))
            for m in cfg.methods:
                if (m, _param_key(params[(m, s)])) not in done:
                    groups.append((k, ((m, params[(m, s)]),), False))
                    done.add((m, _param_key(params[(m, s)])))
    return groups


def run(
    cfg: Config,
    client=None,
    progress: bool = False,
    *,
    chunk_size: int | None = None,
    store: Store | None = None,
) -> Results:
    """Runs the experiment: the paper-literal parameters, and with ``cfg.tune`` also the
    per-SNR tuned ones (picked on ``cfg.tune_seed``, evaluated on ``cfg.seed``).

    The work is a list of tasks (chunks of ``chunk_size`` repetitions of one SNR and group of
    methods, :mod:`.tasks`), run in-process, or on the Dask cluster of ``client`` (a
    ``dask.distributed.Client``): the rows are the same either way, whatever the chunking.
    ``store`` (a :class:`.tasks.Store`) saves each finished task and skips those it holds.
    The paper's methods run fused with the simulation (:func:`locate_paper`); the others
    on stored frames (:func:`locate`)."""
    cfg.validate()
    warming = []  # held until the end: Dask forgets a task nobody holds
    if client is not None:
        from .distributed import warm

        warming = warm(client, cells.warm, cfg, digest(config_json(cfg)))
    setup = build_setup(cfg)
    share_setup(cfg, setup)
    timings = dict(setup.timings)
    stats = Stats.on(client)
    variants = {
        "paper": {(m, s): method_params(m, cfg, setup, s) for m in cfg.methods for s in cfg.snrs}
    }
    bar = progress_bar(progress, "experiment")
    if cfg.tune:
        t0 = time.perf_counter()
        variants["tuned"] = tune(
            setup, cfg, bar, client=client, chunk_size=chunk_size, store=store, stats=stats
        )
        timings["tuning"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    paths = simulate_paths(setup, cfg, cfg.seed, cfg.reps)
    timings["paths"] = time.perf_counter() - t0
    tasks, owner = [], []
    for k, members, fused in evaluation_groups(cfg, variants):
        group = group_tasks(cfg, "eval", k, members, cfg.seed, cfg.reps, fused, chunk_size)
        tasks += group
        owner += [(k, members)] * len(group)
    errors, done, thread_s = {}, {}, {}
    for (k, members), res in zip(owner, execute(cfg, tasks, client, bar, store, stats)):
        s = cfg.snrs[k]
        for j, (m, p) in enumerate(members):
            errors.setdefault((s, m, _param_key(p)), []).append(res["errors"][j])
            if res["sample"] is not None:
                done[(s, m, _param_key(p))] = res["sample"][j]
        for key, t in res["seconds"].items():
            timings[key] = timings.get(key, 0.0) + t
        for part, t in res["threads"].items():
            thread_s[part] = thread_s.get(part, 0.0) + t
    bar.close()
    warmed = [f.result() for f in warming if f.status == "finished"]
    if warmed:
        timings[cells.SETUP_KEY] = timings.get(cells.SETUP_KEY, 0.0) + sum(warmed)
    rows, sample = [], {"truth": setup.forward_mesh.centroids[paths[0]]}
    for s in cfg.snrs:
        for method in cfg.methods:
            for variant, params in variants.items():
                key = (s, method, _param_key(params[(method, s)]))
                for rep, e in enumerate(np.concatenate(errors[key])):
                    rows.append((rep, s, method, variant, float(e)))
                sample[(method, s, variant)] = done[key]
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
        tasks=stats,
    )
