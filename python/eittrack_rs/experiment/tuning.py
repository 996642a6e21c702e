"""Per-SNR parameters picked on a separate tuning seed."""

from __future__ import annotations

import numpy as np

from .cells import group_tasks
from .config import LAM_GRID, LIKELIHOOD_METHODS, NOISE_RATIO_GRID, Config, default_params
from .methods import method_params
from .setup import Setup
from .tasks import Stats, Store, execute_groups


def grid(method: str, cfg: Config, setup: Setup, snr: float) -> list[dict]:
    """The parameters tried for a method at an SNR: lambda for JAC and HMM, the noise ratio
    q / r for the Kalman filter (only the ratio changes its estimates); the likelihood
    methods have nothing to tune."""
    if method == "kf":
        return [dict(default_params(cfg), q=g, r=1.0) for g in NOISE_RATIO_GRID]
    if method in LIKELIHOOD_METHODS:
        return [method_params(method, cfg, setup, snr)]
    return [dict(default_params(cfg), lam=g) for g in LAM_GRID]


def tune(
    setup: Setup,
    cfg: Config,
    progress=None,
    *,
    client=None,
    chunk_size: int | None = None,
    store: Store | None = None,
    stats: Stats | None = None,
) -> dict:
    """Per (method, snr), the parameters with the lowest mean error on the tuning seed. Each
    (SNR, method) grid is a group of tasks (chunks of the tuning repetitions, every grid point
    on the same frames), run as :func:`.tasks.execute` runs them."""
    grids = {(m, s): grid(m, cfg, setup, s) for m in cfg.methods for s in cfg.snrs}
    groups = {}
    for k, s in enumerate(cfg.snrs):
        for m in cfg.methods:
            if len(g := grids[(m, s)]) > 1:
                members = tuple((m, p) for p in g)
                groups[(m, s)] = group_tasks(
                    cfg, "tune", k, members, cfg.tune_seed, cfg.tune_reps, False, chunk_size
                )
    parts = execute_groups(cfg, groups, client, progress, store, stats)
    chosen = {}
    for key, g in grids.items():
        if len(g) == 1:
            chosen[key] = g[0]
        else:
            errors = [res["errors"] for res in parts[key]]
            scores = [np.concatenate([e[j] for e in errors]).mean() for j in range(len(g))]
            chosen[key] = g[int(np.argmin(scores))]
    return chosen
