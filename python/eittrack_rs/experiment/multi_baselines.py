"""The multi-target scenario's baselines, without a motion model: (a) JAC with peak detection,
(b) greedy matching pursuit on the likelihood dictionary with a penalised-likelihood count;
both labelled frame to frame by the Hungarian method."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from .metrics import C


def hungarian_labels(centers: list, gate: float = C) -> list:
    """Labels per frame: each estimate takes the label of the previous frame's estimate it is
    assigned to (minimum total distance, pairs closer than ``gate``), else a new one."""
    labels, prev_pos, prev_lab, nxt = [], np.zeros((0, 2)), np.zeros(0, dtype=np.int64), 0
    for pos in centers:
        lab = np.full(len(pos), -1, dtype=np.int64)
        if len(pos) and len(prev_pos):
            d = np.sqrt(((pos[:, None] - prev_pos[None]) ** 2).sum(-1))
            for i, j in zip(*linear_sum_assignment(d)):
                if d[i, j] < gate:
                    lab[i] = prev_lab[j]
        for i in np.flatnonzero(lab < 0):
            lab[i] = nxt
            nxt += 1
        labels.append(lab)
        prev_pos, prev_lab = pos, lab
    return labels


def jac_peaks(x: np.ndarray, neighbours: list, frac: float, max_targets: int) -> list:
    """Per frame of ``x`` (T, E) = H y: the elements that are local maxima over their
    neighbours and above ``frac`` of the frame's largest value, the largest
    ``max_targets``."""
    out = []
    nb_max = np.stack([x[:, nb].max(axis=1) if len(nb) else -np.inf for nb in neighbours], 1)
    for t in range(len(x)):
        top = x[t].max()
        cand = np.flatnonzero((x[t] >= nb_max[t]) & (x[t] >= frac * top) & (x[t] > 0))
        out.append(cand[np.argsort(-x[t, cand])][:max_targets])
    return out


def matching_pursuit(y: np.ndarray, model, max_targets: int):
    """Per frame, targets added greedily (each the state that most raises the joint
    likelihood, refitted jointly by NNLS), and the count k maximising
    log L_k - k (3/2) log n (BIC: an amplitude and two coordinates per target; no motion
    model, so the position is a free parameter here). Returns (T, max_targets) states, -1
    for none."""
    t = y.shape[0]
    sigma2 = model.noise(y)
    rho2, dof = model.mismatch(y, model.greedy_fit(y, max_targets), sigma2)
    states = np.full((t, max_targets), -1, dtype=np.int64)
    signal, basis = np.zeros_like(y), np.zeros((t, 0, y.shape[1]))
    pen = 1.5 * np.log(model.n_meas)
    best = model.log_lik(np.einsum("ij,ij->i", y, y), np.zeros(t), sigma2, rho2, dof)
    keep = np.zeros(t, dtype=np.int64)
    for j in range(max_targets):
        present, _ = model.one_more(y, signal, basis, sigma2, rho2, dof)
        present[model.blocked(states[:, :j])] = -np.inf
        states[:, j] = present.argmax(axis=1)
        signal, basis = model.fit(y, states[:, : j + 1])
        r = y - signal
        ll = (
            model.log_lik(
                np.einsum("ij,ij->i", r, r),
                np.einsum("ij,ij->i", signal, signal),
                sigma2,
                rho2,
                dof,
            )
            - (j + 1) * pen
        )
        better = ll > best
        best = np.where(better, ll, best)
        keep = np.where(better, j + 1, keep)
    states[np.arange(max_targets)[None, :] >= keep[:, None]] = -1
    return states
