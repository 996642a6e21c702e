"""Simulated data for the paper's experiment: a target random-walking over mesh elements, and
the noise level at an SNR (the noisy frames themselves are drawn in Rust, `_core.noisy_frames`)."""

from __future__ import annotations

import numpy as np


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


def noise_std(v: np.ndarray, snr_db: float) -> np.ndarray:
    """Per-frame noise std at ``snr_db``: rms(v_t) / 10^(snr/20) over the last axis."""
    return np.sqrt(np.mean(v**2, axis=-1)) / 10.0 ** (snr_db / 20.0)
