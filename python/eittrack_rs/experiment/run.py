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

from .config import PAPER_METHODS, Config
from .methods import Frames, locate, locate_paper, mean_errors, method_params
from .setup import Setup, build_setup
from .simulation import noise_seeds, simulate_frames, simulate_paths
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
