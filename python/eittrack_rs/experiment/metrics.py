"""Multi-target metrics: GOSPA per frame (Rahmathullah, Garcia-Fernandez, Svensson 2017,
alpha = 2), its localisation / missed / false parts, and identity switches.

With alpha = 2 and cut-off c, for truth X and estimates Y,

    GOSPA^p = min over partial assignments g of
              sum_{(i, j) in g} d(x_i, y_j)^p + (c^p / 2) (|X| + |Y| - 2 |g|),

pairs only with d < c. Minimising sum min(d, c)^p over the full matchings of size
min(|X|, |Y|) and adding (c^p / 2) ||X| - |Y|| gives the same value (a pair at d >= c costs
c^p = the two unassigned halves), so one ``linear_sum_assignment`` does it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

#: The issue's parameters: p = 2, c = 0.3 disk radii.
P, C = 2.0, 0.3


@dataclass
class Gospa:
    """One frame: ``total`` = GOSPA (the p-th root); the parts add up to total^p."""

    total: float
    localisation: float
    missed: float
    false: float
    pairs: list  # (truth index, estimate index) with d < c


def gospa(truth, est, *, c: float = C, p: float = P) -> Gospa:
    x = np.asarray(truth, dtype=float).reshape(-1, 2)
    y = np.asarray(est, dtype=float).reshape(-1, 2)
    half = c**p / 2.0
    if len(x) == 0 or len(y) == 0:
        miss, false = half * len(x), half * len(y)
        return Gospa((miss + false) ** (1 / p), 0.0, miss, false, [])
    d = np.sqrt(((x[:, None, :] - y[None, :, :]) ** 2).sum(-1))
    rows, cols = linear_sum_assignment(np.minimum(d, c) ** p)
    pairs = [(int(i), int(j)) for i, j in zip(rows, cols) if d[i, j] < c]
    loc = float(sum(d[i, j] ** p for i, j in pairs))
    miss = half * (len(x) - len(pairs))
    false = half * (len(y) - len(pairs))
    return Gospa((loc + miss + false) ** (1 / p), loc, miss, false, pairs)


@dataclass
class SequenceMetrics:
    gospa: float  # mean over frames
    localisation: float  # mean over frames of each part of GOSPA^p
    missed: float
    false: float
    count_right: float  # fraction of frames with the right number of targets
    switches_per_100: float  # identity switches per true track per 100 frames of its life
    switches: int


def sequence_metrics(truth_pos, truth_ids, est_pos, est_labels) -> SequenceMetrics:
    """Per-sequence metrics from per-frame lists: ``truth_pos[t]`` (n_t, 2), ``truth_ids[t]``
    (n_t,), ``est_pos[t]`` (k_t, 2), ``est_labels[t]`` (k_t,).

    An identity switch: a true target assigned (GOSPA pair) to an estimate whose label differs
    from the label it was last assigned to."""
    g = [gospa(x, y) for x, y in zip(truth_pos, est_pos)]
    last: dict = {}
    switches, life = 0, 0
    for _fr, (gf, ids, labs) in enumerate(zip(g, truth_ids, est_labels)):
        life += len(ids)
        for i, j in gf.pairs:
            tid, lab = int(ids[i]), int(labs[j])
            if tid in last and last[tid] != lab:
                switches += 1
            last[tid] = lab
    counts = np.array([len(x) == len(y) for x, y in zip(truth_pos, est_pos)])
    return SequenceMetrics(
        gospa=float(np.mean([x.total for x in g])),
        localisation=float(np.mean([x.localisation for x in g])),
        missed=float(np.mean([x.missed for x in g])),
        false=float(np.mean([x.false for x in g])),
        count_right=float(counts.mean()),
        switches_per_100=100.0 * switches / life if life else 0.0,
        switches=switches,
    )
