"""Per-SNR parameters picked on a separate tuning seed."""

from __future__ import annotations

import numpy as np

from .config import LAM_GRID, LIKELIHOOD_METHODS, NOISE_RATIO_GRID, Config, default_params
from .methods import Frames, locate, mean_errors, method_params
from .setup import Setup
from .simulation import noise_seeds, simulate_frames, simulate_paths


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
