"""The single-target experiment's task: a chunk of repetitions of one SNR, tracked by a group
of (method, parameters) on the same simulated data. The evaluation and the tuning grid are
both made of it; :mod:`.tasks` runs it in-process or on a cluster."""

from __future__ import annotations

import time

from .config import LIKELIHOOD_METHODS, Config
from .methods import Frames, locate, locate_paper, mean_errors
from .simulation import noise_seeds, simulate_frames, simulate_paths
from .tasks import Task, chunk_size, chunks, digest, worker_setup

FUSED_KEY = "paper methods, fused with the simulation"
#: Building the setup where a task runs: once per worker process, never in-process.
SETUP_KEY = "setup on the workers"


def params_name(p: dict) -> list:
    """A method's parameters without the configuration some carry along (for keys)."""
    return sorted((k, v) for k, v in p.items() if k != "cfg")


def evaluate(
    cfg: Config,
    snr_index: int,
    members: tuple,
    seed: int,
    first: int,
    reps: int,
    fused: bool,
    sample: bool,
) -> dict:
    """Per member ``(method, params)``, the mean error of each repetition
    ``first .. first + reps - 1`` of ``seed`` at ``cfg.snrs[snr_index]`` (and, with ``sample``,
    its first repetition's estimated centres). ``fused``: the members are distinct paper
    methods, run in one pass with the simulation (:func:`locate_paper`); otherwise each on
    the stored frames (:func:`locate`), sharing their reconstructions."""
    setup, built = worker_setup(cfg)
    seconds = {SETUP_KEY: built} if built else {}
    snr = cfg.snrs[snr_index]
    paths = simulate_paths(setup, cfg, seed, reps, first)
    seeds = noise_seeds(seed, reps, snr_index, first)
    threads = {}
    if fused:
        t0 = time.perf_counter()
        found, threads = locate_paper(dict(members), setup, paths, snr, seeds)
        seconds[FUSED_KEY] = time.perf_counter() - t0
        centers = [found[m] for m, _ in members]
    else:
        frames, centers = None, []
        for method, params in members:
            t0 = time.perf_counter()
            if frames is None:
                frames = Frames(simulate_frames(setup, paths, snr, seeds), setup)
            centers.append(locate(method, frames, setup, params))
            key = f"method {method}"
            seconds[key] = seconds.get(key, 0.0) + time.perf_counter() - t0
    return {
        "errors": [mean_errors(paths, c, setup) for c in centers],
        "sample": [c[0] for c in centers] if sample else None,
        "seconds": seconds,
        "threads": threads,
    }


def warm(cfg: Config) -> float:
    """What a worker builds before its first task: the setup and, for the likelihood methods,
    their emission on the state mesh (``et.track``'s automatic one for ``hmm-likelihood``).
    Returns the seconds it took."""
    t0 = time.perf_counter()
    setup, _ = worker_setup(cfg)
    if "hmm-likelihood" in cfg.methods:
        setup.auto_tracker()
    if "hmm-likelihood-viterbi" in cfg.methods:
        setup.likelihood(cfg)
    return time.perf_counter() - t0


def group_tasks(
    cfg: Config,
    kind: str,
    snr_index: int,
    members: tuple,
    seed: int,
    reps: int,
    fused: bool,
    size: int | None,
) -> list[Task]:
    """The tasks of one group, chunked by :func:`chunk_size`; the chunk holding repetition 0
    also returns its sample."""
    heavy = any(m in LIKELIHOOD_METHODS for m, _ in members)
    name = "+".join(dict.fromkeys(m for m, _ in members))
    tag = digest([params_name(p) for _, p in members])
    return [
        Task(
            key=f"{kind}-snr{snr_index}-{name}-{tag}-r{r0}-{r1}",
            fn=evaluate,
            args=(snr_index, members, seed, r0, r1 - r0, fused, r0 == 0),
        )
        for r0, r1 in chunks(reps, chunk_size(cfg, "likelihood" if heavy else "paper", size))
    ]
