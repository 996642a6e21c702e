"""The paper's numerical experiment (section 4), end to end: configuration, simulation,
methods, tuning, the run itself, and its report.

``run(Config())`` reproduces the paper's setup; ``eittrack experiment`` is the same from the
shell.
"""

from .config import (
    ALL_METHODS,
    LIKELIHOOD_METHODS,
    PAPER_METHODS,
    Config,
    config_dict,
    default_params,
)
from .methods import Frames, locate, locate_paper, mean_errors, method_params
from .run import Results, run
from .setup import Setup, build_setup
from .simulation import noise_seeds, simulate_frames, simulate_paths
from .tuning import tune

__all__ = [
    "ALL_METHODS",
    "LIKELIHOOD_METHODS",
    "PAPER_METHODS",
    "Config",
    "Frames",
    "Results",
    "Setup",
    "build_setup",
    "config_dict",
    "default_params",
    "locate",
    "locate_paper",
    "mean_errors",
    "method_params",
    "noise_seeds",
    "run",
    "simulate_frames",
    "simulate_paths",
    "tune",
]
