"""Simulated data for the paper's experiment: a target random-walking over mesh elements, one
path per repetition, and its noisy frames (drawn in Rust, ``_core.noisy_frames``)."""

from __future__ import annotations

import numpy as np

from .. import _core


def neighbour_table(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Padded neighbour lists (E, max_degree) and degrees (E,), edge OR node adjacency."""
    indptr, indices = mesh.adjacency_csr()
    deg = np.diff(indptr)
    table = np.zeros((len(deg), int(deg.max())), dtype=np.int64)
    for e in range(len(deg)):
        table[e, : deg[e]] = indices[indptr[e] : indptr[e + 1]]
    return table, deg


def random_walk(table: np.ndarray, deg: np.ndarray, start: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Walks (R, T): from ``start`` (R,), each frame a move to a uniformly chosen adjacent
    element (never staying), using uniforms ``u`` (R, T - 1) in [0, 1)."""
    r, t1 = u.shape
    path = np.empty((r, t1 + 1), dtype=np.int64)
    path[:, 0] = start
    cur = np.asarray(start, dtype=np.int64)
    for t in range(t1):
        k = np.minimum((u[:, t] * deg[cur]).astype(np.int64), deg[cur] - 1)
        cur = table[cur, k]
        path[:, t + 1] = cur
    return path


def simulate_paths(setup, cfg, seed: int, reps: int, first: int = 0) -> np.ndarray:
    """True paths (R, T) of repetitions ``first .. first + reps - 1``: repetition r draws its
    start and the walk's uniforms from ``default_rng([seed, r])``, so any range of
    repetitions gives the same rows as the whole run (what lets a run be split into tasks)."""
    n_el = setup.forward_mesh.n_elements
    starts = np.empty(reps, dtype=np.int64)
    u = np.empty((reps, cfg.frames - 1))
    for i, r in enumerate(range(first, first + reps)):
        rng = np.random.default_rng([seed, r])
        starts[i] = rng.integers(n_el)
        u[i] = rng.random(cfg.frames - 1)
    return random_walk(setup.table, setup.degree, starts, u)


def noise_seeds(seed: int, reps: int, snr_index: int, first: int = 0) -> np.ndarray:
    """One 64-bit noise seed per repetition ``first .. first + reps - 1`` for the SNR at
    ``snr_index``, from (seed, repetition, SNR index) only."""
    return np.array(
        [
            np.random.SeedSequence([seed, r, snr_index]).generate_state(1, np.uint64)[0]
            for r in range(first, first + reps)
        ],
        dtype=np.uint64,
    )


def simulate_frames(setup, paths: np.ndarray, snr: float, seeds: np.ndarray) -> np.ndarray:
    """Frames (R, T, n_meas) for the true paths at one SNR (noise drawn in Rust)."""
    return _core.noisy_frames(setup.dictionary, setup.v0, paths, float(snr), seeds)
