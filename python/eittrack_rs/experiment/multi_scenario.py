"""The multi-target scenario's data: up to 3 single-element targets on the forward mesh, each
doing the paper's random walk, born and dying at random; and the two-target separation
scenario. Voltages from the joint (rank-2K) model of the forward mesh, noise as the paper's
(std = rms(v) / 10^(snr / 20) on the absolute voltages of each frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_TARGETS = 3
BIRTH, DEATH = 0.01, 0.005


@dataclass
class Scenario:
    """One sequence: ``elements`` (T, MAX_TARGETS) forward-mesh element per slot (-1 empty)
    and ``ids`` (T, MAX_TARGETS) the target identity in it (-1 empty)."""

    elements: np.ndarray
    ids: np.ndarray

    def truth(self, centroids: np.ndarray):
        on = self.elements >= 0
        pos = [centroids[self.elements[t, on[t]]] for t in range(len(on))]
        ids = [self.ids[t, on[t]] for t in range(len(on))]
        return pos, ids


def _free(adj_sets, others, n_el) -> np.ndarray:
    """Elements neither equal nor adjacent to any of ``others``."""
    ok = np.ones(n_el, dtype=bool)
    for o in others:
        ok[o] = False
        ok[list(adj_sets[o])] = False
    return ok


def simulate_multi(
    table, degree, frames: int, rng, *, birth=BIRTH, death=DEATH, max_targets=MAX_TARGETS
) -> Scenario:
    """Starts with 1..max_targets targets (uniform); per frame each target moves to a
    uniformly chosen adjacent element that is neither equal nor adjacent to another target's
    (staying when there is none), then each dies with probability ``death`` and, while
    fewer than ``max_targets`` are present, one is born with probability ``birth`` in a
    uniformly chosen free element."""
    n_el = len(degree)
    adj = [set(table[e, : degree[e]].tolist()) for e in range(n_el)]
    elements = np.full((frames, max_targets), -1, dtype=np.int64)
    ids = np.full((frames, max_targets), -1, dtype=np.int64)
    live: dict = {}  # slot -> (id, element)
    nxt = 0

    def born(slot):
        nonlocal nxt
        free = np.flatnonzero(_free(adj, [e for _, e in live.values()], n_el))
        if free.size:
            live[slot] = (nxt, int(rng.choice(free)))
            nxt += 1

    for slot in range(int(rng.integers(1, max_targets + 1))):
        born(slot)
    for t in range(frames):
        if t > 0:
            for slot in sorted(live):
                tid, e = live[slot]
                others = [x for s, (_, x) in live.items() if s != slot]
                ok = _free(adj, others, n_el)
                moves = [m for m in table[e, : degree[e]] if ok[m]]
                if moves:
                    live[slot] = (tid, int(moves[int(rng.random() * len(moves)) % len(moves)]))
            for slot in sorted(live):
                if rng.random() < death:
                    del live[slot]
            if len(live) < max_targets and rng.random() < birth:
                born(min(s for s in range(max_targets) if s not in live))
        for slot, (tid, e) in live.items():
            elements[t, slot], ids[t, slot] = e, tid
    return Scenario(elements, ids)


def simulate_pair(mesh, table, degree, frames: int, d: float, rng) -> Scenario:
    """Exactly two targets held apart by ``d`` (disk radii): their midpoint does the random
    walk over the elements whose centroid lies within 0.9 - d / 2 of the centre, the axis
    turns slowly (a Gaussian walk of 0.05 rad per frame), and each target is the element
    nearest midpoint +- (d / 2) axis."""
    c = mesh.centroids
    inner = np.linalg.norm(c, axis=1) <= 0.9 - d / 2
    start = np.flatnonzero(inner)
    m = int(rng.choice(start))
    theta = rng.uniform(0, 2 * np.pi)
    elements = np.empty((frames, 2), dtype=np.int64)
    for t in range(frames):
        if t > 0:
            moves = [x for x in table[m, : degree[m]] if inner[x]]
            if moves:
                m = int(moves[int(rng.random() * len(moves)) % len(moves)])
            theta += 0.05 * rng.standard_normal()
        u = np.array([np.cos(theta), np.sin(theta)]) * d / 2
        for k, p in enumerate((c[m] + u, c[m] - u)):
            elements[t, k] = int(np.argmin(((c - p) ** 2).sum(1)))
    ids = np.tile(np.arange(2), (frames, 1))
    return Scenario(elements, ids)


def noisy_frames(joint, v0: np.ndarray, target: float, elements: np.ndarray, snr: float, rng):
    """(T, n) difference frames for ``elements`` (T, K) (-1 empty) with the paper's noise."""
    clean = joint.contributions_batch(np.ascontiguousarray(elements), float(target)).sum(axis=1)
    v = v0[None, :] + clean
    std = np.sqrt((v**2).mean(axis=1)) / 10 ** (snr / 20)
    return clean + std[:, None] * rng.standard_normal(clean.shape)
