"""What defines a run of the experiment: its configuration, the methods and the tuning grids."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..model.reconstruction import DEFAULT_LAM
from ..track.paper_emission import DEFAULT_FLOOR

PAPER_METHODS = ("jac", "kf", "hmm")
#: Beyond the paper: ``hmm-likelihood`` is exactly ``et.track`` with its defaults (automatic
#: state mesh, each sequence's own maximum-likelihood step, the posterior mean);
#: ``hmm-likelihood-viterbi`` the likelihood emission's Viterbi path on a ``state_h0`` mesh
#: with a step by maximum likelihood on tuning-seed data.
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


def default_params(cfg: Config) -> dict:
    return {"lam": cfg.lam, "q": cfg.q, "r": cfg.r, "floor": cfg.floor}


def config_dict(cfg: Config) -> dict:
    d = dataclasses.asdict(cfg)
    d["snrs"] = list(cfg.snrs)
    d["methods"] = list(cfg.methods)
    return d
